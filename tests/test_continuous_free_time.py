"""``continuous: true`` with a free final time: the between-node rows on the dilated interval.

The vehicle is a planar point mass flown to a target in minimum time around one keep-out circle
(``tests/data/point2d_mintime.yaml``, K = 12: no node falls where the optimum grazes the circle).
Held at the nodes only, its optimum cuts the circle between two nodes; with the flag the rows
of gps_casadi.dynamics.continuous, built on the dilated model and linearized in t_f too, keep
the path out. What happens between the nodes is measured here independently: every interval is
integrated by scipy's DOP853 from the node with its input held, at 400 points.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.subproblem import Subproblem
from gps_casadi.scp.workspace import problem_discretizer
from gps_casadi.spec.problem import load_problem

DATA = Path(__file__).resolve().parent / "data"
FLAG = ", continuous: true"


def _load(tmp_path: Path, continuous: bool, bound: str = "true"):
    """The minimum-time problem, with or without ``continuous: <bound>`` on the keep-out row."""
    text = (DATA / "point2d_mintime.yaml").read_text()
    assert FLAG in text
    folder = tmp_path / (f"continuous-{bound}" if continuous else "nodes")
    folder.mkdir()
    text = text.replace(FLAG, f", continuous: {bound}") if continuous else text.replace(FLAG, "")
    (folder / "point2d_mintime.yaml").write_text(text)
    (folder / "problem.yaml").write_text((DATA / "point2d_mintime_problem.yaml").read_text())
    p = load_problem(folder / "problem.yaml")
    disc, build = problem_discretizer(p)
    return p, disc, build


def _worst_incursion(problem, X: np.ndarray, U: np.ndarray, t_f: float) -> float:
    """max over the horizon of (R − ‖p(t) − c‖) / R, by DOP853 at 1e-12 over each interval of
    length t_f / (K − 1) from the node with its ZOH input, read off the dense output."""
    f = problem.model.f_function()
    c, R = problem.model.params["c"], float(problem.model.params["R"])
    dt = t_f / (problem.K - 1)
    worst = -np.inf
    for k in range(problem.K - 1):
        sol = solve_ivp(
            lambda t, x, u=U[k]: np.array(f(t, x, u)).ravel(),
            (0.0, dt),
            X[k],
            method="DOP853",
            rtol=1e-12,
            atol=1e-12,
            dense_output=True,
        )
        P = sol.sol(np.linspace(0.0, dt, 400))[0:2].T
        worst = max(worst, float(np.max((R - np.linalg.norm(P - c, axis=1)) / R)))
    return worst


def test_free_time_discretizer_adds_the_between_node_rows(tmp_path):
    """With the flag the dilated discretizer has the two between-node rows, their t_f derivative
    E_k, and another cache entry than without it."""
    p, disc, build = _load(tmp_path, True)
    p0, disc0, build0 = _load(tmp_path, False)
    assert [c.name for c in disc.sym.nonconvex] == [
        "keep_out",
        "keep_out (between nodes)",
        "keep_out (closest between nodes)",
    ]
    assert [c.name for c in disc0.sym.nonconvex] == ["keep_out"]
    assert disc.sym.E_pattern is not None and disc0.sym.E_pattern is None
    assert build.key != build0.key


def test_between_node_rows_are_linearized_in_the_final_time(tmp_path):
    """E_k = ∂s/∂t_f of the between-node rows against central differences of s in t_f, and the
    node row (a function of x_k alone) has none."""
    p, disc, _ = _load(tmp_path, True)
    x0 = np.zeros(4)
    X, U = interpolation(p, "straight-line").guess(x0)
    X[:, 0] += 0.8  # beside the circle: the closest-approach row has a usable gradient
    t_f, h = 4.0, 1e-6
    d = disc.discretize(X, U, t_f)
    assert d.E_nz is not None and d.E_pattern is not None
    E = d.E_pattern.dense(d.E_nz)[..., 0]  # (K, ns)
    fd = (disc.discretize(X, U, t_f + h).s - disc.discretize(X, U, t_f - h).s) / (2 * h)
    rows = np.arange(p.K - 1)
    np.testing.assert_allclose(E[rows, 1:], fd[rows, 1:], rtol=1e-5, atol=1e-7)
    assert np.all(E[:, 0] == 0.0)
    assert np.any(np.abs(E[rows, 2]) > 1e-3)  # the interval's states do move with t_f
    # r_k = s − C x̄ − D ū − E t̄_f: the linearized row reproduces s at the reference
    lin = d.r + np.einsum("kij,kj->ki", d.C, X) + np.einsum("kij,kj->ki", d.D, U) + E * t_f
    np.testing.assert_allclose(lin, d.s, rtol=0, atol=1e-12)


@pytest.mark.parametrize("stop", ["paper", "optimal"])
def test_continuous_rows_hold_the_circle_between_nodes_with_free_final_time(tmp_path, stop):
    """From straight-line with the schema's PTR defaults, from the origin: without the flag the
    optimum cuts into the circle between two nodes by more than 1 % of R; with it PTR converges
    and the path stays out to 1e-3 of R (solve_ivp), at a longer final time (the detour).

    The test set's states are held to the same bound at their last iterate. One of them (the
    first) does not converge within 50 iterations in either stop: the adaptive trust region
    alternates between two iterates (ρ 0.81, then 0.03, w_tr 0.001 ↔ 0.002) whose step,
    Σ‖Δ‖² = 1.5e-3, stays above ε_tr; the RMS row (b = 1e-6, the default of ``true``) is
    violated at both, by 4e-6 and 1.5e-4. Both iterates keep the circle; with a looser bound
    every state converges (the next test), which is what ``solve`` suggests for it."""
    p0, disc0, _ = _load(tmp_path, False)
    settings0 = p0.ptr.with_overrides(stop=stop)
    x0 = np.zeros(4)
    r0 = solve_ptr(
        p0, disc0, Subproblem(p0, disc0.sym, settings0), x0, *interpolation(p0, "straight-line").guess(x0), settings0
    )
    assert r0.converged and r0.t_f is not None
    assert _worst_incursion(p0, r0.X, r0.U, r0.t_f) > 1e-2

    p, disc, _ = _load(tmp_path, True)
    settings = p.ptr.with_overrides(stop=stop)
    sub = Subproblem(p, disc.sym, settings)
    r = solve_ptr(p, disc, sub, x0, *interpolation(p, "straight-line").guess(x0), settings)
    assert r.converged, (r.status, r.iterations)
    assert r.t_f is not None and r.t_f > r0.t_f + 1e-3
    assert _worst_incursion(p, r.X, r.U, r.t_f) <= 1e-3
    assert np.abs(r.X[1:] - disc.step_all(r.X, r.U, r.t_f)).max() <= 1e-5
    for x in p.sets["test"].states:
        r = solve_ptr(p, disc, sub, x, *interpolation(p, "straight-line").guess(x), settings)
        assert r.t_f is not None
        assert _worst_incursion(p, r.X, r.U, r.t_f) <= 1e-3, (x, r.status)


@pytest.mark.parametrize("stop", ["paper", "optimal"])
def test_a_looser_between_node_bound_converges_every_test_state(tmp_path, stop):
    """``continuous: 1.0e-4`` (the RMS incursion allowed, in metres; 5e-5 of R): every test state
    and the origin converge from straight-line with the defaults, and hold the circle between
    the nodes to 1e-3 of R."""
    p, disc, _ = _load(tmp_path, True, bound="1.0e-4")
    settings = p.ptr.with_overrides(stop=stop)
    sub = Subproblem(p, disc.sym, settings)
    for x in [np.zeros(4), *p.sets["test"].states]:
        r = solve_ptr(p, disc, sub, x, *interpolation(p, "straight-line").guess(x), settings)
        assert r.converged, (x, r.status, r.iterations)
        assert r.t_f is not None
        assert _worst_incursion(p, r.X, r.U, r.t_f) <= 1e-3, x
