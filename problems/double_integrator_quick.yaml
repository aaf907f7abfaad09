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

# GPS at quick size comes from tools/gps_weights.py's overlay (its QUICK_GPS, 48 training and 8
# validation states drawn in the test box); this vehicle's own key (record 0053): no on-policy
# samples. The policy's rollouts run at its time head's t_f, 0.75-1.06 s rms off the t_f of the
# references whose node-indexed LQR labels them, so at the brake the labels belong to other times;
# with them no GPS rollout met the final conditions (0/10 at seeds 0-3), without them 3, 3, 3, 2
# (imitation 3, 2, 2, 5) and PTR from the policy 9.80 / 9.10 iterations (imitation 10.70 / 10.00)
gps:
  on_policy: 0
