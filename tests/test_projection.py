"""The deployed policy's input projection (gps_casadi.learning.projection): onto the model's input-only
constraints, the nearest point, feasible inputs untouched, rollouts free of input violations; the
closed form (gps_casadi.learning.projection_forms) against Clarabel and the polished general path."""

from __future__ import annotations

import numpy as np
import pytest

from gps_casadi.learning.deploy import rollout
from gps_casadi.learning.network import Policy
from gps_casadi.learning.projection import FEASIBLE_TOL, InputProjection, clarabel_projection
from gps_casadi.learning.projection_forms import ROLE_BALL, ROLE_CONE, ROLE_SHELL
from gps_casadi.scp.solver import clarabel_settings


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
