"""The PTR loop (gps_casadi.scp.ptr) and the initial guesses (gps_casadi.scp.initial): convergence on the
quick training states, 'optimal' vs paper stop, an independent physics check of a converged
trajectory with scipy's DOP853, and failures that are recorded rather than raised.

Fixtures ``quick_problem`` and ``compiled_disc`` come from tests/conftest.py.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.ptr import PTRResult, solve_ptr
from gps_casadi.scp.solver import GOOD_STATUS
from gps_casadi.scp.subproblem import Subproblem
from gps_casadi.spec.model import resolve_where
from gps_casadi.spec.settings import PTRSettings


@pytest.fixture(scope="module")
def ptr_disc(compiled_disc):
    return compiled_disc[0]


@pytest.fixture(scope="module")
def ptr_paper_results(quick_problem, ptr_disc):
    """PTR with the paper's stop from the straight-line guess, for the 8 quick training states."""
    p = quick_problem
    settings = p.ptr
    assert settings.stop == "paper"
    init = interpolation(p, "straight-line")
    sub = Subproblem(p, ptr_disc.sym)
    out = []
    for x0 in p.sets["train"].states:
        X, U = init.guess(x0)
        out.append((x0, solve_ptr(p, ptr_disc, sub, x0, X, U, settings)))
    return out


def _check_converged(r: PTRResult, settings: PTRSettings, x0: np.ndarray, problem) -> None:
    assert r.converged, (r.status, r.iterations)
    assert r.status == "converged"
    assert r.failed_iteration == -1
    assert 1 <= r.iterations <= settings.max_iterations
    assert len(r.records) == r.iterations  # one record per iteration
    assert [rec.iteration for rec in r.records] == list(range(1, r.iterations + 1))
    assert all(rec.status == "Solved" for rec in r.records)
    last = r.records[-1]
    assert last.vc <= settings.eps_nu and last.dtr <= settings.eps_tr
    # earlier iterates did not satisfy the rule (otherwise PTR would have stopped there)
    assert not any(rec.vc <= settings.eps_nu and rec.dtr <= settings.eps_tr for rec in r.records[:-1])
    assert r.paper_iterations == r.iterations
    np.testing.assert_array_equal(r.X_paper, r.X)
    np.testing.assert_array_equal(r.X[0], x0)
    for j, v in problem.final_fixed.items():
        assert r.X[-1, j] == v
    assert last.cost == pytest.approx(problem.cost(r.X, r.U))
    assert len(r.log()) == r.iterations and r.log()[-1]["status"] == "Solved"


def test_paper_rule_converges_on_quick_training_states(quick_problem, ptr_paper_results):
    p = quick_problem
    settings = p.ptr
    assert len(ptr_paper_results) == 8
    m_dry = float(p.model.params["m_dry"])
    for x0, r in ptr_paper_results:
        _check_converged(r, settings, x0, p)
        m_f = r.X[-1, p.model.state_index("m")]
        assert m_dry < m_f < x0[0]  # fuel was burnt, and not more than there is
        assert r.records[-1].max_defect < 1e-4


@pytest.fixture(scope="module")
def ptr_optimal_result(quick_problem, ptr_disc, ptr_paper_results):
    """PTR with stop = optimal from the straight-line guess, for the first training state."""
    p = quick_problem
    x0 = ptr_paper_results[0][0]
    X, U = interpolation(p, "straight-line").guess(x0)
    return solve_ptr(p, ptr_disc, Subproblem(p, ptr_disc.sym), x0, X, U, p.ptr.with_overrides(stop="optimal"))


def test_optimal_mode_reaches_at_least_the_paper_mass(
    quick_problem, ptr_paper_results, ptr_optimal_result, record_property
):
    p = quick_problem
    x0, paper = ptr_paper_results[0]
    settings = p.ptr.with_overrides(stop="optimal")
    r = ptr_optimal_result
    assert r.converged and r.status == "converged", r.status
    assert r.paper_iterations > 0 and r.iterations >= r.paper_iterations + settings.optimal.patience - 1
    assert len(r.records) == r.iterations
    assert all(rec.status in GOOD_STATUS for rec in r.records)
    assert r.records[-1].vc <= settings.eps_nu
    np.testing.assert_array_equal(r.X[0], x0)
    im = p.model.state_index("m")
    m_paper, m_opt = float(paper.X[-1, im]), float(r.X[-1, im])
    record_property("m_f_paper", m_paper)
    record_property("m_f_optimal", m_opt)
    print(f"final mass: paper {m_paper:.9f}, optimal {m_opt:.9f} (+{m_opt - m_paper:.3e})")
    assert m_opt - m_paper >= -1e-6
    # the iterate where the paper's rule first held in this run is (to solver tolerance) the
    # paper-mode result: same iterations from the same guess
    assert r.paper_iterations == paper.iterations
    assert r.X_paper[-1, im] == pytest.approx(m_paper, abs=1e-4)
    # the cost is J = -m(t_f)
    assert r.records[-1].cost == pytest.approx(-m_opt)


