"""The floor of the first PTR step (gps_casadi.scp.step_floor) against an independent formulation,
as a lower bound of the step the subproblem takes, and where a final component is unreachable;
and the quaternion's scalar part left to the unit norm in the subproblem's final conditions."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse as sp

from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.layout import imposed_final, variable_layout
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.step_floor import step_floor
from gps_casadi.scp.subproblem import Subproblem


@pytest.fixture(scope="module")
def setup(quick_problem, compiled_disc):
    """A converged PTR solution of the quick problem (with ``quaternion_final: vector``; the file
    pins the paper's ``all``), and guesses that miss its final state: the solution's inputs
    perturbed, rolled out through the RK4 map."""
    p, disc = quick_problem, compiled_disc[0]
    assert p.ptr.quaternion_final == "all"
    p = p.with_settings(ptr=replace(p.ptr, quaternion_final="vector"))
    sub = Subproblem(p, disc.sym)
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    r = solve_ptr(p, disc, sub, x0, X, U, p.ptr)
    assert r.converged
    rng = np.random.default_rng(3)
    guesses = []
    for scale in (2e-3, 5e-3, 1e-2):
        Ug = r.U + scale * rng.standard_normal(r.U.shape)
        Xg = np.zeros_like(r.X)
        Xg[0] = x0
        for k in range(p.K - 1):
            Xg[k + 1] = disc.step(k, Xg[k], Ug[k])
        guesses.append((Xg, Ug))
    return p, disc, sub, x0, r, guesses


def kkt_floor(p, d, X, final) -> float:
    """The same minimum in the uncondensed variables (Δx_1..K−1, Δu_0..K−1): min ‖Δx‖² + ‖Δu‖²
    subject to the dynamics rows and Δx_{K−1,i} = x_f,i − x̄_{K−1,i}, from the KKT system by least
    squares (it is singular: the ω_z row no input reaches is a combination of the dynamics rows)."""
    K, nx, nu = p.K, p.model.nx, p.model.nu
    A, B = d.A, d.B
    nX, nU = (K - 1) * nx, K * nu
    rows, rhs = [], []
    delta = X[1:] - d.x_next
    for k in range(K - 1):
        E = sp.lil_matrix((nx, nX + nU))
        E[:, k * nx : (k + 1) * nx] = np.eye(nx)
        if k:
            E[:, (k - 1) * nx : k * nx] = -A[k]
        E[:, nX + k * nu : nX + (k + 1) * nu] = -B[k]
        rows.append(E.tocsr())
        rhs.append(-delta[k])
    fixed = sorted(final)
    T = sp.lil_matrix((len(fixed), nX + nU))
    for r, i in enumerate(fixed):
        T[r, (K - 2) * nx + i] = 1.0
    rows.append(T.tocsr())
    rhs.append(np.array([final[i] - X[-1, i] for i in fixed]))
    E, f = sp.vstack(rows).tocsc(), np.concatenate(rhs)
    n = nX + nU
    kkt = sp.bmat([[2 * sp.eye(n), E.T], [E, None]]).toarray()
    rhs_all = np.concatenate([np.zeros(n), f])
    sol = np.linalg.lstsq(kkt, rhs_all, rcond=None)[0]
    assert np.linalg.norm(kkt @ sol - rhs_all) < 1e-9 * (1 + np.linalg.norm(f))  # consistent
    z = sol[:n]
    return float(z @ z)


def test_floor_matches_an_uncondensed_kkt_solve(setup):
    p, disc, _, _, _, guesses = setup
    for X, U in guesses:
        d = disc.discretize(X, U)
        got = step_floor(p, d, X, Subproblem(p, disc.sym).scaling).total
        want = kkt_floor(p, d, X, imposed_final(p))
        assert want > 1e-8
        assert got == pytest.approx(want, rel=1e-6), (got, want)


def test_floor_is_zero_at_a_solution_and_bounds_the_first_step(setup):
    """At PTR's converged iterate the final conditions hold (floor ≈ 0); from a guess that misses
    them the first subproblem's step is at least the floor (the cost and trust region only add)."""
    p, disc, sub, x0, r, guesses = setup
    Xr = np.zeros_like(r.X)  # the converged inputs rolled out: on the nonlinear dynamics
    Xr[0] = x0
    for k in range(p.K - 1):
        Xr[k + 1] = disc.step(k, Xr[k], r.U[k])
    assert step_floor(p, disc.discretize(Xr, r.U), Xr, sub.scaling).total < 1e-8
    one = p.ptr.with_overrides(max_iterations=1)
    for X, U in guesses:
        f = step_floor(p, disc.discretize(X, U), X, sub.scaling)
        rec = solve_ptr(p, disc, sub, x0, X, U, one).records[0]
        assert rec.vc < 1e-6  # the step met the final conditions without virtual control
        assert f.total <= rec.dtr * (1 + 1e-6), (f.total, rec.dtr)
        assert set(f.by_group) == {g.name for g in p.model.states if g.name != "m"}
        assert all(0.0 <= v < float("inf") for v in f.by_group.values())  # parts may exceed the whole


def test_unreachable_final_component_gives_an_infinite_floor(setup):
    """The rocket's gimbal makes no torque about its thrust axis and J_x = J_y, so ω_z is
    constant: a rollout that starts spinning cannot end at ω_z = 0 in one step or any."""
    p, disc, sub, x0, r, _ = setup
    wz = p.model.state_index("wz")
    x_spin = x0.copy()
    x_spin[wz] = 0.05
    X = np.zeros_like(r.X)
    X[0] = x_spin
    for k in range(p.K - 1):
        X[k + 1] = disc.step(k, X[k], r.U[k])
    assert X[-1, wz] == pytest.approx(0.05, abs=1e-9)
    f = step_floor(p, disc.discretize(X, r.U), X, sub.scaling)
    assert f.total == float("inf") and f.by_group["w"] == float("inf") and np.isfinite(f.by_group["r"])


def test_quaternion_scalar_part_is_left_to_the_unit_norm(setup):
    """``vector`` fixes q_v at the final node and leaves q_w free (the sphere fixes it): from a
    rollout that misses the final attitude the first step needs no virtual control, while with the
    paper's ``all`` it pays ν = ‖q̄_v‖²/2 (the scalar row's second-order error), and the iterate
    ``vector`` converges to ends at q_w = 1 on the unit sphere."""
    from gps_casadi.scp.step_floor import quaternion_row_nu

    p, disc, sub, x0, r, guesses = setup
    qw = p.model.state_index("qw")
    assert qw in p.final_fixed and qw not in imposed_final(p) and qw in imposed_final(p, "all")
    var = variable_layout(p)
    assert var.x_index[p.K - 1, qw] >= 0 and np.isnan(var.final_values[qw])
    assert variable_layout(p, "all").x_index[p.K - 1, qw] < 0
    p_all = p.with_settings(ptr=replace(p.ptr, quaternion_final="all"))
    sub_all = Subproblem(p_all, disc.sym)
    one = p.ptr.with_overrides(max_iterations=1)
    for X, U in guesses:
        qv = X[-1, qw + 1 : qw + 4]
        assert 0.5 * qv @ qv > 1e-9
        rec = solve_ptr(p, disc, sub, x0, X, U, one).records[0]
        assert rec.vc < 1e-3 * 0.5 * qv @ qv
        rec_all = solve_ptr(p_all, disc, sub_all, x0, X, U, replace(one, quaternion_final="all")).records[0]
        assert rec_all.vc == pytest.approx(0.5 * qv @ qv, rel=0.05)
        assert quaternion_row_nu(p_all, X) == pytest.approx(0.5 * qv @ qv, rel=1e-3) and quaternion_row_nu(p, X) == 0.0
    assert r.X[-1, qw] == pytest.approx(1.0, abs=1e-6)
    norms = np.linalg.norm(r.X[:, qw : qw + 4], axis=1)
    np.testing.assert_allclose(norms, 1.0, atol=1e-6)


def test_first_step_report_on_a_run(tiny_run):
    """gps_casadi.evaluation.first_step (tools/first_step_floor.py) on a trained run: one floor
    per test state, at most the measured first step wherever that step paid no virtual control
    (both formulations; the tiny policy is far off, so some steps pay ν instead), no state above
    the floor confirmed at iteration 1, and the PTR it runs converges; a missing set is a
    one-line error naming the run."""
    from gps_casadi.errors import InputError
    from gps_casadi.evaluation.first_step import first_step_report, report_lines, run_policy_states

    out = {}
    for qf in ("vector", "all"):
        problem, policy, X0 = run_policy_states(tiny_run, quaternion_final=qf)
        report = first_step_report(problem, policy, X0, ptr=True)
        assert report.quaternion_final == qf
        assert any(line.startswith("  PTR to the paper's rule: ") for line in report_lines(report))
        out[qf] = report.as_json()
    n = len(out["vector"]["floor"])
    assert n > 0 and all(len(out[q]["first_step"]) == n for q in out)
    eps = out["vector"]["eps_tr"]
    for q in out:
        fl, st, it, nu = (np.array(out[q][k]) for k in ("floor", "first_step", "paper_iterations", "first_step_nu"))
        no_nu = nu <= 1e-9
        assert q == "all" or no_nu.any()  # the bound is checked on some states
        assert np.all(fl[no_nu] <= st[no_nu] * (1 + 1e-6) + 1e-12)
        assert np.all(it >= 1)
        assert np.all(it[fl > eps] >= 2)  # the floor is a bound: no state above it is confirmed at 1
    assert out["vector"]["floor"] == out["all"]["floor"]  # the floor does not depend on the formulation
    assert all(v == 0.0 for v in out["vector"]["quaternion_row_nu"]) and max(out["all"]["quaternion_row_nu"]) > 0
    with pytest.raises(InputError, match=f"{tiny_run}: no initial-state set 'nope'"):
        run_policy_states(tiny_run, "nope")


def test_floor_with_a_free_final_time_bounds_the_first_step(repo):
    """With a free final time (the rover's minimum-time problem, auto scaling) the final time is a
    variable of the floor (its column S_k, scaled by S_t): the floor stays below the step the
    subproblem takes without virtual control, and is positive off the final conditions."""
    from gps_casadi.scp.workspace import problem_discretizer
    from gps_casadi.spec.problem import load_problem

    p = load_problem(repo / "problems" / "rover_mintime_quick.yaml")
    assert p.free_t_f is not None
    disc, _ = problem_discretizer(p)
    sub = Subproblem(p, disc.sym)
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    r = solve_ptr(p, disc, sub, x0, X, U, p.ptr, t_f=p.t_f)
    assert r.converged and r.t_f is not None
    rng = np.random.default_rng(0)
    one = p.ptr.with_overrides(max_iterations=1)
    for scale in (1e-3, 3e-3):
        Ug = r.U + scale * rng.standard_normal(r.U.shape)
        Xg = np.zeros_like(r.X)
        Xg[0] = x0
        for k in range(p.K - 1):
            Xg[k + 1] = disc.step(k, Xg[k], Ug[k], r.t_f)
        f = step_floor(p, disc.discretize(Xg, Ug, r.t_f), Xg, sub.scaling, r.t_f)
        rec = solve_ptr(p, disc, sub, x0, Xg, Ug, one, t_f=r.t_f).records[0]
        assert rec.vc < 1e-9
        assert 0.0 < f.total <= rec.dtr * (1 + 1e-6), (f.total, rec.dtr)
    with pytest.raises(AssertionError, match="free final time"):
        step_floor(p, disc.discretize(Xg, Ug, r.t_f), Xg, sub.scaling)
