# Judge an identified model offline against the actuator of config/identify_forc.yaml:
#   preisach-ff simulate runs/identified/identified.yaml config/identify_check.yaml
# The compensator's model comes from identified.yaml (the first file); this file, applied
# after it, puts back the true actuator as the plant and runs the paper's chirp.
/**:
  ros__parameters:
    channels: [actuator]
compensator:
  ros__parameters:
    method: implicit
    gain: 6000.0
reference_generator:
  ros__parameters:
    signal: chirp
    amplitude: 0.9
    offset: 0.2               # inside the actuator's output range [-0.8, 1.2]
    duration: 10.0
    rate: 1000.0
plant_simulator:
  ros__parameters:
    mesh: 40
    mode: continuous
    density: identify_plant.npy
    reversible: [0.0]         # none of its own (the identified file's R is the model's)
    input_range: [-1.0, 1.0]
    output_range: [-0.8, 1.2]
    noise_std: 0.001
