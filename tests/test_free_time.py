"""Free final time by time dilation (t = t_f τ): a model written here (not from models/) with a
quadratic cost and a minimum-time term, solved by PTR, checked by solve_ivp and against an
independent cvxpy formulation of the same convex subproblem."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_subproblem import ORACLE_TOL, cvxpy_oracle

from gps_casadi.dynamics.verify import node_defects
from gps_casadi.errors import SpecError
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.solver import clarabel_settings
from gps_casadi.scp.subproblem import Penalty, Subproblem
from gps_casadi.scp.workspace import compile_problem, problem_discretizer
from gps_casadi.spec.problem import load_problem

MODEL = """
name: glider2d
parameters:
  drag: {value: 0.3, unit: 1/s}
  a_max: {value: 2.0, unit: m/s^2}
  wind: {value: 0.2, unit: m/s^2}
states:
  p: {size: 2, names: [px, py], unit: m}
  v: {size: 2, names: [vx, vy], unit: m/s}
inputs:
  a: {size: 2, names: [ax, ay], unit: m/s^2}
dynamics:
  p: v
  v: a - drag * v + [wind * sin(t), 0.0]   # time-varying: the dilation must carry t = t_f τ
constraints:
  accel: {kind: soc, norm: a, bound: a_max}
"""

PROBLEM = """
model: glider2d.yaml
horizon: {t_f: {min: 1.0, max: 8.0, guess: 4.0}, K: 21, substeps: 3}
boundary:
  final: {px: 0.0, py: 0.0, vx: 0.0, vy: 0.0}
cost:
  terminal: t_f                 # minimum time ...
  running: 0.05 * sum_sq(a)     # ... plus a little control effort (quadratic: into P)
ptr:
  guess_input: "[0.1, 0.1]"
  w_tr: 0.03                    # a linear cost in t_f creeps with w_tr = 1 (49 iterations; 12 here)
  scaling: none                 # the fixed, hand-tuned w_tr above, unscaled (what the cvxpy
  trust_region: fixed           # oracle writes); with the defaults: 29 paper / 34 optimal iterations
  stop: optimal
initial_states:
  train:
    base: {vx: 0.0, vy: 0.0}
    grid: {px: [3.0], py: [-1.5]}
