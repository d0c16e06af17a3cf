# Paper scenario (Ruderman, ECC 2023, section V): uniform density, zigzag of 10 periods, amplitude 0.1 -> 1.0 over 10 s (Fig. 7).
# A ROS 2 parameters file: `ros2 run preisach_ff <node> --ros-args --params-file <this>`,
# and `preisach-ff simulate <this>` runs the same experiment offline.
/**:
  ros__parameters:
    channels: [actuator]
    mesh: 400                 # 80200 hysterons
    mode: discrete            # the paper's relay hysterons (staircase y*)
    density: uniform
    input_range: [-1.0, 1.0]
    output_range: [-1.0, 1.0]
    initial_state: negative   # model and plant start at negative saturation

compensator:
  ros__parameters:
    gain: 6000.0              # K
    method: explicit          # forward Euler, as in the paper
    max_step: 1.0e-5          # h = 10 us
    command_limits: [-1.0, 1.0]
    initial_command: 0.0      # u0
    reference_timeout: 0.1
    reference_depth: 1000     # queue every 1 kHz sample: the run must lose none

plant_simulator:
  ros__parameters:
    noise_std: 0.0
    lag_time_constant: 0.0    # the plant is an identical model

reference_generator:
  ros__parameters:
    rate: 1000.0              # reference sampled at 1 kHz
    duration: 10.0
    signal: zigzag
    periods: 10
    amplitude_start: 0.1
    amplitude_end: 1.0
