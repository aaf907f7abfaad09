# Planar quadrotor from hover to hover 6 m away past two keep-out circles in minimum time
# (free t_f ∈ [1, 10] s), plus a small thrust-effort term that makes the optimum unique (pure
# minimum time is bang-bang). Quick: for the vehicle suite (tools/bench_suite.py) and CI.
model: ../models/planar_quadrotor.yaml

horizon:
  t_f: {min: 1.0, max: 10.0, guess: 4.0}
  K: 31
  substeps: 6                   # RK4 substeps: with 2 the optimum's fast pitch left solve_ivp defects of 1.5e-4

boundary:
  final: {x: 6.0, z: 1.0, theta: 0.0, vx: 0.0, vz: 0.0, omega: 0.0}

cost:
  terminal: t_f                         # minimum time [s]
  running: 0.01 * sum_sq(T - [2.4525, 2.4525])   # ∫ ‖T − T_hover‖² dt, small

ptr:
  guess_input: "[2.4525, 2.4525]"      # hover: m g / 2 per rotor

initial_states:
  test:
    base: {x: 0.0, z: 1.0, theta: 0.0, vx: 0.0, vz: 0.0, omega: 0.0}
    uniform: {x: [-0.3, 0.3], z: [0.8, 1.2], vx: [-0.3, 0.3], vz: [-0.2, 0.2]}
    count: 6
    seed: 3
