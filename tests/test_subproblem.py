"""The convex subproblem (gps_casadi.scp.subproblem): in-place updates, fixed sparsity, an independent
cvxpy formulation of the same math, non-finite data, save/replay and dropped boundary rows.

Fixtures ``quick_problem`` and ``compiled_disc`` come from tests/conftest.py (session scope, with
a private GPS_CASADI_CACHE).
"""

from __future__ import annotations

import dataclasses
import json

import clarabel
import numpy as np
import pytest

from gps_casadi.errors import SubproblemError
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.solver import clarabel_settings
from gps_casadi.scp.subproblem import Penalty, Subproblem, load_saved
from gps_casadi.spec.model import resolve_where

# Tight but attainable tolerances for the oracle comparison (1e-11 makes Clarabel report
# "AlmostSolved"/"optimal_inaccurate"); both solvers get the same ones.
ORACLE_TOL = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def socp_disc(compiled_disc):
    return compiled_disc[0]


@pytest.fixture(scope="module")
def socp_x0(quick_problem):
    return quick_problem.sets["train"].states[0].copy()


@pytest.fixture(scope="module")
def socp_guess(quick_problem, socp_x0):
    X, U = interpolation(quick_problem, "straight-line").guess(socp_x0)
    return X, U


def _ptr_references(problem, disc, x0, X, U, n, settings=None):
    """n PTR-like iterations with one Subproblem: [(X_ref, U_ref, Discretization, Penalty), ...]."""
    sub = Subproblem(problem, disc.sym, settings=settings)
    w_tr = float(problem.ptr.w_tr)
    out = []
    for _ in range(n):
        D = disc.discretize(X, U)
        pen = Penalty.trust_region(w_tr, X, U)
        out.append((X, U, D, pen))
        sub.write(x0, D, pen)
        sol = sub.solve()
        assert sol.status == "Solved"
        X, U = sol.X, sol.U
    return out


def _assert_same_data(a: Subproblem, b: Subproblem) -> None:
    for name in ("P", "A"):
        Ma, Mb = getattr(a, name), getattr(b, name)
        assert Ma.shape == Mb.shape, name
        np.testing.assert_array_equal(Ma.indptr, Mb.indptr, err_msg=f"{name}.indptr")
        np.testing.assert_array_equal(Ma.indices, Mb.indices, err_msg=f"{name}.indices")
        np.testing.assert_array_equal(Ma.data, Mb.data, err_msg=f"{name}.data")
    np.testing.assert_array_equal(a.q, b.q, err_msg="q")
    np.testing.assert_array_equal(a.b, b.b, err_msg="b")


def cvxpy_cost_term(term, problem, X, U, T, dt=None):
    """A cost term in cvxpy, from the term's data (not from our P, q or cones); T the final time,
    ``dt`` the running terms' weight (default the problem's Δt)."""
    cp = pytest.importorskip("cvxpy")
    K = problem.K
    dt = problem.dt if dt is None else dt
    nodes = [(K - 1, 1.0)] if term.stage == "terminal" else [(k, dt) for k in range(K - 1)]
    out = 0.0
    for k, w in nodes:
        v = cp.hstack([X[k], U[k], cp.reshape(T, (1,), order="C")])
        if term.kind == "affine":
            e = term.g @ v + term.c
        elif term.kind == "quadratic":
            e = 0.5 * cp.quad_form(v, cp.psd_wrap(term.H)) + term.g @ v + term.c
        else:
            e = cp.norm(term.L @ v + term.l, {"norm2": 2, "norm1": 1, "norm_inf": "inf"}[term.kind])
        out = out + w * term.weight * e
    return out


def cvxpy_running(problem, X, U, T):
    """R = Σ_{k<K-1} Σ_running ℓ(x_k, u_k) (no Δt) in cvxpy, constants included; X, U variables
    or numbers (then ``.value`` is the number)."""
    K = problem.K
    cx, cu = problem.cost_running
    R = sum(X[k] @ cx + U[k] @ cu for k in range(K - 1)) + (K - 1) * problem.running_constant
    return R + sum((cvxpy_cost_term(t, problem, X, U, T, 1.0) for t in problem.cost_terms if t.stage == "running"), 0.0)


