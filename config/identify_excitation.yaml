# Identification run with alternating extrema of decaying random amplitude: shorter
# than forc, covers the plane less evenly (see config/identify_forc.yaml).
/**:
  ros__parameters:
    channels: [actuator]
reference_generator:
  ros__parameters:
    signal: excitation
    publish_as: command
    excitation_extrema: 200
    seed: 1
    amplitude: 1.0
    rate: 1000.0
    duration: 20.0
    start_delay: 1.0
    min_subscribers: 2        # the plant (or actuator driver) and the recorder
plant_simulator:
  ros__parameters:
    mesh: 40
    mode: continuous
    density: identify_plant.npy
    input_range: [-1.0, 1.0]
    output_range: [-0.8, 1.2]
    noise_std: 0.001
