"""GPS's default recipe (decision record 0036): under a scaled PTR the references start at the
training states' straight-line PTR solutions, the optimal mode's PTR steps follow every policy
step and the deployed policy's own rollouts join the samples; a problem with ``ptr.scaling:
none`` (the rocket's, its golden runs) keeps the paper's Algorithm 1."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from gps_casadi.errors import SpecError
from gps_casadi.learning.gps import (
    AUTO_ON_POLICY,
    GPSItem,
    GPSRun,
    _gps_scaling,
    _update_task,
    best_iteration,
    gps_mode,
    initial_references,
    keep_mode,
    lqr_weights,
    on_policy_count,
    on_policy_reach,
    optimal_guard,
    policy_penalty,
    problem_scaling,
    start_mode,
    within_reach,
)
from gps_casadi.learning.network import load_policy, torch_load
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.linearization import linearize
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.workspace import ProblemRef, compile_problem
from gps_casadi.spec.problem import load_problem
from gps_casadi.util.atomic import atomic_npz
from gps_casadi.util.parallel import make_executor

REPO = Path(__file__).resolve().parents[1]
ROVER = REPO / "problems" / "rover_mintime_quick.yaml"  # free t_f, ptr.scaling auto
TINY = REPO / "tests" / "data" / "rocket_tiny.yaml"  # ptr.scaling: none


@pytest.fixture(scope="module")
def rover():
    return load_problem(ROVER)


def test_auto_recipe_follows_the_ptr_scaling(rover):
    """auto: the new recipe under a scaled PTR, the paper's where the file pins ptr.scaling: none."""
    assert (start_mode(rover), gps_mode(rover), on_policy_count(rover)) == ("solutions", "optimal", AUTO_ON_POLICY)
    tiny = load_problem(TINY)
    assert (tiny.gps.start, tiny.gps.on_policy) == ("auto", "auto")  # its file pins gps.mode: paper
    assert (start_mode(tiny), on_policy_count(tiny)) == ("straight-line", 0)
    unpinned = tiny.with_settings(gps=replace(tiny.gps, mode="auto"))
    assert gps_mode(unpinned) == "paper"


def test_explicit_recipe_values_are_honoured(rover):
    g = replace(rover.gps, start="straight-line", mode="paper", on_policy=3)
    p = rover.with_settings(gps=g)
    assert (start_mode(p), gps_mode(p), on_policy_count(p)) == ("straight-line", "paper", 3)


def test_on_policy_refuses_other_words(tmp_path):
    text = ROVER.read_text().replace("  samples: 4\n", "  samples: 4\n  on_policy: some\n", 1)
    path = tmp_path / ROVER.name
    path.write_text(text.replace("model: ../models/", f"model: {REPO / 'models'}/"))
    with pytest.raises(SpecError, match="on_policy"):
        load_problem(path)


def test_on_policy_beyond_the_samples_starts_is_refused_at_load(tmp_path):
    """n rollouts start from the training state and n − 1 of its samples' starts: with 4 samples
    at most 5 (6 broke the run at its second iteration, a reshape of the rollouts)."""
    path = tmp_path / "rover_on_policy.yaml"
    for n, ok in ((5, True), (6, False)):
        path.write_text(f"extends: {ROVER}\ngps:\n  samples: 4\n  on_policy: {n}\n")
        if ok:
            assert on_policy_count(load_problem(path)) == 5
        else:
            with pytest.raises(SpecError, match=r"gps\.on_policy: expected at most gps\.samples \+ 1 = 5 .*got 6"):
                load_problem(path)


def test_auto_on_policy_takes_at_most_the_samples_starts(rover):
    few = rover.with_settings(gps=replace(rover.gps, samples=2))
    assert on_policy_count(few) == 3 < AUTO_ON_POLICY


def test_initial_references_are_the_solutions_or_the_guess(rover):
    """``solutions`` hands over datasets.npz's PTR solutions and their t_f; ``straight-line`` the
    guess at t_f's guess."""
    x0 = rover.sets["train"].states[:2]
    X, U = interpolation(rover, "straight-line").guess(x0[0])
    data = {
        "train": x0,
        "train_ptr_X": np.stack([X + 1.0, X + 2.0]),
        "train_ptr_U": np.stack([U + 1.0, U + 2.0]),
        "train_ptr_T": np.array([6.1, 6.2]),
    }
    Xr, Ur, Tr = initial_references(rover, data)
    assert np.array_equal(Xr, data["train_ptr_X"]) and np.array_equal(Ur, data["train_ptr_U"])
    assert np.array_equal(Tr, [6.1, 6.2])
    paper = rover.with_settings(gps=replace(rover.gps, start="straight-line"))
    Xs, Us, Ts = initial_references(paper, data)
    assert np.array_equal(Xs[0], X) and np.array_equal(Us[0], U)
    assert np.array_equal(Ts, [rover.t_f, rover.t_f])


