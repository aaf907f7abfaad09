# The paper's experiment as published (Kim, Elango, Malyuta, Acikmese; Table 1, section 4, Algorithm 1):
# problems/rocket.yaml with the paper's PTR (fixed trust region w_tr = 1 in the model's units, no
# scaling, all four quaternion components fixed at t_f) and its GPS (paper-mode references from the
# straight-line guess, 3 x 50 network, w_trp = 10, S = 20). It reproduces Tables 2 and 3 as
# docs/REPRODUCTION.md states; rocket.yaml itself trains with the schema's default recipe.
# Every setting below was the whole of rocket.yaml's ptr and gps sections until 2026-12-24 (rocket.yaml
# keeps the input guess; polish_steps: 0 and polish_loss: raw undo its polish).
extends: rocket.yaml

initial_states:
  train: {uniform: null, count: null, seed: null}   # the paper's 3^6 grid alone

ptr:
  w_nu: 1.0e4                  # virtual-control weight (Table 1)
  w_tr: 1.0                    # trust-region weight
  trust_region: fixed          # the paper's fixed w_tr (and the optimal stop's continuation)
  scaling: none                # the paper's units: the golden iterates are made without scaling
  quaternion_final: all        # the paper's x(t_f) = x_f on all four of q (golden iterates, records);
                               # `vector` (the default) leaves q_w to the unit norm (decision record 0027)
  eps_nu: 1.0e-6               # stop: sum ||nu_k||_1 <= eps_nu
  eps_tr: 1.0e-3               # stop: sum ||dx_k||^2 + ||du_k||^2 <= eps_tr
  max_iterations: 50           # the paper's limit
  stop: paper                  # paper | optimal
  optimal:                     # used when stop = optimal (after the paper rule holds)
    rel_cost_tol: 1.0e-6       # stop once |J_i - J_{i-1}| <= rel_cost_tol |J_i| ...
    patience: 5                # ... for this many consecutive iterations
    w_tr_factor: 0.25          # continuation: w_tr <- max(w_tr_min, w_tr * factor) per iteration; on the
                               # 100 test states 0.25 reached the same final masses as 0.5 (mean equal to
                               # 1e-6) in 3 fewer iterations from straight-line, 4 fewer from the policy
    w_tr_min: 1.0e-3           # 1e-4 oscillates (defects ~1e-2); 1e-2 creeps 5x slower
    defect_tol: 1.0e-4         # an iterate with a larger nonlinear defect tightens w_tr again
    retries: 3                 # a subproblem Clarabel cannot finish in the continuation is retried tighter
    max_iterations: 300
  # Scaling and solver settings, measured on the 100 test states (tools/bench_ptr.py --tune and
  # the grid run): nu = nu_scale (nu+ - nu-) brings the 1-norm's cost coefficient from 1e4 to 1e2
  # and Clarabel from ~22 to ~14 interior-point iterations; iterative refinement off with a small
  # static regularization halves each iteration. Same PTR iterations, final masses within 1.2e-5.
  nu_scale: 0.01
  # no equilibration: the same iterations to the paper rule and the optimum on the 729-state grid,
  # fewer interior-point iterations, and the solver is kept between trajectories (decision record
  # 0023 in docs/decisions/)
  clarabel: {iterative_refinement_enable: false, static_regularization_constant: 1.0e-10, equilibrate_enable: false}


gps:
  reference_parameters: null   # the references at the model's own bounds (rocket.yaml moves one)
  w_trp: 10.0                  # policy trust-region weight (Table 1)
  samples: 20                  # S, LQR-perturbed samples per trajectory and iteration
  # sigma of the initial-state noise (per state; roll/pitch/yaw in degrees), shrunk every iteration
  sigma: {rx: 0.1, ry: 0.1, rz: 0.1, vx: 0.05, vy: 0.05, vz: 0.05, roll_deg: 3.0, pitch_deg: 3.0, yaw_deg: 3.0}
  sigma_decay: 0.8             # slower than 0.7: after 18 iterations sigma is still 2.3% of its start
  # LQR of the samples: Q = I except mass, R = 0.1 I, Q_f = 10 Q. The cheaper input makes the samples'
  # feedback stronger; measured at full size (16 iterations), validation |dr_f| 0.0059 with R = I,
  # 0.0051 with R = 0.1 (test 0.0131 -> 0.0093), at |dv_f| 0.0053 -> 0.0063. R = 0.03 and 0.01 were
  # worse at iteration 14 (0.0071, 0.0057), Q_f = 100 Q too (0.0074 at 16).
  lqr: {Q: 1.0, R: 0.1, Q_f_factor: 10.0, skip_states: [m]}
  # The paper's network. project_inputs: the deployed policy projects the network's output onto the
  # input-only constraints (thrust bounds, gimbal cone; gps_casadi/projection.py). The network alone
  # leaves the gimbal cone between training points, which was ~97% of the validation max c_k.
  network: {hidden: [50, 50, 50], activation: relu, project_inputs: true}
  # Adam steps per GPS iteration (warm-started; a list gives one entry per iteration, the last
  # repeating). What lowers the boundary errors is GPS iterations (references and policy adapting
  # to each other), not longer fits: refitting one iteration's samples with 120k steps, lr down to
  # 1e-5, node weights, other sigmas, S = 40, stronger LQR, time as an input, or on-policy LQR
  # labels all left validation |dr_f| at 0.0064-0.0076, while more iterations of fewer steps went
  # 0.0070 (8 iterations of 10k..40k) -> 0.0062 (12 of 20k) -> 0.0059 (16 of 15k); with R = 0.1
  # below, 0.0051 at 16 and 0.0049 at 18 iterations (8.9 min), on a plateau from iteration 13.
  # samples_from: latest (this iteration's samples) measured |dr_f| ~0.005 against ~0.019 when
  # all iterations' samples are kept (decision record 0011 in docs/decisions/): early samples
  # sit around poor trajectories.
  train: {batch: 512, lr: 1.0e-3, lr_final: 1.0e-4, steps: [10000, 15000], samples_from: latest, polish_steps: 0,
         polish_loss: raw}
  eps_J: 1.0e-4
  max_iterations: 18
  # The paper's stop (|dJ_val| < eps_J) fires while the boundary errors still fall (measured:
  # |dJ| < 1e-4 from iteration 5 on, |dr_f| falling until iteration 18), so the run takes its
  # whole budget of 18 iterations; eps_J is checked from then on.
  min_iterations: 18
  mode: paper                  # paper | optimal
  optimal_steps: 10            # optimal mode: PTR steps per trajectory after the penalized step ...
  optimal_w_tr: 1.0e-3         # ... with this trust-region weight (the optimal stop's floor)
  seed: 0

