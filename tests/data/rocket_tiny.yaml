# A tiny GPS problem for the tests (tests/test_cli_pipeline.py): the quick problem of
# problems/rocket_quick.yaml as it was on 2026-12-15, with 2 GPS iterations of 300 Adam steps.
# Its policy is a golden file (tests/golden/tiny_gps_policy.npz): keep this file unchanged.
# Units as in the model: U_M, U_L, U_T; angles in degrees where a key ends in _deg.
model: ../../models/rocket6dof.yaml
parameters: {}                 # overrides of model parameters, e.g. {T_max: 6.0}

horizon:
  t_f: 5.0                     # [U_T] fixed final time
  K: 31                        # nodes t_k = k t_f / (K - 1)
  substeps: 7                  # RK4 substeps per interval: 7 keeps one interval within 1e-9 of
                               # solve_ivp at flight-like states with 10 deg gimbal (5 reaches 2.7e-9)

boundary:
  # Initial states come from the sets below (m(0) = m_wet is part of every set's base).
  final:                       # x(t_f) components fixed; omitted components (m) are free
    rx: 0.0                    # [U_L]
    ry: 0.0
    rz: 0.0
    vx: 0.0                    # [U_L/U_T]
    vy: 0.0
    vz: -0.1
    qw: 1.0                    # [-]
    qx: 0.0
    qy: 0.0
    qz: 0.0
    wx: 0.0                    # [rad/U_T]
    wy: 0.0
    wz: 0.0

cost:
  terminal: -m                 # minimum fuel: maximize final mass (affine in x)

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
  guess_input: "[0, 0, m * norm_2(g_I)]"   # input guess at each node: hover-like thrust (0 thrust is infeasible)

initial_states:
  train:                       # 2^3 = 8 corners of the paper's grid
    base: {m: 2.0, rx: 0.0, ry: 0.0, rz: 0.0, vx: 0.0, vy: 0.0, vz: -1.0,
           roll_deg: 0.0, pitch_deg: 0.0, yaw_deg: 0.0, wx: 0.0, wy: 0.0, wz: 0.0}
    grid:
      rx: [2.0, 3.0]
      rz: [2.0, 3.0]
      roll_deg: [-15.0, 15.0]
  validation:
    base: {m: 2.0, rx: 0.0, ry: 0.0, rz: 0.0, vx: 0.0, vy: 0.0, vz: -1.0,
           roll_deg: 0.0, pitch_deg: 0.0, yaw_deg: 0.0, wx: 0.0, wy: 0.0, wz: 0.0}
    grid:
      rx: [2.25, 2.75]
      rz: [2.5]
      pitch_deg: [-10.0, 10.0]
  test:
    base: {m: 2.0, rx: 0.0, ry: 0.0, rz: 0.0, vx: 0.0, vy: 0.0, vz: -1.0,
           roll_deg: 0.0, pitch_deg: 0.0, yaw_deg: 0.0, wx: 0.0, wy: 0.0, wz: 0.0}
    uniform:
      rx: [2.0, 3.0]
      rz: [2.0, 3.0]
      vx: [-0.1, 0.1]
      vy: [-0.1, 0.1]
      roll_deg: [-15.0, 15.0]
      pitch_deg: [-15.0, 15.0]
    count: 4
    seed: 2023

gps:
  w_trp: 10.0                  # policy trust-region weight (Table 1)
  samples: 5                   # S, LQR-perturbed samples per trajectory and iteration
  # sigma of the initial-state noise (per state; roll/pitch/yaw in degrees), shrunk every iteration
  sigma: {rx: 0.1, ry: 0.1, rz: 0.1, vx: 0.05, vy: 0.05, vz: 0.05, roll_deg: 3.0, pitch_deg: 3.0, yaw_deg: 3.0}
  sigma_decay: 0.7
  lqr: {Q: 1.0, R: 1.0, Q_f_factor: 10.0, skip_states: [m]}   # Q = I except mass, R = I, Q_f = 10 Q
  # The paper's network. project_inputs: the deployed policy projects the network's output onto the
  # input-only constraints (thrust bounds, gimbal cone; gps_casadi/learning/projection.py). The network alone
  # leaves the gimbal cone between training points, which was ~97% of the validation max c_k.
  network: {hidden: [50, 50, 50], activation: relu, project_inputs: true}
  train: {batch: 512, lr: 1.0e-3, lr_final: 1.0e-4, steps: 300, samples_from: latest}
  eps_J: 1.0e-4
  max_iterations: 2
  min_iterations: 2
  mode: paper                  # paper | optimal
  optimal_steps: 10            # optimal mode: PTR steps per trajectory after the penalized step ...
  optimal_w_tr: 1.0e-3         # ... with this trust-region weight (the optimal stop's floor)
  seed: 0
  # the tests train the imitation baseline small (it comes after GPS: the golden weights are GPS's)
  baseline: imitation
  imitation: {samples: 10, steps: 200, check_every: 100}

evaluation:                    # the closing evaluation of the tests: 2 weight pairs, not 18
  w_nu: [1.0e4]
  w_tr: [1.0, 0.1]

execution:
  workers: 0                   # 0 = all cores
  scheduler: null              # a Dask scheduler address, e.g. tcp://127.0.0.1:8786