"""


def _write(tmp_path: Path, problem: str = PROBLEM) -> Path:
    (tmp_path / "glider2d.yaml").write_text(MODEL)
    f = tmp_path / "problem.yaml"
    f.write_text(problem)
    return f


@pytest.fixture(scope="module")
def free_problem(tmp_path_factory):
    p = load_problem(_write(tmp_path_factory.mktemp("free")))
    disc, _ = problem_discretizer(p)
    return p, disc


def test_free_final_time_solves_and_passes_solve_ivp(free_problem):
    p, disc = free_problem
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    r = solve_ptr(p, disc, compile_problem(p).sub, x0, X, U, p.ptr)
    assert r.converged, r.status
    assert 1.0 < r.t_f < 8.0 and abs(r.t_f - p.t_f) > 0.1  # the time moved off the guess
    np.testing.assert_allclose(r.X[-1], 0.0, atol=1e-7)
    assert np.all(np.linalg.norm(r.U, axis=1) <= 2.0 + 1e-6)
    defects = node_defects(p, r.X, r.U, t_f=r.t_f)
    assert defects.max() <= 1e-5, defects.max()
    # at the fixed guess the time-varying wind would not match: the dilation carries t = t_f τ
    assert node_defects(p, r.X, r.U, t_f=p.t_f).max() > 1e-3
    # the convex subproblem at the solution against cvxpy's formulation of it: same objective
    D = disc.discretize(r.X, r.U, r.t_f)
    pen = Penalty.trust_region(float(p.ptr.w_tr), r.X, r.U, r.t_f)
    sub = Subproblem(p, disc.sym, settings=clarabel_settings(**ORACLE_TOL))
    sub.write(x0, D, pen, w_nu=float(p.ptr.w_nu))
    sol = sub.solve()
    prob, _, _, _ = cvxpy_oracle(p, x0, D, pen, float(p.ptr.w_nu), **ORACLE_TOL)
    assert abs(sol.objective - prob.value) <= 1e-6, (sol.objective, prob.value)
    assert abs(sol.t_f - r.t_f) <= 1e-5 and abs(p.cost(sol.X, sol.U, sol.t_f) - p.cost(r.X, r.U, r.t_f)) <= 1e-6


def test_free_final_time_subproblem_matches_cvxpy(free_problem):
    p, disc = free_problem
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    t_ref = 3.5
    D = disc.discretize(X, U, t_ref)
    pen = Penalty.trust_region(float(p.ptr.w_tr), X, U, t_ref)
    sub = Subproblem(p, disc.sym, settings=clarabel_settings(**ORACLE_TOL))
    sub.write(x0, D, pen, w_nu=float(p.ptr.w_nu))
    sol = sub.solve()
    assert sol.status == "Solved"
    prob, Xo, Uo, _ = cvxpy_oracle(p, x0, D, pen, float(p.ptr.w_nu), **ORACLE_TOL)
    assert prob.status == "optimal"
    assert abs(sol.objective - prob.value) <= 1e-6 * max(1.0, abs(prob.value)), (sol.objective, prob.value)
    # the objective is the running cost linearized about the reference (exact there), not the
    # true cost at the solution's own t_f
    J_lin = p.linearized_cost(sol.X, sol.U, sol.t_f, X, U, t_ref)
    J = J_lin + p.ptr.w_nu * np.abs(sol.vc).sum() + pen.value(sol.X, sol.U, sol.t_f)
    assert sol.objective == pytest.approx(J, rel=1e-6, abs=1e-6)
    assert p.linearized_cost(X, U, t_ref, X, U, t_ref) == pytest.approx(p.cost(X, U, t_ref), rel=1e-13)
    assert abs(J_lin - p.cost(sol.X, sol.U, sol.t_f)) > 1e-3  # (t_f moved: the two differ)


def test_free_final_time_jacobian_is_the_derivative(free_problem):
    p, disc = free_problem
    rng = np.random.default_rng(1)
    X, U = rng.normal(size=(p.K, 4)), rng.normal(size=(p.K, 2))
    D = disc.discretize(X, U, 3.0)
    h = 1e-6
    fd = (disc.step_all(X, U, 3.0 + h) - disc.step_all(X, U, 3.0 - h)) / (2 * h)
    np.testing.assert_allclose(D.S, fd, atol=1e-8)


@pytest.mark.parametrize(
    "t_f, words",
    [
        ("{min: 2.0, max: 1.0, guess: 1.5}", ["horizon.t_f", "min <= guess <= max"]),
        ("{min: 1.0, guess: 1.5}", ["horizon.t_f", "exactly the keys min, max, guess"]),
        ("fast", ["horizon.t_f", "a number > 0 (a fixed final time) or a mapping {min, max, guess}"]),
    ],
)
def test_bad_free_final_time_refused(tmp_path, t_f, words):
    f = _write(tmp_path, PROBLEM.replace("{min: 1.0, max: 8.0, guess: 4.0}", t_f))
    with pytest.raises(SpecError) as exc:
        load_problem(f)
    for w in words:
        assert w in str(exc.value), str(exc.value)


def test_t_f_only_affine_in_the_cost(tmp_path):
    f = _write(tmp_path, PROBLEM.replace("terminal: t_f ", "terminal: t_f * t_f"))
    with pytest.raises(SpecError, match="t_f may enter the cost only affinely"):
        load_problem(f)


def test_solve_cli_writes_t_per_trajectory_and_restarts_from_it(tmp_path):
    from gps_casadi.cli.main import main
    from gps_casadi.formats.trajectories import load_trajectories

    f = _write(tmp_path)
    out = tmp_path / "s.npz"
    assert main(["--quiet", "solve", str(f), "--workers", "1", "--out", str(out)]) == 0
    p = load_problem(f)
    d = load_trajectories(out, p)
    assert d["converged"].all() and d["t"].shape == (1, p.K) and d["t_f"].shape == (1,)
    np.testing.assert_allclose(d["t"][0], np.linspace(0, d["t_f"][0], p.K))
    # the solution as a guess (X, U and t_f): PTR starts at the optimum
    out2 = tmp_path / "s2.npz"
    assert main(["--quiet", "solve", str(f), "--workers", "1", "--out", str(out2), "--init", str(out)]) == 0
    d2 = load_trajectories(out2, p)
    # (the optimal stop waits `patience` = 5 iterations of no improvement)
    assert d2["iterations"][0] <= 6 < d["iterations"][0] and abs(d2["t_f"][0] - d["t_f"][0]) < 1e-4


def test_policy_rollouts_use_the_time_head(free_problem):
    """GPS with a free final time: rollouts (RK4 map and solve_ivp) run on the nodes
    t_k = k π_t(x_0) / (K − 1) of the policy's time head, clipped to [min, max]."""
    torch = pytest.importorskip("torch")
    from gps_casadi.dynamics.verify import propagate_zoh
    from gps_casadi.learning.deploy import final_times, policy_rollout_ivp, rollout
    from gps_casadi.learning.network import Policy, TimeHead, fit_time_head

    p, disc = free_problem
    torch.manual_seed(0)
    policy = Policy(4, 2, [8], "tanh")
    X0 = np.array([[3.0, -1.5, 0.0, 0.0], [2.0, 1.0, 0.0, 0.0], [30.0, 0.5, 0.2, 0.0]])
    assert np.all(final_times(policy, p, X0) == p.t_f)  # no head yet: the guess
    # t_f = 1 + 0.5 px
    policy.time_head = TimeHead(np.zeros(4), np.ones(4), np.array([1.0, 0.5, 0.0, 0.0, 0.0]))
    T = final_times(policy, p, X0)
    np.testing.assert_allclose(T, [2.5, 2.0, 8.0])  # 16 clipped to t_f max = 8
    X, U = rollout(policy, p, disc, X0)
    Xi, Ui = policy_rollout_ivp(p, policy, X0)
    for i in range(len(X0)):
        np.testing.assert_allclose(U[i], Ui[i], atol=1e-4)
        # the RK4 map with that t_f agrees with solve_ivp on the same nodes and inputs
        np.testing.assert_allclose(X[i], propagate_zoh(p, X0[i], U[i], t_f=T[i]), atol=1e-5)
    # the fit recovers an affine law from enough states (ridge λ small against the data)
    rng = np.random.default_rng(0)
    Xf = rng.normal(size=(40, 4))
    head = fit_time_head(Xf, 1.0 + 0.5 * Xf[:, 0] - 0.2 * Xf[:, 3], ridge=1e-9)
    np.testing.assert_allclose(head(Xf), 1.0 + 0.5 * Xf[:, 0] - 0.2 * Xf[:, 3], atol=1e-6)
    # the time head survives policy.pt
    from gps_casadi.learning.network import Policy as P

    again = P.from_file(policy.to_file())
    np.testing.assert_allclose(again.time_head(X0), policy.time_head(X0))


