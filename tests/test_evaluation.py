"""The evaluation room: Table 2 metrics on hand-made trajectories, the Table 3 sweep on a small
problem, the fast policy rollout against policy.rollout, and `evaluate` end to end on a quick run."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from gps_casadi.evaluation import metrics as M
from gps_casadi.evaluation import sweep as S
from gps_casadi.spec.model import Group
from gps_casadi.spec.problem import load_problem
from gps_casadi.util.attitude import euler_to_quat

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "problems" / "rocket_quick.yaml"


@pytest.fixture(scope="module")
def quick():
    return load_problem(QUICK)


def _hover(p, n: int = 2):
    """n trajectories that sit at the target with mass 2, r = (0, 0, 1), T = (0, 0, 3): no violation."""
    m = p.model
    X = np.zeros((n, p.K, m.nx))
    X[:, :, m.state_index("m")] = 2.0
    X[:, :, m.state_index("rz")] = 1.0
    X[:, :, m.state_index("vz")] = -0.1
    X[:, :, m.state_index("qw")] = 1.0
    X[:, -1] = np.nan_to_num(p.final_state_target(), nan=2.0)
    U = np.zeros((n, p.K, m.nu))
    U[:, :, 2] = 3.0
    return X, U


def test_metrics_on_hand_made_trajectories(quick):
    p, m = quick, quick.model
    X, U = _hover(p)
    i = m.state_index
    # trajectory 0: final mass 1.9, misses by r (0.3, 0.4, 0), v (0, 0.2, 0), roll 2 deg, w_z 0.1 rad/U_T;
    # thrust 1.2 < T_min = 1.5 at node 3 (c = 0.2), 6.6 > T_max = 6 at node 7 (c = 0.1)
    X[0, -1, i("m")] = 1.9
    X[0, -1, i("rx")], X[0, -1, i("ry")] = 0.3, 0.4
    X[0, -1, i("vy")] = 0.2
    X[0, -1, m.quaternion_slice] = euler_to_quat(np.deg2rad(2.0), 0.0, 0.0)
    X[0, -1, i("wz")] = 0.1
    U[0, 3, 2], U[0, 7, 2] = 1.2, 6.6
    # trajectory 1: on target with mass 1.8, mass 0.95 < m_dry = 1 at node 10 (c = 0.05), the engine
    # gimballed 22 deg > 20 at node 12 (c = 0.1)
    X[1, -1, i("m")] = 1.8
    X[1, 10, i("m")] = 0.95
    U[1, 12] = 3.0 * np.array([np.sin(np.deg2rad(22.0)), 0.0, np.cos(np.deg2rad(22.0))])
    got = M.per_trajectory(p, X, U)
    assert [c.key for c in M.columns(p)] == list(got)
    np.testing.assert_allclose(got["cost"], [-1.9, -1.8], atol=1e-12)
    np.testing.assert_allclose(got["max_violation"], [0.2, 0.1], atol=1e-12)
    np.testing.assert_allclose(got["final_r"], [0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(got["final_v"], [0.2, 0.0], atol=1e-12)
    np.testing.assert_allclose(got["final_q_euler_deg"], [2.0, 0.0], atol=1e-10)
    np.testing.assert_allclose(got["final_w_deg"], [np.rad2deg(0.1), 0.0], atol=1e-12)
    names, H = M.violation_history(p, X, U)
    assert names == [v.name for v in m.violations]
    j = names.index
    np.testing.assert_allclose(H[0, 3, j("thrust_min")], 0.2, atol=1e-12)
    np.testing.assert_allclose(H[0, 7, j("thrust_max")], 0.1, atol=1e-12)
    np.testing.assert_allclose(H[1, 10, j("mass")], 0.05, atol=1e-12)
    np.testing.assert_allclose(H[1, 12, j("gimbal")], 0.1, atol=1e-12)
    assert np.isnan(H[:, -1, j("glide_slope")]).all()  # where: all_but_last
    assert np.nansum(H) == pytest.approx(0.2 + 0.1 + 0.05 + 0.1, abs=1e-12)
    s = M.summarize(got)
    assert s["final_r"] == {"mean": 0.25, "median": 0.25, "p95": pytest.approx(0.475), "max": 0.5}


def test_distribution_statistics():
    d = M.distribution(np.array([5.0, 1.0, 4.0, 2.0, 3.0]))
    assert d == {"mean": 3.0, "median": 3.0, "p95": pytest.approx(4.8), "max": 5.0}
    assert all(np.isnan(v) for v in M.distribution(np.array([])).values())


def test_columns_come_from_the_models_groups():
    """A model without groups named r, v, q, w: columns and final errors follow its own names."""
    states = (
        Group("mass", 0, ("mass",), "kg"),
        Group("pos", 1, ("x", "y"), "m"),
        Group("att", 3, ("a0", "a1", "a2", "a3"), "-", quaternion=True),
        Group("rate", 7, ("p",), "rad/s"),
    )
    xf = np.array([np.nan, 1.0, np.nan, 1.0, 0.0, 0.0, 0.0, 0.0])
    prob = SimpleNamespace(model=SimpleNamespace(states=states), final_state_target=lambda: xf.copy())
    cols = M.columns(prob)
    assert [(c.key, c.unit) for c in cols] == [
        ("cost", "-"),
        ("max_violation", "-"),
        ("final_pos", "m"),
        ("final_att_euler_deg", "deg"),
        ("final_rate_deg", "deg/s"),
    ]
    from gps_casadi.dynamics.metrics import final_errors

    X = np.zeros((1, 3, 8))
    X[0, -1] = [5.0, 3.0, 7.0, 1.0, 0.0, 0.0, 0.0, 0.5]
    e = final_errors(prob, X)
    assert ["final_" + k for k in e] == [c.key for c in cols[2:]]
    # only the fixed component of pos (x) counts: |3 - 1| = 2
    assert e["pos"][0] == pytest.approx(2.0) and e["rate_deg"][0] == pytest.approx(np.rad2deg(0.5))


def test_best_of_and_statistics_on_a_known_grid():
    its = np.array([[3, 2, 50], [1, 4, 2], [50, 50, 50]])
    ok = np.array([[True, True, False], [True, True, True], [False, False, False]])
    sw = S.SweepResult(
        [(1.0, 1.0), (1.0, 10.0), (10.0, 1.0)], its, ok, np.zeros((3, 3)), np.zeros((3, 3)), np.full((3, 3), 50)
    )
    best, success = S.best_of(sw)
    assert best.tolist() == [2, 1, -1] and success.tolist() == [True, True, False]
    st = S.iteration_stats(best, success)
    assert st == {"n": 3, "n_success": 2, "success_rate": 2 / 3, "mean": 1.5, "median": 1.5, "std": 0.5}
    assert S.confirmed_fraction(best, success) == pytest.approx(1 / 3)
    t = S.table3({"a": sw}, (1.0, 1.0))["a"]
    assert (
        t["default"]["mean"] == 2.0
        and t["default"]["n_success"] == 2
        and t["confirmed_default"] == pytest.approx(1 / 3)
    )


def test_sweep_on_a_small_problem_matches_single_ptr_runs(quick):
    """2 states x 2 x 2 weights through the serial executor; every cell equals a direct solve_ptr."""
    from gps_casadi.scp.initial import interpolation
    from gps_casadi.scp.ptr import solve_ptr
    from gps_casadi.scp.workspace import compile_problem
    from gps_casadi.util.parallel import SerialExecutor

    p = quick
    X0 = p.sets["test"].states[:2]
    init = interpolation(p, "straight-line")
    guesses = [init.guess(x) for x in X0]
    weights = [(1e3, 1.0), (1e3, 10.0), (1e4, 1.0), (1e4, 10.0)]
    sw = S.run_sweep(p, X0, guesses, weights, SerialExecutor())
    assert sw.iterations.shape == (2, 4) and sw.converged.all()
    ws = compile_problem(p)
    for i in range(2):
        for j, (w_nu, w_tr) in enumerate(weights):
            s = p.ptr.with_overrides(w_nu=w_nu, w_tr=w_tr, stop="paper")
            r = solve_ptr(p, ws.disc, ws.sub, X0[i], *guesses[i], s)
            assert r.iterations == sw.iterations[i, j]
    t = S.table3({"straight-line": sw}, (1e4, 1.0))["straight-line"]
    best = sw.iterations.min(axis=1)
    assert t["best"]["mean"] == pytest.approx(best.mean()) and t["best_iterations"] == best.tolist()
    assert t["default_iterations"] == sw.iterations[:, 2].tolist()


def test_bounded_sweep_gives_the_full_sweeps_table3(quick):
    """The bounded sweep (default pair first, later pairs cut at the state's best − 1) keeps the
    full sweep's best-of-grid iterations and its default column exactly, on states and pairs whose
    iteration counts differ (straight-line on 3 test states, w_tr from 0.1 to 100)."""
    from gps_casadi.scp.initial import interpolation
    from gps_casadi.util.parallel import SerialExecutor

    p = quick
    X0 = p.sets["test"].states[:3]
    init = interpolation(p, "straight-line")
    guesses = [init.guess(x) for x in X0]
    weights = [(1e3, 0.1), (1e4, 1.0), (1e4, 100.0), (1e5, 10.0)]
    full = S.run_sweep(p, X0, guesses, weights, SerialExecutor())
    seen: list[int] = []
    bounded = S.run_sweep(p, X0, guesses, weights, SerialExecutor(), progress=seen.append, first=1, bounded=True)
    assert len(set(full.iterations.ravel().tolist())) > 1  # the pairs really differ
    assert S.best_of(bounded)[0].tolist() == S.best_of(full)[0].tolist()
    assert bounded.iterations[:, 1].tolist() == full.iterations[:, 1].tolist()
    assert bounded.converged[:, 1].tolist() == full.converged[:, 1].tolist()
    assert (bounded.limit[:, 1] == p.ptr.max_iterations).all()
    assert sum(seen) == len(X0) * len(weights)  # the progress bar counts states left out
    # a converged bounded run is the full run; an unconverged one was cut at a limit below the best
    for i in range(3):
        for j in range(4):
            if bounded.converged[i, j]:
                assert bounded.iterations[i, j] == full.iterations[i, j]
            else:
                assert bounded.limit[i, j] < S.best_of(full)[0][i] or not full.converged[i, j]
    assert bounded.iterations.sum() < full.iterations.sum()
    t_full = S.table3({"s": full}, (1e4, 1.0))["s"]
    t_bounded = S.table3({"s": bounded}, (1e4, 1.0))["s"]
    assert t_full["best"] == t_bounded["best"] and t_full["default"] == t_bounded["default"]


@pytest.mark.parametrize("feasible", [True, False])
def test_fast_rollout_matches_policy_rollout(quick, feasible):
    """The CasADi/numpy rollout equals gps_casadi.policy.rollout: to ≤ 1e-12 where the network stays
    in the input set (near hover), and where it leaves it (a random network) to ≤ 1e-8: there the
    projection's Clarabel solves (tolerances 1e-10) turn rounding-level input differences into
    larger ones, which the dynamics grow along the trajectory (measured ≤ 8e-10)."""
    from gps_casadi.learning.deploy import deployed_projection, rollout
    from gps_casadi.learning.fastpolicy import FastPolicyInitializer, NumpyPolicy
    from gps_casadi.learning.network import Policy
    from gps_casadi.scp.workspace import problem_discretizer

    p = quick
    torch.manual_seed(1)
    pol = Policy(p.model.nx, p.model.nu, [50, 50, 50])
    x = p.sets["gps_train"].states
    rng = np.random.default_rng(0)
    u = np.array([0.0, 0.0, 3.0]) + rng.standard_normal((len(x), 3)) * (1e-3 if feasible else 0.5)
    pol.set_normalization(x, u)
    disc, _ = problem_discretizer(p)
    fast = FastPolicyInitializer(p, pol, "t", disc)
    X0 = p.sets["test"].states
    Xr, Ur = rollout(pol, p, disc, X0, deployed_projection(p))
    for i, x0 in enumerate(X0):
        Xf, Uf = fast.guess(x0)
        tol = 1e-12 if feasible else 1e-8
        np.testing.assert_allclose(Xf, Xr[i], rtol=0, atol=tol)
        np.testing.assert_allclose(Uf, Ur[i], rtol=0, atol=tol)
    raw = NumpyPolicy(pol)(Xr[0])  # the network's outputs along the deployed rollout
    assert (fast.rollout.feasibility(raw) > 1e-9).any() != feasible
    assert (fast.rollout.feasibility(Ur[0]) <= 1e-9).all()
    assert np.abs(NumpyPolicy(pol)(x) - pol(x)).max() <= 1e-12


def _tiny_problem(tmp_path: Path) -> Path:
    """The quick problem cut to seconds: 8 training states, 1 GPS iteration, 2 weight pairs (an
    overlay of problems/rocket_quick.yaml)."""
    text = f"""extends: {QUICK}
gps:
  train_set: train
  samples: 3
  train: {{steps: 300}}
  max_iterations: 1
  min_iterations: 1
  imitation: {{samples: 6, steps: 300, check_every: 100}}
evaluation:
  w_nu: [1.0e4]
  w_tr: [1.0, 1.0e1]
"""
    path = tmp_path / "tiny.yaml"
    path.write_text(text)
    return path


def _rows(path: Path) -> list[dict]:
    with open(path) as fh:
        return list(csv.DictReader(fh))


def test_run_and_evaluate_write_the_report(tmp_path):
    from gps_casadi.cli.main import main

    prob = _tiny_problem(tmp_path)
    run = tmp_path / "run"
    assert main(["--quiet", "run", str(prob), "--out", str(run), "--workers", "1"]) == 0
    assert (run / "imitation.pt").is_file() and (run / "imitation_log.jsonl").is_file()
    data = torch.load(run / "imitation.pt", weights_only=True)
    assert data["nx"] == 14 and data["kind"] == "imitation" and data["selected_step"] in (100, 200, 300)
    ev = run / "evaluation"
    p = load_problem(prob)
    keys = [c.key for c in M.columns(p)]
    for out in (ev, tmp_path / "again"):
        if out != ev:  # the verb itself, Table 2 only, into another directory
            assert main(["--quiet", "evaluate", str(run), "--tables", "2", "--workers", "1", "--out", str(out)]) == 0
        t2 = _rows(out / "table2.csv")
        assert list(t2[0]) == [
            "set",
            "policy",
            "variant",
            "metric",
            "unit",
            "mean",
            "median",
            "p95",
            "max",
            "paper_mean",
        ]
        # 2 sets x 2 policies x 2 variants (deployed, network) x the metrics
        assert len(t2) == 2 * 2 * 2 * len(keys)
        assert {r["metric"] for r in t2} == set(keys)
        assert all(np.isfinite(float(r[s])) for r in t2 for s in ("mean", "median", "p95", "max"))
        assert all(float(r["median"]) <= float(r["p95"]) <= float(r["max"]) for r in t2)
        m = json.loads((out / "metrics.json").read_text())
        assert m["sets"] == {"validation": 4, "test": 4} and m["policies"] == ["gps", "imitation"]
        assert (out / "report.md").read_text().startswith("# Evaluation of")
    t3 = _rows(ev / "table3.csv")
    assert [(r["initializer"], r["selection"]) for r in t3] == [
        (i, s) for i in ("gps", "imitation", "straight-line") for s in ("best", "default")
    ]
    for r in t3:
        assert int(r["n"]) == 4 and 0 <= int(r["n_success"]) <= 4
        assert float(r["success_rate"]) == pytest.approx(int(r["n_success"]) / 4)
    sl = next(r for r in t3 if r["initializer"] == "straight-line" and r["selection"] == "best")
    assert sl["n_success"] == "4" and 1 <= float(sl["mean"]) <= 50 and np.isfinite(float(sl["gap_mean"]))
    m = json.loads((ev / "metrics.json").read_text())
    assert len(m["table3"]["weights"]) == 2 and m["table3"]["default"] == [1e4, 1.0]
    # the first iterate at the optimum: never after the optimal stop, which follows it by its
    # patience; for every state some initializer's run reached the best optimum (its own last iterate)
    opt = m["table3"]["optimal"]
    for o in opt.values():
        assert all(r == -1 or 1 <= r <= it for r, it in zip(o["reached"], o["iterations"], strict=True))
    assert all(max(rs) >= 1 for rs in zip(*(o["reached"] for o in opt.values()), strict=True))
    assert "at the optimum (first feasible iterate within 0.001)" in (ev / "report.md").read_text()
    for f in ("trajectories_3d.png", "iterations.png", "violations.png", "learning.png"):
        assert (ev / f).stat().st_size > 10_000, f
    assert "## Table 3" in (ev / "report.md").read_text()
    # the deployed rollouts' cost against the best optimum, from the same metrics.json
    ro = m["table3"]["rollout_optimality"]
    assert set(ro) == {"gps", "imitation"}
    t2 = _rows(ev / "table2.csv")
    best = np.min([m["table3"]["optimal"][n]["cost"] for n in m["table3"]["optimal"]], axis=0)
    for pol, g in ro.items():
        J = next(
            float(r["mean"])
            for r in t2
            if (r["set"], r["policy"], r["variant"], r["metric"]) == ("test", pol, "deployed", "cost")
        )
        # the gap is over the rollouts that meet the final conditions (the hits) only
        assert g["n"] == 4 and g["n_hit"] + g["n_miss"] == 4 and g["n_within"] <= g["n_hit"]
        if g["n_hit"] == 4:
            assert g["gap_mean"] == pytest.approx(J - best.mean(), rel=1e-9, abs=1e-12)
            assert g["gap_median"] <= g["gap_max"]
        assert np.isnan(g["gap_mean"]) == (g["n_hit"] == 0)
        assert g["within_tol"] == pytest.approx(g["n_within"] / 4)
    assert "within 0.001" in (ev / "report.md").read_text()


def test_rollout_gaps_on_hand_made_costs():
    optimal = {
        "straight-line": {"cost": [-2.0, -1.0, -3.0], "converged": [True, True, False]},
        "gps": {"cost": [-2.0005, -1.0, -2.9], "converged": [True, False, True]},
    }
    hits = {"gps": np.ones(3, bool)}  # every rollout meets the final conditions
    g = S.rollout_gaps({"gps": np.array([-2.0, -0.9985, -2.9])}, hits, optimal, 1e-3, 1e-2)["gps"]
    # best optimum per state: -2.0005, -1.0 (gps did not converge there), -2.9 (straight-line did not)
    assert g["n"] == 3 and (g["n_hit"], g["n_miss"]) == (3, 0)
    np.testing.assert_allclose([g["gap_mean"], g["gap_median"], g["gap_max"]], [(5e-4 + 1.5e-3) / 3, 5e-4, 1.5e-3])
    assert g["within_tol"] == pytest.approx(2 / 3) and g["tol"] == 1e-3


def test_an_unknown_gps_train_set_is_a_spec_error(tmp_path):
    from gps_casadi.errors import SpecError

    (tmp_path / "p.yaml").write_text(f"extends: {QUICK}\ngps:\n  train_set: nowhere\n")
    with pytest.raises(SpecError) as info:
        load_problem(tmp_path / "p.yaml")
    assert "gps.train_set: no initial-state set 'nowhere'" in str(info.value)


def test_imitation_samples_at_zero_sigma_reproduce_the_solution(quick):
    """Samples around a converged PTR solution, through the model linearized there with ν̂ its own
    defect: with zero noise every sample is the solution itself."""
    from gps_casadi.learning.gps import lqr_weights
    from gps_casadi.learning.imitation import _samples_task
    from gps_casadi.scp.batch import ProblemRef
    from gps_casadi.scp.initial import interpolation
    from gps_casadi.scp.ptr import solve_ptr
    from gps_casadi.scp.workspace import compile_problem

    p = quick
    ws = compile_problem(p)
    x0 = p.sets["train"].states[0]
    r = solve_ptr(p, ws.disc, ws.sub, x0, *interpolation(p, "straight-line").guess(x0), p.ptr)
    out = _samples_task(
        {
            "problem": ProblemRef.of(p),
            "index": 0,
            "X": r.X,
            "U": r.U,
            "lqr": lqr_weights(p),
            "sigma": np.zeros(p.model.nx),
            "sigma_euler": np.zeros(3),
            "count": 7,
            "block": 3,
            "decay": 0.8,
            "seed": 0,
        }
    )
    assert out["X"].shape == (8, p.K, p.model.nx) and out["U"].shape == (8, p.K, p.model.nu)
    np.testing.assert_allclose(out["X"], np.broadcast_to(r.X, out["X"].shape), atol=1e-9)
    np.testing.assert_allclose(out["U"], np.broadcast_to(r.U, out["U"].shape), atol=1e-9)


def test_selection_objective_on_hand_made_trajectories(quick):
    from gps_casadi.learning.imitation import PENALTY, selection_objective

    p = quick
    X, U = _hover(p)
    X[0, -1, p.model.state_index("rx")] = 0.3  # final error 0.3 in state units
    U[1, 5, 2] = 1.2  # thrust_min violation 0.2
    X[:, -1, 0] = [1.9, 1.8]
    got = selection_objective(p, X, U)
    assert got["cost"] == pytest.approx(-1.85)
    assert got["final_error"] == pytest.approx(0.15) and got["max_violation"] == pytest.approx(0.1)
    assert got["objective"] == pytest.approx(-1.85 + PENALTY * (0.15 + 0.1))