# ---------------------------------------------------------------------------------------------
# independent physics check
# ---------------------------------------------------------------------------------------------


def _node_defects(problem, X, U):
    from scipy.integrate import solve_ivp

    f = problem.model.f_function()
    t = problem.times
    out = np.zeros((problem.K - 1, problem.model.nx))
    for k in range(problem.K - 1):
        uk = U[k]

        def rhs(tt, x, uk=uk):
            return np.asarray(f(tt, x, uk)).ravel()

        sol = solve_ivp(rhs, (t[k], t[k + 1]), X[k], method="DOP853", rtol=1e-12, atol=1e-12)
        assert sol.success, sol.message
        out[k] = sol.y[:, -1] - X[k + 1]
    return out


def _constraint_values(problem, X, U):
    """max violation per constraint, from the nonlinear expressions and from the affine data."""
    model = problem.model
    worst = {}
    for c in model.constraints:
        fn = model.constraint_function(c.name)
        viol = []
        for k in resolve_where(c.where, problem.K):
            v = np.asarray(fn(X[k], U[k])).ravel()
            if c.kind == "soc":  # expr = vertcat(b, a): ||a|| <= b
                viol.append(np.linalg.norm(v[1:]) - v[0])
            else:
                viol.append(v.max())
            if c.kind != "nonconvex":  # the affine data say the same
                np.testing.assert_allclose(c.G_x @ X[k] + c.G_u @ U[k] + c.g_0, v, rtol=0, atol=1e-12)
        worst[c.name] = max(viol)
    return worst


def test_converged_trajectory_physics(quick_problem, ptr_paper_results, ptr_optimal_result):
    p = quick_problem
    cases = {"paper 0": ptr_paper_results[0][1], "paper 7": ptr_paper_results[7][1], "optimal 0": ptr_optimal_result}
    for i, r in cases.items():
        d = _node_defects(p, r.X, r.U)
        assert np.abs(d).max() <= 1e-5, (i, np.abs(d).max())
        worst = _constraint_values(p, r.X, r.U)
        assert set(worst) == {c.name for c in p.model.constraints}
        for name, v in worst.items():
            assert v <= 1e-6, (i, name, v)
        # quaternion stays (nearly) unit along the trajectory
        qs = p.model.quaternion_slice
        np.testing.assert_allclose(np.linalg.norm(r.X[:, qs], axis=1), 1.0, atol=1e-4)


def test_physics_check_detects_a_wrong_trajectory(quick_problem, ptr_paper_results):
    """The check is not vacuous: a small input change is seen as node defects."""
    p = quick_problem
    _, r = ptr_paper_results[0]
    U = r.U.copy()
    U[10, 2] += 1e-2
    d = _node_defects(p, r.X, U)
    assert np.abs(d[10]).max() > 1e-5
    assert np.abs(np.delete(d, 10, axis=0)).max() <= 1e-5


# ---------------------------------------------------------------------------------------------
# initial guesses
# ---------------------------------------------------------------------------------------------


def _check_guess(problem, x0, X, U):
    K, nx, nu = problem.K, problem.model.nx, problem.model.nu
    assert X.shape == (K, nx) and U.shape == (K, nu)
    np.testing.assert_allclose(X[0], x0, rtol=0, atol=1e-12)
    for j, v in problem.final_fixed.items():
        assert X[-1, j] == pytest.approx(v, abs=1e-12)
    im = problem.model.state_index("m")
    assert np.all(X[:, im] == x0[im])  # the free final mass is held at m0
    qs = problem.model.quaternion_slice
    np.testing.assert_allclose(np.linalg.norm(X[:, qs], axis=1), 1.0, atol=1e-12)
    # hover-like thrust m |g| along body z
    g = np.linalg.norm(problem.model.params["g_I"])
    assert np.all(U[:, 2] > 0)
    np.testing.assert_allclose(U[:, 2], X[:, im] * g, rtol=1e-12)
    np.testing.assert_array_equal(U[:, :2], 0.0)


@pytest.mark.parametrize("name", ["straight-line", "slerp"])
def test_initial_guess_shape_and_boundary_values(quick_problem, name):
    p = quick_problem
    init = interpolation(p, name)
    assert init.name == name
    for x0 in p.sets["train"].states[[0, 5]]:
        X, U = init.guess(x0)
        _check_guess(p, x0, X, U)


def test_slerp_differs_from_straight_line_in_attitude_only(quick_problem):
    p = quick_problem
    x0 = p.sets["train"].states[0]
    Xs, _Us = interpolation(p, "straight-line").guess(x0)
    Xq, _Uq = interpolation(p, "slerp").guess(x0)
    qs = p.model.quaternion_slice
    other = np.ones(p.model.nx, dtype=bool)
    other[qs] = False
    np.testing.assert_allclose(Xs[:, other], Xq[:, other], atol=1e-14)
    # slerp: constant angular step between consecutive nodes
    dots = np.abs(np.sum(Xq[1:, qs] * Xq[:-1, qs], axis=1))
    np.testing.assert_allclose(dots, dots[0], atol=1e-12)


