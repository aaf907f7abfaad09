"""GPS room: LQR, samples, policy fit, resume and executors, on small sizes."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from gps_casadi.learning.gps import GPSRun
from gps_casadi.learning.lqr import linear_samples, lqr_gains, perturb_initial
from gps_casadi.learning.network import Policy, fit, load_policy
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.subproblem import Subproblem
from gps_casadi.scp.workspace import problem_discretizer
from gps_casadi.spec.problem import load_problem
from gps_casadi.util.parallel import DaskExecutor, SerialExecutor

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "problems" / "rocket_quick.yaml"
# GPS runs use the tiny problem (the quick problem as it was before it trained on the 3^6 grid)
TINY = REPO / "tests" / "data" / "rocket_tiny.yaml"


@pytest.fixture(scope="module")
def solved():
    """A converged PTR trajectory of the quick problem and its linearization."""
    p = load_problem(QUICK)
    disc, _ = problem_discretizer(p)
    sub = Subproblem(p, disc.sym)
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    r = solve_ptr(p, disc, sub, x0, X, U, p.ptr)
    assert r.converged
    d = disc.discretize(r.X, r.U)
    return p, disc, r, d


def test_lqr_gains_stabilize_the_linearized_model(solved):
    p, _disc, _r, d = solved
    A, B = d.A, d.B
    Q = np.eye(p.model.nx)
    Q[0, 0] = 0.0
    gains = lqr_gains(A, B, Q, np.eye(p.model.nu), 10 * Q)
    rng = np.random.default_rng(0)
    e0 = rng.standard_normal((20, p.model.nx)) * 0.05
    e0[:, 0] = 0.0
    open_loop, closed = e0.copy(), e0.copy()
    for k in range(p.K - 1):
        open_loop = open_loop @ A[k].T
        closed = closed @ (A[k] + B[k] @ gains[k]).T
    # Closed-loop deviations of position, velocity and rates shrink; open-loop ones grow ~15x.
    # (The quaternion's radial direction is an uncontrollable, marginally stable mode of
    # q' = ½Ω(ω)q, so it is left out of the measure.)
    idx = np.r_[1:7, 11:14]

    def size(e: np.ndarray) -> float:
        return float(np.linalg.norm(e[:, idx], axis=1).mean())

    assert size(closed) < 0.8 * size(e0)
    assert size(closed) < 0.1 * size(open_loop)


def test_samples_at_zero_sigma_reproduce_the_reference(solved):
    p, disc, r, d = solved
    # one policy-penalized step gives (x̂, û, ν̂) that satisfy the linear model exactly
    sub = Subproblem(p, disc.sym)
    from gps_casadi.scp.subproblem import Penalty

    Xb, Ub = r.X, r.U
    sub.write(Xb[0], d, Penalty.policy(10.0, Xb, Ub + 0.01))
    sol = sub.solve()
    gains = lqr_gains(d.A, d.B, np.eye(p.model.nx), np.eye(p.model.nu), 10 * np.eye(p.model.nx))
    X0 = perturb_initial(
        Xb[0], np.zeros(p.model.nx), np.zeros(3), p.model.quaternion_slice, 4, np.random.default_rng(1)
    )
    Xs, Us = linear_samples(sol.X, sol.U, sol.vc, d.A, d.B, d.z, gains, X0)
    np.testing.assert_allclose(Xs, np.broadcast_to(sol.X, Xs.shape), atol=1e-7)
    np.testing.assert_allclose(Us, np.broadcast_to(sol.U, Us.shape), atol=1e-7)


def test_attitude_noise_goes_on_euler_angles_and_stays_unit(solved):
    p = solved[0]
    x0 = p.sets["train"].states[0]
    sig = np.zeros(p.model.nx)
    X0 = perturb_initial(x0, sig, np.deg2rad([3.0, 3.0, 3.0]), p.model.quaternion_slice, 200, np.random.default_rng(2))
    q = X0[:, p.model.quaternion_slice]
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    from gps_casadi.util.attitude import quat_to_euler

    d = np.rad2deg(quat_to_euler(q) - quat_to_euler(x0[p.model.quaternion_slice]))
    assert 2.0 < d.std(axis=0).mean() < 4.0  # ~3 degrees per axis
    np.testing.assert_array_equal(X0[:, :7], np.broadcast_to(x0[:7], (200, 7)))


def test_policy_fits_a_known_linear_map():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    W = rng.standard_normal((3, 5))
    x = rng.standard_normal((4000, 5))
    u = x @ W.T + np.array([1.0, -2.0, 0.5])
    pol = Policy(5, 3, [50, 50, 50])
    pol.set_normalization(x, u)
    opt = torch.optim.Adam(pol.parameters(), lr=1e-3)
    res = fit(pol, opt, x, u, steps=3000, batch=512, lr=3e-3, lr_final=1e-4, seed=0)
    xt = rng.standard_normal((500, 5))
    ut = xt @ W.T + np.array([1.0, -2.0, 0.5])
    rel = np.sqrt(np.mean((pol(xt) - ut) ** 2, axis=0)) / ut.std(axis=0)
    # a ReLU MLP approximates the plane piecewise: RMS error below 3% of the output's spread
    assert res.loss_last < 2e-3 * res.loss_first
    assert np.all(rel < 0.03), rel


def test_fit_is_deterministic_under_a_seed():
    rng = np.random.default_rng(0)
    x, u = rng.standard_normal((1000, 4)), rng.standard_normal((1000, 2))
    outs = []
    for _ in range(2):
        torch.manual_seed(3)
        pol = Policy(4, 2, [16, 16])
        pol.set_normalization(x, u)
        fit(pol, torch.optim.Adam(pol.parameters()), x, u, 200, 64, 1e-3, 1e-4, seed=5)
        outs.append(pol(x[:10]))
    np.testing.assert_array_equal(outs[0], outs[1])


def _policy_params(run_dir: Path) -> list[np.ndarray]:
    pol, _data = load_policy(run_dir / "policy.pt")
    return [v.numpy() for v in pol.state_dict().values()]


def test_resume_after_interruption_gives_the_identical_policy(tmp_path):
    p = load_problem(TINY)
    ex = SerialExecutor()
    full = GPSRun(p, tmp_path / "full", ex, say=lambda s: None).run()
    # "killed" after one iteration, then resumed by a new process-like object
    GPSRun(p, tmp_path / "cut", ex, say=lambda s: None).run(stop_after=1)
    assert len(list((tmp_path / "cut" / "checkpoints").glob("iter_*.pt"))) == 1
    resumed = GPSRun(p, tmp_path / "cut", ex, say=lambda s: None).run(resume=True)
    assert resumed.iteration == full.iteration
    np.testing.assert_array_equal(resumed.X, full.X)
    for a, b in zip(_policy_params(tmp_path / "full"), _policy_params(tmp_path / "cut"), strict=False):
        np.testing.assert_array_equal(a, b)
    # policy.pt loads with weights_only=True and carries the architecture
    data = torch.load(tmp_path / "full" / "policy.pt", weights_only=True)
    assert data["hidden"] == [50, 50, 50] and data["nx"] == 14 and data["nu"] == 3


def test_dask_and_local_executors_give_the_same_references(tmp_path):
    distributed = pytest.importorskip("distributed")
    p = load_problem(TINY)
    p = p.with_settings(gps=replace(p.gps, max_iterations=1, train=replace(p.gps.train, steps=50)))
    local = GPSRun(p, tmp_path / "local", SerialExecutor(), say=lambda s: None).run()
    with (
        distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl,
        distributed.Client(cl) as client,
    ):
        dask_state = GPSRun(p, tmp_path / "dask", DaskExecutor(client=client), say=lambda s: None).run()
    np.testing.assert_array_equal(local.X, dask_state.X)
    np.testing.assert_array_equal(local.U, dask_state.U)


def test_optimal_mode_references_approach_the_optimum(tmp_path):
    """gps.mode = optimal: after two GPS iterations the references are dynamically feasible and
    carry more final mass than PTR reaches from straight-line with the paper's stop."""
    p = load_problem(TINY)
    p = p.with_settings(
        gps=replace(p.gps, mode="optimal", max_iterations=2, min_iterations=2, train=replace(p.gps.train, steps=200))
    )
    run = GPSRun(p, tmp_path / "opt", SerialExecutor(), say=lambda s: None)
    st = run.run()
    paper_mass = run.datasets()["train_ptr_X"][:, -1, 0]
    disc, _ = problem_discretizer(p)
    for X, U in zip(st.X, st.U, strict=False):
        np.testing.assert_allclose(disc.step_all(X, U), X[1:], atol=1e-4)
    gain = st.X[:, -1, 0] - paper_mass
    assert gain.mean() > 2e-3, gain