def cvxpy_oracle(problem, x0, D, pen: Penalty, w_nu: float, **solver_opts):
    """The subproblem written directly from the model and the Discretization (not from our A, b).

    minimize   J(X, U) + w_ν Σ|ν| + w_x ‖X − X_t‖² + w_u ‖U − U_t‖²
    subject to X_0 = x0, X_{K-1}[fixed] = final values,
               X_{k+1} = A_k X_k + B_k U_k + z_k + ν_k,
               linear / soc constraints at their nodes, C_k X_k + D_k U_k + r_k <= 0.

    With a free final time T the running part of J is linearized about the reference (X̄, Ū, t̄_f)
    of D: Δt̄ R(X, U) + R(X̄, Ū) (T − t̄_f) / (K − 1), Δt̄ = t̄_f / (K − 1) (spec/cost.py).
    """
    cp = pytest.importorskip("cvxpy")
    m = problem.model
    K, nx, nu = problem.K, m.nx, m.nu
    X = cp.Variable((K, nx))
    U = cp.Variable((K, nu))
    V = cp.Variable((K - 1, nx))
    free = problem.free_t_f
    T = cp.Variable() if free is not None else problem.t_f  # the free final time (time dilation)
    cx, cu = problem.cost_running
    dt = problem.dt  # running terms: rectangle rule on the ZOH nodes k = 0..K-2 (spec/cost.py)
    if free is None:
        obj = problem.cost_terminal @ X[K - 1] + dt * cp.sum(X[: K - 1] @ cx) + dt * cp.sum(U[: K - 1] @ cu)
        obj = obj + sum((cvxpy_cost_term(t, problem, X, U, T) for t in problem.cost_terms), 0.0)
    else:
        X_ref, U_ref, t_ref = D.X_ref, D.U_ref, D.t_f
        dt_ref = t_ref / (K - 1)
        terminal = [t for t in problem.cost_terms if t.stage == "terminal"]
        obj = problem.cost_terminal @ X[K - 1] + sum((cvxpy_cost_term(t, problem, X, U, T) for t in terminal), 0.0)
        R_ref = cvxpy_running(problem, X_ref, U_ref, t_ref)
        R_ref = float(R_ref.value) if hasattr(R_ref, "value") else float(R_ref)
        obj = obj + dt_ref * cvxpy_running(problem, X, U, T) + R_ref * (T / (K - 1) - dt_ref)
    obj = obj + w_nu * cp.sum(cp.abs(V))
    obj = obj + pen.w_x * cp.sum_squares(X - pen.x_target) + pen.w_u * cp.sum_squares(U - pen.u_target)
    cons = [X[0] == x0]
    cons += [X[K - 1, j] == v for j, v in problem.final_fixed.items()]
    A, B, z = D.A, D.B, D.z
    S = D.S if free is not None else np.zeros((K - 1, nx))
    if free is not None:
        cons += [T >= free.min, T <= free.max]
        obj = obj + pen.w_t * cp.square(T - pen.t_target)
    for k in range(K - 1):
        cons.append(X[k + 1] == A[k] @ X[k] + B[k] @ U[k] + S[k] * T + z[k] + V[k])
    C, Dm, r = D.C, D.D, D.r
    r0 = 0
    for c in m.constraints:
        for k in resolve_where(c.where, K):
            if c.kind == "linear":
                cons.append(c.G_x @ X[k] + c.G_u @ U[k] + c.g_0 <= 0)
            elif c.kind == "soc":
                e = c.G_x @ X[k] + c.G_u @ U[k] + c.g_0  # [b; a]: ||a|| <= b
                cons.append(cp.norm(e[1:], 2) <= e[0])
            else:
                sl = slice(r0, r0 + c.rows)
                cons.append(C[k, sl] @ X[k] + Dm[k, sl] @ U[k] + r[k, sl] <= 0)
        if c.kind == "nonconvex":
            r0 += c.rows
    prob = cp.Problem(cp.Minimize(obj), cons)
    prob.solve(solver=cp.CLARABEL, **solver_opts)
    return prob, X.value, U.value, V.value