def test_first_policy_step_from_the_solution_keeps_its_final_time(rover):
    """The mechanism: from straight-line the first penalized step drops the rover's free t_f to its
    lower bound (record 0034); from the PTR solution, with ū and t̄_f its own, it stays at the
    solution's t_f, so the first samples and the time head start at the optimum."""
    ctx = compile_problem(rover, rover.ptr)
    x0 = rover.sets["train"].states[0]
    X, U = interpolation(rover, "straight-line").guess(x0)
    sc = _gps_scaling(rover, ctx.sub.scaling)

    def first_step(X: np.ndarray, U: np.ndarray, t_f: float) -> float:
        d, _ = linearize(ctx.disc, X, U, t_f)
        ctx.sub.write(x0, d, policy_penalty(rover.gps.w_trp, X, U, t_f, sc), w_nu=rover.ptr.w_nu, fresh=True)
        return float(ctx.sub.solve().t_f)

    lower = rover.free_t_f.min
    assert first_step(X, U, rover.t_f) == pytest.approx(lower, abs=1e-3)
    sol = solve_ptr(rover, ctx.disc, ctx.sub, x0, X, U, rover.ptr.with_overrides(stop="paper"), t_f=rover.t_f)
    assert sol.converged and sol.t_f > lower + 1.0
    assert first_step(sol.X, sol.U, sol.t_f) == pytest.approx(sol.t_f, abs=0.05)


ROCKET_QUICK = REPO / "problems" / "rocket_quick.yaml"
# the rocket under the schema's PTR (scaled, adaptive): every pinned paper setting removed
SCALED_ROCKET = """extends: {base}
ptr: {{w_tr: null, trust_region: null, scaling: null, quaternion_final: null, eps_nu: null, eps_tr: null,
       optimal: null, nu_scale: null, clarabel: null}}
gps: {{w_trp: null, lqr: null, mode: null, optimal_steps: null, optimal_w_tr: null}}
"""


def _reference_defect(problem, ctx, X: np.ndarray, U: np.ndarray) -> float:
    d, _ = linearize(ctx.disc, X, U, None)
    return ctx.sub.scaling.defect(X[1:] - d.x_next)


def test_guarded_optimal_steps_keep_the_reference_on_the_dynamics(tmp_path):
    """At the scaled optimal_w_tr the rocket's plain steps outrun the linearization (scaled defect
    ~1e-3 after five steps from its PTR solution); the guard (record 0041) tightens the trust region
    after such a step and returns the last iterate within ptr.optimal.defect_tol, which still
    moves the reference toward the optimum (more final mass than the paper rule's solution)."""
    path = tmp_path / "rocket_scaled.yaml"
    path.write_text(SCALED_ROCKET.format(base=ROCKET_QUICK))
    p = load_problem(path)
    assert optimal_guard(p) == (p.ptr.optimal.defect_tol, p.ptr.optimal.w_tr_factor, p.ptr.w_tr)
    assert optimal_guard(load_problem(TINY)) is None  # ptr.scaling: none: the records' unguarded steps
    ctx = compile_problem(p, p.ptr)
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    sol = solve_ptr(p, ctx.disc, ctx.sub, x0, X, U, p.ptr.with_overrides(stop="paper"))
    assert sol.converged
    item = GPSItem(
        problem=ProblemRef.of(p), ptr=p.ptr, index=0, x0=x0, t_f=None, t_target=None, X=sol.X, U=sol.U,
        U_target=sol.U, w_trp=p.gps.w_trp, w_nu=p.ptr.w_nu, lqr=lqr_weights(p), sigma=np.zeros(p.model.nx),
        sigma_euler=np.zeros(3), S=0, seed=0, iteration=0, optimal_steps=5, optimal_w_tr=p.gps.optimal_w_tr,
        X_policy=None, project_labels=False, optimal_guard=optimal_guard(p),
    )  # fmt: skip
    guarded = _update_task(item)
    plain = _update_task(replace(item, optimal_guard=None))
    tol = p.ptr.optimal.defect_tol
    assert _reference_defect(p, ctx, plain["X"], plain["U"]) > 10 * tol  # the defect the guard exists for
    assert _reference_defect(p, ctx, guarded["X"], guarded["U"]) <= tol
    assert guarded["X"][-1, 0] > sol.X[-1, 0]  # more fuel left than at the paper rule's stop


