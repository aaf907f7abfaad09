# Spacecraft slew from yaw 75-95 deg (small roll and pitch, at rest) to the identity at rest in
# 20 s, minimum ∫‖τ‖² dt; the straight line sweeps the boresight through the Sun's keep-out cone.
# Quick: for the vehicle suite (tools/bench_suite.py) and CI.
model: ../models/spacecraft.yaml

horizon: {t_f: 20.0, K: 31, substeps: 2}

boundary:
  final: {q: [1.0, 0.0, 0.0, 0.0], w: [0.0, 0.0, 0.0]}

cost:
  running: 1.0e4 * sum_sq(tau)             # ∫ ‖τ‖² dt, in (0.01 N m)² s

initial_states:
  test:
    base: {roll_deg: 0.0, pitch_deg: 0.0, yaw_deg: 85.0, wx: 0.0, wy: 0.0, wz: 0.0}
    uniform: {roll_deg: [-10.0, 10.0], pitch_deg: [-10.0, 10.0], yaw_deg: [75.0, 95.0]}
    count: 6
    seed: 6
