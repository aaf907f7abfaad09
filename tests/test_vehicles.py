"""The three example vehicles (models/ + problems/*_quick.yaml) through the CLI: `run` (a tiny
GPS), then `solve` of the test set from straight-line and from the trained policy. Converged
solutions pass the solve_ivp node check, and the policy start needs fewer PTR iterations."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gps_casadi.cli.main import main
from gps_casadi.dynamics.verify import node_defects
from gps_casadi.formats.trajectories import load_trajectories
from gps_casadi.spec.problem import load_problem

REPO = Path(__file__).resolve().parents[1]
VEHICLES = ["lander_quick", "quadrotor_quick", "rover_mintime_quick"]


@pytest.mark.parametrize("name", VEHICLES)
def test_vehicle_quick_pipeline(tmp_path, name):
    problem_file = REPO / "problems" / f"{name}.yaml"
    p = load_problem(problem_file)
    run = tmp_path / "run"
    assert main(["--quiet", "run", str(problem_file), "--out", str(run), "--workers", "1"]) == 0
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["gps_iterations"] == 2 and np.isfinite(metrics["test_ivp"]["cost"])
    if p.free_t_f is not None:  # the policy predicts the time: rollouts on its own horizon
        assert p.free_t_f.min <= metrics["test_ivp"]["t_f"] <= p.free_t_f.max
        _check_free_time_imitation(p, run)
    iterations = {}
    for init in ("straight-line", str(run)):
        out = tmp_path / f"{Path(init).name}.npz"
        assert (
            main(
                [
                    "--quiet",
                    "solve",
                    str(problem_file),
                    "--set",
                    "test",
                    "--workers",
                    "1",
                    "--init",
                    init,
                    "--out",
                    str(out),
                ]
            )
            == 0
        )
        d = load_trajectories(out, p)
        assert d["converged"].all(), (init, d["status"])
        for i in range(len(d["X"])):
            t_f = float(d["t_f"][i]) if "t_f" in d else None
            assert node_defects(p, d["X"][i], d["U"][i], t_f=t_f).max() <= 1e-5
        iterations[init] = d["iterations"].mean()
    assert iterations[str(run)] < iterations["straight-line"], iterations


def _check_free_time_imitation(p, run: Path) -> None:
    """The imitation baseline with a free final time: trained by `run` with a time head fitted to
    the training solutions' t_f, its solve_ivp rollouts on horizons within [min, max], and its rows
    in `evaluate`'s Table 2 and Table 3."""
    from gps_casadi.learning.network import load_policy

    imitation, _ = load_policy(run / "imitation.pt", p.model.nx, p.model.nu)
    assert imitation.time_head is not None
    with np.load(run / "datasets.npz") as f:
        T_train = f["train_ptr_T"]
        assert T_train.shape == (len(f["train"]),) and np.all((p.free_t_f.min <= T_train) & (T_train <= p.free_t_f.max))
        # the head reproduces the solutions' times on the training states (ridge: not exactly)
        np.testing.assert_allclose(imitation.time_head(f["train"]), T_train, rtol=0.05)
    ev = json.loads((run / "evaluation" / "metrics.json").read_text())
    assert "imitation" in ev["policies"]
    for name in ("validation", "test"):
        t_f = ev["table2"][name]["imitation"]["deployed"]["t_f"]
        assert p.free_t_f.min <= t_f["mean"] <= t_f["max"] <= p.free_t_f.max, t_f
        gps = ev["table2"][name]["gps"]["deployed"]["t_f"]
        assert p.free_t_f.min <= gps["mean"] <= gps["max"] <= p.free_t_f.max, gps
    row = ev["table3"]["per_initializer"]["imitation"]
    assert row["best"]["n"] == len(ev["table3"]["per_initializer"]["straight-line"]["best_iterations"])
    assert row["default"]["n_success"] > 0
