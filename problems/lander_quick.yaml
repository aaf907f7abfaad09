# 3-DoF lander, minimum fuel (maximum final mass) with a fixed final time. Quick: small sets and a
# tiny GPS, for CI (tests/test_vehicles.py) and the README's vehicle table.
model: ../models/lander3dof.yaml

horizon: {t_f: 5.0, K: 21, substeps: 3}

boundary:
  final: {rx: 0.0, ry: 0.0, rz: 0.0, vx: 0.0, vy: 0.0, vz: 0.0}   # m(t_f) is free

cost:
  terminal: -m                  # minimum fuel

ptr:                            # w_tr, w_nu, eps_*: the defaults (scaling auto, adaptive trust region)
  max_iterations: 50
  stop: paper
  # hover-like thrust: at T = 0 the linearized ||T|| >= T_min (and the mass rate) is undefined
  guess_input: "[0, 0, m * norm_2(g_I)]"

initial_states:
  # training and validation states drawn in the test box (vx included), as tools/gps_weights.py
  # draws them for a suite file (48 and 8, seeds 1000 and 1001; record 0045); the 4-state grid at
  # vx = 0 left every rollout of either policy outside the final conditions (record 0051)
  train:
    base: {rx: 0.0, ry: 0.0, rz: 6.0, vx: 0.0, vy: 0.0, vz: -1.0, m: 2.0}
    uniform: {rx: [1.5, 3.0], ry: [-1.0, 1.0], vx: [-0.2, 0.2]}
    count: 48
    seed: 1000
  validation:
    base: {rx: 0.0, ry: 0.0, rz: 6.0, vx: 0.0, vy: 0.0, vz: -1.0, m: 2.0}
    uniform: {rx: [1.5, 3.0], ry: [-1.0, 1.0], vx: [-0.2, 0.2]}
    count: 8
    seed: 1001
  test:
    base: {rx: 0.0, ry: 0.0, rz: 6.0, vx: 0.0, vy: 0.0, vz: -1.0, m: 2.0}
    uniform: {rx: [1.5, 3.0], ry: [-1.0, 1.0], vx: [-0.2, 0.2]}
    count: 4
    seed: 7

gps:                            # w_trp and gps.lqr: the defaults, in the vehicle's magnitudes (record 0034)
  samples: 4
  sigma: {rx: 0.1, ry: 0.1, rz: 0.1, vx: 0.05, vy: 0.05, vz: 0.05}
  # the samples' terminal weight Q_f = 1000 Q (the schema's 10 Q): flown from the policy's states
  # at node 5, the samples' law lands r 0.09-0.20 off at 10 Q (tolerance 0.06), 0.011 at 1000 Q
  # (tools/teacher_gap.py); PTR from the policy then 1.50 / 1.60 iterations against imitation's
  # 2.00 / 1.90 at seeds 0 / 1 (record 0051)
  lqr: {Q_f_factor: 1000.0}
  # a tiny run (docs/adding-a-model.md, "Keep `run` small"): a [64, 64] network (record 0045), 1000
  # Adam steps per iteration, the default 8 iterations (record 0039: 2 left the swing-ups' policies
  # undertrained); the imitation baseline's fit 2000 steps (the default 20000) on 20 samples per
  # training state (100), scored every 200 (500); `gps.baseline: none` drops it
  network: {hidden: [64, 64], activation: relu, project_inputs: true}
  train: {batch: 256, lr: 1.0e-3, lr_final: 1.0e-4, steps: 1000}
  max_iterations: 8
  min_iterations: 8
  imitation: {samples: 20, steps: 2000, check_every: 200}

execution: {workers: 1}
