# Kinematic bicycle passing a parked car: 30 m along the right lane in 3 s, back in the lane
# (py = −1, ψ = 0) at the end, minimum ∫ a² + (10 δ)² dt. The straight line runs through the
# parked car. Quick: for the vehicle suite (tools/bench_suite.py) and CI.
model: ../models/bicycle.yaml

horizon: {t_f: 3.0, K: 31, substeps: 2}

boundary:
  final: {px: 30.0, py: -1.0, psi: 0.0}    # the speed is free

cost:
  running: "sum_sq([acc, 10 * delta])"     # ∫ a² + (10 δ)² dt

initial_states:
  test:
    base: {px: 0.0, py: -1.0, psi: 0.0, v: 10.0}
    uniform: {py: [-1.3, -0.7], psi: [-0.05, 0.05], v: [9.0, 11.0]}
    count: 6
    seed: 5