# ---------------------------------------------------------------------------------------------
# the running cost weighted by the iterate's Δt = t_f / (K − 1), not the guess's (spec/cost.py)
# ---------------------------------------------------------------------------------------------

DATA = Path(__file__).resolve().parent / "data"
DINT_MODEL = (DATA / "dint.yaml").read_text()
DINT_PROBLEM = (DATA / "dint_problem.yaml").read_text().replace("terminal: 1.0 * t_f", "terminal: LAMBDA * t_f")


def _dint_energy(T: float, K: int, d: float) -> tuple[float, np.ndarray]:
    """min Δt Σ_k u_k² over ZOH inputs u_0..u_{K-2} taking the double integrator from rest at 0
    to rest at d in time T, Δt = T / (K − 1): the least-norm solution of M u = (d, 0) with the
    exact ZOH map (RK4 is exact here: the state is quadratic in t on every interval)."""
    N = K - 1
    dt = T / N
    Phi, G = np.array([[1.0, dt], [0.0, 1.0]]), np.array([0.5 * dt * dt, dt])
    M = np.stack([np.linalg.matrix_power(Phi, N - 1 - k) @ G for k in range(N)], axis=1)
    u = np.linalg.lstsq(M, np.array([d, 0.0]), rcond=None)[0]
    return float(dt * u @ u), u