def test_projected_labels_are_the_raw_labels_projected(tmp_path):
    """gps.project_labels: the first iteration's samples are the raw run's, states bitwise, each
    label replaced by its projection onto the input-only constraints (some of them move), so
    every label is an input the deployed policy can apply."""
    from gps_casadi.learning.projection import FEASIBLE_TOL, InputProjection

    p = load_problem(TINY)
    base = replace(p.gps, max_iterations=1, min_iterations=1, train=replace(p.gps.train, steps=50))
    samples = {}
    for flag in (False, True):
        q = p.with_settings(gps=replace(base, project_labels=flag))
        GPSRun(q, tmp_path / str(flag), SerialExecutor(), say=lambda s: None).run(stop_after=1)
        with np.load(tmp_path / str(flag) / "checkpoints" / "samples_000.npz") as f:
            samples[flag] = (f["X"], f["U"])
    (X_raw, U_raw), (X_pr, U_pr) = samples[False], samples[True]
    np.testing.assert_array_equal(X_pr, X_raw)
    proj = InputProjection(p.model, p.K)
    moved = 0
    for k in range(p.K):
        np.testing.assert_array_equal(U_pr[:, k], proj(k, U_raw[:, k]))
        assert np.all(proj.residual(k, U_pr[:, k]) <= FEASIBLE_TOL)
        moved += int(np.sum(np.any(U_pr[:, k] != U_raw[:, k], axis=1)))
    assert moved > 0


