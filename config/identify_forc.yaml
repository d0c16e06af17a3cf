# Identification run: the reference generator drives the actuator open loop with
# first-order reversal curves (publish_as: command), the plant simulator (or a real
# actuator driver, plant:=false) answers, the recorder keeps /commands and /output.
#   ros2 launch preisach_ff identify.launch.py config:=<this file> output:=run.mcap
#   preisach-ff simulate config/identify_forc.yaml --out runs/identify_forc  (offline)
#   preisach-ff identify runs/identify_forc/run.mcap --out runs/identified
/**:
  ros__parameters:
    channels: [actuator]
reference_generator:
  ros__parameters:
    signal: forc
    publish_as: command
    forc_levels: 16
    amplitude: 1.0
    rate: 1000.0
    duration: 30.0
    start_delay: 1.0
    min_subscribers: 2        # the plant (or actuator driver) and the recorder
plant_simulator:
  ros__parameters:
    # An actuator whose density is none of the built-in ones (a two-peak mixture,
    # see config/identify_plant.npy); replace this node by the real driver.
    mesh: 40
    mode: continuous
    density: identify_plant.npy
    input_range: [-1.0, 1.0]
    output_range: [-0.8, 1.2]
    noise_std: 0.001
