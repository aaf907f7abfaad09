"""What ``gps-casadi solve`` says about a state it did not converge, ``--max-iterations``, and
singular linearizations (a reference through an obstacle's centre) counted on the console."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from gps_casadi.cli import why
from gps_casadi.cli.main import main
from gps_casadi.errors import SpecError
from gps_casadi.scp import ptr as ptr_module
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.subproblem import Subproblem
from gps_casadi.scp.workspace import problem_discretizer
from gps_casadi.spec.problem import load_problem

DATA = Path(__file__).resolve().parent / "data"
REPO = Path(__file__).resolve().parents[1]


def _origin_csv(tmp_path: Path) -> Path:
    """The point mass's origin: its straight line to (5, 5) has node 10 on obstacle1's centre."""
    csv = tmp_path / "origin.csv"
    csv.write_text("px,py,vx,vy\n0,0,0,0\n")
    return csv


def test_unconverged_state_says_what_held_it(tmp_path, capsys):
    """Cut short at 3 iterations: the console gives ν, the step against ε_tr, w_tr, the active
    rows by name, a suggestion (here more iterations), and the singular linearization at the
    centre by name; --json carries the same."""
    problem = DATA / "point2d_problem.yaml"
    args = ["solve", str(problem), "--states", str(_origin_csv(tmp_path)), "--max-iterations", "3"]
    capsys.readouterr()
    assert main([*args, "--out", str(tmp_path / "a.npz")]) == 1
    text = capsys.readouterr().out
    assert "#0 (max_iterations after 3 iterations): ν = " in text
    assert "(ε_tr 0.001), w_tr = " in text
    assert "  active: effort" in text  # ‖a‖ ≤ s, the effort slack: active wherever a ≠ 0
    assert "  try: feasible and still moving" in text and "--max-iterations 6" in text
    assert "singular linearizations: 1 row re-linearized at a moved point on 1 state (obstacle1 ×1;" in text
    assert main(["--quiet", "--json", *args, "--out", str(tmp_path / "b.npz")]) == 1
    data = json.loads(capsys.readouterr().out)
    (held,) = data["unconverged"]
    assert held["status"] == "max_iterations" and held["step"] > 1e-3 and held["nu"] < 1e-6
    assert "effort" in held["active"] and held["suggestion"].startswith("feasible and still moving")
    assert data["singular"].startswith("singular linearizations: 1 row")


def test_max_iterations_flag_is_checked_like_the_file_key(tmp_path, capsys):
    """--max-iterations 0 is refused with the words of ptr.max_iterations: 0 in the file."""
    text = (DATA / "point2d_problem.yaml").read_text().replace("cost:\n", "ptr: {max_iterations: 0}\ncost:\n", 1)
    (tmp_path / "point2d.yaml").write_text((DATA / "point2d.yaml").read_text())
    (tmp_path / "p.yaml").write_text(text)
    with pytest.raises(SpecError) as file_error:
        load_problem(tmp_path / "p.yaml")
    with pytest.raises(SystemExit) as flag_exit:
        main(["solve", str(DATA / "point2d_problem.yaml"), "--max-iterations", "0", "--out", str(tmp_path / "o.npz")])
    assert flag_exit.value.code == 2
    flag_error = capsys.readouterr().err
    words = str(file_error.value).split("ptr.max_iterations: ", 1)[1]
    assert words == "must be an integer >= 1, got 0"
    assert f"argument --max-iterations: {words}" in flag_error


def test_step_measure_is_the_paper_rules():
    """why.step_measure reproduces the stop test's own measure (gps_casadi.scp.ptr) on a run's
    records, at weights below, at and above the first iteration's, adaptive and fixed."""
    p = load_problem(DATA / "point2d_problem.yaml")
    disc, _ = problem_discretizer(p)
    for settings in (p.ptr, p.ptr.with_overrides(trust_region="fixed")):
        sub = Subproblem(p, disc.sym, settings)
        x0 = np.zeros(4)
        r = solve_ptr(
            p, disc, sub, x0, *interpolation(p, "straight-line").guess(x0), settings.with_overrides(max_iterations=4)
        )
        ctx = ptr_module._Context.of(p, disc, sub, settings)
        for rec in r.records:
            for w in (0.1, 1.0, 4.0, 100.0):
                moved = dataclasses.replace(rec, w_tr=w * settings.w_tr)
                assert why.step_measure(settings, moved.dtr, moved.w_tr) == ptr_module._step_measure(ctx, moved)
        # the default `weighted` rule: × w_tr / w_tr,0 up to 16 w_tr,0 (record 0033); fixed: Σ‖Δ‖²
        assert why.step_measure(settings, 1.0, 4.0 * settings.w_tr) == (
            4.0 if settings.trust_region == "adaptive" else 1.0
        )


