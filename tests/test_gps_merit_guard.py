"""``gps.optimal_guard: merit`` and ``gps.optimal_curvature`` (decision record 0060): the optimal
mode's plain steps under PTR's ratio test, with or without the Lagrangian's term.

The merit guard's two branches are pinned against the loops they reduce to: a rule that accepts
every step and never moves the weight is the unguarded loop (every step at ``optimal_w_tr``), bit
for bit; a rule that rejects every step returns the penalized step's solution itself. Between
them, on the rocket under the schema's PTR (whose first-order steps outrun the linearization), the
ratio test is the one that decides."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_gps_optimal_steps import QUAD, ROVER, _item, _reference, _scaled_rocket, result_digest

from gps_casadi.errors import SpecError
from gps_casadi.learning.gps import (
    _update_task,
    guard_mode,
    optimal_curvature,
    optimal_guard,
    optimal_merit,
    updates_ptr,
)
from gps_casadi.spec.problem import load_problem

REPO = Path(__file__).resolve().parents[1]
BICYCLE = REPO / "problems" / "bicycle_quick.yaml"  # non-convex keep-out rows, a fixed t_f
INF = float("inf")


def _merit_item(path: Path, name: str, *, steps: int, **rule: float):
    """The update item of test_gps_optimal_steps for ``name`` with the merit guard's rule
    (``ptr.adaptive`` at the floor ``optimal_w_tr``, ``rule`` replacing its thresholds)."""
    p, x0, X, U, t_f = _reference(name, path)
    item = _item(p, x0, X, U, t_f, steps=steps, auto=False, guard=False)
    merit = replace(p.ptr.adaptive, w_tr_min=p.gps.optimal_w_tr, **rule)
    return p, item, replace(item, optimal_merit=merit)


@pytest.mark.parametrize("name", ["quad", "rover", "rocket"])
def test_accepting_every_step_is_the_unguarded_loop(name, tmp_path):
    """reject_below −∞ and thresholds that never move w: every step accepted at optimal_w_tr, the
    iterates (and the samples drawn about the last) those of the unguarded loop, bit for bit; a
    free final time (the rover) included."""
    path = {"quad": QUAD, "rover": ROVER, "rocket": _scaled_rocket(tmp_path)}[name]
    _, plain, merit = _merit_item(path, name, steps=3, reject_below=-INF, tighten_below=-INF, relax_above=INF)
    a, b = _update_task(plain), _update_task(merit)
    assert a["ok"] and b["ok"]
    assert b["optimal_steps"] == a["optimal_steps"] == 3
    assert result_digest(b) == result_digest(a)


def test_rejecting_every_step_keeps_the_penalized_steps_solution(tmp_path):
    """reject_below +∞: every step undone (the weight raised each time), the reference returned is
    the penalized step's solution: that of an update with no plain steps, bit for bit, although
    all 3 subproblems were solved."""
    p, _, merit = _merit_item(_scaled_rocket(tmp_path), "rocket", steps=3, reject_below=INF)
    none = replace(merit, optimal_steps=0, optimal_merit=None)
    a, b = _update_task(none), _update_task(merit)
    assert b["optimal_steps"] == 3 and a["optimal_steps"] == 0
    np.testing.assert_array_equal(b["X"], a["X"])
    np.testing.assert_array_equal(b["U"], a["U"])


def test_the_ratio_test_decides_on_the_rocket(tmp_path):
    """Not vacuous: on the scaled rocket the merit-guarded reference differs from both the
    unguarded and the defect-guarded ones, and its nonlinear defect is below the unguarded one's
    (the ratio test undid or shortened the steps that outran the linearization)."""
    p, plain, merit = _merit_item(_scaled_rocket(tmp_path), "rocket", steps=5)
    defect = replace(plain, optimal_guard=optimal_guard(p.with_settings(gps=replace(p.gps, optimal_guard="on"))))
    r = {k: _update_task(i) for k, i in (("off", plain), ("on", defect), ("merit", merit))}
    digests = {k: result_digest(v) for k, v in r.items()}
    assert len(set(digests.values())) == 3
    assert r["merit"]["vc"] < r["off"]["vc"]


def test_guard_and_curvature_resolution(tmp_path):
    """auto: merit when the steps carry the term (gps.optimal_curvature, or ptr.curvature through
    its auto), on under a scaled PTR otherwise, off with ptr.scaling: none; the updates' subproblem
    is ptr with the resolved curvature, and ptr.curvature itself is left as it was."""
    p = load_problem(BICYCLE)
    assert (guard_mode(p), optimal_curvature(p), optimal_merit(p)) == ("on", "none", None)
    assert updates_ptr(p) == p.ptr
    f = tmp_path / "b.yaml"
    f.write_text(f"extends: {BICYCLE}\ngps: {{optimal_curvature: lagrangian}}\n")
    q = load_problem(f)
    assert (guard_mode(q), optimal_curvature(q), optimal_guard(q)) == ("merit", "lagrangian", None)
    merit = optimal_merit(q)
    assert merit is not None and merit.w_tr_min == q.gps.optimal_w_tr
    assert q.ptr.curvature == "none" and updates_ptr(q).curvature == "lagrangian"
    f.write_text(f"extends: {BICYCLE}\nptr: {{curvature: lagrangian}}\n")
    assert guard_mode(load_problem(f)) == "merit"
    f.write_text(f"extends: {BICYCLE}\nptr: {{curvature: lagrangian}}\ngps: {{optimal_curvature: none}}\n")
    r = load_problem(f)
    assert (guard_mode(r), updates_ptr(r).curvature) == ("on", "none")
    f.write_text(f"extends: {BICYCLE}\ngps: {{optimal_guard: merit}}\n")
    assert (guard_mode(load_problem(f)), optimal_curvature(load_problem(f))) == ("merit", "none")
    tiny = load_problem(REPO / "tests" / "data" / "rocket_tiny.yaml")  # ptr.scaling: none
    assert guard_mode(tiny) == "off"
    # a bare off / on, which YAML reads as false / true, is the switch's off / on
    for word, mode in (("off", "off"), ("on", "on"), ("false", "off"), ("true", "on")):
        f.write_text(f"extends: {BICYCLE}\ngps: {{optimal_guard: {word}}}\n")
        assert guard_mode(load_problem(f)) == mode, word


def test_refused_where_unread(tmp_path):
    """A free final time refuses the term in the steps (as ptr.curvature); the paper mode refuses
    both keys, which only the optimal mode's steps read."""
    f = tmp_path / "x.yaml"
    f.write_text(f"extends: {ROVER}\ngps: {{optimal_curvature: lagrangian}}\n")
    with pytest.raises(SpecError, match=r"gps\.optimal_curvature.*expected none or auto with horizon\.t_f free"):
        load_problem(f)
    f.write_text(f"extends: {BICYCLE}\ngps: {{mode: paper, optimal_guard: merit}}\n")
    with pytest.raises(SpecError, match=r"gps\.optimal_guard: merit is read by the optimal mode's steps"):
        load_problem(f)
    f.write_text(f"extends: {BICYCLE}\ngps: {{mode: paper, optimal_curvature: lagrangian}}\n")
    with pytest.raises(SpecError, match=r"gps\.optimal_curvature: lagrangian is read by the optimal mode"):
        load_problem(f)