def test_keep_and_on_policy_reach_follow_the_ptr_scaling(rover):
    """auto: the best iteration's policy and the on-policy nodes within the teacher's reach under a
    scaled PTR (decision record 0039); the paper's last policy and every node with ptr.scaling: none."""
    assert (keep_mode(rover), on_policy_reach(rover)) == ("best", "inputs")
    tiny = load_problem(TINY)
    assert (tiny.gps.keep, tiny.gps.on_policy_reach) == ("auto", "auto")
    assert (keep_mode(tiny), on_policy_reach(tiny)) == ("last", "all")
    pinned = rover.with_settings(gps=replace(rover.gps, keep="last", on_policy_reach="all"))
    assert (keep_mode(pinned), on_policy_reach(pinned)) == ("last", "all")


def test_within_reach_cuts_each_rollout_at_its_first_node_out_of_reach():
    """A node is kept while the LQR correction |u − û| stays within S_u in every input, and a
    rollout is dropped from its first node beyond, even where it comes back within reach."""
    S_u = np.array([1.0, 10.0])
    U_hat = np.zeros((1, 4, 2))
    labels = np.zeros((1, 2, 4, 2))
    labels[0, 0, :, 1] = [0.0, 9.9, 10.5, 0.0]  # out at node 2 (second input), back at node 3
    labels[0, 1, :, 0] = [-1.0, 1.0, 0.5, -0.2]  # within S_u everywhere
    keep = within_reach(U_hat, labels, S_u)
    assert keep.tolist() == [[[True, True, False, False], [True, True, True, True]]]


def test_best_iteration_is_the_lowest_validation_selection():
    logs = [{"iteration": 1, "selection": 5.0}, {"iteration": 2, "selection": 3.0}, {"iteration": 3, "selection": 4.0}]
    assert best_iteration(logs) == 2
    assert best_iteration([{"iteration": 1}, {"iteration": 2}]) == 2  # logs from before the rule: the last


def test_training_data_leaves_out_the_on_policy_nodes_out_of_reach(rover, tmp_path):
    """The samples file of a GPS iteration after the first holds, per trajectory, its reference,
    gps.samples LQR samples, then its on-policy rollouts: only those are cut (at S_u), the LQR
    samples are fitted whatever their labels, and the first iteration's file is fitted whole."""
    run = GPSRun(rover, tmp_path / "run", make_executor(1), say=lambda _m: None)
    K, nx, nu = rover.K, rover.model.nx, rover.model.nu
    S, n_op = rover.gps.samples, on_policy_count(rover)
    S_u = problem_scaling(rover).u
    b = 1 + S + n_op
    U = np.zeros((2 * b, K, nu))
    U[1, 3] = 5 * S_u  # an LQR sample's label: kept
    U[1 + S, 10] = 2 * S_u  # the first trajectory's first rollout: out of reach from node 10
    X = np.arange(2 * b * K * nx, dtype=float).reshape(2 * b, K, nx)
    atomic_npz(run.run_dir.samples(1), X=X, U=U)
    xs, us = run._training_data(1)
    assert xs.shape == (2 * b * K - (K - 10), nx) and us.shape == (xs.shape[0], nu)
    dropped = X[1 + S, 10:]
    assert not any((xs == row).all(axis=1).any() for row in dropped)
    atomic_npz(run.run_dir.samples(0), X=X, U=U)
    assert run._training_data(0)[0].shape == (2 * b * K, nx)  # iteration 1 has no rollouts


def test_run_writes_the_policy_of_its_best_iteration(tmp_path):
    """``gps.keep: best``: policy.pt is the network of the iteration with the lowest validation
    J_sel and says which; an earlier iteration's network, time head and optimizer come from its
    checkpoint."""
    over = tmp_path / "rover.yaml"
    over.write_text(
        f"extends: {ROVER}\ngps: {{max_iterations: 3, min_iterations: 3, train: {{steps: 30}}, baseline: none}}\n"
    )
    p = load_problem(over)
    run = GPSRun(p, tmp_path / "run", make_executor(1), say=lambda _m: None)
    st = run.run()
    sel = [lg["selection"] for lg in st.logs]
    assert np.isfinite(sel).all()
    written, extra = load_policy(run.run_dir.policy)
    assert extra["selected_iteration"] == best_iteration(st.logs) and sel[extra["selected_iteration"] - 1] == min(sel)
    st.logs[0]["selection"] = min(sel) - 1.0  # make the first iteration the best
    assert run.keep_best(st) == 1
    first = torch_load(run.run_dir.checkpoint(1))
    for name, value in run.policy.state_dict().items():
        assert torch.equal(value, first["policy"][name]), name
    assert run.policy.time_head is not None and run.policy.time_head.to_file() == first["time_head"]