def test_alternating_iterates_are_named():
    """Four iterates alternating between two costs suggest the fixed trust region; a descent does not."""
    rec = [{"cost": c} for c in (5.2807, 5.2805, 5.2807, 5.2805)]
    s = why.suggestion(ptr_settings(), "max_iterations", rec, 1e-15, 1.5e-3, (), "f")
    assert s.startswith("the iterates alternate between two points")
    rec = [{"cost": c} for c in (5.4, 5.3, 5.2, 5.1)]
    assert why.suggestion(ptr_settings(), "max_iterations", rec, 1e-15, 1.5e-3, (), "f").startswith("feasible")


def ptr_settings():
    return load_problem(DATA / "point2d_problem.yaml").ptr


@pytest.mark.parametrize("stop", ["paper", "optimal"])
def test_reference_through_an_obstacle_centre_converges(stop):
    """The quadrotor's straight line with node 13 moved exactly onto obstacle 2's centre (the
    keep-out row is 0/0 there): the row is re-linearized at a moved point, named, and PTR
    converges outside the obstacle (what docs/adding-a-model.md and problems/quadrotor_quick.yaml
    now say)."""
    p = load_problem(REPO / "problems" / "quadrotor_quick.yaml")
    disc, _ = problem_discretizer(p)
    cx, cy, R = p.model.params["obstacles"][1]
    x0 = np.array([0.0, -0.9, 1.0, 0.0, 0.0, 0.0])
    X, U = interpolation(p, "straight-line").guess(x0)
    X[13, 0:2] = [cx, cy]
    settings = p.ptr.with_overrides(stop=stop)
    r = solve_ptr(p, disc, Subproblem(p, disc.sym, settings), x0, X, U, settings)
    assert r.records[0].singular == ("keep_out[1][0] at node 13 (non-finite)",)
    assert r.converged, (r.status, r.iterations)
    assert np.min(np.linalg.norm(r.X[:, 0:2] - [cx, cy], axis=1)) >= R - 1e-6


def test_between_node_rms_inverts_the_rms_row():
    """The RMS row sqrt(m + η²) − sqrt(b² + η²), η = b/10, read back as sqrt(m) (why.py reports a
    between-node row as active only when the path reaches into the zone)."""
    from gps_casadi.dynamics.continuous import ETA_FRACTION, between_node_rms

    b = 1e-6
    eta = ETA_FRACTION * b
    for m in (0.0, 1e-14, 1e-12, 4e-12, 1e-6):
        row = np.sqrt(m + eta**2) - np.sqrt(b**2 + eta**2)
        # at m = 0 round-off stays below the threshold why.py calls touching
        assert between_node_rms(row, b) == pytest.approx(np.sqrt(m), rel=1e-6, abs=why.RMS_TOUCH * b)


def test_unconverged_report_names_the_between_node_rows(tmp_path):
    """The minimum-time point mass's first test state cycles under record 0022's trust region:
    its account names the between-node RMS row violated at the end and suggests the looser bound
    that tests/test_continuous_free_time.py shows converging every test state."""
    folder = tmp_path / "m"
    folder.mkdir()
    for name in ("point2d_mintime.yaml", "point2d_mintime_problem.yaml"):
        (folder / name).write_text((DATA / name).read_text())
    p = load_problem(folder / "point2d_mintime_problem.yaml")
    disc, _ = problem_discretizer(p)
    x0 = p.sets["test"].states[0]
    # record 0022's adaptive trust region (before record 0033's defaults, which converge this
    # state in 11 iterations): it cycles next to the circle, the case the account must explain
    ptr = p.ptr.with_overrides(
        adaptive=dataclasses.replace(
            p.ptr.adaptive, merit="multipliers", step_measure="first_weight", probe_after=0, creep_floor=1e-3
        ),
        optimal=dataclasses.replace(p.ptr.optimal, defect_tol=1e-4),
    )
    r = solve_ptr(p, disc, Subproblem(p, disc.sym, ptr), x0, *interpolation(p, "straight-line").guess(x0), ptr)
    assert not r.converged
    held = why.unconverged(p, disc, ptr, 0, r.status, r.log(), r.X, r.U, r.t_f, "f")
    assert [v.name for v in held.violated] == ["keep_out (between nodes)"]
    assert "accel_max" in [a.name for a in held.active]
    assert held.suggestion.startswith("keep_out (between nodes) is violated at node 5 (RMS incursion ")
    assert "a looser bound, continuous: 0.0001 on keep_out in the model" in held.suggestion
    s = why.suggestion(ptr, r.status, r.log(), held.nu, held.step, (), "f")
    assert s.startswith("the iterates alternate between two points")  # without the row: the cycle
