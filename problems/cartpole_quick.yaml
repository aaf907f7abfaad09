# Cart-pole swing-up: from hanging at rest near the track's centre to upright at rest at x = 0
# in 2 s, minimum ∫F² dt. Quick: for the vehicle suite (tools/bench_suite.py) and CI.
model: ../models/cartpole.yaml

horizon: {t_f: 2.0, K: 41, substeps: 3}

boundary:
  final: {x: 0.0, theta: 3.141592653589793, xd: 0.0, thd: 0.0}

cost:
  running: sum_sq(F)              # ∫ F² dt [N² s]

initial_states:
  test:
    base: {x: 0.0, theta: 0.0, xd: 0.0, thd: 0.0}
    uniform: {x: [-0.3, 0.3], theta: [-0.3, 0.3], xd: [-0.2, 0.2], thd: [-0.5, 0.5]}
    count: 8
    seed: 1
