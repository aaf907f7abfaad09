# Quadrotor from hover to hover past two keep-out cylinders, minimum control effort
# (a quadratic running cost, integrated over the horizon with Δt). Quick: for CI and the README.
#
# The keep-out constraints are non-convex: at a reference through an obstacle's centre the
# linearization of ||r_xy - c|| is 0/0; PTR re-linearizes such a row at a slightly moved point and
# `solve` names it (gps_casadi.scp.linearization), so a guess may pass through a centre
# (tests/test_solve_report.py puts a node of the straight line on obstacle 2's).
model: ../models/quadrotor.yaml

horizon: {t_f: 4.0, K: 21, substeps: 2}

boundary:
  final: {rx: 6.0, ry: 0.0, rz: 1.0, vx: 0.0, vy: 0.0, vz: 0.0}

cost:
  running: sum_sq(a + g_I)      # control effort above hover: ∫ ||a + g||^2 dt (into Clarabel's P)

ptr:                            # w_tr, w_nu, eps_*: the defaults (scaling auto, adaptive trust region)
  max_iterations: 50
  stop: paper
  guess_input: "[0, 0, 9.81]"   # hover: ||a|| >= a_min linearizes well there

initial_states:
  # training and validation states drawn in the test box (vx included), as tools/gps_weights.py
  # draws them for a suite file (48 and 8, seeds 1000 and 1001; record 0045); from the 4-state grid
  # at vx = 0 PTR needed 3.90 / 3.40 iterations from the policy (seeds 0 / 1), from these 2.50 /
  # 2.40 (record 0051)
  train:
    base: {rx: 0.0, ry: 0.0, rz: 1.0, vx: 0.0, vy: 0.0, vz: 0.0}
    uniform: {ry: [-0.4, 0.4], rz: [0.8, 1.4], vx: [0.0, 0.5]}
    count: 48
    seed: 1000
  validation:
    base: {rx: 0.0, ry: 0.0, rz: 1.0, vx: 0.0, vy: 0.0, vz: 0.0}
    uniform: {ry: [-0.4, 0.4], rz: [0.8, 1.4], vx: [0.0, 0.5]}
    count: 8
    seed: 1001
  test:
    base: {rx: 0.0, ry: 0.0, rz: 1.0, vx: 0.0, vy: 0.0, vz: 0.0}
    uniform: {ry: [-0.4, 0.4], rz: [0.8, 1.4], vx: [0.0, 0.5]}
    count: 4
    seed: 11

gps:                            # w_trp and gps.lqr: the defaults, in the vehicle's magnitudes (record 0034)
  samples: 4
  sigma: {rx: 0.05, ry: 0.05, rz: 0.05, vx: 0.05, vy: 0.05, vz: 0.05}
  # a tiny run (docs/adding-a-model.md, "Keep `run` small"): a [64, 64] network (record 0045), 1000
  # Adam steps per iteration, the default 8 iterations (record 0039: 2 left the swing-ups' policies
  # undertrained); the imitation baseline's fit 2000 steps (the default 20000) on 20 samples per
  # training state (100), scored every 200 (500); `gps.baseline: none` drops it
  network: {hidden: [64, 64], activation: relu, project_inputs: true}
  train: {batch: 256, lr: 1.0e-3, lr_final: 1.0e-4, steps: 1000}
  max_iterations: 8
  min_iterations: 8
  imitation: {samples: 20, steps: 2000, check_every: 200}
  # no on-policy samples (the default's 4 rollouts per trajectory; not a key of the snippet): PTR
  # from the policy 2.40 / 2.30 / 2.30 / 2.40 iterations at seeds 0-3 (with them 2.50 / 2.40 /
  # 2.80 / 2.20; imitation 2.50 / 2.60 / 2.70 / 2.30), rollouts meeting the final conditions
  # 3 / 7 / 5 / 4 (2 / 3 / 2 / 4; imitation 3 / 3 / 3 / 2) (record 0053)
  on_policy: 0

execution: {workers: 1}