# ---------------------------------------------------------------------------------------------
# in-place update == rebuild; fixed pattern
# ---------------------------------------------------------------------------------------------


def test_update_equals_rebuild(quick_problem, socp_disc, socp_x0, socp_guess):
    """Three PTR-like iterations: the updated Subproblem holds exactly the data of a fresh one.

    Equilibration is disabled here so that the solutions are comparable bit for bit: Clarabel's
    in-place ``update`` re-applies the equilibration computed at the *first* write (see
    test_update_with_equilibration_within_tolerance).
    """
    p = quick_problem

    def settings():
        return clarabel_settings(equilibrate_enable=False)

    sub = Subproblem(p, socp_disc.sym, settings=settings())
    X, U = socp_guess
    w_tr = float(p.ptr.w_tr)
    for it in range(3):
        D = socp_disc.discretize(X, U)
        pen = Penalty.trust_region(w_tr, X, U)
        sub.write(socp_x0, D, pen)
        sol = sub.solve()
        fresh = Subproblem(p, socp_disc.sym, settings=settings())
        fresh.write(socp_x0, D, pen)
        ref = fresh.solve()
        _assert_same_data(sub, fresh)
        assert sol.status == ref.status == "Solved", it
        np.testing.assert_allclose(sol.X, ref.X, rtol=0, atol=1e-8)
        np.testing.assert_allclose(sol.U, ref.U, rtol=0, atol=1e-8)
        np.testing.assert_allclose(sol.vc, ref.vc, rtol=0, atol=1e-8)
        assert sol.objective == pytest.approx(ref.objective, rel=1e-10, abs=1e-10)
        X, U = sol.X, sol.U


def test_without_equilibration_the_solver_is_kept_across_trajectories(quick_problem, socp_disc):
    """With equilibrate_enable = False a new trajectory's first write updates the solver instead of
    building one (ClarabelUpdates), and its PTR iterates are bitwise those of a new Subproblem:
    what the solver solved before leaves no trace."""
    from gps_casadi.scp.ptr import solve_ptr

    p = quick_problem
    settings = p.ptr.with_overrides(stop="paper")
    line = interpolation(p, "straight-line")
    a, b = p.sets["validation"].states[:2]
    shared = Subproblem(p, socp_disc.sym, settings=clarabel_settings(equilibrate_enable=False))
    solve_ptr(p, socp_disc, shared, a, *line.guess(a), settings)
    solver = shared.clarabel.solver
    second = solve_ptr(p, socp_disc, shared, b, *line.guess(b), settings)
    assert shared.clarabel.solver is solver  # updated, not rebuilt
    alone_sub = Subproblem(p, socp_disc.sym, settings=clarabel_settings(equilibrate_enable=False))
    alone = solve_ptr(p, socp_disc, alone_sub, b, *line.guess(b), settings)
    assert second.iterations == alone.iterations and second.converged
    np.testing.assert_array_equal(second.X, alone.X)
    np.testing.assert_array_equal(second.U, alone.U)
    # with equilibration (Clarabel's default) every trajectory starts on a new solver
    eq = Subproblem(p, socp_disc.sym, settings=clarabel_settings())
    solve_ptr(p, socp_disc, eq, a, *line.guess(a), settings)
    solver = eq.clarabel.solver
    solve_ptr(p, socp_disc, eq, b, *line.guess(b), settings)
    assert eq.clarabel.solver is not solver


