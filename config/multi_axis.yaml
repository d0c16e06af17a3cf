# Three-axis nanopositioning stage: one compensator channel per axis, each axis with its
# own hysteresis (density), gain and limits; the plant simulator's axes likewise.
# Per-channel sections override the node's values for that channel only (config/README.md):
#   ros2 param set /compensator x.gain 8000.0      # one axis, live
#   ros2 param set /compensator gain 5000.0        # every axis without its own gain
/**:
  ros__parameters:
    channels: [x, 'y', z]       # quoted: the ROS 2 parser reads a bare y as true
    mesh: 400
    mode: continuous
    density: gaussian            # default for every channel
    density_mean: [0.2, -0.2]
    density_cov: [0.15, 0.05, 0.05, 0.15]
    input_range: [-1.0, 1.0]
    output_range: [-1.0, 1.0]
    initial_state: negative
    y:
      density_mean: [0.3, -0.1]  # a wider, shifted loop on y
      density_cov: [0.2, 0.08, 0.08, 0.2]
    z:
      density: uniform           # the z actuator: uniform density, smaller stroke
      input_range: [-0.5, 0.5]

compensator:
  ros__parameters:
    gain: 6000.0                 # K
    method: implicit
    command_limits: [-1.0, 1.0]
    initial_command: 0.0
    reference_timeout: 0.1
    reference_depth: 1000
    x:
      gain: 8000.0
    z:
      command_limits: [-0.5, 0.5]  # the z stroke

plant_simulator:
  ros__parameters:
    noise_std: 0.0
    lag_time_constant: 0.0
    z:
      lag_time_constant: 0.0005  # a slower driver on z

reference_generator:
  ros__parameters:
    rate: 1000.0
    duration: 3.0
    signal: chirp
    amplitude: 0.9
    f0: 0.1
    f1: 3.0
