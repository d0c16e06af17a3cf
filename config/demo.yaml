# Short closed-loop demo: 3 s of a 0.9-amplitude chirp from 0.1 to 3 Hz, C0-continuous
# model and implicit integration at the 1 kHz reference rate (K = 6000).
/**:
  ros__parameters:
    channels: [actuator]
    mesh: 400
    mode: continuous
    density: gaussian
    density_mean: [0.2, -0.2]
    density_cov: [0.15, 0.05, 0.05, 0.15]
    input_range: [-1.0, 1.0]
    output_range: [-1.0, 1.0]
    initial_state: negative

compensator:
  ros__parameters:
    gain: 6000.0
    method: implicit
    command_limits: [-1.0, 1.0]
    initial_command: 0.0
    reference_timeout: 0.1
    reference_depth: 1000     # queue every 1 kHz sample: the run must lose none

plant_simulator:
  ros__parameters:
    noise_std: 0.0
    lag_time_constant: 0.0

reference_generator:
  ros__parameters:
    signal: chirp
    rate: 1000.0
    duration: 3.0
    amplitude: 0.9
    f0: 0.1
    f1: 3.0
    start_delay: 1.0
