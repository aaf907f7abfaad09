# Dubins car to a pose 9 m ahead past two keep-out circles in minimum time (at constant speed:
# the shortest path), free t_f ∈ [8, 30] s, with a small turn-rate effort term.
# Quick: for the vehicle suite (tools/bench_suite.py) and CI.
model: ../models/dubins.yaml

horizon:
  t_f: {min: 8.0, max: 30.0, guess: 12.0}
  K: 31
  substeps: 2

boundary:
  final: {px: 9.0, py: 0.0, psi: 0.0}

cost:
  terminal: t_f                     # minimum time [s]
  running: 0.1 * sum_sq(omega)      # ∫ ω² dt, small

initial_states:
  test:
    base: {px: 0.0, py: 0.0, psi: 0.0}
    uniform: {py: [-0.3, 0.3], psi: [-0.3, 0.3]}
    count: 6
    seed: 4
