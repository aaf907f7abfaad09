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

from gps_casadi.dynamics.verify import between_nodes
from gps_casadi.errors import SubproblemError
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.linearization import linearize, singular_rows
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.replay import replay_saved
from gps_casadi.scp.subproblem import Penalty, Subproblem
from gps_casadi.scp.workspace import compile_problem, problem_discretizer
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
    disc, _ = problem_discretizer(p)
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
    disc, _ = problem_discretizer(p)
    sub = Subproblem(p, disc.sym)
    assert sub.buffered == (buffers == "on")
    x0 = np.zeros(4)
    X, U = interpolation(p, "straight-line").guess(x0)
    X[5, 0:2] = [2.5, 2.5]  # the midpoint of the centres: inside both zones
    d, singular = linearize(disc, X, U)
    assert singular == []
    sub.write(x0, d, Penalty.trust_region(1.0, X, U), fresh=True)
    sol = sub.solve()
    if buffers == "off":
        assert sol.status == "PrimalInfeasible"
        return
    assert sol.status == "Solved"
    assert sol.vb is not None and sol.vb[5].sum() > 0.1  # the contradiction is paid for at node 5
    lin = d.r + np.einsum("kij,kj->ki", d.C, sol.X) + np.einsum("kij,kj->ki", d.D, sol.U)
    np.testing.assert_allclose(sol.vb, np.maximum(lin, 0.0) * (sub.lay.nc_rows >= 0), atol=0)


def test_buffer_layout_and_auto_setting(quick_problem, compiled_disc, point):
    """``auto`` is off on the rocket (thrust_min involves the input only: its layout is unchanged)
    and on for the keep-out zones; one buffer per non-convex row, priced like ν: w_ν s_vc σ_J / S_s
    with the default scaling (S_s = 5 m, the positions' scale; σ_J = 10), w_ν s_vc without."""
    rocket = Subproblem(quick_problem, compiled_disc[0].sym)
    assert not rocket.buffered and rocket.lay.var.buffer_columns.size == 0
    p, disc = point
    sub = Subproblem(p, disc.sym)
    cols = sub.lay.var.buffer_columns
    n_rows = int((sub.lay.nc_rows >= 0).sum())
    assert sub.buffered and cols.size == n_rows == 2 * (p.K - 2)  # x_0 and x_{K-1} are fixed
    assert np.all(sub._vc_q[cols] == sub.lay.vc_scale * 10.0 / 5.0)
    unscaled = Subproblem(p, disc.sym, p.ptr.with_overrides(scaling="none"))
    assert np.all(unscaled._vc_q[cols] == unscaled.lay.vc_scale)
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
    np.testing.assert_allclose(-c, dhat, atol=1e-9)  # ∂(R − ‖p − c‖)/∂p = −d̂
    # the raw discretization is refused by write() with the constraint and node named
    sub = Subproblem(p, disc.sym)
    with pytest.raises(SubproblemError, match=r"'obstacle1' at node 10"):
        sub.write(np.zeros(4), raw, Penalty.trust_region(1.0, X, U), fresh=True)


def test_zero_gradient_of_a_violated_row_is_moved(tmp_path):
    """The squared form R² − ‖p − c‖² has a zero gradient at the centre with s = R² > 0."""
    model = (DATA / "point2d.yaml").read_text().replace('"R1 - norm_2(p - c1)"', '"R1**2 - dot(p - c1, p - c1)"')
    p = _problem_in(tmp_path, (DATA / "point2d_problem.yaml").read_text(), model)
    disc, _ = problem_discretizer(p)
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


def test_saved_infeasible_subproblem_names_its_rows(tmp_path):
    """Without buffers the overlapping zones' subproblem is infeasible; its saved file names the
    two obstacle rows at node 5 as the certificate, and its replay (gps_casadi.scp.replay, what
    tools/replay_subproblem.py prints) names them again."""
    import json

    p = _problem_in(tmp_path, OVERLAP.replace("BUFFERS", "off"))
    disc, _ = problem_discretizer(p)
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
    replay = replay_saved(path)
    assert replay.status == "PrimalInfeasible" and "obstacle1" in replay.diagnosis and "obstacle2" in replay.diagnosis


# ---------------------------------------------------------------------------------------------
# 3. continuous-time constraint satisfaction
# ---------------------------------------------------------------------------------------------