@pytest.mark.parametrize("lam", [1.0, 4.0])
def test_min_energy_plus_min_time_matches_the_discretized_optimum(tmp_path, lam):
    """min ∫a² dt + λ t_f, rest to rest over d = 1, free t_f: PTR's converged solution against
    the same discretized problem (ZOH, same K) solved independently (least-norm inputs at every
    t_f, minimized over t_f by scipy), and against the continuous optimum t_f* = (36 d²/λ)^¼,
    J* = 12 d²/t_f*³ + λ t_f*, within the discretization error. With the guess's Δt (as before)
    the optimum would sit at (48 t_guess/λ)^⅕ = 2.86 (λ = 1): far from both."""
    from scipy.optimize import minimize_scalar

    (tmp_path / "dint.yaml").write_text(DINT_MODEL)
    (tmp_path / "problem.yaml").write_text(DINT_PROBLEM.replace("LAMBDA", str(lam)))
    p = load_problem(tmp_path / "problem.yaml")
    disc, _ = problem_discretizer(p)
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    r = solve_ptr(p, disc, compile_problem(p).sub, x0, X, U, p.ptr)
    assert r.converged, r.status
    J = p.cost(r.X, r.U, r.t_f)
    assert r.records[-1].cost == J  # the logged cost is the true one at the iterate's t_f

    def total(T: float) -> float:
        return _dint_energy(T, p.K, 1.0)[0] + lam * T

    best = minimize_scalar(total, bounds=(0.5, 10.0), method="bounded", options={"xatol": 1e-12})
    assert abs(J - best.fun) <= 1e-6 * abs(best.fun), (J, best.fun)
    assert abs(r.t_f - best.x) <= 1e-4, (r.t_f, best.x)
    np.testing.assert_allclose(r.U[:-1, 0], _dint_energy(best.x, p.K, 1.0)[1], atol=1e-4)
    # the continuous problem's optimum, within the discretization error (O(1/K²))
    T_star = (36.0 / lam) ** 0.25
    assert abs(r.t_f - T_star) <= 2e-3 * T_star and abs(J - (12.0 / T_star**3 + lam * T_star)) <= 2e-3 * J
    # the solution passes solve_ivp on its own horizon
    assert node_defects(p, r.X, r.U, t_f=r.t_f).max() <= 1e-5


@pytest.mark.parametrize("lam", [1.0, 4.0])
def test_min_energy_plus_min_time_with_the_default_ptr_settings(tmp_path, lam):
    """The same problem with nothing set in ``ptr:`` (scaling auto, the adaptive trust region):
    the optimal stop reaches the discretized optimum and the paper's stop ends near it. Two
    defects this pins: the input scale taken from the guess's horizon (a = 0.0625 against
    |a| ≈ 2 at the optimum, which made the trust region 1000x too tight: the paper's stop ended
    at J = 16.2 for λ = 4, optimum 9.24), and the stall test returning an early feasible iterate
    while the iterates still descended (J = 16.1)."""
    from scipy.optimize import minimize_scalar

    (tmp_path / "dint.yaml").write_text(DINT_MODEL)
    text = DINT_PROBLEM.replace("LAMBDA", str(lam)).replace("  w_tr: 0.1\n", "").replace("  stop: optimal\n", "")
    assert "w_tr" not in text and "stop:" not in text
    (tmp_path / "problem.yaml").write_text(text)
    p = load_problem(tmp_path / "problem.yaml")
    assert (p.ptr.scaling, p.ptr.trust_region, p.ptr.w_tr) == ("auto", "adaptive", 1.0)
    disc, _ = problem_discretizer(p)
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)

    def total(T: float) -> float:
        return _dint_energy(T, p.K, 1.0)[0] + lam * T

    best = minimize_scalar(total, bounds=(0.5, 10.0), method="bounded", options={"xatol": 1e-12}).fun
    for stop, tol in (("optimal", 1e-6), ("paper", 1e-4)):
        s = p.ptr.with_overrides(stop=stop)
        r = solve_ptr(p, disc, compile_problem(p, s).sub, x0, X, U, s)
        assert r.converged and r.iterations <= 30, (stop, r.status, r.iterations)
        J = p.cost(r.X, r.U, r.t_f)
        assert abs(J - best) <= tol * best, (stop, J, best)


RUNNING_KINDS = {
    "quadratic": "running: 0.05 * sum_sq(a)",
    "quadratic_vector": "running: [{kind: quadratic, expr: 'a - [0.1, 0.0]', weight: 0.1}]",
    "norm2": "running: [{kind: norm2, expr: a, weight: 0.2}]",
    "norm1": "running: [{kind: norm1, expr: a, weight: 0.2}, 0.05 * sum_sq(a)]",
    "norm_inf": "running: [{kind: norm_inf, expr: a, weight: 0.2}]",
    "affine_and_constant": "running: 0.5 + 0.01 * vx + 0.02 * ax",  # 0.5 t_f: a minimum-time term
}


