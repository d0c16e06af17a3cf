# Drift scenario (issues 21, 32): the plant's hysteresis changes at 60 s of reference time
# (density_after: another density, drift_after.npy; reversible_after: the reversible part
# from 0.1 to 0.05 below the middle of the input range and 0.15 above); the online
# identifier keeps a recursive estimate of every channel's model from the running loop and
# swaps a better one in (docs/keeping_current.md).  K = 6000 implicit, compensator M = 40
# continuous, plant n = 400 discrete; the reference a 0.9-amplitude chirp sweeping from
# 0.2 to 0.6 Hz over the run's 180 s.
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