def test_update_through_memoryviews_equals_numpy_update(quick_problem, socp_disc, socp_x0, socp_guess):
    """Subproblem.write hands Clarabel memoryviews (faster in this binding) and leaves an
    unchanged P out; the solver must see exactly what a full numpy update gives it: bitwise-identical
    solutions."""
    p = quick_problem
    X, U = socp_guess
    sub = Subproblem(p, socp_disc.sym)
    sub.write(socp_x0, socp_disc.discretize(X, U), Penalty.trust_region(1.0, X, U))
    first = sub.solve()
    z_first = np.array(sub.clarabel.solver.solve().x)
    sub.write(socp_x0, socp_disc.discretize(first.X, first.U), Penalty.trust_region(1.0, first.X, first.U))
    via_views = np.array(sub.clarabel.solver.solve().x)
    sub.clarabel.solver.update(P=sub.P.data, q=sub.q, A=sub.A.data, b=sub.b)  # the same values as numpy arrays
    via_numpy = np.array(sub.clarabel.solver.solve().x)
    np.testing.assert_array_equal(via_views, via_numpy)
    assert np.abs(via_views - z_first).max() > 1e-6  # the second write did change the problem


def test_changed_penalty_weight_reaches_the_solver(quick_problem, socp_disc, socp_x0, socp_guess):
    """P is sent only when it changes: a new w_tr in place must solve like a freshly built solver."""
    X, U = socp_guess
    D = socp_disc.discretize(X, U)

    def settings():
        return clarabel_settings(equilibrate_enable=False)  # comparable bit for bit

    sub = Subproblem(quick_problem, socp_disc.sym, settings=settings())
    sub.write(socp_x0, D, Penalty.trust_region(1.0, X, U))
    sub.solve()
    sub.write(socp_x0, D, Penalty.trust_region(1.0, X, U))  # unchanged P: not sent again
    sub.solve()
    sub.write(socp_x0, D, Penalty.trust_region(10.0, X, U))
    in_place = sub.solve()
    fresh = Subproblem(quick_problem, socp_disc.sym, settings=settings())
    fresh.write(socp_x0, D, Penalty.trust_region(10.0, X, U))
    ref = fresh.solve()
    _assert_same_data(sub, fresh)
    np.testing.assert_allclose(in_place.X, ref.X, rtol=0, atol=1e-8)
    assert in_place.objective == pytest.approx(ref.objective, rel=1e-10)


def test_update_with_equilibration_within_tolerance(quick_problem, socp_disc, socp_x0, socp_guess):
    """With the default settings (equilibration on) the data are still identical, and the
    solutions agree to solver tolerance only (~sqrt(gap tolerance) in X, U for w_tr = 1)."""
    p = quick_problem
    equilibrated = {**dict(p.ptr.clarabel), "equilibrate_enable": True}  # the rocket files turn it off
    sub = Subproblem(p, socp_disc.sym, settings=clarabel_settings(**equilibrated))
    X, U = socp_guess
    for it in range(3):
        D = socp_disc.discretize(X, U)
        pen = Penalty.trust_region(float(p.ptr.w_tr), X, U)
        sub.write(socp_x0, D, pen)
        sol = sub.solve()
        fresh = Subproblem(p, socp_disc.sym, settings=clarabel_settings(**equilibrated))
        fresh.write(socp_x0, D, pen)
        ref = fresh.solve()
        _assert_same_data(sub, fresh)
        assert sol.status == ref.status
        if it == 0:  # same data, same equilibration: identical
            np.testing.assert_array_equal(sol.X, ref.X)
            np.testing.assert_array_equal(sol.U, ref.U)
        np.testing.assert_allclose(sol.X, ref.X, rtol=0, atol=1e-3)
        np.testing.assert_allclose(sol.U, ref.U, rtol=0, atol=1e-3)
        X, U = sol.X, sol.U


