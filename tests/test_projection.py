"""The deployed policy's input projection (gps_casadi.learning.projection): onto the model's input-only
constraints, the nearest point, feasible inputs untouched, rollouts free of input violations; the
closed form (gps_casadi.learning.projection_forms) against Clarabel and the polished general path;
box rows (the rover's input bounds, and boxes beside a ball, a cone and a shell on other inputs)
recognized, exact against cvxpy and the general path, and bitwise equal in Python and in C."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from gps_casadi.learning.deploy import rollout
from gps_casadi.learning.network import Policy
from gps_casadi.learning.projection import FEASIBLE_TOL, InputProjection, clarabel_projection
from gps_casadi.learning.projection_forms import (
    ROLE_BALL,
    ROLE_BOX,
    ROLE_CONE,
    ROLE_NONE,
    ROLE_SHELL,
    ClosedFormRole,
    box_role,
    closed_form_applies,
    node_form,
    project_closed_form,
    soc_role,
)
from gps_casadi.scp.solver import clarabel_settings
from gps_casadi.spec.problem import load_problem

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def proj(quick_problem):
    return InputProjection(quick_problem.model, quick_problem.K)


@pytest.fixture(scope="module")
def general(quick_problem):
    """The general path (Clarabel and the KKT polish) on the same rows."""
    return InputProjection(quick_problem.model, quick_problem.K, closed_form=False)


def _params(problem) -> tuple[float, float, float]:
    P = problem.model.params  # in model units: delta_max in radians
    return float(P["T_min"]), float(P["T_max"]), float(P["delta_max"])


def _gimbal_angle(u: np.ndarray) -> float:
    return float(np.arccos(np.clip(u[2] / np.linalg.norm(u), -1, 1)))


def test_only_input_constraints_are_used(proj):
    # glide slope, tilt, ω and mass involve the state: they shape trajectories, not inputs alone
    assert proj.names == ["thrust_max", "gimbal", "thrust_min"]


def test_feasible_inputs_are_returned_unchanged(quick_problem, proj):
    U = np.array([[0.0, 0.0, 3.0], [0.3, -0.2, 2.0], [0.0, 0.0, 5.9]])
    assert np.all(proj.residual(4, U) <= 0)
    out = proj(4, U)
    np.testing.assert_array_equal(out, U)


@pytest.mark.parametrize(
    "v",
    [
        [1.5, 0.0, 2.0],  # gimbal 36.9° > 20°
        [0.0, 0.0, 8.0],  # above T_max
        [0.1, 0.0, 0.5],  # below T_min
        [-2.0, 2.5, 9.0],  # above T_max and outside the gimbal cone
        [0.9, 0.9, 0.8],  # below T_min and outside the cone
    ],
)
def test_projection_is_feasible(quick_problem, proj, v):
    T_min, T_max, delta = _params(quick_problem)
    u = proj(0, np.array([v]))[0]
    n = np.linalg.norm(u)
    assert T_min - 1e-12 <= n <= T_max + 1e-12
    assert _gimbal_angle(u) <= delta + 1e-7  # arccos near the boundary: ~1e-8 of round-off
    assert proj.residual(0, u[None])[0] <= 1e-12


def _nearest_by_geometry(v: np.ndarray, T_max: float, delta: float) -> np.ndarray:
    """Nearest point of {‖u‖ ≤ T_max, angle(u, e_z) ≤ δ} to v (T_min inactive), by geometry:
    inside the cone, scale onto the ball; outside, drop onto the cone's edge in v's azimuth plane
    and then onto the ball if needed."""
    n = np.linalg.norm(v)
    theta = np.arccos(v[2] / n)
    if theta <= delta:
        return v * min(1.0, T_max / n)
    phi = np.arctan2(v[1], v[0])
    edge = np.array([np.sin(delta) * np.cos(phi), np.sin(delta) * np.sin(phi), np.cos(delta)])
    return edge * min(T_max, n * np.cos(theta - delta))


@pytest.mark.parametrize("v", [[1.5, 0.0, 2.0], [0.0, 0.0, 8.0], [-2.0, 2.5, 9.0], [3.0, 1.0, 1.0], [4.0, -4.0, 6.0]])
def test_projection_is_the_nearest_point(quick_problem, proj, v):
    """Where T_min is inactive the set is convex: the projection equals the nearest point found
    by spherical geometry (angles and trigonometry, not the algebra of projection_forms)."""
    T_min, T_max, delta = _params(quick_problem)
    v = np.array(v)
    ref = _nearest_by_geometry(v, T_max, delta)
    assert np.linalg.norm(ref) > T_min  # the premise of the closed form
    np.testing.assert_allclose(proj(0, v[None])[0], ref, rtol=0, atol=1e-13)


def test_rollouts_with_projection_have_no_input_violations(quick_problem, compiled_disc, proj):
    """A policy that always asks for an infeasible thrust: projected rollouts violate nothing."""
    import torch

    p = quick_problem
    pol = Policy(p.model.nx, p.model.nu, [8])
    with torch.no_grad():
        for prm in pol.net.parameters():
            prm.zero_()
        pol.u_mean.copy_(torch.tensor([1.2, 0.0, 1.0], dtype=torch.float64))  # 50° off axis, below T_min
    X0 = p.sets["validation"].states[:2]
    _, Ur = rollout(pol, p, compiled_disc[0], X0)
    _, Up = rollout(pol, p, compiled_disc[0], X0, proj)
    assert np.all([_gimbal_angle(u) > 0.5 for u in Ur.reshape(-1, 3)])
    T_min, T_max, delta = _params(p)
    for u in Up.reshape(-1, 3):
        assert _gimbal_angle(u) <= delta + 1e-6
        assert T_min - 1e-7 <= np.linalg.norm(u) <= T_max + 1e-7


# ---------------------------------------------------------------------------------------------
# the closed form against Clarabel and the polished general path
# ---------------------------------------------------------------------------------------------


def _raw_outputs(proj, n: int = 400, seed: int = 5) -> np.ndarray:
    """Infeasible raw outputs v ~ N(0, 3²) + 2 e_z outside the gimbal cone's polar cone."""
    tau = proj.roles[1].tan
    V = np.random.default_rng(seed).normal(0.0, 3.0, (n, 3)) + [0.0, 0.0, 2.0]
    V = V[proj.residual(0, V) > FEASIBLE_TOL]
    return V[tau * np.hypot(V[:, 0], V[:, 1]) > -V[:, 2]]


