# Quadrotor from hover through two gates (at nodes 10 and 20 of 31) to hover 9 m away, minimum
# time (free t_f ∈ [2, 10] s) plus a small effort term ∫‖a + g‖² dt.
# Quick: for the vehicle suite (tools/bench_suite.py) and CI.
model: ../models/gates_quadrotor.yaml

horizon:
  t_f: {min: 2.0, max: 10.0, guess: 5.0}
  K: 31
  substeps: 2

boundary:
  final: {rx: 9.0, ry: 0.0, rz: 1.0, vx: 0.0, vy: 0.0, vz: 0.0}

cost:
  terminal: t_f                     # minimum time [s]
  running: 0.01 * sum_sq(a + g_I)   # ∫ ‖a + g‖² dt, small

ptr:
  guess_input: "[0, 0, 9.81]"       # hover

initial_states:
  test:
    base: {rx: 0.0, ry: 0.0, rz: 1.0, vx: 0.0, vy: 0.0, vz: 0.0}
    uniform: {rx: [-0.5, 0.5], ry: [-0.5, 0.5], rz: [0.8, 1.2]}
    count: 6
    seed: 7