def test_sparsity_pattern_never_changes(quick_problem, socp_disc, socp_x0, socp_guess):
    p = quick_problem
    sub = Subproblem(p, socp_disc.sym)
    lay = sub.lay
    A_indptr, A_indices = lay.A.indptr.copy(), lay.A.indices.copy()
    P_indptr, P_indices = lay.penalty.P.indptr.copy(), lay.penalty.P.indices.copy()
    nnz_A, nnz_P = lay.A.nnz, lay.penalty.P.nnz
    # P is the diagonal over the free x entries and all u entries
    assert nnz_P == int((lay.var.x_index >= 0).sum()) + lay.var.K * lay.var.nu

    def check():
        assert sub.A.nnz == nnz_A and sub.P.nnz == nnz_P
        np.testing.assert_array_equal(sub.A.indptr, A_indptr)
        np.testing.assert_array_equal(sub.A.indices, A_indices)
        np.testing.assert_array_equal(sub.P.indptr, P_indptr)
        np.testing.assert_array_equal(sub.P.indices, P_indices)
        assert sub.A.data.size == nnz_A and sub.P.data.size == nnz_P

    X, U = socp_guess
    for _ in range(3):
        D = socp_disc.discretize(X, U)
        sub.write(socp_x0, D, Penalty.trust_region(1.0, X, U))
        check()
        sol = sub.solve()
        X, U = sol.X, sol.U
    # structural entries of A_k that are exactly zero at this reference stay as explicit zeros
    assert np.count_nonzero(sub.A.data == 0) > 0

    # data with many exact zeros: A_k, B_k, C_k, D_k zeroed -> pattern and nnz unchanged
    D = socp_disc.discretize(X, U)
    Dz = dataclasses.replace(
        D,
        A_nz=np.where(np.arange(D.A_nz.shape[1]) % 2 == 0, 0.0, D.A_nz),
        B_nz=np.zeros_like(D.B_nz),
        C_nz=np.zeros_like(D.C_nz),
        D_nz=np.zeros_like(D.D_nz),
    )
    n_zero_before = np.count_nonzero(sub.A.data == 0)
    sub.write(socp_x0, Dz, Penalty.trust_region(1.0, X, U))
    check()
    assert np.count_nonzero(sub.A.data == 0) > n_zero_before
    sub.solve()  # Clarabel accepts the in-place update (any status)

    # GPS penalty: the state weight is zero, its P entries stay as explicit zeros
    sub.write(socp_x0, D, Penalty.policy(10.0, X, U))
    check()
    assert np.all(sub.P.data[lay.penalty.x_pos] == 0.0) and np.all(sub.P.data[lay.penalty.u_pos] == 20.0)
    assert sub.solve().status == "Solved"


# ---------------------------------------------------------------------------------------------
# independent cvxpy oracle
# ---------------------------------------------------------------------------------------------


def _compare_with_oracle(problem, disc, x0, X_ref, U_ref, pen, label):
    sub = Subproblem(problem, disc.sym, settings=clarabel_settings(**ORACLE_TOL))
    D = disc.discretize(X_ref, U_ref)
    w_nu = float(problem.ptr.w_nu)
    sub.write(x0, D, pen, w_nu=w_nu)
    sol = sub.solve()
    assert sol.status == "Solved", label
    prob, Xo, Uo, Vo = cvxpy_oracle(problem, x0, D, pen, w_nu, **ORACLE_TOL)
    assert prob.status == "optimal", (label, prob.status)
    assert sol.objective == pytest.approx(prob.value, rel=1e-6), label
    assert np.abs(sol.X - Xo).max() <= 1e-4, label
    assert np.abs(sol.U - Uo).max() <= 1e-4, label
    assert np.abs(sol.vc - Vo).max() <= 1e-4, label
    # the objective is J + w_ν Σ|ν| + penalty at our own solution, too
    J = problem.cost(sol.X, sol.U) + w_nu * np.abs(sol.vc).sum() + pen.value(sol.X, sol.U)
    assert sol.objective == pytest.approx(J, rel=1e-6, abs=1e-6), label
    return sol


def test_oracle_straight_line_reference(quick_problem, socp_disc, socp_x0, socp_guess):
    X, U = socp_guess
    pen = Penalty.trust_region(float(quick_problem.ptr.w_tr), X, U)
    sol = _compare_with_oracle(quick_problem, socp_disc, socp_x0, X, U, pen, "straight-line")
    # the straight-line reference is dynamically infeasible: the virtual control is active
    assert np.abs(sol.vc).sum() > 1e-3


def test_oracle_after_two_ptr_iterations(quick_problem, socp_disc, socp_x0, socp_guess):
    refs = _ptr_references(quick_problem, socp_disc, socp_x0, *socp_guess, n=3)
    X, U = refs[2][0], refs[2][1]  # the reference after 2 iterations
    pen = Penalty.trust_region(float(quick_problem.ptr.w_tr), X, U)
    _compare_with_oracle(quick_problem, socp_disc, socp_x0, X, U, pen, "after 2 iterations")


