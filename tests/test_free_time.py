"""Free final time by time dilation (t = t_f τ): a model written here (not from models/) with a
quadratic cost and a minimum-time term, solved by PTR, checked by solve_ivp and against an
independent cvxpy formulation of the same convex subproblem."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_socp import ORACLE_TOL, cvxpy_oracle

from gps_casadi.dynamics.discretize import load_discretizer
from gps_casadi.dynamics.verify import node_defects
from gps_casadi.errors import SpecError
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.solver import clarabel_settings
from gps_casadi.scp.subproblem import Penalty, Subproblem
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
  trust_region: fixed           # oracle writes); with the defaults: 64 paper / 78 optimal iterations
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
    disc, _ = load_discretizer(p.model, p.t_f, p.K, p.substeps, free_time=True)
    return p, disc


def test_free_final_time_solves_and_passes_solve_ivp(free_problem):
    p, disc = free_problem
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    r = solve_ptr(p, disc, Subproblem(p, disc.sym), x0, X, U, p.ptr)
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
    J = p.cost(sol.X, sol.U, sol.t_f) + p.ptr.w_nu * np.abs(sol.vc).sum() + pen.value(sol.X, sol.U, sol.t_f)
    assert sol.objective == pytest.approx(J, rel=1e-6, abs=1e-6)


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