def _tight_clarabel(general, k: int, v: np.ndarray) -> np.ndarray:
    """project_one's sequence with raw Clarabel answers (no polish), at tolerances 1e-12."""
    st = clarabel_settings(tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12, tol_ktratio=1e-12)
    u = clarabel_projection(general.qp(k, None), v, st)
    if general._nonconvex_residual(k, u) > FEASIBLE_TOL:
        u = clarabel_projection(general.qp(k, u), v, st)
    return u


def test_rocket_rows_are_recognized_as_ball_cone_and_shell(quick_problem, proj, general):
    T_min, T_max, delta = _params(quick_problem)
    assert proj.closed_form and not general.closed_form
    ball, cone, shell = proj.roles
    assert (ball.role, cone.role, shell.role) == (ROLE_BALL, ROLE_CONE, ROLE_SHELL)
    assert ball.radius == T_max and shell.radius == pytest.approx(T_min, abs=1e-15)
    np.testing.assert_allclose(cone.axis, [0.0, 0.0, 1.0], atol=1e-15)
    assert cone.tan == pytest.approx(np.tan(delta), rel=1e-14)


def test_closed_form_equals_a_tight_clarabel_solve(proj, general):
    """To Clarabel's accuracy: an objective gap ε leaves its point ~√ε off along the curved rows
    (here ≤ ~1e-6 at ε = 1e-12), and to round-off for most points; the polished general path
    (the same Clarabel answers refined on the KKT system of their active rows) to round-off."""
    V = _raw_outputs(proj)
    d_tight, d_polished = [], []
    for v in V:
        u = proj.project_one(0, v)
        d_tight.append(np.abs(u - _tight_clarabel(general, 0, v)).max())
        d_polished.append(np.abs(u - general.project_one(0, v)).max())
    print(
        f"{len(V)} raw outputs: |closed form - Clarabel 1e-12| max {max(d_tight):.1e}, median "
        f"{np.median(d_tight):.1e}; |closed form - Clarabel + polish| max {max(d_polished):.1e}"
    )
    assert len(V) > 250
    assert max(d_tight) < 1e-5 and np.median(d_tight) < 1e-10
    assert max(d_polished) < 1e-13


