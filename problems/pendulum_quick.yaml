# Pendulum swing-up: from near the bottom to upright at rest in 5 s with a torque below m g l,
# minimum ∫τ² dt. Quick: for the vehicle suite (tools/bench_suite.py) and CI.
model: ../models/pendulum.yaml

horizon: {t_f: 5.0, K: 41, substeps: 3}

boundary:
  final: {theta: 3.141592653589793, omega: 0.0}

cost:
  running: sum_sq(tau)            # ∫ τ² dt [N² m² s]

initial_states:
  test:
    base: {theta: 0.0, omega: 0.0}
    uniform: {theta: [-0.4, 0.4], omega: [-1.0, 1.0]}
    count: 8
    seed: 2
