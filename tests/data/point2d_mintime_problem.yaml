# The point mass from rest at the origin to rest at (5, 5) in minimum time, t_f ∈ [1, 10] s, a
# little control effort so that the optimum is unique (pure minimum time is bang-bang). K = 11
# nodes: coarse enough that, held at the nodes only, the path cuts the circle between them.
model: point2d_mintime.yaml
horizon: {t_f: {min: 1.0, max: 10.0, guess: 5.0}, K: 12, substeps: 2}
boundary:
  final: {px: 5.0, py: 5.0, vx: 0.0, vy: 0.0}
cost:
  terminal: t_f
  running: 0.05 * sum_sq(a)
ptr:
  guess_input: "[0.1, 0.1]"
initial_states:
  test:
    base: {px: 0.0, py: 0.0, vx: 0.0, vy: 0.0}
    uniform: {px: [-0.3, 0.3], py: [-0.3, 0.3]}
    count: 3
    seed: 2