def test_closed_form_is_feasible_and_no_farther_than_clarabel(proj, general):
    """Feasible to 1e-12, and ‖u − v‖ ≤ ‖u_Clarabel − v‖ + dist(u_Clarabel, set): Clarabel's point
    may lie outside the set by its feasibility tolerance, and so be that much closer. The distance
    is bounded by the residual over the smallest row gradient norm: 1 for ‖T‖, and for the gimbal
    row ‖T‖ − T_z/cos δ it is ‖T̂ − e_z/cos δ‖ = tan δ on the cone's boundary."""
    tau = proj.roles[1].tan
    for v in _raw_outputs(proj, seed=7):
        u = proj(0, v[None])[0]
        ur = _tight_clarabel(general, 0, v)
        assert proj.residual(0, u[None])[0] <= 1e-12
        dist = max(float(proj.residual(0, ur[None])[0]), 0.0) / min(1.0, tau)
        assert np.linalg.norm(u - v) <= np.linalg.norm(ur - v) + dist + 1e-14


@pytest.mark.parametrize("path", ["proj", "general"])
def test_feasible_inputs_are_returned_unchanged_bitwise(proj, general, path):
    """Points inside the set, and projected points (on its boundary, feasible to round-off)."""
    p = {"proj": proj, "general": general}[path]
    rng = np.random.default_rng(3)
    V = rng.normal(0.0, 1.0, (300, 3)) * [0.5, 0.5, 1.5] + [0.0, 0.0, 3.5]
    inside = V[p.residual(0, V) <= FEASIBLE_TOL]
    boundary = p(0, _raw_outputs(proj)[:50])
    for U in (inside, boundary):
        assert len(U) > 20 and np.all(p.residual(0, U) <= FEASIBLE_TOL)
        np.testing.assert_array_equal(p(0, U), U)
        np.testing.assert_array_equal(p(0, U.copy()).view(np.uint64), U.view(np.uint64))


def test_polar_cone_goes_to_t_min_on_the_nearest_boundary_ray(quick_problem, proj):
    """v in the polar cone of the gimbal cone: P_K(v) = 0, where ∇‖T‖ is undefined; the documented
    rule (the C's) is T_min along the boundary ray of v's azimuth, or the axis without azimuth."""
    T_min, _T_max, delta = _params(quick_problem)
    for v in ([0.3, -0.4, -5.0], [2.0, 1.0, -6.0]):
        u = proj(0, np.array([v]))[0]
        phi = np.arctan2(v[1], v[0])
        ray = np.array([np.sin(delta) * np.cos(phi), np.sin(delta) * np.sin(phi), np.cos(delta)])
        np.testing.assert_allclose(u, T_min * ray, rtol=0, atol=1e-14)
        assert proj.residual(0, u[None])[0] <= 1e-12
    np.testing.assert_array_equal(proj(0, np.array([[0.0, 0.0, -2.0]]))[0], [0.0, 0.0, T_min])


# ---------------------------------------------------------------------------------------------
# box rows: a u_j + g <= 0 with one nonzero coefficient, clipped in closed form
# ---------------------------------------------------------------------------------------------


def test_box_rows_of_any_sign_and_scale_combine_per_component():
    # 2 u_0 - 3 <= 0, -0.5 u_0 - 1 <= 0, u_0 - 1 <= 0 (the tighter upper bound), -4 u_2 <= 0
    G = np.array([[2.0, 0.0, 0.0], [-0.5, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -4.0]])
    r = box_role(G, np.array([-3.0, -1.0, -1.0, 0.0]))
    assert r.role == ROLE_BOX and r.support == (0, 2)
    np.testing.assert_array_equal(r.lo, [-2.0, -np.inf, -0.0])
    np.testing.assert_array_equal(r.hi, [1.0, np.inf, np.inf])
    # a bound is -g/a in one division: 3 u_1 - 1 <= 0 gives u_1 <= fl(1/3)
    assert box_role(np.array([[0.0, 3.0, 0.0]]), np.array([-1.0])).hi[1] == 1.0 / 3.0
    # not a box: two inputs in one row, however small the second coefficient, or no input at all
    for G_bad in ([[1.0, 1.0, 0.0]], [[1.0, 1e-20, 0.0]], [[0.0, 0.0, 0.0]]):
        assert box_role(np.array(G_bad), np.array([-1.0])).role == ROLE_NONE


def _ball_on(S, nu, R):
    """The SOC data of ‖u_S‖ ≤ R: [R; P_S u] (rows of the identity on S)."""
    G = np.vstack([np.zeros(nu), np.eye(nu)[list(S)]])
    return soc_role(G, np.concatenate([[R], np.zeros(len(S))]))