def test_lqr_weights_by_group_and_component():
    """gps.lqr.Q_states puts its weights in place of Q (a group's on all its components), and
    skip_states zeroes last; Q_f = Q_f_factor Q."""
    from gps_casadi.learning.gps import lqr_weights

    p = load_problem(TINY)
    lqr = replace(p.gps.lqr, Q=1.0, Q_states=(("q", 10.0), ("rx", 3.0)), skip_states=("m",), Q_f_factor=5.0)
    Q, R, Qf = lqr_weights(p.with_settings(gps=replace(p.gps, lqr=lqr)))
    want = np.ones(p.model.nx)
    want[[p.model.state_index(n) for n in ("qw", "qx", "qy", "qz")]] = 10.0
    want[p.model.state_index("rx")] = 3.0
    want[p.model.state_index("m")] = 0.0
    np.testing.assert_array_equal(np.diag(Q), want)
    np.testing.assert_array_equal(Q, np.diag(want))
    np.testing.assert_array_equal(Qf, 5.0 * Q)
    assert R.shape == (p.model.nu, p.model.nu)


def test_lqr_terminal_weights_by_group():
    """gps.lqr.Q_f_states puts its weights in place of Q's in Q_f, before Q_f_factor, and leaves Q
    alone; skip_states zeroes them too; without it Q_f is Q_f_factor Q to the bit."""
    from gps_casadi.learning.gps import lqr_weights

    p = load_problem(TINY)
    base = replace(p.gps.lqr, Q=2.0, Q_states=(("rx", 3.0),), skip_states=("m",), Q_f_factor=100.0)
    Q0, _, Qf0 = lqr_weights(p.with_settings(gps=replace(p.gps, lqr=base)))
    np.testing.assert_array_equal(Qf0, Q0 * 100.0)
    lqr = replace(base, Q_f_states=(("q", 30.0), ("w", 10.0), ("m", 5.0)))
    Q, _, Qf = lqr_weights(p.with_settings(gps=replace(p.gps, lqr=lqr)))
    np.testing.assert_array_equal(Q, Q0)
    want = np.diag(Q0).copy()
    want[[p.model.state_index(n) for n in ("qw", "qx", "qy", "qz")]] = 30.0
    want[[p.model.state_index(n) for n in ("wx", "wy", "wz")]] = 10.0
    np.testing.assert_array_equal(np.diag(Qf), 100.0 * want)
    assert Qf[p.model.state_index("m"), p.model.state_index("m")] == 0.0
    assert Qf[p.model.state_index("rx"), p.model.state_index("rx")] == 300.0


