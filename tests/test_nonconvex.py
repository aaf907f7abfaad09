"""Non-convex constraints on a vehicle other than the rocket (issue 11): virtual buffers, singular
linearizations, continuous-time constraint satisfaction, the adaptive trust region and failures
that name their rows.

The test vehicle is a 2-D double integrator with circular keep-out zones r − ‖p − c‖ ≤ 0
(``tests/data/point2d.yaml``); its straight-line guess from the origin passes through the centre
of ``obstacle1``, where the constraint's gradient is 0/0.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from gps_casadi.dynamics.discretize import load_discretizer
from gps_casadi.errors import SubproblemError
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.linearization import linearize, singular_rows
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.subproblem import Penalty, Subproblem
from gps_casadi.spec.problem import load_problem

DATA = Path(__file__).resolve().parent / "data"


def _problem_in(tmp_path: Path, problem_text: str, model_text: str | None = None):
    """A problem written next to a copy of (or a variant of) the point-mass model."""
    (tmp_path / "point2d.yaml").write_text(model_text or (DATA / "point2d.yaml").read_text())
    (tmp_path / "problem.yaml").write_text(problem_text)
    return load_problem(tmp_path / "problem.yaml")


@pytest.fixture(scope="module")
def point():
    p = load_problem(DATA / "point2d_problem.yaml")
    disc, _ = load_discretizer(p.model, p.t_f, p.K, p.substeps)
    return p, disc


def _obstacle_margin(problem, X: np.ndarray) -> float:
    """min over nodes and obstacles of ‖p − c‖ − R (≥ 0: outside every zone)."""
    prm = problem.model.params
    return min(float(np.min(np.linalg.norm(X[:, 0:2] - prm[f"c{i}"], axis=1) - prm[f"R{i}"])) for i in (1, 2))


# ---------------------------------------------------------------------------------------------
# 1. virtual buffers
# ---------------------------------------------------------------------------------------------

OVERLAP = """
model: point2d.yaml
parameters: {c1: [2.0, 1.5], c2: [3.0, 3.5], R1: 1.5, R2: 1.5}
horizon: {t_f: 5.0, K: 11, substeps: 2}
boundary: {final: {px: 5.0, py: 5.0, vx: 0.0, vy: 0.0}}
cost: {running: s}
ptr: {buffers: BUFFERS, w_tr: 0.1}
"""


@pytest.mark.parametrize("buffers", ["off", "on"])
def test_buffers_make_a_contradictory_linearization_feasible(tmp_path, buffers):
    """Two overlapping zones linearized at a point between their centres: the half-planes
    (p − c_i)ᵀ d_i ≥ R_i point away from each other and exclude every p. Without buffers the
    subproblem is infeasible whatever the virtual control does; with them it is solved and the
    buffers carry exactly the violation of the linearized rows."""
    p = _problem_in(tmp_path, OVERLAP.replace("BUFFERS", buffers))
    disc, _ = load_discretizer(p.model, p.t_f, p.K, p.substeps)
    sub = Subproblem(p, disc.sym)
    assert sub.buffered == (buffers == "on")
    x0 = np.zeros(4)
    X, U = interpolation(p, "straight-line").guess(x0)
    X[5, 0:2] = [2.5, 2.5]   # the midpoint of the centres: inside both zones
    d, singular = linearize(disc, X, U)
    assert singular == []
    sub.write(x0, d, Penalty.trust_region(1.0, X, U), fresh=True)
    sol = sub.solve()
    if buffers == "off":
        assert sol.status == "PrimalInfeasible"
        return
    assert sol.status == "Solved"
    assert sol.vb is not None and sol.vb[5].sum() > 0.1      # the contradiction is paid for at node 5
    lin = d.r + np.einsum("kij,kj->ki", d.C, sol.X) + np.einsum("kij,kj->ki", d.D, sol.U)
    np.testing.assert_allclose(sol.vb, np.maximum(lin, 0.0) * (sub.lay.nc_rows >= 0), atol=0)


def test_buffer_layout_and_auto_setting(quick_problem, compiled_disc, point):
    """``auto`` is off on the rocket (thrust_min involves the input only: its layout is unchanged)
    and on for the keep-out zones; one buffer per non-convex row, priced w_ν s_vc like ν."""
    rocket = Subproblem(quick_problem, compiled_disc[0].sym)
    assert not rocket.buffered and rocket.lay.var.buffer_columns.size == 0
    p, disc = point
    sub = Subproblem(p, disc.sym)
    cols = sub.lay.var.buffer_columns
    n_rows = int((sub.lay.nc_rows >= 0).sum())
    assert sub.buffered and cols.size == n_rows == 2 * (p.K - 2)   # x_0 and x_{K-1} are fixed
    assert np.all(sub._vc_q[cols] == sub.lay.vc_scale)
    names = {b.name for b in sub.lay.blocks}
    assert "virtual buffer >= 0" in names
    off = Subproblem(p, disc.sym, dataclasses.replace(p.ptr, buffers="off"))
    assert off.lay.var.n_var == sub.lay.var.n_var - n_rows


# ---------------------------------------------------------------------------------------------
# 2. singular linearizations
# ---------------------------------------------------------------------------------------------


def test_singular_rows_are_named_and_moved(point):
    """The straight line through obstacle1's centre: node 10 sits on it (0/0); linearize()
    reports it by name and node and replaces the row by the half-plane d̂ᵀ(p − c) ≥ R."""
    p, disc = point
    X, U = interpolation(p, "straight-line").guess(np.zeros(4))
    raw = disc.discretize(X, U)
    assert singular_rows(raw, disc.sym) == [(10, 0, "non-finite")]
    d, singular = linearize(disc, X, U)
    assert [str(s) for s in singular] == ["obstacle1[0] at node 10 (non-finite)"]
    assert np.all(np.isfinite(d.C_nz)) and np.all(np.isfinite(d.r))
    c = d.C[10, 0, 0:2]
    dhat = np.array([1.0, -0.5]) / np.linalg.norm([1.0, -0.5])
    np.testing.assert_allclose(-c, dhat, atol=1e-9)       # ∂(R − ‖p − c‖)/∂p = −d̂
    # the raw discretization is refused by write() with the constraint and node named
    sub = Subproblem(p, disc.sym)
    with pytest.raises(SubproblemError, match=r"'obstacle1' at node 10"):
        sub.write(np.zeros(4), raw, Penalty.trust_region(1.0, X, U), fresh=True)


def test_zero_gradient_of_a_violated_row_is_moved(tmp_path):
    """The squared form R² − ‖p − c‖² has a zero gradient at the centre with s = R² > 0."""
    model = (DATA / "point2d.yaml").read_text().replace('"R1 - norm_2(p - c1)"', '"R1**2 - dot(p - c1, p - c1)"')
    p = _problem_in(tmp_path, (DATA / "point2d_problem.yaml").read_text(), model)
    disc, _ = load_discretizer(p.model, p.t_f, p.K, p.substeps)
    X, U = interpolation(p, "straight-line").guess(np.zeros(4))
    assert singular_rows(disc.discretize(X, U), disc.sym) == [(10, 0, "zero gradient")]
    d, singular = linearize(disc, X, U)
    assert [s.reason for s in singular] == ["zero gradient"] and np.abs(d.C[10, 0]).sum() > 0


@pytest.mark.parametrize("stop", ["paper", "optimal"])
def test_obstacle_through_the_centre_converges(point, stop):
    """PTR from the straight line through obstacle1's centre converges (the first iteration
    reports the moved row), ends outside both zones at the nodes, with buffers and ν vanished."""
    p, disc = point
    ptr = p.ptr.with_overrides(stop=stop)
    sub = Subproblem(p, disc.sym, ptr)
    x0 = np.zeros(4)
    X, U = interpolation(p, "straight-line").guess(x0)
    r = solve_ptr(p, disc, sub, x0, X, U, ptr)
    assert r.converged, (r.status, r.iterations)
    assert r.records[0].singular == ("obstacle1[0] at node 10 (non-finite)",)
    last = r.records[-1]
    assert last.vb <= ptr.eps_nu and last.vc <= ptr.eps_nu
    assert _obstacle_margin(p, r.X) > -1e-6
    assert last.max_defect < 1e-6


# ---------------------------------------------------------------------------------------------
# 6. failures that explain themselves
# ---------------------------------------------------------------------------------------------


def test_saved_infeasible_subproblem_names_its_rows(tmp_path, repo):
    """Without buffers the overlapping zones' subproblem is infeasible; its saved file names the
    two obstacle rows at node 5 as the certificate, and the replay tool prints them."""
    import json
    import os
    import subprocess
    import sys

    p = _problem_in(tmp_path, OVERLAP.replace("BUFFERS", "off"))
    disc, _ = load_discretizer(p.model, p.t_f, p.K, p.substeps)
    sub = Subproblem(p, disc.sym)
    x0 = np.zeros(4)
    X, U = interpolation(p, "straight-line").guess(x0)
    X[5, 0:2] = [2.5, 2.5]
    d, _ = linearize(disc, X, U)
    sub.write(x0, d, Penalty.trust_region(1.0, X, U), fresh=True)
    assert sub.solve().status == "PrimalInfeasible"
    path = sub.save(tmp_path / "failed.json")
    diag = json.loads(path.read_text())["diagnosis"]
    named = {(r["name"], r["node"]) for r in diag["infeasible"]}
    assert {("obstacle1", 5), ("obstacle2", 5)} <= named
    assert all(r["weight"] > 1e-6 for r in diag["infeasible"])
    out = subprocess.run([sys.executable, str(repo / "tools" / "replay_subproblem.py"), str(path), "--quiet"],
                         capture_output=True, text=True, check=True, env={**os.environ, "PYTHONPATH": str(repo)})
    assert "PrimalInfeasible" in out.stdout and "obstacle1" in out.stdout and "obstacle2" in out.stdout
