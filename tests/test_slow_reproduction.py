"""Full-size reproduction runs of the paper's experiment (``python -m pytest -m slow``).

These take minutes to tens of minutes on 2 cores; the default suite skips them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gps_casadi.cli.main import main
from gps_casadi.formats.trajectories import load_trajectories
from gps_casadi.scp.batch import solve_batch
from gps_casadi.scp.initial import interpolation
from gps_casadi.spec.problem import load_problem
from gps_casadi.util.parallel import make_executor

REPO = Path(__file__).resolve().parents[1]
ROCKET = REPO / "problems" / "rocket_paper.yaml"  # the paper's settings: Tables 2 and 3

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("w_tr", [0.1, 1.0, 10.0])
def test_straight_line_ptr_on_the_full_grid(w_tr):
    """The paper converged on 707 of 729; we require at least that many, in <= 6 iterations on average."""
    p = load_problem(ROCKET)
    X0 = p.sets["train"].states
    init = interpolation(p, "straight-line")
    ex = make_executor(0)
    try:
        r = solve_batch(p, X0, [init.guess(x) for x in X0], p.ptr.with_overrides(w_tr=w_tr), ex)
    finally:
        ex.close()
    assert r.converged.sum() >= 707
    assert r.iterations[r.converged].mean() <= 6.0
    assert 1.84 < -r.cost[r.converged].mean() < 1.87


def test_full_gps_run_reproduces_the_paper(tmp_path):
    """GPS at N = 729, S = 20; rollouts checked by solve_ivp; PTR from the policy in ~2 iterations.

    Measured with the committed problem (README): validation max c 0.0001 with the input
    projection (0.0031 for the network alone), |dr_f| 0.0049. The paper's 0.0031 is required; the
    |dr_f| bound leaves room for the iteration-to-iteration spread of the plateau (0.0049-0.0055)."""
    run = tmp_path / "run"
    assert main(["--quiet", "run", str(ROCKET), "--out", str(run)]) == 0
    m = json.loads((run / "metrics.json").read_text())
    val = m["validation_ivp"]
    assert val["max_violation"] <= 0.003
    assert m["validation_ivp_network"]["max_violation"] <= 0.005
    assert val["final_r"] <= 0.006
    out = tmp_path / "warm.npz"
    assert main(["--quiet", "solve", str(ROCKET), "--set", "test", "--init", str(run), "--out", str(out)]) == 0
    d = load_trajectories(out)
    assert d["converged"].all()
    assert np.mean(d["iterations"]) <= 2.5