def test_optimal_steps_schedule_is_per_iteration(tmp_path):
    """gps.optimal_steps as a list gives each GPS iteration its own count (the last repeating):
    [2, 2] is bitwise the constant 2, and [2, 0] shares its first iteration bitwise but not its
    second, whose references are the penalized step's alone."""
    from gps_casadi.spec.settings import schedule_at

    assert [schedule_at((5, 3), i) for i in range(4)] == [5, 3, 3, 3] and schedule_at(4, 7) == 4
    p = load_problem(TINY)
    base = replace(p.gps, mode="optimal", max_iterations=2, min_iterations=2, train=replace(p.gps.train, steps=100))
    runs = {}
    for name, steps in {"const": 2, "same": [2, 2], "drop": [2, 0]}.items():
        q = p.with_settings(gps=replace(base, optimal_steps=steps if isinstance(steps, int) else tuple(steps)))
        assert [q.gps.optimal_steps_at(i) for i in range(3)] == ([2, 2, 2] if name != "drop" else [2, 0, 0])
        runs[name] = (GPSRun(q, tmp_path / name, SerialExecutor(), say=lambda s: None).run(), tmp_path / name)

    def samples(name: str, it: int) -> np.ndarray:
        with np.load(runs[name][1] / "checkpoints" / f"samples_{it:03d}.npz") as f:
            return f["X"]

    np.testing.assert_array_equal(runs["same"][0].X, runs["const"][0].X)
    np.testing.assert_array_equal(samples("drop", 0), samples("const", 0))
    assert np.abs(runs["drop"][0].X - runs["const"][0].X).max() > 1e-6


def test_on_policy_labels_are_the_references_lqr_feedback():
    """u = û_k + K_k (x^π_k − x̂_k) at every node (the last holds the last gain); at the reference
    itself the label is û."""
    from gps_casadi.learning.lqr import on_policy_labels

    rng = np.random.default_rng(0)
    K, nx, nu = 5, 3, 2
    Xh, Uh = rng.standard_normal((K, nx)), rng.standard_normal((K, nu))
    gains = rng.standard_normal((K - 1, nu, nx))
    Xp = Xh[None] + rng.standard_normal((2, K, nx))
    U = on_policy_labels(Xh, Uh, gains, Xp)
    for s in range(2):
        for k in range(K):
            np.testing.assert_allclose(U[s, k], Uh[k] + gains[min(k, K - 2)] @ (Xp[s, k] - Xh[k]), atol=1e-14)
    np.testing.assert_allclose(on_policy_labels(Xh, Uh, gains, Xh[None]), Uh[None], atol=0)


def test_on_policy_samples_are_the_deployed_policys_rollouts(tmp_path):
    """gps.on_policy = n adds, from the second iteration on, n rollouts per trajectory of the
    deployed policy (from x_init and the first n − 1 perturbed starts of its LQR samples)."""
    from gps_casadi.learning.gps import sigma_vectors

    p = load_problem(TINY)
    p = p.with_settings(gps=replace(p.gps, on_policy=3, max_iterations=2, min_iterations=2))
    run = GPSRun(p, tmp_path / "dagger", SerialExecutor(), say=lambda s: None)
    run.run(stop_after=1)
    X0 = run.datasets()["train"]
    n0 = len(np.load(tmp_path / "dagger" / "checkpoints" / "samples_000.npz")["X"])
    assert n0 == len(X0) * (1 + p.gps.samples)  # the paper's samples only at the first iteration
    sig, sig_e = sigma_vectors(p)
    expected = run._on_policy_states(X0, 1, sig * p.gps.sigma_decay, sig_e * p.gps.sigma_decay)
    run.run(resume=True)
    with np.load(tmp_path / "dagger" / "checkpoints" / "samples_001.npz") as f:
        Xs = f["X"].reshape(len(X0), 1 + p.gps.samples + 3, p.K, p.model.nx)
    np.testing.assert_array_equal(Xs[:, -3:], expected)
    np.testing.assert_array_equal(Xs[:, -3, 0], X0)  # the first one starts at x_init
    np.testing.assert_array_equal(Xs[:, -2:, 0], Xs[:, 1:3, 0])  # the others where the LQR samples do


