"""Convex cost terms (gps_casadi.spec.cost): each kind verified, refused with file:line when not
convex, assembled into P / the cones (gps_casadi.scp.layout) and checked against an independent
cvxpy formulation of the same subproblem (tests/test_subproblem.py's oracle)."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest
from test_subproblem import ORACLE_TOL, cvxpy_oracle

from gps_casadi.errors import SpecError
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.solver import clarabel_settings
from gps_casadi.scp.subproblem import Penalty, Subproblem
from gps_casadi.scp.workspace import problem_discretizer
from gps_casadi.spec.problem import load_problem

MODEL = """
name: cart2d
parameters:
  drag: {value: 0.2, unit: 1/s}
  a_max: {value: 3.0, unit: m/s^2}
states:
  p: {size: 2, names: [px, py], unit: m}
  v: {size: 2, names: [vx, vy], unit: m/s}
inputs:
  a: {size: 2, names: [ax, ay], unit: m/s^2}
dynamics:
  p: v
  v: a - drag * v
constraints:
  accel: {kind: soc, norm: a, bound: a_max}
"""

PROBLEM = """
model: cart2d.yaml
horizon: {{t_f: 3.0, K: 16, substeps: 2}}
boundary:
  final: {final}
cost:
{cost}
initial_states:
  train:
    base: {{vx: 0.0, vy: 0.0}}
    grid: {{px: [2.0], py: [-1.0]}}
