"""The evaluation's claims about deployed rollouts and PTR successes, on constructed data: a
rollout that misses the final conditions is a miss, whatever its cost; the gap to the optimum is
measured over the rollouts that meet them; the report states the iteration limit actually used."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gps_casadi.evaluation import metrics as M
from gps_casadi.evaluation import report
from gps_casadi.evaluation import sweep as S
from gps_casadi.spec.problem import load_problem

REPO = Path(__file__).resolve().parents[1]
POINT = REPO / "tests" / "data" / "point2d_problem.yaml"  # final (px, py, vx, vy) = (5, 5, 0, 0)


@pytest.fixture(scope="module")
def point():
    return load_problem(POINT)


def _landed(p, n: int) -> np.ndarray:
    """n trajectories (n, K, nx) that end exactly on the final conditions."""
    X = np.zeros((n, p.K, p.model.nx))
    X[:, -1] = np.nan_to_num(p.final_state_target())
    return X


def test_state_scales_are_the_auto_magnitudes(point):
    """The yardstick of a hit: positions to 5 m (the final condition), so a 1 % tolerance is 5 cm."""
    S_x = M.state_scales(point)
    tol = M.final_tolerances(point, S_x, 1e-2)
    m = point.model
    assert S_x[m.state_index("px")] == pytest.approx(5.0)
    assert tol[m.state_index("px")] == pytest.approx(0.05) and tol[m.state_index("py")] == pytest.approx(0.05)
    assert M.group_tolerances(point, tol)["p"] == pytest.approx(0.05)


def test_a_rollout_meets_the_final_conditions_only_within_the_tolerance(point):
    m = point.model
    tol = M.final_tolerances(point, M.state_scales(point), 1e-2)
    X = _landed(point, 4)
    px, vy = m.state_index("px"), m.state_index("vy")
    X[1, -1, px] += 0.9 * tol[px]  # inside the tolerance
    X[2, -1, px] -= 1.1 * tol[px]  # just outside, on one component
    X[3, -1, vy] += 1.1 * tol[vy]
    assert M.meets_final(point, X, tol).tolist() == [True, True, False, False]


def test_the_misses_are_counted_by_component(point):
    """final_misses names the fixed final components and marks each one a rollout misses;
    meets_final is no miss in its row; rollout_gaps counts the misses by component over the
    states with an optimum, and the report prints them beside the misses."""
    m = point.model
    tol = M.final_tolerances(point, M.state_scales(point), 1e-2)
    X = _landed(point, 4)
    px, vy = m.state_index("px"), m.state_index("vy")
    X[1, -1, px] += 1.1 * tol[px]
    X[2, -1, px] -= 1.1 * tol[px]
    X[2, -1, vy] += 1.1 * tol[vy]
    X[3, -1, vy] -= 1.1 * tol[vy]
    names, missed = M.final_misses(point, X, tol)
    fixed = ~np.isnan(point.final_state_target())
    assert names == [n for n, f in zip(m.state_names, fixed, strict=True) if f]
    assert missed[:, names.index("px")].tolist() == [False, True, True, False]
    assert missed[:, names.index("vy")].tolist() == [False, False, True, True]
    assert M.meets_final(point, X, tol).tolist() == (~missed.any(axis=1)).tolist() == [True, False, False, False]
    optimal = {"straight-line": {"cost": [1.0, 1.0, float("nan"), 1.0], "converged": [True, True, False, True]}}
    hits = {"gps": ~missed.any(axis=1)}
    g = S.rollout_gaps({"gps": np.ones(4)}, hits, optimal, 1e-3, 1e-2, {"gps": (names, missed)})["gps"]
    assert g["misses_by_component"] == {"px": 1, "vy": 1}  # state 2 (both) has no optimum
    result = _table3_result(50)
    result["table3"]["rollout_optimality"]["gps"]["misses_by_component"] = {"px": 1, "vy": 1}
    row = next(line for line in report.markdown(point, result, []).splitlines() if line.startswith("| gps | 2 |"))
    assert "| 1 (px 1, vy 1) |" in row


def test_a_miss_cheaper_than_the_optimum_is_no_success():
    """The cart-pole case: rollouts that never reach the target end cheaper than the optimum
    (negative gaps); they count as misses, not as within the tolerance, and leave the gap alone."""
    optimal = {"straight-line": {"cost": [1.0, 1.0, 1.0, 1.0], "converged": [True, True, True, True]}}
    costs = {"gps": np.array([1.0005, 0.2, 0.1, 1.5])}  # 2 and 3 spend less than the optimum ...
    hits = {"gps": np.array([True, False, False, True])}  # ... because they miss the target
    g = S.rollout_gaps(costs, hits, optimal, 1e-3, 1e-2)["gps"]
    assert (g["n"], g["n_hit"], g["n_miss"], g["n_within"]) == (4, 2, 2, 1)
    assert g["within_tol"] == pytest.approx(0.25)  # counting the misses' negative gaps gave 75 %
    np.testing.assert_allclose([g["gap_mean"], g["gap_max"]], [(5e-4 + 0.5) / 2, 0.5])
    assert g["gap_median"] >= 0.0 and g["final_tol"] == 1e-2


def test_every_rollout_missing_leaves_no_gap():
    optimal = {"straight-line": {"cost": [1.0, 1.0], "converged": [True, True]}}
    g = S.rollout_gaps({"gps": np.array([0.0, 0.0])}, {"gps": np.zeros(2, bool)}, optimal, 1e-3, 1e-2)["gps"]
    assert (g["n_hit"], g["n_miss"], g["within_tol"]) == (0, 2, 0.0) and np.isnan(g["gap_mean"])


def _table3_result(limit: int) -> dict:
    """A result dict as evaluate_run makes it, from constructed sweeps: 2 states, 1 pair."""
    its = np.array([[3], [60]])
    ok = np.array([[True], [True]])
    cost = np.array([[1.0], [1.0]])
    sw = S.SweepResult([(1e4, 1.0)], its, ok, cost, np.zeros((2, 1)), np.full((2, 1), limit))
    sweeps = {"gps": sw, "straight-line": sw}
    table = S.table3(sweeps, (1e4, 1.0))
    optimal = {
        n: {"converged": [True, True], "iterations": [5, 70], "cost": [1.0, 1.0], "seconds": [0.1, 0.2]} for n in sweeps
    }
    ro = S.rollout_gaps({"gps": np.array([0.5, 1.0])}, {"gps": np.array([False, True])}, optimal, 1e-3, 1e-2)
    return {
        "run_dir": "run",
        "problem": "p.yaml",
        "model": "point2d",
        "sets": {"test": 2},
        "table3": {
            "per_initializer": table,
            "weights": [(1e4, 1.0)],
            "default": [1e4, 1.0],
            "optimality": S.optimality_gaps(table, optimal),
            "rollout_optimality": ro,
            "final_tolerances": {"p": 0.05, "v": 0.01},
            "max_iterations": limit,
            "optimal_max_iterations": 300,
        },
    }


def test_the_report_states_the_limit_used_and_the_misses(point):
    text = report.markdown(point, _table3_result(200), [])
    assert "success = the paper's stop within 200 iterations" in text and "within 50 iterations" not in text
    assert "at most 300 iterations" in text
    row = next(line for line in text.splitlines() if line.startswith("| gps | 2 |"))
    # 1 of 2 meets the final conditions, 1 miss, and the miss's negative gap is not a success
    assert row == "| gps | 2 | 1/2 | 1 | 0.00e+00 / 0.00e+00 / 0.00e+00 | 1/2 (50%) |"
    assert "within 0.01 of its state's magnitude S_x (so within p 0.05, v 0.01" in text


def _record(it: int, cost: float, vc: float = 0.0, defect: float = 1e-7, accepted: bool = True) -> dict:
    return {"iteration": it, "cost": cost, "vc": vc, "vb": 0.0, "max_defect_scaled": defect, "accepted": accepted}


def test_reached_iteration_is_the_first_feasible_iterate_within_the_gap():
    """Iteration 1 is infeasible (ν), 2 outran the dynamics, 3 was rejected by the ratio test,
    4 is 2e-3 short: the first iterate at the optimum (within 1e-3, feasible) is 5, though the
    optimal stop's patience goes on to 10."""
    recs = [
        _record(1, 0.0, vc=1e-3),
        _record(2, 1.0, defect=1e-3),
        _record(3, 1.0, accepted=False),
        _record(4, 1.002),
        *[_record(i, 1.0005) for i in range(5, 11)],
    ]
    assert S.reached_iteration(recs, 1.0, 1e-3, 1e-6, 3e-6) == 5
    assert S.reached_iteration(recs, 1.0, 1e-4, 1e-6, 3e-6) == -1  # never within 1e-4
    assert S.reached_iteration(recs, float("inf"), 1e-3, 1e-6, 3e-6) == -1  # no optimum to reach


def test_the_report_shows_the_iterations_to_the_optimum_beside_the_stop(point):
    result = _table3_result(50)
    optimal = {
        n: {
            "converged": [True, True],
            "iterations": [8, 12],
            "cost": [1.0, 1.0],
            "seconds": [0.1, 0.2],
            "reached": [2, -1],
            "reached_gap_tol": 1e-3,
        }
        for n in ("gps", "straight-line")
    }
    opt = S.optimality_gaps(result["table3"]["per_initializer"], optimal)["gps"]
    assert (opt["n_reached"], opt["reached_mean"], opt["iterations_mean"]) == (1, 2.0, 10.0)
    result["table3"]["optimality"] = S.optimality_gaps(result["table3"]["per_initializer"], optimal)
    text = report.markdown(point, result, [])
    assert "at the optimum (first feasible iterate within 0.001), mean / median |" in text
    row = next(line for line in text.splitlines() if line.startswith("| gps | 2/2 |"))
    assert row.startswith("| gps | 2/2 | 10.0 / 10.0 | 2.0 / 2.0 (1/2) |")
    # a metrics.json of before: no such column
    assert "at the optimum" not in report.markdown(point, _table3_result(50), [])
