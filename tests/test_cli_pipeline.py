"""End to end through the CLI on the quick problem: solve, run, rollout, solve --init RUN_DIR."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from gps_casadi.cli import main
from gps_casadi.spec import load_problem
from gps_casadi.states import write_states_csv
from gps_casadi.trajectories import load_trajectories

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "problems" / "rocket_quick.yaml"


def test_solve_writes_the_npz_format(tmp_path, capsys):
    out = tmp_path / "sol.npz"
    assert main(["solve", str(QUICK), "--limit", "3", "--workers", "1", "--out", str(out)]) == 0
    p = load_problem(QUICK)
    d = load_trajectories(out, p)
    assert d["X"].shape == (3, p.K, 14) and d["U"].shape == (3, p.K, 3)
    assert d["converged"].all() and (d["iterations"] >= 2).all()
    assert list(d["state_names"]) == p.model.state_names
    np.testing.assert_allclose(d["t"], np.linspace(0, p.t_f, p.K))
    text = capsys.readouterr().out
    assert "3/3" in text
    log = [json.loads(line) for line in (tmp_path / "sol.jsonl").read_text().splitlines()]
    assert {"cost", "J_vc", "J_tr", "max_defect", "status", "ipm_iterations", "t_solve"} <= set(log[0])


def test_solve_reads_a_csv_with_euler_columns(tmp_path):
    p = load_problem(QUICK)
    csv = tmp_path / "s.csv"
    write_states_csv(csv, p.model, p.sets["test"].states[:2], euler=True)
    out = tmp_path / "s.npz"
    assert main(["solve", str(QUICK), "--states", str(csv), "--workers", "1", "--stop", "paper", "--out", str(out)]) == 0
    d = load_trajectories(out, p)
    np.testing.assert_allclose(d["X"][:, 0], p.sets["test"].states[:2], atol=1e-12)


def _small_quick(tmp_path) -> Path:
    """rocket_quick.yaml with the small GPS settings it had before training on the 3^6 grid (and 3
    instead of 18 weight pairs in the evaluation that ends `run`)."""
    text = QUICK.read_text().replace("model: ../models/rocket6dof.yaml", f"model: {REPO / 'models' / 'rocket6dof.yaml'}")
    for a, b in (("train_set: gps_train", "train_set: train"), ("samples: 20 ", "samples: 5 "),
                 ("steps: 6000,", "steps: 1500,"), ("max_iterations: 6\n", "max_iterations: 3\n"),
                 ("min_iterations: 6", "min_iterations: 2"), ("steps: 10000, check_every", "steps: 1000, check_every"),
                 ("w_tr: [1.0e-2, 1.0e-1, 1.0, 1.0e1, 1.0e2, 1.0e3]", "w_tr: [1.0]")):
        assert a in text, a
        text = text.replace(a, b)
    (tmp_path / "quick_small.yaml").write_text(text)
    return tmp_path / "quick_small.yaml"


def test_run_rollout_and_policy_init(tmp_path, capsys):
    run = tmp_path / "run"
    QUICK = _small_quick(tmp_path)
    assert main(["--quiet", "run", str(QUICK), "--out", str(run), "--workers", "1"]) == 0
    for f in ("config.yaml", "policy.pt", "metrics.json", "log.jsonl", "datasets.npz"):
        assert (run / f).is_file(), f
    assert list((run / "checkpoints").glob("iter_*.pt"))
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["gps_iterations"] >= 2
    assert set(metrics["validation_ivp"]) >= {"cost", "max_violation", "final_r", "final_v"}
    torch.load(run / "policy.pt", weights_only=True)
    # a second run into the same directory without --resume is refused, nothing overwritten
    assert main(["--quiet", "run", str(QUICK), "--out", str(run)]) == 2
    p = load_problem(QUICK)
    csv = tmp_path / "v.csv"
    write_states_csv(csv, p.model, p.sets["validation"].states)
    assert main(["rollout", str(run), "--states", str(csv), "--out", str(tmp_path / "r.npz")]) == 0
    r = load_trajectories(tmp_path / "r.npz", p)
    assert np.all(np.isfinite(r["X"])) and r["X"].shape[0] == len(p.sets["validation"].states)
    out = tmp_path / "warm.npz"
    assert main(["solve", str(QUICK), "--set", "test", "--init", str(run), "--workers", "1", "--out", str(out)]) == 0
    w = load_trajectories(out, p)
    assert w["converged"].any()