def _between_node_incursion(problem, X: np.ndarray, U: np.ndarray) -> float:
    """max over the horizon of R_i − ‖p(t) − c_i‖ by an independent fine integration: DOP853 at
    1e-12 from every node with its input held, read off its dense output at 400 points."""
    prm = problem.model.params
    worst = -np.inf
    for xs in between_nodes(problem, X, U, 400):
        P = xs[0:2].T
        for i in (1, 2):
            worst = max(worst, float(np.max(prm[f"R{i}"] - np.linalg.norm(P - prm[f"c{i}"], axis=1))))
    return worst


def _continuous_model() -> str:
    text = (DATA / "point2d.yaml").read_text()
    for i in (1, 2):
        old = f'expr: "R{i} - norm_2(p - c{i})", where: all}}'
        assert old in text
        text = text.replace(old, old[:-1] + ", continuous: true}")
    return text


def test_continuous_constraint_keeps_the_path_out_between_nodes(tmp_path, point):
    """Node constraints only: the optimal path cuts the zones between nodes (~5e-2 here, K = 21;
    the optimal stop, since with the Δt-weighted running cost the paper's stop holds within 2
    iterations, before the path hugs a zone); with ``continuous: true`` the incursion measured by
    solve_ivp is below 1e-4."""
    p, disc = point
    x0 = np.zeros(4)
    r = solve_ptr(
        p,
        disc,
        Subproblem(p, disc.sym),
        x0,
        *interpolation(p, "straight-line").guess(x0),
        p.ptr.with_overrides(stop="optimal"),
    )
    assert r.converged
    assert _between_node_incursion(p, r.X, r.U) > 1e-2

    pc = _problem_in(tmp_path, (DATA / "point2d_problem.yaml").read_text(), _continuous_model())
    dc, _ = problem_discretizer(pc)
    names = [c.name for c in dc.sym.nonconvex]
    assert names == [
        "obstacle1",
        "obstacle2",
        "obstacle1 (between nodes)",
        "obstacle2 (between nodes)",
        "obstacle1 (closest between nodes)",
        "obstacle2 (closest between nodes)",
    ]
    rc = solve_ptr(pc, dc, compile_problem(pc).sub, x0, *interpolation(pc, "straight-line").guess(x0), pc.ptr)
    assert rc.converged, (rc.status, rc.iterations)
    assert _between_node_incursion(pc, rc.X, rc.U) < 1e-4
    assert rc.records[-1].max_defect < 1e-6


@pytest.mark.parametrize("stop", ["paper", "optimal"])
def test_continuous_constraints_converge_on_every_test_state(tmp_path, stop):
    """With ``continuous: true`` every state converges from straight-line in either stop (the
    optimal stop ran to 300 iterations before the closest-approach rows and the stall test) and
    stays out of the zones between the nodes to 1e-4 by solve_ivp."""
    pc = _problem_in(tmp_path, (DATA / "point2d_problem.yaml").read_text(), _continuous_model())
    dc, _ = problem_discretizer(pc)
    ptr = pc.ptr.with_overrides(stop=stop)
    sub = Subproblem(pc, dc.sym, ptr)
    for x0 in [np.zeros(4), *pc.sets["test"].states]:
        r = solve_ptr(pc, dc, sub, x0, *interpolation(pc, "straight-line").guess(x0), ptr)
        assert r.converged, (x0, r.status, r.iterations)
        assert _between_node_incursion(pc, r.X, r.U) < 1e-4
        assert np.abs(r.X[1:] - dc.step_all(r.X, r.U)).max() <= ptr.optimal.defect_tol


def test_continuous_key_is_checked(tmp_path):
    from gps_casadi.errors import SpecError

    text = (
        (DATA / "point2d.yaml")
        .read_text()
        .replace("where: all}\n  obstacle2", 'where: all, continuous: "yes"}\n  obstacle2')
    )
    with pytest.raises(SpecError, match=r"obstacle1.continuous: must be true, false or a bound > 0"):
        _problem_in(tmp_path, (DATA / "point2d_problem.yaml").read_text(), text)


# ---------------------------------------------------------------------------------------------
# 4. the adaptive trust region
# ---------------------------------------------------------------------------------------------