@pytest.mark.parametrize("name", list(RUNNING_KINDS))
def test_free_time_running_cost_linearized_about_the_reference(tmp_path, name):
    """Every kind of running term, free t_f, at a reference t̄_f ≠ the guess: the subproblem
    against cvxpy's formulation of Δt̄ R(z) + R(z̄)(Δt − Δt̄), and its objective against
    Problem.linearized_cost; at the reference the linearization is the true cost."""
    problem = PROBLEM.replace(
        "  running: 0.05 * sum_sq(a)     # ... plus a little control effort (quadratic: into P)\n", ""
    )
    problem = problem.replace(
        "  terminal: t_f                 # minimum time ...\n", "  terminal: t_f\n  " + RUNNING_KINDS[name] + "\n"
    )
    p = load_problem(_write(tmp_path, problem))
    assert p.has_running_cost
    disc, _ = problem_discretizer(p, compiled=False)
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    U = U + 0.3  # off 0: the 1- and ∞-norms are not differentiable there
    t_ref = 3.0
    D = disc.discretize(X, U, t_ref)
    pen = Penalty.trust_region(0.5, X, U, t_ref)
    sub = Subproblem(p, disc.sym, settings=clarabel_settings(**ORACLE_TOL))
    sub.write(x0, D, pen, w_nu=float(p.ptr.w_nu))
    sol = sub.solve()
    assert sol.status == "Solved"
    prob, _, _, _ = cvxpy_oracle(p, x0, D, pen, float(p.ptr.w_nu), **ORACLE_TOL)
    assert prob.status == "optimal"
    assert abs(sol.objective - prob.value) <= 1e-6 * max(1.0, abs(prob.value)), (sol.objective, prob.value)
    J_lin = p.linearized_cost(sol.X, sol.U, sol.t_f, X, U, t_ref)
    J = J_lin + p.ptr.w_nu * np.abs(sol.vc).sum() + pen.value(sol.X, sol.U, sol.t_f)
    assert sol.objective == pytest.approx(J, rel=1e-6, abs=1e-6)
    assert p.linearized_cost(X, U, t_ref, X, U, t_ref) == pytest.approx(p.cost(X, U, t_ref), rel=1e-12)
    # the true cost at t_f: Δt = t_f / (K − 1) (the guess's only without a t_f)
    R = p.running_sum(X, U)
    assert p.cost(X, U, t_ref) == pytest.approx(t_ref + t_ref / (p.K - 1) * R, rel=1e-12)
    assert p.cost(X, U) == pytest.approx(p.t_f + p.dt * R, rel=1e-12)


def test_constant_running_cost_is_minimum_time(tmp_path):
    """``running: 1`` is ∫ 1 dt = t_f with a free final time (Σ_k Δt · 1), not a dropped constant."""
    problem = PROBLEM.replace("terminal: t_f ", "terminal: 0 * t_f").replace("0.05 * sum_sq(a)", "1 + 0.05 * sum_sq(a)")
    p = load_problem(_write(tmp_path, problem))
    X, U = np.zeros((p.K, 4)), np.zeros((p.K, 2))
    assert p.cost(X, U, 3.0) == pytest.approx(3.0, rel=1e-14) and p.cost(X, U, 5.0) == pytest.approx(5.0, rel=1e-14)


def test_free_time_P_follows_the_reference_dt(free_problem):
    """With a running quadratic P scales with Δt̄: it is sent when t̄_f changes, not otherwise, and
    the solver updated in place solves as a freshly built one."""
    p, disc = free_problem
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    sent: list[bool] = []

    def settings():
        return clarabel_settings(equilibrate_enable=False)  # comparable bit for bit

    sub = Subproblem(p, disc.sym, settings=settings())
    pen = Penalty.trust_region(0.5, X, U, 3.0)
    sub.write(x0, disc.discretize(X, U, 3.0), pen, fresh=True)

    class Spy:  # records whether each in-place update carries P
        def __init__(self, solver):
            self.solver = solver

        def update(self, **kw):
            sent.append("P" in kw)
            return self.solver.update(**kw)

        def solve(self):
            return self.solver.solve()

    sub.clarabel.solver = Spy(sub.clarabel.solver)
    sub.write(x0, disc.discretize(X, U, 3.0), pen)  # (the first update always sends P)
    P_at_3 = sub.P.data.copy()
    sub.write(x0, disc.discretize(X, U, 3.0), pen)  # same weights, same Δt̄: P not sent
    pen5 = Penalty.trust_region(0.5, X, U, 5.0)
    sub.write(x0, disc.discretize(X, U, 5.0), pen5)  # same weights, another Δt̄: sent
    assert sent == [True, False, True]
    assert not np.array_equal(sub.P.data, P_at_3)
    in_place = sub.solve()
    fresh = Subproblem(p, disc.sym, settings=settings())
    fresh.write(x0, disc.discretize(X, U, 5.0), pen5)
    np.testing.assert_array_equal(sub.P.data, fresh.P.data)
    np.testing.assert_array_equal(sub.q, fresh.q)
    ref = fresh.solve()
    np.testing.assert_allclose(in_place.X, ref.X, rtol=0, atol=1e-8)
    assert in_place.t_f == pytest.approx(ref.t_f, abs=1e-8)
