"""GPS's weights derived from the problem (decision record 0034): the policy penalty w_trp in the
units of PTR's scaled trust region, the samples' LQR weighted by the state magnitudes and the
final conditions; an unscaled problem (``ptr.scaling: none``, the rocket's) keeps its numbers."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gps_casadi.errors import SpecError
from gps_casadi.learning.gps import (
    _gps_scaling,
    derived_lqr_weights,
    lqr_weights,
    optimal_step_penalty,
    policy_penalty,
    problem_scaling,
)
from gps_casadi.learning.lqr import lqr_gains
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.subproblem import Penalty
from gps_casadi.spec.problem import load_problem

REPO = Path(__file__).resolve().parents[1]
ROVER = REPO / "problems" / "rover_mintime_quick.yaml"  # free t_f, ptr.scaling auto
LANDER = REPO / "problems" / "lander_quick.yaml"  # m(t_f) free
TINY = REPO / "tests" / "data" / "rocket_tiny.yaml"  # ptr.scaling: none


@pytest.fixture(scope="module")
def rover():
    return load_problem(ROVER)


def _reference(p):
    X, U = interpolation(p, "straight-line").guess(p.sets["train"].states[0])
    return X, U


def test_policy_penalty_weighs_like_the_scaled_trust_region(rover):
    """σ_J w_trp / S_u² on the inputs and σ_J w_trp / S_t² on a free t_f: the rover's σ_J = S_t =
    10 s, S_u = 1, so w_trp = 10 prices an input deviation 100 and a second of t_f 1."""
    sc = problem_scaling(rover)
    X, U = _reference(rover)
    pen = policy_penalty(10.0, X, U, 9.0, _gps_scaling(rover, sc))
    np.testing.assert_allclose(pen.w_u, sc.cost * 10.0 / sc.u**2)
    assert pen.w_t == pytest.approx(sc.cost * 10.0 / sc.t**2) and pen.w_t == pytest.approx(1.0)
    assert np.all(pen.w_x == 0.0) and pen.t_target == 9.0
    # the optimal mode's steps: PTR's own scaled trust region, the time term included
    step = optimal_step_penalty(1e-3, X, U, 9.0, sc)
    w_x, w_u = sc.trust_weights(1e-3)
    np.testing.assert_allclose(step.w_x, w_x)
    np.testing.assert_allclose(step.w_u, w_u)
    assert step.w_t == pytest.approx(sc.time_weight(1e-3))


def test_gps_scaling_none_and_an_unscaled_problem_keep_the_raw_penalty(rover):
    X, U = _reference(rover)
    raw = Penalty.policy(10.0, X, U, 9.0)
    off = rover.with_settings(gps=replace(rover.gps, scaling="none"))
    assert _gps_scaling(off, problem_scaling(off)) is None
    assert policy_penalty(10.0, X, U, 9.0, None).key == raw.key
    tiny = load_problem(TINY)
    assert tiny.ptr.scaling == "none" and _gps_scaling(tiny, problem_scaling(tiny)) is None


def test_derived_lqr_weights_from_magnitudes_and_final_conditions():
    """The lander: positions per (6 m)², velocities per (1.2 m/s)², thrust per (4 N)²; the mass,
    free at t_f, gets no weight without naming it (the file's skip_states is not needed)."""
    p = load_problem(LANDER)
    p = p.with_settings(gps=replace(p.gps, lqr=replace(p.gps.lqr, Q=2.0, R=3.0, Q_f_factor=10.0, skip_states=())))
    sc = problem_scaling(p)
    Q, R, Q_f = lqr_weights(p)
    fixed = ~np.isnan(p.final_state_target())
    m = p.model.state_index("m")
    assert not fixed[m] and Q[m, m] == 0.0 and Q_f[m, m] == 0.0
    np.testing.assert_allclose(np.diag(Q)[fixed], 2.0 / sc.x[fixed] ** 2)
    np.testing.assert_allclose(np.diag(Q_f), 10.0 * np.diag(Q))
    np.testing.assert_allclose(np.diag(R), 3.0 / sc.u**2)
    assert np.count_nonzero(Q - np.diag(np.diag(Q))) == 0
    # Q_f_states are multipliers of one magnitude in their places
    g = replace(p.gps.lqr, Q_f_states=(("v", 5.0),))
    _, _, Q_f5 = lqr_weights(p.with_settings(gps=replace(p.gps, lqr=g)))
    v = p.model.state_index("vx")
    assert Q_f5[v, v] == pytest.approx(10.0 * 5.0 / sc.x[v] ** 2)
    # given: the numbers as written
    given = replace(p.gps.lqr, weights="given", Q=2.0, R=3.0)
    Qg, Rg, _ = lqr_weights(p.with_settings(gps=replace(p.gps, lqr=given)))
    np.testing.assert_array_equal(np.diag(Qg), np.full(p.model.nx, 2.0))
    np.testing.assert_array_equal(Rg, 3.0 * np.eye(p.model.nu))


def test_derived_gains_are_the_gains_of_the_scaled_problem(rover):
    """The oracle of "weights from the state scales": in the variables x̂ = S_x⁻¹ x, û = S_u⁻¹ u
    the derived weights are Q f, R I and Q_f_factor Q f, so the LQR there has gains K̂ with
    K = S_u K̂ S_x⁻¹ — the teacher does not depend on the units the model is written in."""
    from gps_casadi.scp.workspace import problem_discretizer

    sc = problem_scaling(rover)
    disc, _ = problem_discretizer(rover)
    X, U = _reference(rover)
    d = disc.discretize(X, U, rover.free_t_f.guess)
    Q, R, Q_f = derived_lqr_weights(rover, sc)
    K = lqr_gains(d.A, d.B, Q, R, Q_f)
    Sx, Su = np.diag(sc.x), np.diag(sc.u)
    A_hat = np.linalg.inv(Sx) @ d.A @ Sx
    B_hat = np.linalg.inv(Sx) @ d.B @ Su
    cfg = rover.gps.lqr
    f = np.diag((~np.isnan(rover.final_state_target())).astype(float))
    K_hat = lqr_gains(A_hat, B_hat, cfg.Q * f, cfg.R * np.eye(rover.model.nu), cfg.Q_f_factor * cfg.Q * f)
    np.testing.assert_allclose(K, Su @ K_hat @ np.linalg.inv(Sx), rtol=1e-9, atol=1e-12)


def test_an_unscaled_problem_keeps_its_given_lqr_weights_bitwise():
    tiny = load_problem(TINY)
    assert tiny.gps.lqr.weights == "auto"
    given = tiny.with_settings(gps=replace(tiny.gps, lqr=replace(tiny.gps.lqr, weights="given")))
    for a, b in zip(lqr_weights(tiny), lqr_weights(given), strict=True):
        assert a.tobytes() == b.tobytes()


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("  scaling: raw", r"p.yaml:\d+: gps.scaling: .*auto.*none.*'raw'"),
        ("  lqr: {weights: derived}", r"p.yaml:\d+: gps.lqr.weights: .*auto.*given.*'derived'"),
    ],
)
def test_bad_gps_weight_settings_name_the_key(tmp_path, line, message):
    text = ROVER.read_text().replace("model: ../models/rover.yaml", f"model: {REPO / 'models' / 'rover.yaml'}")
    assert "  lqr:" not in text and "  scaling:" not in text  # the file leaves both to their defaults
    text, n = re.subn(r"^gps:.*$", f"gps:\n{line}", text, flags=re.M)
    assert n == 1
    (tmp_path / "p.yaml").write_text(text)
    with pytest.raises(SpecError, match=message):
        load_problem(tmp_path / "p.yaml")
