# Drift scenario (issue 21): the plant's hysteresis changes at 60 s of reference time
# (density_after, reversible_after); the online identifier refits the compensator's model
# from the running loop and swaps it in.  K = 6000 implicit, compensator M = 40
# continuous, plant n = 400 discrete; a 0.9-amplitude sine of 0.5 Hz whose amplitude
# breathes (the reference a positioning user runs), 180 s.
#   preisach-ff simulate config/drift.yaml --out out/drift
/**:
  ros__parameters:
    channels: [actuator]
    density: gaussian
    density_mean: [0.2, -0.2]
    density_cov: [0.15, 0.05, 0.05, 0.15]
    reversible: [0.1]
    input_range: [-1.0, 1.0]
    output_range: [-1.0, 1.0]
    initial_state: negative

compensator:
  ros__parameters:
    mesh: 40
    mode: continuous
    gain: 6000.0
    method: implicit
    command_limits: [-1.0, 1.0]
    reference_depth: 1000

plant_simulator:
  ros__parameters:
    mesh: 400
    mode: discrete
    density_after: drift_after.npy      # 100 x 100, resampled onto the plant mesh
    reversible_after: [0.05, 0.15]
    change_at: 60.0

reference_generator:
  ros__parameters:
    signal: chirp
    rate: 1000.0
    duration: 180.0
    amplitude: 0.9
    f0: 0.2
    f1: 0.6
    start_delay: 1.0

online_identifier:
  ros__parameters:
    apply: true
    out_dir: identifier
