# Reversing a truck and trailer onto a loading bay: from 14–18 m in front of the bay, up to 2 m
# to either side and 10° off, at rest, backwards to the bay (the trailer's axle at the origin,
# both headings 0) at rest in 20 s, minimum ∫ a² + (5 φ)² dt, without a jackknife. Reversing is
# the trailer's unstable direction: the steering must keep catching the trailer angle. Quick: for
# the vehicle suite (tools/bench_suite.py) and CI.
model: ../models/truck_trailer.yaml

horizon: {t_f: 20.0, K: 41, substeps: 3}

boundary:
  final: {px: 0.0, py: 0.0, th0: 0.0, th1: 0.0, v: 0.0}

cost:
  running: "sum_sq([acc, 5 * phi])"        # ∫ a² + (5 φ)² dt

initial_states:
  test:
    base: {px: 16.0, py: 0.0, th0: 0.0, th1: 0.0, v: 0.0}
    uniform: {px: [14.0, 18.0], py: [-2.0, 2.0], th0: [-0.17, 0.17], th1: [-0.17, 0.17]}
    count: 6
    seed: 10