def test_oracle_gps_policy_penalty(quick_problem, socp_disc, socp_x0, socp_guess):
    refs = _ptr_references(quick_problem, socp_disc, socp_x0, *socp_guess, n=3)
    X, U = refs[2][0], refs[2][1]
    rng = np.random.default_rng(0)
    U_target = U + 0.05 * rng.standard_normal(U.shape)
    pen = Penalty.policy(10.0, X, U_target)
    assert pen.w_x == 0.0
    _compare_with_oracle(quick_problem, socp_disc, socp_x0, X, U, pen, "gps policy")


def test_oracle_reference_off_the_boundary_values(quick_problem, socp_disc, socp_x0):
    """A reference built for another initial state: X_ref[0] != x0. The solutions agree; the
    reported objective must still be J + w_ν Σ|ν| + w_tr (‖X − X̄‖² + ‖U − Ū‖²)."""
    x_other = quick_problem.sets["train"].states[5]
    X, U = interpolation(quick_problem, "straight-line").guess(x_other)
    assert np.abs(X[0] - socp_x0).max() > 0.1
    pen = Penalty.trust_region(1.0, X, U)
    _compare_with_oracle(quick_problem, socp_disc, socp_x0, X, U, pen, "reference off x0")


# ---------------------------------------------------------------------------------------------
# errors, save / replay
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("field", ["z", "A_nz", "B_nz", "D_nz", "r"])  # C_nz is empty for the rocket
def test_non_finite_discretization_is_caught(quick_problem, socp_disc, socp_x0, socp_guess, field):
    X, U = socp_guess
    D = socp_disc.discretize(X, U)
    bad = getattr(D, field).copy()
    bad[3, min(1, bad.shape[1] - 1)] = np.nan if field != "r" else np.inf
    Dbad = dataclasses.replace(D, **{field: bad})
    sub = Subproblem(quick_problem, socp_disc.sym)
    with pytest.raises(SubproblemError, match="non-finite"):
        sub.write(socp_x0, Dbad, Penalty.trust_region(1.0, X, U))
    assert sub.clarabel.solver is None  # nothing reached Clarabel
    with pytest.raises(SubproblemError):
        sub.solve()


def test_non_finite_x0_and_targets_are_caught(quick_problem, socp_disc, socp_x0, socp_guess):
    X, U = socp_guess
    D = socp_disc.discretize(X, U)
    sub = Subproblem(quick_problem, socp_disc.sym)
    x_bad = socp_x0.copy()
    x_bad[2] = np.nan
    with pytest.raises(SubproblemError, match="x_0"):
        sub.write(x_bad, D, Penalty.trust_region(1.0, X, U))
    U_bad = U.copy()
    U_bad[4, 2] = np.nan
    with pytest.raises(SubproblemError, match="u target"):
        sub.write(socp_x0, D, Penalty.policy(10.0, X, U_bad))


def test_rejected_write_keeps_the_previous_subproblem(quick_problem, socp_disc, socp_x0, socp_guess):
    """A write refused for non-finite data commits nothing: the data, the solver and its answer
    are those of the last good write (nothing already computed is lost)."""
    X, U = socp_guess
    D = socp_disc.discretize(X, U)
    sub = Subproblem(quick_problem, socp_disc.sym)
    sub.write(socp_x0, D, Penalty.trust_region(1.0, X, U))
    good = sub.solve()
    before = (sub.A.data.copy(), sub.b.copy(), sub.q.copy(), sub.P.data.copy(), sub.x_fixed.copy())
    bad = D.z.copy()
    bad[2, 5] = np.inf
    with pytest.raises(SubproblemError, match="z_k"):
        sub.write(socp_x0, dataclasses.replace(D, z=bad), Penalty.trust_region(5.0, X, U))
    for old, new in zip(before, (sub.A.data, sub.b, sub.q, sub.P.data, sub.x_fixed), strict=False):
        np.testing.assert_array_equal(old, new)
    again = sub.solve()
    np.testing.assert_array_equal(again.X, good.X)
    assert again.objective == good.objective