def test_slerp_initializer_converges(quick_problem, ptr_disc):
    p = quick_problem
    settings = p.ptr
    init = interpolation(p, "slerp")
    sub = Subproblem(p, ptr_disc.sym)
    for x0 in p.sets["train"].states[[0, 3, 6]]:
        X, U = init.guess(x0)
        r = solve_ptr(p, ptr_disc, sub, x0, X, U, settings)
        _check_converged(r, settings, x0, p)


# ---------------------------------------------------------------------------------------------
# failures are recorded, not raised
# ---------------------------------------------------------------------------------------------


def test_failing_solve_is_recorded(quick_problem, ptr_disc, monkeypatch):
    p = quick_problem
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    sub = Subproblem(p, ptr_disc.sym)
    original = Subproblem.solve
    calls = {"n": 0}

    def solve(self):
        calls["n"] += 1
        sol = original(self)
        return dataclasses.replace(sol, status="PrimalInfeasible") if calls["n"] == 2 else sol

    monkeypatch.setattr(Subproblem, "solve", solve)
    failures, iterations = [], []
    r = solve_ptr(
        p,
        ptr_disc,
        sub,
        x0,
        X,
        U,
        p.ptr,
        on_iteration=iterations.append,
        on_failure=lambda s, it: failures.append((s, it)),
    )
    assert calls["n"] == 2
    assert r.converged is False
    assert r.status == "PrimalInfeasible"
    assert r.failed_iteration == 2 and r.iterations == 2
    assert failures == [(sub, 2)]
    assert len(r.records) == 1 and r.records[0].status == "Solved"  # the good iteration is kept
    assert iterations == r.records
    # the returned reference is the last good iterate, not the failed solution
    assert np.all(np.isfinite(r.X)) and np.all(np.isfinite(r.U))
    assert r.paper_iterations == -1 and r.X_paper is None


@pytest.mark.parametrize("fail_calls, retried", [({8}, True), ({8, 9, 10, 11}, False)])
def test_continuation_failure_is_retried_tighter(
    quick_problem, ptr_disc, ptr_optimal_result, monkeypatch, fail_calls, retried
):
    """In the optimal mode's continuation (the paper rule already held) a subproblem Clarabel cannot
    finish is retried from the same reference with a tighter trust region, up to ``retries`` times."""
    p = quick_problem
    assert ptr_optimal_result.paper_iterations < 8  # call 8 is inside the continuation
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    original = Subproblem.solve
    calls = {"n": 0}

    def solve(self):
        calls["n"] += 1
        sol = original(self)
        return dataclasses.replace(sol, status="InsufficientProgress") if calls["n"] in fail_calls else sol

    monkeypatch.setattr(Subproblem, "solve", solve)
    settings = p.ptr.with_overrides(stop="optimal")
    failures: list = []
    r = solve_ptr(
        p, ptr_disc, Subproblem(p, ptr_disc.sym), x0, X, U, settings, on_failure=lambda s, it: failures.append(it)
    )
    if retried:
        assert r.converged and r.status == "converged" and failures == []
        assert r.iterations == len(r.records) + 1  # the failed solve counts as an iteration
        w_before, w_after = r.records[6].w_tr, r.records[7].w_tr
        assert w_after == pytest.approx(
            min(settings.w_tr, w_before * settings.optimal.w_tr_factor / settings.optimal.w_tr_factor**2)
        )
        im = p.model.state_index("m")
        assert r.X[-1, im] == pytest.approx(ptr_optimal_result.X[-1, im], abs=1e-4)
    else:  # failing on: retried until w_tr is back at its start or the retries are used, then a failure
        assert not r.converged and r.status == "InsufficientProgress"
        assert failures == [r.failed_iteration] and r.failed_iteration in fail_calls
        assert r.failed_iteration - 8 <= settings.optimal.retries
        assert np.all(np.isfinite(r.X))  # the last good iterate is kept


def test_non_finite_solution_is_recorded(quick_problem, ptr_disc, monkeypatch):
    p = quick_problem
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    sub = Subproblem(p, ptr_disc.sym)
    original = Subproblem.solve

    def solve(self):
        sol = original(self)
        Xb = sol.X.copy()
        Xb[5, 1] = np.nan
        return dataclasses.replace(sol, X=Xb)

    monkeypatch.setattr(Subproblem, "solve", solve)
    r = solve_ptr(p, ptr_disc, sub, x0, X, U, p.ptr)
    assert not r.converged and r.failed_iteration == 1 and r.records == []
    np.testing.assert_array_equal(r.X, X)


def test_max_iterations_is_not_converged(quick_problem, ptr_disc):
    p = quick_problem
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    sub = Subproblem(p, ptr_disc.sym)
    r = solve_ptr(p, ptr_disc, sub, x0, X, U, p.ptr.with_overrides(max_iterations=2))
    assert not r.converged and r.status == "max_iterations"
    assert len(r.records) == 2 and r.failed_iteration == -1