def test_boxes_combine_with_norm_rows_only_on_disjoint_inputs():
    nu, K = 4, 3
    ball = _ball_on((1, 2, 3), nu, 2.0)
    assert ball.role == ROLE_BALL and ball.support == (1, 2, 3)
    box0 = box_role(np.array([[1.0, 0, 0, 0], [-1.0, 0, 0, 0]]), np.array([-0.5, -0.5]))
    box1 = box_role(np.array([[0, 1.0, 0, 0]]), np.array([-1.0]))  # u_1 <= 1: on the ball's input
    on = np.ones((2, K), dtype=np.uint8)
    assert closed_form_applies([ball, box0], on)
    assert not closed_form_applies([ball, box1], on)  # not separable: the general path
    # box1 only where the ball is not active: there the set is the box alone
    assert closed_form_applies([ball, box1], np.array([[1, 1, 0], [0, 0, 1]], dtype=np.uint8))
    # an empty box at some node (u_0 <= -1 and u_0 >= 0.5 at node 2)
    low = box_role(np.array([[1.0, 0, 0, 0]]), np.array([1.0]))
    assert not closed_form_applies([box0, low], np.array([[1, 1, 1], [0, 0, 1]], dtype=np.uint8))
    assert closed_form_applies([box0, low], np.array([[1, 1, 0], [0, 0, 1]], dtype=np.uint8))
    # norm rows on two different supports: no single closed form
    assert not closed_form_applies([ball, _ball_on((0, 1), nu, 1.0)], on)
    # the node's form: the active bounds, the ball's support, the projection a clip and a scaling
    f = node_form([ball, box0], on[:, 0])
    assert (f.lo, f.hi, f.support, f.R) == (
        (-0.5, -np.inf, -np.inf, -np.inf),
        (0.5, np.inf, np.inf, np.inf),
        (1, 2, 3),
        2.0,
    )
    np.testing.assert_allclose(project_closed_form(f, [3.0, 0.0, 3.0, 4.0]), [0.5, 0.0, 1.2, 1.6], rtol=0, atol=1e-15)
    assert np.isnan(project_closed_form(f, [np.nan, 0.0, 0.0, 0.0])[0])  # a NaN stays NaN, as in C


def test_cone_on_a_subset_of_inputs_is_recognized_as_on_its_support():
    """‖(u_1, u_2)‖ ≤ u_3 tan 30° beside u_0: the cone of the rocket's gimbal, on inputs 1..3."""
    nu, tau = 4, np.tan(np.radians(30.0))
    G = np.zeros((3, nu))
    G[0, 3], G[1, 1], G[2, 2] = tau, 1.0, 1.0  # [tau u_3; u_1; u_2] ∈ SOC
    r = soc_role(G, np.zeros(3))
    assert r.role == ROLE_CONE and r.support == (1, 2, 3)
    f = node_form([r], [1])
    assert f.axis == (0.0, 0.0, 1.0) and f.tan == pytest.approx(tau, rel=1e-14)
    # v = (7, 1, 0, 0): u_0 free, (1, 0, 0) onto the cone's edge in its azimuth plane, c (τ, 0, 1)
    c = tau / (1.0 + tau * tau)
    np.testing.assert_allclose(project_closed_form(f, [7.0, 1.0, 0.0, 0.0]), [7.0, c * tau, 0.0, c], rtol=0, atol=1e-15)


@pytest.fixture(scope="module")
def rover():
    p = load_problem(REPO / "tests" / "data" / "rover_tiny.yaml")
    return p, InputProjection(p.model, p.K), InputProjection(p.model, p.K, closed_form=False)


def test_rover_bounds_are_recognized_as_boxes(rover):
    p, proj, general = rover
    a_max, w_max = float(p.model.params["a_max"]), float(p.model.params["omega_max"])  # omega in rad/s
    assert proj.names == ["acc_bound", "turn_bound"]  # speed_bound involves the state
    assert proj.closed_form and not general.closed_form
    assert [r.role for r in proj.roles] == [ROLE_BOX, ROLE_BOX]
    assert [r.support for r in proj.roles] == [(0,), (1,)]
    for f in proj.forms:
        assert f.lo == (-a_max, -w_max) and f.hi == (a_max, w_max) and f.support == ()


def _cvxpy_projection(proj, k: int, v: np.ndarray) -> np.ndarray:
    """An independent oracle: min ½‖u − v‖² over the node's linear rows in cvxpy (Clarabel, 1e-10)."""
    import cvxpy as cp

    u = cp.Variable(proj.nu)
    rows = [r.G_u @ u + r.g_0 <= 0 for r in proj.rows if k in r.nodes and r.kind == "linear"]
    cp.Problem(cp.Minimize(0.5 * cp.sum_squares(u - v)), rows).solve(
        solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10
    )
    return np.asarray(u.value, float)