def test_zero_thrust_reference_is_caught(quick_problem, socp_disc, socp_x0, socp_guess):
    """∂‖T‖/∂T is undefined at T = 0: the linearized thrust_min row is NaN and refused."""
    X, U = socp_guess
    D = socp_disc.discretize(X, np.zeros_like(U))
    with pytest.raises(SubproblemError, match="non-finite"):
        Subproblem(quick_problem, socp_disc.sym).write(socp_x0, D, Penalty.trust_region(1.0, X, U))


def _replay(path):
    P, q, A, b, cones, saved = load_saved(path)
    s = clarabel.DefaultSettings()
    for k, v in saved.items():
        setattr(s, k, v)
    s.verbose = False
    return P, q, A, b, cones, clarabel.DefaultSolver(P, q, A, b, cones, s).solve()


def test_save_and_replay(quick_problem, socp_disc, socp_x0, socp_guess, tmp_path):
    p = quick_problem
    X, U = socp_guess
    sub = Subproblem(p, socp_disc.sym)
    D = socp_disc.discretize(X, U)
    sub.write(socp_x0, D, Penalty.trust_region(1.0, X, U))
    sol = sub.solve()
    path = sub.save(tmp_path / "sub.json")
    data = json.loads(path.read_text())
    assert {"P", "q", "A", "b", "cones", "settings"} <= set(data)
    assert data["settings"]["presolve_enable"] is False
    assert data["settings"]["input_sparse_dropzeros"] is False

    P, q, A, b, cones, res = _replay(path)
    # exact round trip of the data, explicit zeros included
    for M, N in ((P, sub.P), (A, sub.A)):
        assert M.shape == N.shape and M.nnz == N.nnz
        np.testing.assert_array_equal(M.indptr, N.indptr)
        np.testing.assert_array_equal(M.indices, N.indices)
        np.testing.assert_array_equal(M.data, N.data)
    np.testing.assert_array_equal(q, sub.q)
    np.testing.assert_array_equal(b, sub.b)
    assert [type(c).__name__ for c in cones] == [type(c).__name__ for c in sub.lay.cones]
    assert [c.dim for c in cones] == [c.dim for c in sub.lay.cones]
    assert str(res.status) == sol.status == "Solved"
    z = np.asarray(res.x)
    var = sub.lay.var
    np.testing.assert_allclose(z[var.u_index], sol.U, rtol=0, atol=1e-8)
    free = var.x_index >= 0
    np.testing.assert_allclose(z[var.x_index[free]], sol.X[free], rtol=0, atol=1e-8)
    assert float(res.obj_val) + sub._penalty_const == pytest.approx(sol.objective, rel=1e-10)

    # after in-place updates the saved file replays the *current* data: same as a fresh build
    X2, U2 = sol.X, sol.U
    D2 = socp_disc.discretize(X2, U2)
    sub.write(socp_x0, D2, Penalty.trust_region(1.0, X2, U2))
    sol2 = sub.solve()
    path2 = sub.save(tmp_path / "sub2.json")
    fresh = Subproblem(p, socp_disc.sym)
    fresh.write(socp_x0, D2, Penalty.trust_region(1.0, X2, U2))
    ref = fresh.solve()
    *_, res2 = _replay(path2)
    z2 = np.asarray(res2.x)
    np.testing.assert_allclose(z2[var.u_index], ref.U, rtol=0, atol=1e-8)
    np.testing.assert_allclose(z2[var.u_index], sol2.U, rtol=0, atol=1e-3)


