"""The deployed policy's input projection (gps_casadi.learning.projection): onto the model's input-only
constraints, the nearest point, feasible inputs untouched, rollouts free of input violations."""
from __future__ import annotations

import numpy as np
import pytest

from gps_casadi.learning.deploy import rollout
from gps_casadi.learning.network import Policy
from gps_casadi.learning.projection import InputProjection


@pytest.fixture(scope="module")
def proj(quick_problem):
    return InputProjection(quick_problem.model, quick_problem.K)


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


@pytest.mark.parametrize("v", [
    [1.5, 0.0, 2.0],      # gimbal 36.9° > 20°
    [0.0, 0.0, 8.0],      # above T_max
    [0.1, 0.0, 0.5],      # below T_min
    [-2.0, 2.5, 9.0],     # above T_max and outside the gimbal cone
    [0.9, 0.9, 0.8],      # below T_min and outside the cone
])
def test_projection_is_feasible(quick_problem, proj, v):
    T_min, T_max, delta = _params(quick_problem)
    u = proj(0, np.array([v]))[0]
    n = np.linalg.norm(u)
    assert T_min - 1e-7 <= n <= T_max + 1e-7
    assert _gimbal_angle(u) <= delta + 1e-6
    assert proj.residual(0, u[None])[0] <= 1e-6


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
    """Where T_min is inactive the set is convex and its projection has a closed form.

    Clarabel stops on the objective gap (1e-10 here); for a quadratic objective that leaves the
    argument ~sqrt(1e-10) = 1e-5 from the exact point, on the feasible side."""
    T_min, T_max, delta = _params(quick_problem)
    v = np.array(v)
    ref = _nearest_by_geometry(v, T_max, delta)
    assert np.linalg.norm(ref) > T_min  # the premise of the closed form
    np.testing.assert_allclose(proj(0, v[None])[0], ref, atol=5e-5)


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