"""

FINAL_ALL = "{px: 0.0, py: 0.0, vx: 0.0, vy: 0.0}"
FINAL_V = "{vx: 0.0, vy: 0.0}"


def write(tmp_path: Path, cost: str, final: str = FINAL_ALL) -> Path:
    (tmp_path / "cart2d.yaml").write_text(MODEL)
    f = tmp_path / "problem.yaml"
    f.write_text(PROBLEM.format(final=final, cost=textwrap.indent(textwrap.dedent(cost).strip(), "  ")))
    return f


COSTS = {
    "quadratic_sum_sq": ("running: sum_sq(a)", FINAL_ALL),
    "quadratic_weight_matrix": ("running: transpose(a) @ diag([1.0, 4.0]) @ a + 0.1 * vx", FINAL_ALL),
    "quadratic_vector": ("running: [{kind: quadratic, expr: 'a - [0.1, 0.0]', weight: 2}]", FINAL_ALL),
    "terminal_quadratic": ("terminal: 10 * sum_sq(p - [0.5, 0.2])\nrunning: sum_sq(a)", FINAL_V),
    "norm2": ("running: [{kind: norm2, expr: a}]", FINAL_ALL),
    "norm1": ("running: [{kind: norm1, expr: a, weight: 0.5}, sum_sq(a)]", FINAL_ALL),
    "norm_inf": ("running: [{kind: norm_inf, expr: a}]", FINAL_ALL),
    "terminal_norm1": ("terminal: [{kind: norm1, expr: p}]\nrunning: sum_sq(a)", FINAL_V),
}


@pytest.mark.parametrize("name", list(COSTS))
def test_cost_kind_solves_and_matches_cvxpy(tmp_path, name):
    cost, final = COSTS[name]
    p = load_problem(write(tmp_path, cost, final))
    disc, _ = problem_discretizer(p, compiled=False)
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    U = U + 0.3  # off the straight line: the 1- and ∞-norms are not differentiable at 0
    # one subproblem against the oracle written from the terms' data (not from our P, q, cones)
    sub = Subproblem(p, disc.sym, settings=clarabel_settings(**ORACLE_TOL))
    D = disc.discretize(X, U)
    pen = Penalty.trust_region(float(p.ptr.w_tr), X, U)
    sub.write(x0, D, pen, w_nu=float(p.ptr.w_nu))
    sol = sub.solve()
    assert sol.status == "Solved"
    prob, Xo, Uo, _ = cvxpy_oracle(p, x0, D, pen, float(p.ptr.w_nu), **ORACLE_TOL)
    assert prob.status == "optimal"
    assert abs(sol.objective - prob.value) <= 1e-6 * max(1.0, abs(prob.value)), (sol.objective, prob.value)
    J = p.cost(sol.X, sol.U) + p.ptr.w_nu * np.abs(sol.vc).sum() + pen.value(sol.X, sol.U)
    assert sol.objective == pytest.approx(J, rel=1e-6, abs=1e-6)
    # and PTR converges with the term
    r = solve_ptr(p, disc, Subproblem(p, disc.sym), x0, X, U, p.ptr)
    assert r.converged, r.status


def test_running_quadrature_on_zoh_nodes(tmp_path):
    """J = Σ_{k=0}^{K-2} Δt ℓ(x_k, u_k): the last input carries no cost."""
    p = load_problem(write(tmp_path, "running: sum_sq(a)"))
    X, U = np.zeros((p.K, 4)), np.ones((p.K, 2))
    assert p.cost(X, U) == pytest.approx(2.0 * p.t_f)  # (K−1) Δt · 2 = 2 t_f
    U[-1] = 100.0
    assert p.cost(X, U) == pytest.approx(2.0 * p.t_f)


@pytest.mark.parametrize(
    "cost, words",
    [
        ("running: -sum_sq(a)", ["cost.running", "quadratic but not convex", "ax", "ay"]),
        ("running: ax * ay", ["cost.running", "not convex", "eigenvalue"]),
        ("running: norm_2(a)", ["cost.running", "Hessian depends on ax, ay", "kind: norm2"]),
        ("running: [sum_sq(a), {kind: norm2, expr: 'a * vx'}]", ["cost.running[1]", "affine argument", "vx"]),
        ("running: [{kind: affine, expr: 'vx * vx'}]", ["cost.running[0]", "declared affine", "vx"]),
        ("running: [{kind: norm3, expr: a}]", ["cost.running[0].kind", "must be one of affine, quadratic"]),
        ("terminal: sum_sq(a)", ["cost.terminal", "state (and t_f) only"]),
        ("running: [{expr: sum_sq(a), weight: -1}]", ["cost.running[0].weight", "quadratic: its weight must be >= 0"]),
        ("terminal: exp(px)", ["cost.terminal", "Hessian depends on px"]),
    ],
)
def test_nonconvex_terms_refused_with_file_line(tmp_path, cost, words):
    f = write(tmp_path, cost)
    with pytest.raises(SpecError) as exc:
        load_problem(f)
    text = str(exc.value)
    lines = f.read_text().splitlines()
    line = next(i + 1 for i, text in enumerate(lines) if text.strip().startswith(cost.split(":")[0]))
    assert f"problem.yaml:{line}" in text, text
    for w in words:
        assert w in text, (w, text)


def test_fixed_final_time_cost_data_bitwise(tmp_path):
    """With a fixed final time the per-iteration weighting of a free one stays out: P and q of a
    problem with quadratic, norm and affine running terms (and a terminal quadratic) are bit for
    bit what they were before it (sha256 and float.hex taken from main at 21106f9), and so is the
    cost; the objective's constant to one ulp (its dot products round by the CPU's kernel); and
    an unchanged P is never sent to Clarabel again."""
    import hashlib

    cost = (
        "running: [sum_sq(a), {kind: norm2, expr: a, weight: 0.5}, "
        "{kind: norm1, expr: 'a - [0.1, 0.0]', weight: 0.2}, 0.1 * vx]\nterminal: 2 * sum_sq(v)"
    )
    p = load_problem(write(tmp_path, cost, "{px: 0.0, py: 0.0}"))
    disc, _ = problem_discretizer(p, compiled=False)
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    U = U + 0.3
    # the schema's scaling (auto since decision record 0022 in docs/decisions/) scales the trust
    # region; the digest was taken unscaled, the default then
    sub = Subproblem(p, disc.sym, p.ptr.with_overrides(scaling="none", trust_region="fixed"))
    assert sub.lay.running is None  # (the free final time's per-iteration weighting)
    sub.write(x0, disc.discretize(X, U), Penalty.trust_region(0.7, X, U), w_nu=100.0, fresh=True)
    P, q = sub.P, sub.q
    digest = hashlib.sha256(P.data.tobytes() + P.indices.tobytes() + P.indptr.tobytes() + q.tobytes()).hexdigest()
    assert digest == "fc726e11c1bc37d63f44fbbafdbfc24704c6f0c10d28a4c9e4c30c482f8393a4"
    # the constant is a sum of dot products, whose reduction order is the CPU's BLAS kernel's: an
    # AMD EPYC gives one ulp below the recorded Intel Xeon's; P and q above are elementwise
    assert abs(sub._penalty_const - float.fromhex("0x1.1ce0d32beb10ap+4")) <= np.spacing(sub._penalty_const)
    assert p.cost(X, U).hex() == "0x1.79f518529e526p+0"
    # P is sent with the first update, then only when the penalty's weights change
    sent: list[bool] = []

    class Spy:
        def __init__(self, solver):
            self.solver = solver

        def update(self, **kw):
            sent.append("P" in kw)
            return self.solver.update(**kw)

    sub.clarabel.solver = Spy(sub.clarabel.solver)
    for X_ref in (X, X + 0.01, X + 0.02):
        sub.write(x0, disc.discretize(X_ref, U), Penalty.trust_region(0.7, X_ref, U), w_nu=100.0)
    assert sent == [True, False, False]
