# The point mass from (0, 0) to (5, 5) at rest in 5 s: the straight-line guess passes through
# the centre of obstacle1, where the gradient of R1 - ||p - c1|| is 0/0.
model: point2d.yaml
horizon: {t_f: 5.0, K: 21, substeps: 4}
boundary:
  final: {px: 5.0, py: 5.0, vx: 0.0, vy: 0.0}
cost:
  running: s
# ptr: every setting at its default (scaling: auto, trust_region: adaptive, w_tr = 1 the first
# iteration's weight); unscaled with a fixed w_tr = 1 it loses 3 of the 5 states to the
# 50-iteration limit here
initial_states:
  test:
    base: {px: 0.0, py: 0.0, vx: 0.0, vy: 0.0}
    uniform: {px: [-0.5, 0.5], py: [-0.5, 0.5], vx: [-0.2, 0.2], vy: [-0.2, 0.2]}
    count: 4
    seed: 1