def test_ratio_test_rule():
    from gps_casadi.scp import trust_region
    from gps_casadi.spec.settings import AdaptiveTrustRegion

    s = AdaptiveTrustRegion()
    assert trust_region.update(1.0, -0.5, s) == (2.0, False, 1)  # worse: rejected, tighter
    assert trust_region.update(1.0, 0.1, s) == (2.0, True, 1)  # poor: accepted, tighter
    assert trust_region.update(1.0, 0.5, s) == (1.0, True, 0)
    assert trust_region.update(1.0, 0.9, s) == (0.5, True, -1)  # good: looser
    assert trust_region.update(s.w_tr_min, 1.0, s) == (s.w_tr_min, True, -1)
    # changes in a row grow: the third tightening in a row is by grow³, a reversal starts over
    assert trust_region.update(1.0, -0.5, s, streak=2) == (8.0, False, 3)
    assert trust_region.update(1.0, 0.9, s, streak=-2) == (0.125, True, -3)
    assert trust_region.update(1.0, 0.9, s, streak=2) == (0.5, True, -1)
    assert trust_region.ratio(10.0, 9.0, 8.0) == pytest.approx(0.5)
    assert trust_region.ratio(10.0, 10.0, 10.0) == 1.0  # nothing predicted: round-off


@pytest.mark.parametrize("stop", ["paper", "optimal"])
def test_default_settings_converge_on_every_test_state(point, stop):
    """From straight-line with every PTR setting at its default (scaling auto, the adaptive trust
    region from w_tr = 1; a cost of ~4 on this vehicle): unscaled with a fixed w_tr = 1 the paper
    rule loses 3 of 5 states to the 50-iteration limit; here every state converges in ≤ 25, the
    optimal stop's returned iterate meets the dynamics to ``defect_tol``."""
    p, disc = point
    assert p.ptr.trust_region == "adaptive" and p.ptr.w_tr == 1.0 and p.ptr.scaling == "auto"
    ptr = p.ptr.with_overrides(stop=stop)
    sub = Subproblem(p, disc.sym, ptr)
    for x0 in [np.zeros(4), *p.sets["test"].states]:
        r = solve_ptr(p, disc, sub, x0, *interpolation(p, "straight-line").guess(x0), ptr)
        assert r.converged, (x0, r.status, r.iterations)
        assert r.paper_iterations <= 25
        assert _obstacle_margin(p, r.X) > -1e-6
        assert any(not rec.accepted or rec.w_tr != 1.0 for rec in r.records)  # it did adapt
        defect = np.abs(r.X[1:] - disc.step_all(r.X, r.U)).max()
        assert defect <= ptr.optimal.defect_tol


def test_merit_price_comes_from_the_multipliers(point):
    """μ of the ratio test: w_ν while the virtual control or a buffer is active (the multipliers
    sit at their bound w_ν), far below it once the iterate is feasible, never below 1."""
    from gps_casadi.scp import trust_region

    p, disc = point
    sub = Subproblem(p, disc.sym, p.ptr)
    prices: list[float] = []
    records: list = []

    def on_iteration(rec):
        records.append(rec)
        prices.append(trust_region.merit_price(sub, sub.scaling, p.ptr.w_nu))

    x0 = np.zeros(4)  # the straight line through obstacle1's centre
    r = solve_ptr(p, disc, sub, x0, *interpolation(p, "straight-line").guess(x0), p.ptr, on_iteration=on_iteration)
    assert r.converged
    assert all(1.0 <= m <= p.ptr.w_nu for m in prices)
    assert prices[0] == p.ptr.w_nu and records[0].vb + records[0].vc > p.ptr.eps_nu
    assert prices[-1] < 1e-2 * p.ptr.w_nu
    old = p.ptr.with_overrides(adaptive=dataclasses.replace(p.ptr.adaptive, merit="w_nu"))
    r_old = solve_ptr(p, disc, compile_problem(p, old).sub, x0, *interpolation(p, "straight-line").guess(x0), old)
    assert r_old.converged  # the old merit is still selectable


