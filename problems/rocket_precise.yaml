# The paper's experiment at full size, the precise mode of issue 15 (decision records 0025 to 0028 in
# docs/decisions/): problems/rocket_paper.yaml with six changes and nothing else.
extends: rocket_paper.yaml

ptr:
  # q(t_f): its vector part fixed, q_w left to the unit norm (rocket_paper.yaml pins the paper's `all`): with
  # the four components fixed a rollout more than 0.16 deg off the final attitude cannot be confirmed by
  # the first subproblem (nu = ||q_v||^2/2 > eps_nu; record 0027)
  quaternion_final: vector

initial_states:
  train:                       # the paper's 3^6 grid, then as many states uniform in its box (seed other
    uniform:                   # than the test set's): the test states lie between the grid's points (test
      rx: [2.0, 3.0]           # attitude errors were 3x the training states' without them)
      rz: [2.0, 3.0]
      vx: [-0.1, 0.1]
      vy: [-0.1, 0.1]
      roll_deg: [-15.0, 15.0]
      pitch_deg: [-15.0, 15.0]
    count: 729
    seed: 1

gps:
  # the optimum's switching thrust is harder to fit than the plateau's; with 3 x 50 the optimal-mode
  # policy lands twice as far off
  network: {hidden: [128, 128, 128]}
  # polish: after the last iteration one more fit of 30k steps on its samples, lr 1e-3 -> 1e-5
  # (record 0028): each iteration's fit is one noisy draw of the network (validation |dr_f| moved by
  # +-25 % between the last iterations); the polish lands 20-35 % closer on three runs of the mode
  train: {polish_steps: 30000, polish_lr_final: 1.0e-5}
  # references (and the policy) fly the optimum's fuel instead of the paper rule's plateau (8.5e-3 short)
  mode: optimal
  optimal_steps: 3             # PTR steps per trajectory after the penalized step
  on_policy: 5                 # the deployed policy's own rollouts per trajectory, labelled by the
                               # reference's LQR feedback (DAgger-style; x_init + 4 perturbed starts)