def test_rover_projection_is_the_clip_and_matches_cvxpy_and_the_general_path(rover):
    _p, proj, general = rover
    f = proj.forms[0]
    rng = np.random.default_rng(11)
    V = rng.normal(0.0, 1.5, (400, 2))
    out = V[proj.residual(0, V) > FEASIBLE_TOL]
    inside = V[proj.residual(0, V) <= FEASIBLE_TOL]
    assert len(out) > 200 and len(inside) > 50
    np.testing.assert_array_equal(proj(0, inside).view(np.uint64), inside.view(np.uint64))
    U = proj(0, out)
    np.testing.assert_array_equal(U, np.clip(out, f.lo, f.hi))  # exactly the clip
    assert np.all(proj.residual(0, U) <= 0.0)  # the rover's bounds are exact doubles
    d_cvx = max(float(np.abs(u - _cvxpy_projection(proj, 0, v)).max()) for u, v in zip(U[:60], out[:60], strict=True))
    d_gen = max(float(np.abs(u - general.project_one(0, v)).max()) for u, v in zip(U, out, strict=True))
    print(f"rover boxes, {len(out)} raw outputs: |clip - cvxpy| {d_cvx:.1e}, |clip - Clarabel + polish| {d_gen:.1e}")
    assert d_cvx < 1e-7 and d_gen < 1e-13


# A vehicle with a box beside a ball, a cone and a shell: a torque tau (input 0, bounded by two
# box rows of other scales) and a thrust T (inputs 1..3) as the rocket's, for the separable case,
# and with T_x bounded too (``tx_bound``) for the case the closed form leaves to the general path.
THRUSTER = """
name: thruster
parameters:
  T_max: {value: 4.0, unit: "-"}
  T_min: {value: 1.0, unit: "-"}
  delta: {value: 25.0, unit: deg}
  tau_max: {value: 0.3, unit: "-"}
states:
  p: {size: 3, names: [px, py, pz], unit: m}
  w: {unit: rad/s}
inputs:
  tau: {unit: "-"}
  T: {size: 3, names: [Tx, Ty, Tz], unit: "-"}
dynamics:
  p: T
  w: tau
constraints:
  thrust_max: {kind: soc, norm: T, bound: T_max}
  gimbal: {kind: soc, norm: T, bound: "T[2] / cos(delta)"}
  thrust_min: {kind: nonconvex, expr: T_min - norm_2(T)}
  torque: {kind: linear, expr: "[3 * tau - 3 * tau_max, -0.5 * tau - 0.2 * tau_max]"}
  EXTRA
"""
THRUSTER_PROBLEM = """
model: thruster.yaml
horizon: {t_f: 2.0, K: 5, substeps: 1}
boundary:
  final: {px: 0.0, py: 0.0, pz: 0.0, w: 0.0}
cost:
  running: "0.1 * sum_sq(T)"
ptr:
  guess_input: "[0.0, 0.0, 0.0, 2.0]"
gps:
  network: {hidden: [8], activation: tanh, project_inputs: true}
initial_states:
  train:
    base: {px: 1.0, py: 0.0, pz: 1.0, w: 0.0}
    grid: {px: [1.0, 2.0]}
"""


def _thruster(tmp_path: Path, extra: str = "") -> Path:
    (tmp_path / "thruster.yaml").write_text(THRUSTER.replace("EXTRA", extra))
    (tmp_path / "problem.yaml").write_text(THRUSTER_PROBLEM)
    return tmp_path / "problem.yaml"


def _thruster_outputs(n: int, seed: int) -> np.ndarray:
    """Raw outputs: tau ~ N(0, 0.5²), T ~ N(0, 3²) + 1.5 e_z outside the gimbal cone's polar cone
    (where the closed form and the general path differ by design)."""
    rng = np.random.default_rng(seed)
    V = np.hstack([rng.normal(0.0, 0.5, (n, 1)), rng.normal(0.0, 3.0, (n, 3)) + [0.0, 0.0, 1.5]])
    return V[np.tan(np.radians(25.0)) * np.hypot(V[:, 1], V[:, 2]) > -V[:, 3]]