@pytest.mark.parametrize(
    "name, change",
    [
        ("mass_min", {0: 0.9}),  # m0 below m_dry
        ("omega_max", {11: 2.0}),  # wx above omega_max = 60 deg/U_T
        ("tilt", {7: np.cos(np.deg2rad(50.0)), 8: np.sin(np.deg2rad(50.0)), 9: 0.0, 10: 0.0}),  # 100° roll
        ("glide_slope", {3: -0.5}),  # below the ground at node 0
    ],
)
def test_dropped_constraint_violated_by_x0(quick_problem, socp_disc, socp_x0, name, change):
    """Constraints at node 0 have no free variable (x0 is fixed) and are checked on write."""
    p = quick_problem
    sub = Subproblem(p, socp_disc.sym)
    assert (name, 0) in sub.lay.dropped
    x0 = socp_x0.copy()
    for j, v in change.items():
        x0[j] = v
    X, U = interpolation(p, "straight-line").guess(x0)
    D = socp_disc.discretize(X, U)
    with pytest.raises(SubproblemError, match=name) as exc:
        sub.write(x0, D, Penalty.trust_region(1.0, X, U))
    assert "initial" in str(exc.value)
    # the nominal x0 is fine
    X, U = interpolation(p, "straight-line").guess(socp_x0)
    sub.write(socp_x0, socp_disc.discretize(X, U), Penalty.trust_region(1.0, X, U))
    # the check is skipped only while x_0 stays the same: a new, bad x_0 is caught again
    with pytest.raises(SubproblemError, match=name):
        sub.write(x0, D, Penalty.trust_region(1.0, X, U))


def test_replay_solves_a_saved_subproblem(quick_problem, socp_disc, socp_x0, tmp_path):
    """gps_casadi.scp.replay (tools/replay_subproblem.py) rebuilds and solves what Subproblem.save
    wrote, to the saved solve's objective (the file leaves out the penalty's constant); a
    setting override reaches the solver, and a malformed one is a one-line error."""
    from gps_casadi.errors import InputError
    from gps_casadi.scp.replay import replay_saved, setting_overrides

    sub = Subproblem(quick_problem, socp_disc.sym)
    X, U = interpolation(quick_problem, "straight-line").guess(socp_x0)
    sub.write(socp_x0, socp_disc.discretize(X, U), Penalty.trust_region(1.0, X, U))
    ref = sub.solve()
    path = sub.save(tmp_path / "sp.json")
    replay = replay_saved(path)
    assert replay.status == "Solved" and replay.summary().startswith("status Solved, ")
    assert abs(replay.objective + sub._penalty_const - ref.objective) <= 1e-6 * max(1.0, abs(ref.objective))
    assert replay_saved(path, ["max_iter=1"]).status == "MaxIterations"
    assert setting_overrides({"max_iter": 200, "presolve_enable": True}, ["max_iter=5", "verbose=true"]) == {
        "max_iter": 5,
        "verbose": True,
    }
    with pytest.raises(InputError, match="expected NAME=VALUE"):
        replay_saved(path, ["tol_feas"])
    with pytest.raises(InputError, match="expected a number, true or false, got 'tight'"):
        replay_saved(path, ["tol_feas=tight"])


def test_wrong_x0_dimension_is_named(quick_problem, socp_disc, socp_x0, socp_guess):
    X, U = socp_guess
    sub = Subproblem(quick_problem, socp_disc.sym)
    with pytest.raises(SubproblemError, match=r"x_0 must have shape \(14,\).*got \(13,\)"):
        sub.write(socp_x0[:-1], socp_disc.discretize(X, U), Penalty.trust_region(1.0, X, U))
    assert sub.clarabel.solver is None


def test_rocket_yaml_solves_without_refinement_and_the_schema_with_it():
    """problems/rocket.yaml's subproblem runs Clarabel without iterative refinement (decision
    record 0065: its last input is held by its constraints); the schema's default keeps
    Clarabel's own refinement, which fixes a free last input where the problem does not."""
    from pathlib import Path

    from gps_casadi.scp.workspace import compile_problem
    from gps_casadi.spec.problem import load_problem
    from gps_casadi.spec.settings import PTRSettings

    assert PTRSettings().clarabel == ()
    assert clarabel_settings().iterative_refinement_enable
    rocket = load_problem(Path(__file__).resolve().parents[1] / "problems" / "rocket.yaml")
    assert dict(rocket.ptr.clarabel) == {"iterative_refinement_enable": False}
    assert not compile_problem(rocket).sub.settings.iterative_refinement_enable