def test_last_node_skip_leaves_the_last_nodes_rows_out_of_every_fit(rover, tmp_path):
    """``gps.train.last_node: skip`` (decision record 0065): GPS's training data (with and without
    the reach rule) and the imitation baseline's samples hold no row of the last node, whose input
    the zero-order hold never applies; ``fit`` (the default) keeps every node, as before."""
    from gps_casadi.learning.imitation import imitation_samples

    assert rover.gps.train.last_node == "fit"
    skip = rover.with_settings(gps=replace(rover.gps, train=replace(rover.gps.train, last_node="skip")))
    K, nx, nu = rover.K, rover.model.nx, rover.model.nu
    b = 1 + rover.gps.samples + on_policy_count(rover)
    X = np.arange(2 * b * K * nx, dtype=float).reshape(2 * b, K, nx)
    U = np.zeros((2 * b, K, nu))
    for p, rows in ((rover, 2 * b * K), (skip, 2 * b * (K - 1))):
        run = GPSRun(p, tmp_path / p.gps.train.last_node, make_executor(1), say=lambda _m: None)
        for it in (0, 1):  # iteration 1: the reach rule's mask as well
            atomic_npz(run.run_dir.samples(it), X=X, U=U)
            xs, _ = run._training_data(it)
            assert xs.shape == (rows, nx), (p.gps.train.last_node, it)
            last = X[:, K - 1]
            assert any((xs == row).all(axis=1).any() for row in last) == (p is rover)
    sol = rover.sets["train"].states[:2]
    Xs = np.stack([np.linspace(x0, x0, K) for x0 in sol])
    Us = np.zeros((2, K, nu))
    x_fit, _ = imitation_samples(rover, Xs, Us, make_executor(1), T=np.full(2, rover.t_f))
    x_skip, _ = imitation_samples(skip, Xs, Us, make_executor(1), T=np.full(2, rover.t_f))
    assert x_skip.shape[0] * K == x_fit.shape[0] * (K - 1)


def test_last_node_hold_fits_every_node_with_the_last_applied_input(rover, tmp_path):
    """``gps.train.last_node: hold`` (decision record 0066): every row is fitted, the last node's
    labelled with the node before's input (u_{K-1} := u_{K-2}), the other rows' labels and every
    state as under ``fit``; GPS's data (with and without the reach rule), the polish's rows and
    the imitation baseline's samples alike; the samples file itself is left as written."""
    from gps_casadi.learning.gps import read_sample_rows
    from gps_casadi.learning.imitation import imitation_samples

    hold = rover.with_settings(gps=replace(rover.gps, train=replace(rover.gps.train, last_node="hold")))
    K, nx, nu = rover.K, rover.model.nx, rover.model.nu
    b = 1 + rover.gps.samples + on_policy_count(rover)
    rng = np.random.default_rng(0)
    X = rng.normal(size=(2 * b, K, nx))
    U = rng.normal(size=(2 * b, K, nu))
    for it in (0, 1):
        data = {}
        for p in (rover, hold):
            run = GPSRun(p, tmp_path / f"{p.gps.train.last_node}{it}", make_executor(1), say=lambda _m: None)
            atomic_npz(run.run_dir.samples(it), X=X, U=U)
            data[p.gps.train.last_node] = read_sample_rows(run.samples_files(it))
            assert np.array_equal(np.load(run.run_dir.samples(it))["U"], U)  # not rewritten
        (xf, uf, kf), (xh, uh, kh) = data["fit"], data["hold"]
        assert np.array_equal(xf, xh) and np.array_equal(kf, kh)
        last = kh == K - 1
        assert last.any() and np.array_equal(uh[~last], uf[~last])
        assert not np.array_equal(uh[last], uf[last])
        # each last-node row (its state X[m, K-1]) carries the same trajectory's u at node K-2
        held = {tuple(X[m, K - 1]): U[m, K - 2] for m in range(2 * b)}
        assert all(np.array_equal(held[tuple(x)], u) for x, u in zip(xh[last], uh[last], strict=True))
    sol = rover.sets["train"].states[:2]
    Xs = np.stack([np.linspace(x0, x0, K) for x0 in sol])
    Us = np.repeat(np.linspace(0.0, 1.0, K)[None, :, None], 2, axis=0) * np.ones((1, 1, nu))
    x_fit, u_fit = imitation_samples(rover, Xs, Us, make_executor(1), T=np.full(2, rover.t_f))
    x_hold, u_hold = imitation_samples(hold, Xs, Us, make_executor(1), T=np.full(2, rover.t_f))
    assert np.array_equal(x_fit, x_hold)
    uf3, uh3 = u_fit.reshape(-1, K, nu), u_hold.reshape(-1, K, nu)
    assert np.array_equal(uh3[:, :-1], uf3[:, :-1]) and np.array_equal(uh3[:, -1], uf3[:, -2])