def test_box_beside_ball_cone_and_shell_separates_exactly(tmp_path):
    p = load_problem(_thruster(tmp_path))
    proj = InputProjection(p.model, p.K)
    general = InputProjection(p.model, p.K, closed_form=False)
    assert proj.closed_form
    assert [r.role for r in proj.roles] == [ROLE_BALL, ROLE_CONE, ROLE_SHELL, ROLE_BOX]
    f = proj.forms[0]
    assert f.support == (1, 2, 3) and f.lo[1:] == (-np.inf,) * 3 and f.hi[1:] == (np.inf,) * 3
    assert f.lo[0] == -0.2 * 0.3 / 0.5 and f.hi[0] == 0.9 / 3.0  # -g/a in one division
    # the thrust alone, as the rocket's rows on a 3-input model: the same closed form
    thrust = [
        ClosedFormRole(r.role, r.radius, r.axis[1:] if r.axis is not None else None, r.tan, (0, 1, 2))
        for r in proj.roles[:3]
    ]
    f3 = node_form(thrust, [1, 1, 1])
    V = _thruster_outputs(500, 3)
    V = V[proj.residual(0, V) > FEASIBLE_TOL]
    worst = 0.0
    for v in V:
        u = proj.project_one(0, v)
        assert u[0] == min(max(v[0], f.lo[0]), f.hi[0])  # the clip on tau
        np.testing.assert_array_equal(u[1:], project_closed_form(f3, v[1:]))  # the thrust's own projection
        worst = max(worst, float(np.abs(u - general.project_one(0, v)).max()))
        assert proj.residual(0, u[None])[0] <= 1e-12
    print(f"box + ball, cone, shell: {len(V)} raw outputs, |closed form - Clarabel + polish| max {worst:.1e}")
    assert len(V) > 300 and worst < 1e-12


def test_box_on_a_norm_rows_input_falls_back_to_the_general_path(tmp_path):
    """T_x ≤ 0.5 cuts the ball and the cone: the set is not a product, no closed form."""
    p = load_problem(_thruster(tmp_path, 'tx_bound: {kind: linear, expr: "Tx - 0.5"}'))
    proj = InputProjection(p.model, p.K)
    assert proj.roles[-1].role == ROLE_BOX and proj.roles[-1].support == (1,)
    assert not proj.closed_form
    v = np.array([0.0, 3.0, 0.0, 2.0])
    u = proj(0, v[None])[0]
    assert proj.residual(0, u[None])[0] <= 1e-12 and u[1] == pytest.approx(0.5, abs=1e-9)


@pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")
def test_box_closed_form_is_bitwise_the_c(tmp_path):
    """The export of the thruster (box + ball, cone, shell) through tests/test_export_c.py's helpers:
    mode 1, and its project_input equals project_closed_form bit for bit, in and out of the set."""
    import torch
    from test_export_c import DP, _build

    from gps_casadi.export import export_c
    from gps_casadi.formats.rundir import write_run_spec
    from gps_casadi.learning.network import save_policy

    p = load_problem(_thruster(tmp_path))
    run = tmp_path / "run"
    run.mkdir()
    write_run_spec(run, p)
    torch.manual_seed(0)
    pol = Policy(4, 4, [8], "tanh")
    pol.set_normalization(np.zeros((4, 4)), np.ones((4, 4)))
    save_policy(pol, run / "policy.pt")
    res = export_c(run, tmp_path / "c", "thr")
    assert res.projection.mode == 1
    header = (tmp_path / "c" / "thr.h").read_text()
    assert "the boxed inputs clipped to the node's box, and on the inputs [1, 2, 3]" in header
    _exe, lib = _build(tmp_path / "c", "thr")
    proj = InputProjection(p.model, p.K)
    rng = np.random.default_rng(8)
    V = np.vstack(
        [_thruster_outputs(400, 9), rng.normal(0.0, 1.0, (100, 4)) * [0.05, 0.3, 0.3, 0.3] + [0.05, 0.0, 0.0, 2.0]]
    )
    V[:5, 1:] = 0.0  # T = 0: the shell has no nearest point, both keep it
    u = np.zeros(4)
    n_out = 0
    for i, v in enumerate(V):
        v = np.ascontiguousarray(v)
        k = i % p.K
        lib.thr_project_input(k, v.ctypes.data_as(DP), u.ctypes.data_as(DP))
        np.testing.assert_array_equal(u.view(np.uint64), proj(k, v[None])[0].view(np.uint64))
        n_out += bool(proj.residual(k, v[None])[0] > FEASIBLE_TOL)
    assert n_out > 300 and len(V) - n_out > 50