def test_lqr_terminal_weights_by_state_group_of_the_deep_mode():
    """problems/rocket_precise_deep.yaml's samples' LQR (decision record 0032): Q_f = 100
    diag(q_f) with the attitude q weighted 30 and the rate w 10 in q_f, the mass skipped."""
    from gps_casadi.learning.gps import lqr_weights

    p = load_problem(REPO / "problems" / "rocket_precise_deep.yaml")
    assert p.gps.mode == "optimal" and p.gps.optimal_steps_at(17) == 10
    Q, _, Q_f = lqr_weights(p)
    names = p.model.state_names
    expected = [
        0.0 if n == "m" else 3000.0 if n.startswith("q") else 1000.0 if n.startswith("w") else 100.0 for n in names
    ]
    np.testing.assert_array_equal(np.diag(Q_f), expected)
    np.testing.assert_array_equal(np.diag(Q), [0.0 if n == "m" else 1.0 for n in names])


def test_polish_fits_the_last_samples_again_and_resumes_bitwise(tmp_path):
    """gps.train.polish_steps: after the last iteration one more fit on its samples (lr down to
    polish_lr_final), recorded in polish.json; the policy is then no longer the last
    checkpoint's, and a run resumed after the last iteration polishes to the same bits."""
    p = load_problem(TINY)
    q = p.with_settings(gps=replace(p.gps, train=replace(p.gps.train, polish_steps=200, polish_lr_final=1e-5)))
    full = GPSRun(q, tmp_path / "full", SerialExecutor(), say=lambda s: None)
    full.run()
    info = json.loads((tmp_path / "full" / "polish.json").read_text())
    assert info["steps"] == 200 and info["lr_final"] == 1e-5 and info["iteration"] == q.gps.max_iterations
    assert {"final_r", "max_violation"} <= set(info["validation_after"]) and full.polish_log == info
    last = torch.load(tmp_path / "full" / "checkpoints" / f"iter_{q.gps.max_iterations:03d}.pt", weights_only=True)
    polished = torch.load(tmp_path / "full" / "policy.pt", weights_only=True)["state_dict"]
    assert any(not torch.equal(last["policy"][k], polished[k]) for k in polished)
    GPSRun(q, tmp_path / "cut", SerialExecutor(), say=lambda s: None).run(stop_after=q.gps.max_iterations - 1)
    assert not (tmp_path / "cut" / "polish.json").exists()  # stopped before the end: no polish yet
    GPSRun(q, tmp_path / "cut", SerialExecutor(), say=lambda s: None).run(resume=True)
    for a, b in zip(_policy_params(tmp_path / "full"), _policy_params(tmp_path / "cut"), strict=True):
        np.testing.assert_array_equal(a, b)
    # without polish_steps the run ends with the last iteration's network, as before
    GPSRun(p, tmp_path / "plain", SerialExecutor(), say=lambda s: None).run()
    assert not (tmp_path / "plain" / "polish.json").exists()


