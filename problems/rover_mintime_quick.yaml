# Rover to a parking pose in minimum time: a free final time t_f ∈ [2, 30] s by time dilation,
# plus a small control-effort term so that the optimum is unique (pure minimum time is
# bang-bang, where PTR creeps). Quick: for CI and the README.
model: ../models/rover.yaml

horizon:
  t_f: {min: 2.0, max: 30.0, guess: 10.0}
  K: 21
  substeps: 2

boundary:
  final: {px: 8.0, py: 0.0, theta: 0.0, v: 0.0}

cost:
  terminal: t_f                          # minimum time
  running: 0.05 * sum_sq(u)              # ∫ dt with Δt = t_f / (K − 1): spec/cost.py

ptr:                                     # w_tr, w_nu, eps_*: the defaults (scaling auto, adaptive)
  max_iterations: 60
  stop: paper
  guess_input: "[0.2, 0.0]"

initial_states:
  train:
    base: {px: 0.0, py: 0.0, theta: 0.0, v: 0.0}
    grid: {py: [-2.0, 2.0], theta: [-0.5, 0.5]}
  validation:
    base: {px: 0.0, py: 0.0, theta: 0.0, v: 0.0}
    grid: {py: [-1.0, 1.0]}
  test:
    base: {px: 0.0, py: 0.0, theta: 0.0, v: 0.0}
    uniform: {py: [-2.0, 2.0], theta: [-0.5, 0.5], v: [0.0, 0.5]}
    count: 4
    seed: 5

gps:                                     # w_trp and gps.lqr: the defaults, in the vehicle's magnitudes (record 0034)
  samples: 4
  sigma: {px: 0.05, py: 0.05, theta: 0.02, v: 0.02}
  # a tiny run (docs/adding-a-model.md, "Keep `run` small"): a [64, 64] network (record 0045), 1000
  # Adam steps per iteration, the default 8 iterations (record 0039: 2 left the swing-ups' policies
  # undertrained); the imitation baseline's fit 2000 steps (the default 20000) on 20 samples per
  # training state (100), scored every 200 (500); `gps.baseline: none` drops it
  network: {hidden: [64, 64], activation: relu, project_inputs: true}
  train: {batch: 256, lr: 1.0e-3, lr_final: 1.0e-4, steps: 1000}
  max_iterations: 8
  min_iterations: 8
  imitation: {samples: 20, steps: 2000, check_every: 200}

execution: {workers: 1}
