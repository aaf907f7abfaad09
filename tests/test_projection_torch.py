"""The deployed projection in torch (gps_casadi.learning.projection_torch) and the polish fitted
through it (``gps.train.polish_loss: projected``): equal to InputProjection's numpy result on the
rocket's ball, cone and shell and on the rover's boxes, a finite gradient everywhere, the fit's
loss through it, and the settings it is refused with, at load time and at the start of a run."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from gps_casadi.errors import GpsCasadiError, InputError
from gps_casadi.learning.network import Policy, ProjectedLoss, Trainer
from gps_casadi.learning.projection import FEASIBLE_TOL, InputProjection
from gps_casadi.learning.projection_torch import TorchProjection, polish_loss
from gps_casadi.spec.problem import load_problem

REPO = Path(__file__).resolve().parents[1]


def _rocket_outputs(problem, n: int, seed: int) -> np.ndarray:
    """Raw thrusts around the rocket's set: inside, beyond T_max, below T_min, outside the gimbal
    cone, in its polar cone (pointing down), near 0 and exactly 0, and on the cone's axis."""
    P = problem.model.params
    t_min, t_max = float(P["T_min"]), float(P["T_max"])
    rng = np.random.default_rng(seed)
    V = rng.standard_normal((n, 3)) * [1.5, 1.5, 2.5] + [0.0, 0.0, 0.5 * (t_min + t_max)]
    V[: n // 10] *= 1e-3  # near the cone's vertex
    V[n // 10 : n // 5, 2] = -np.abs(V[n // 10 : n // 5, 2]) - 0.5  # the polar cone and beside it
    V[n // 5 : n // 5 + 5] = 0.0
    V[n // 5 + 5 : n // 5 + 10] = [[0.0, 0.0, z] for z in (0.5 * t_min, t_min, 2.0 * t_min, t_max, 1.5 * t_max)]
    return V


@pytest.fixture(scope="module")
def rocket(rocket_problem):
    proj = InputProjection(rocket_problem.model, rocket_problem.K)
    return rocket_problem, proj, TorchProjection(proj)


def test_rocket_torch_projection_equals_the_numpy_one(rocket):
    p, proj, tp = rocket
    V = _rocket_outputs(p, 5000, 0)
    ref = proj(0, V)
    out = tp(torch.as_tensor(V, dtype=torch.float64)).numpy()
    moved = np.mean(np.abs(ref - V).max(axis=1) > 0)
    err = float(np.abs(out - ref).max())
    print(f"rocket: {len(V)} raw thrusts, {moved:.0%} projected, |torch - numpy| max {err:.1e}")
    assert 0.3 < moved < 0.95 and err <= 1e-9
    inside = proj.residual(0, V) <= FEASIBLE_TOL
    np.testing.assert_array_equal(out[inside], V[inside])  # feasible outputs pass through unchanged


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_rocket_torch_projection_has_a_finite_gradient(rocket, dtype):
    """Everywhere, the vertex, the polar cone and the cone's axis included (the norms under a
    square root are floored where their piece is not selected), in float64 and in the float32
    of a fit under a scaled PTR (`gps.train.precision: auto`)."""
    p, _proj, tp = rocket
    V = torch.as_tensor(_rocket_outputs(p, 2000, 1), dtype=dtype).requires_grad_(True)
    (tp(V) ** 2).sum().backward()
    assert V.grad is not None and bool(torch.isfinite(V.grad).all())
    if dtype is torch.float32:
        return
    # the Jacobian of the projection onto the ball at a point beyond it: (R/‖v‖)(I − v̂v̂ᵀ)
    R = float(p.model.params["T_max"])
    v = torch.tensor([[0.3, -0.2, 2.0 * R]], dtype=torch.float64)
    J = torch.autograd.functional.jacobian(lambda x: tp(x)[0], v)[:, 0, :].numpy()
    e = v[0].numpy() / np.linalg.norm(v[0].numpy())
    np.testing.assert_allclose(J, R / np.linalg.norm(v[0].numpy()) * (np.eye(3) - np.outer(e, e)), atol=1e-12)


def test_rover_boxes_in_torch_are_the_clip():
    p = load_problem(REPO / "tests" / "data" / "rover_tiny.yaml")
    proj = InputProjection(p.model, p.K)
    tp = TorchProjection(proj)
    V = np.random.default_rng(3).normal(0.0, 1.5, (500, 2))
    np.testing.assert_array_equal(tp(torch.as_tensor(V)).numpy(), proj(0, V))


def test_fit_through_the_projection_lowers_the_deployed_policy_loss(rocket):
    """The same rows, steps and seed, raw against projected loss: the projected fit ends with
    the lower mean ‖(Proj(π_θ(x)) − u)/σ_u‖² (the loss it minimizes), ``both`` between them, and
    its raw network nearer the labels than the projected fit's. The labels are the projection
    of a linear map of the state, half of them on the set's boundary: through the projection the
    network has the linear map to learn, without it the kinked one."""
    p, proj, tp = rocket
    X = np.random.default_rng(5).standard_normal((2000, p.model.nx))
    V = X[:, :3] * [1.5, 1.5, 2.5] + [0.0, 0.0, 3.0]
    U = proj(0, V)
    assert 0.3 < np.mean(np.abs(U - V).max(axis=1) > 0) < 0.9

    def losses(loss: ProjectedLoss | None) -> tuple[float, float]:
        torch.manual_seed(0)
        pol = Policy(p.model.nx, p.model.nu, [16])
        pol.set_normalization(X, U)
        Trainer(pol, 1e-2).fit(X, U, 400, 256, 1e-2, 1e-3, seed=0, loss=loss)
        with torch.no_grad():
            y = (torch.as_tensor(U) - pol.u_mean) / pol.u_std
            deployed = ProjectedLoss(tp).net(pol.normalized, pol)(torch.as_tensor(X))
            raw = pol.normalized(torch.as_tensor(X))
            return float(torch.mean((deployed - y) ** 2)), float(torch.mean((raw - y) ** 2))

    raw, projected, both = losses(None), losses(ProjectedLoss(tp)), losses(ProjectedLoss(tp, with_raw=True))
    print(
        f"after 400 steps, deployed / raw network scaled MSE: raw fit {raw[0]:.4f} / {raw[1]:.4f}, "
        f"projected {projected[0]:.4f} / {projected[1]:.4f}, both {both[0]:.4f} / {both[1]:.4f}"
    )
    assert projected[0] < 0.5 * raw[0] and both[0] < raw[0]
    assert both[1] < projected[1]


def test_both_compares_the_deployed_and_the_raw_output_with_the_labels_twice(rocket):
    p, _proj, tp = rocket
    torch.manual_seed(0)
    pol = Policy(p.model.nx, p.model.nu, [8])
    z = torch.randn(5, p.model.nx, dtype=torch.float64)
    Y = torch.randn(5, p.model.nu, dtype=torch.float64)
    both = ProjectedLoss(tp, with_raw=True)
    out = both.net(pol.normalized, pol)(z)
    torch.testing.assert_close(out[:, : p.model.nu], ProjectedLoss(tp).net(pol.normalized, pol)(z), rtol=0, atol=0)
    torch.testing.assert_close(out[:, p.model.nu :], pol.normalized(z), rtol=0, atol=0)
    assert torch.equal(torch.cat(both.targets(Y), 1), torch.cat([Y, Y], 1))


def _overlay(tmp_path: Path, base: Path, gps: str) -> Path:
    f = tmp_path / "problem.yaml"
    f.write_text(f"extends: {base}\ngps:\n{gps}")
    return f


@pytest.mark.parametrize(
    ("gps", "why"),
    [
        ("  network: {project_inputs: false}\n  train: {polish_loss: projected}\n", "project_inputs is off"),
        ("  train: {polish_steps: 0, polish_loss: both}\n", "polish_steps is 0"),
    ],
)
def test_projected_polish_is_refused_without_a_projection_or_a_polish(tmp_path, gps, why):
    with pytest.raises(GpsCasadiError, match=f"gps.train.polish_loss: expected raw, got (projected|both): .*{why}"):
        load_problem(_overlay(tmp_path, REPO / "problems" / "rocket.yaml", gps))


def test_projected_polish_is_refused_without_an_input_only_constraint(tmp_path):
    for name in ("dint.yaml", "dint_problem.yaml"):
        (tmp_path / name).write_text((REPO / "tests" / "data" / name).read_text())
    f = tmp_path / "dint_problem.yaml"
    f.write_text(f.read_text() + "gps:\n  train: {polish_steps: 100, polish_loss: projected}\n")
    with pytest.raises(GpsCasadiError, match="no constraint on the inputs alone"):
        load_problem(f)


# a thrust whose x component is bounded as well: the ball and the cone cut by a box, no closed
# form (InputProjection takes the general path); and one whose T_min shell applies from node 1 on
THRUSTER = """
name: thruster
parameters:
  T_max: {value: 4.0, unit: "-"}
  T_min: {value: 1.0, unit: "-"}
states:
  p: {size: 3, names: [px, py, pz], unit: m}
inputs:
  T: {size: 3, names: [Tx, Ty, Tz], unit: "-"}
dynamics:
  p: T
constraints:
  thrust_max: {kind: soc, norm: T, bound: T_max}
  EXTRA
"""
THRUSTER_PROBLEM = """
model: thruster.yaml
horizon: {t_f: 2.0, K: 5, substeps: 1}
boundary:
  final: {px: 0.0, py: 0.0, pz: 0.0}
cost:
  running: "0.1 * sum_sq(T)"
ptr:
  guess_input: "[0.0, 0.0, 2.0]"
gps:
  train: {polish_steps: 100, polish_loss: projected}
initial_states:
  train:
    base: {px: 1.0, py: 0.0, pz: 1.0}
    grid: {px: [1.0, 2.0]}
"""


@pytest.mark.parametrize(
    ("extra", "why"),
    [
        ('tx_bound: {kind: linear, expr: "Tx - 0.5"}', "no closed-form projection"),
        ("thrust_min: {kind: nonconvex, expr: T_min - norm_2(T), where: [1, 2, 3, 4]}", "differs between nodes"),
    ],
)
def test_projected_polish_is_refused_without_one_closed_form(tmp_path, extra, why):
    (tmp_path / "thruster.yaml").write_text(THRUSTER.replace("EXTRA", extra))
    (tmp_path / "problem.yaml").write_text(THRUSTER_PROBLEM)
    p = load_problem(tmp_path / "problem.yaml")  # the spec layer cannot tell: the run refuses it
    with pytest.raises(InputError, match=f"gps.train.polish_loss: expected raw for this model, got projected .*{why}"):
        polish_loss(p)


def test_polish_loss_raw_builds_no_projection_and_the_others_the_rocket_closed_form(rocket_problem):
    def with_loss(loss: str):
        g = rocket_problem.gps
        return rocket_problem.with_settings(gps=replace(g, train=replace(g.train, polish_loss=loss)))

    assert polish_loss(with_loss("raw")) is None
    for mode in ("projected", "both"):
        loss = polish_loss(with_loss(mode))
        assert isinstance(loss, ProjectedLoss) and loss.with_raw == (mode == "both")
        assert isinstance(loss.projection, TorchProjection) and loss.projection.form.support == (0, 1, 2)