def test_teachers_law_hands_over_from_the_policy_to_the_samples_law(tiny_run):
    """gps_casadi.learning.teacher (tools/teacher_gap.py): handing over at the last node leaves
    the policy's rollouts; the Q_f weights are those of the overrides. On references made exact
    (their inputs rolled through the RK4 map), the law flown from their own initial states
    reproduces them to rounding (x = x̂, u = û all the way), and from a perturbed state at node
    10 its feedback lands closer to the reference than its inputs alone. A node outside 0..K-1
    and a malformed weight are one-line errors."""
    from gps_casadi.errors import InputError
    from gps_casadi.evaluation.run import load_run
    from gps_casadi.learning.gps import lqr_weights
    from gps_casadi.learning.network import load_policy
    from gps_casadi.learning.teacher import (
        check_handover,
        last_references,
        mean_final_errors,
        parse_weights,
        teacher_case,
        teacher_rollouts,
        teacher_weights,
    )

    problem, _, policies = load_run(tiny_run)
    net = load_policy(policies["gps"], problem.model.nx, problem.model.nu)[0]
    name, Xr, Ur = last_references(tiny_run)
    assert name == sorted(p.name for p in (tiny_run / "checkpoints").glob("iter_*.pt"))[-1]
    Q, R, Qf = teacher_weights(problem, 100.0, Q_f_states=parse_weights("q=30"))
    assert np.diag(Qf).tolist() == [0, 100, 100, 100, 100, 100, 100, 3000, 3000, 3000, 3000, 100, 100, 100]
    case = teacher_case(problem, net, Q, R, Qf, Xr[:4], Ur[:4])
    handed_at_end = teacher_rollouts(problem, case, problem.K - 1)
    np.testing.assert_array_equal(handed_at_end, case.Xp)
    assert mean_final_errors(problem, handed_at_end).startswith("r ")

    Xr, Ur = Xr[:3], Ur[:3]
    case = teacher_case(problem, net, *lqr_weights(problem), Xr, Ur)
    assert case.defect > 1e-6  # the tiny run's references are not exact: build exact ones
    Xe = Xr.copy()
    for i in range(len(Xe)):
        for k in range(problem.K - 1):
            Xe[i, k + 1] = case.disc.step(k, Xe[i, k], Ur[i, k], None)
    exact = teacher_case(problem, net, *lqr_weights(problem), Xe, Ur)
    assert exact.defect < 1e-12
    exact = replace(exact, projection=None)
    np.testing.assert_allclose(teacher_rollouts(problem, replace(exact, Xp=Xe), 0), Xe, rtol=0, atol=1e-12)
    kicked = Xe.copy()
    kicked[:, 10, 1:4] += 1e-3  # position, the others from the reference
    closed = teacher_rollouts(problem, replace(exact, Xp=kicked), 10)
    zero = [np.zeros_like(g) for g in exact.gains]
    opened = teacher_rollouts(problem, replace(exact, Xp=kicked, gains=zero), 10)
    miss_closed = np.linalg.norm(closed[:, -1, 1:4] - Xe[:, -1, 1:4], axis=1)
    miss_open = np.linalg.norm(opened[:, -1, 1:4] - Xe[:, -1, 1:4], axis=1)
    assert np.all(miss_closed < 0.5 * miss_open), (miss_closed, miss_open)
    with pytest.raises(InputError, match="nodes must lie in 0..30"):
        check_handover(problem, [31])
    assert parse_weights("q=30, w=10") == (("q", 30.0), ("w", 10.0))
    with pytest.raises(InputError, match="expected name=weight, got 'q'"):
        parse_weights("q")


def test_teachers_law_from_an_iterations_checkpoint(tiny_run):
    """checkpoint_teacher (tools/teacher_gap.py --iteration N): the policy and the references of iteration N's
    checkpoint. The last iteration's references are last_references' to the bit; the network is
    the one that iteration's fit left (its rollouts are the case's own, handed over at K−1); an
    iteration without a checkpoint is a one-line error naming those there are."""
    import torch

    from gps_casadi.errors import InputError
    from gps_casadi.formats.rundir import load_run_problem
    from gps_casadi.learning.deploy import deployed_projection, rollout
    from gps_casadi.learning.gps import lqr_weights
    from gps_casadi.learning.network import torch_load
    from gps_casadi.learning.teacher import checkpoint_teacher, last_references, teacher_case, teacher_rollouts

    problem = load_run_problem(tiny_run)
    ckpts = sorted((tiny_run / "checkpoints").glob("iter_*.pt"))
    last = int(ckpts[-1].stem.split("_")[1])
    name, policy, Xr, Ur = checkpoint_teacher(problem, tiny_run, last)
    name_l, Xl, Ul = last_references(tiny_run)
    assert name == name_l
    np.testing.assert_array_equal(Xr, Xl)
    np.testing.assert_array_equal(Ur, Ul)
    saved = torch_load(ckpts[-1])["policy"]
    for key, value in policy.state_dict().items():
        assert torch.equal(value, saved[key]), key
    case = teacher_case(problem, policy, *lqr_weights(problem), Xr[:3], Ur[:3])
    X, _ = rollout(policy, problem, case.disc, Xr[:3, 0], deployed_projection(problem))
    np.testing.assert_array_equal(teacher_rollouts(problem, case, problem.K - 1), X)
    with pytest.raises(InputError, match=rf"--iteration 99: no checkpoint of that iteration \(the run has 1, {last}\)"):
        checkpoint_teacher(problem, tiny_run, 99)