def test_paper_rule_counts_a_small_step_at_a_large_weight_as_the_first_weight_would():
    """Under the adaptive trust region, Σ‖Δ‖² at w_tr > w_tr,0 counts as Σ‖Δ‖² (w_tr / w_tr,0)²
    (``step_measure: first_weight``) or Σ‖Δ‖² · w_tr / w_tr,0 up to 16 w_tr,0 (``weighted``);
    at or below w_tr,0 (and with the fixed region) it is the paper's Σ‖Δ‖²."""
    from types import SimpleNamespace

    from gps_casadi.scp.ptr import _step_measure
    from gps_casadi.spec.settings import PTRSettings

    ptr = PTRSettings(trust_region="adaptive", w_tr=2.0)
    old = dataclasses.replace(ptr, adaptive=dataclasses.replace(ptr.adaptive, step_measure="first_weight"))
    ctx = SimpleNamespace(adaptive=True, settings=old)
    assert _step_measure(ctx, SimpleNamespace(dtr=1e-4, w_tr=20.0)) == pytest.approx(1e-2)
    assert _step_measure(ctx, SimpleNamespace(dtr=1e-4, w_tr=1.0)) == 1e-4
    # the default (record 0033): linear in w_tr / w_tr,0 up to 16, squared / 16 above
    ctx = SimpleNamespace(adaptive=True, settings=ptr)
    assert _step_measure(ctx, SimpleNamespace(dtr=1e-4, w_tr=20.0)) == pytest.approx(1e-3)
    assert _step_measure(ctx, SimpleNamespace(dtr=1e-4, w_tr=64.0)) == pytest.approx(1e-4 * 32**2 / 16)
    assert _step_measure(ctx, SimpleNamespace(dtr=1e-4, w_tr=1.0)) == 1e-4
    fixed = SimpleNamespace(adaptive=False, settings=PTRSettings(trust_region="fixed", w_tr=2.0))
    assert _step_measure(fixed, SimpleNamespace(dtr=1e-4, w_tr=20.0)) == 1e-4


def test_stall_keeps_the_best_iterates_final_time():
    from gps_casadi.scp.trust_region import Stall

    st = Stall(window=2, tol=1e-3)
    X, U = np.zeros((3, 2)), np.zeros((3, 1))
    st.offer(1, 5.0, X, U, True, t_f=7.0)
    st.offer(2, 6.0, X + 1, U, True, t_f=9.0)  # worse: not kept
    assert st.best is not None and st.best[0] == 5.0 and st.best[3] == 7.0


def test_stall_waits_while_the_accepted_iterates_still_descend():
    """A best feasible iterate that stays put is no stall while the accepted iterates (feasible
    or not: large steps leave defects) still go down; once both are flat it is."""
    from gps_casadi.scp.trust_region import Stall

    st = Stall(window=3, tol=1e-3)
    X, U = np.zeros((3, 2)), np.zeros((3, 1))
    st.offer(1, 16.0, X, U, True)
    for it, J in enumerate([15.0, 14.0, 13.0, 12.0, 11.0], start=2):
        st.offer(it, J, X, U, False)  # descending but infeasible
        assert not st.stalled(it), it
    assert st.best is not None and st.best[0] == 16.0
    for it in range(7, 11):
        st.offer(it, 11.0, X, U, False)  # the descent has stopped too
    assert st.stalled(10)


# ---------------------------------------------------------------------------------------------
# 5. GPS and its tables on any model
# ---------------------------------------------------------------------------------------------


def test_eps_J_stop_watches_violations_and_final_errors():
    """A zero cost that never changes does not stop GPS while the final errors still move."""
    from gps_casadi.learning.gps import _settled

    def log(final_p: float, viol: float = 0.0) -> dict:
        return {"val_metrics": {"cost": 0.0, "max_violation": viol, "final_p": final_p, "final_v": 0.1}}

    assert not _settled([log(0.5)], 1e-4)
    assert not _settled([log(0.5), log(0.3)], 1e-4)  # cost flat, final error moving
    assert not _settled([log(0.3, 0.2), log(0.3, 0.1)], 1e-4)  # violation moving
    assert _settled([log(0.3), log(0.3 + 1e-6)], 1e-4)


def test_final_error_names_are_the_models_own(point, quick_problem):
    import numpy as np

    from gps_casadi.dynamics.metrics import final_error_keys, final_errors

    p, _ = point
    assert final_error_keys(p) == ["p", "v"]
    X = np.zeros((2, p.K, p.model.nx))
    assert list(final_errors(p, X)) == final_error_keys(p)
    Xr = np.tile(np.array([2.0, 0, 0, 1, 0, 0, -1, 1, 0, 0, 0, 0, 0, 0]), (1, quick_problem.K, 1))
    assert (
        list(final_errors(quick_problem, Xr)) == final_error_keys(quick_problem) == ["r", "v", "q_euler_deg", "w_deg"]
    )


def test_sigma_columns_offer_no_euler_angles_without_a_quaternion(tmp_path):
    from gps_casadi.errors import SpecError

    text = (DATA / "point2d_problem.yaml").read_text() + "gps:\n  sigma: {roll_deg: 1.0}\n"
    with pytest.raises(SpecError) as exc:
        _problem_in(tmp_path, text)
    msg = str(exc.value)
    assert "unknown state column 'roll_deg'" in msg and "allowed: px, py, vx, vy" in msg
