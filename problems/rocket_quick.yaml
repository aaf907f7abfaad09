# Quick variant of the paper's experiment, rocket_paper.yaml (same physics, horizon and settings,
# small validation/test sets, short training): the README's main command and the tests' problem. GPS and the imitation baseline
# train on the paper's 3^6 grid (set gps_train) with 6 GPS iterations; the whole `run`
# (data sets, GPS, imitation, evaluation with the 18-pair sweeps) takes ~2.5 min on 2 cores.
# The small sets train/validation/test are also what the tests and golden files use.
extends: rocket_paper.yaml

initial_states:
  train:                       # 2^3 = 8 corners of the paper's grid (null: the axis is not varied)
    grid: {rx: [2.0, 3.0], rz: [2.0, 3.0], vx: null, vy: null, roll_deg: [-15.0, 15.0], pitch_deg: null}
  validation:                  # 2 x 1 x 2 = 4 states
    grid: {rz: [2.5], roll_deg: null, pitch_deg: [-10.0, 10.0]}
  test:
    count: 4
  gps_train:                   # the paper's 3^6 = 729 training grid (gps.train_set)
    base: {m: 2.0, rx: 0.0, ry: 0.0, rz: 0.0, vx: 0.0, vy: 0.0, vz: -1.0,
           roll_deg: 0.0, pitch_deg: 0.0, yaw_deg: 0.0, wx: 0.0, wy: 0.0, wz: 0.0}
    grid:
      rx: [2.0, 2.5, 3.0]
      rz: [2.0, 2.5, 3.0]
      vx: [-0.1, 0.0, 0.1]
      vy: [-0.1, 0.0, 0.1]
      roll_deg: [-15.0, 0.0, 15.0]
      pitch_deg: [-15.0, 0.0, 15.0]

gps:
  train_set: gps_train         # the initial states GPS and the imitation baseline train on
  # Measured on this grid (RK4 validation rollouts, mean |dr_f| by iteration): 6000 steps per
  # iteration 1.38, 0.079, 0.022, 0.016, 0.014, 0.011, 0.010, 0.0094 (8 iterations); 5 iterations of
  # 5000 steps ended at 0.019, too close to the 0.02 aim. 6 x 6000 keeps the whole run near 2.5 min.
  train: {steps: 6000}
  max_iterations: 6
  min_iterations: 6
  # the imitation baseline: 100 LQR samples around each PTR solution, 10000 Adam steps (the
  # default 20000 at full size), the validation check every 500 steps keeping the best checkpoint
  imitation: {steps: 10000}
