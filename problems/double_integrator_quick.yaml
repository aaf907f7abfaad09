# Minimum fuel (∫‖a‖₁ dt: per-axis thrusters) to rest at the origin with a price on time, free
# t_f ∈ [2, 20] s: J = ∫‖a‖₁ dt + 0.2 t_f. Linear dynamics, made non-convex by the free t_f's
# time dilation; the L1 optimum is bang-off-bang. Quick: for the vehicle suite and CI.
model: ../models/double_integrator.yaml

horizon:
  t_f: {min: 2.0, max: 20.0, guess: 6.0}
  K: 31
  substeps: 1

boundary:
  final: {px: 0.0, py: 0.0, vx: 0.0, vy: 0.0}

cost:
  terminal: 0.2 * t_f
  running: {kind: norm1, expr: a}

initial_states:
  test:
    base: {px: 0.0, py: 0.0, vx: 0.0, vy: 0.0}
    uniform: {px: [2.0, 5.0], py: [-3.0, 3.0], vx: [-0.5, 0.5], vy: [-0.5, 0.5]}
    count: 6
    seed: 8
