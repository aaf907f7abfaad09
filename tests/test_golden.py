"""Golden PTR iterates: the solver's answers on ten fixed states must not drift.

``tests/golden/quick_iterates.npz`` holds (X, U, iterations, status, ...) of PTR from
straight-line on ``tests/golden/states.csv`` (problem ``rocket_quick.yaml``), paper and optimal
stop, made by ``python tools/golden.py`` in the environment of ``environment.json``. Here the same
run is compared: bitwise when the environment (library versions, compiler, CPU) is the recorded
one, else to 1e-12 — a different BLAS, compiler or CPU may round differently in the last bits,
but anything above that is a change of the algorithm. Regenerate only on purpose.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gps_casadi.cli.golden import STOPS, solve_golden
from gps_casadi.util.environment import library_environment

REPO = Path(__file__).resolve().parents[1]
GOLDEN = REPO / "tests" / "golden"


@pytest.fixture(scope="module")
def golden_run(tmp_path_factory):
    """gps_casadi.cli.golden's run of the golden states (what tools/golden.py recorded)."""
    return solve_golden(
        REPO / "problems" / "rocket_quick.yaml", GOLDEN / "states.csv", tmp_path_factory.mktemp("golden")
    )


def test_golden_iterates(golden_run):
    res = golden_run
    with np.load(GOLDEN / "quick_iterates.npz") as f:
        ref = {k: f[k] for k in f.files}
    recorded = json.loads((GOLDEN / "environment.json").read_text())
    same_env = library_environment() == recorded
    for stop in STOPS:
        got = res[stop]
        for key in ("iterations", "paper_iterations", "status", "converged"):
            np.testing.assert_array_equal(got[key], ref[f"{stop}_{key}"], err_msg=f"{stop} stop: {key}")
        for key in ("X", "U", "cost"):
            if same_env:
                assert np.array_equal(got[key], ref[f"{stop}_{key}"]), f"{stop} stop: {key} not bitwise equal"
            else:
                np.testing.assert_allclose(
                    got[key], ref[f"{stop}_{key}"], rtol=0, atol=1e-12, err_msg=f"{stop} stop: {key}"
                )
    assert res["paper"]["converged"].all() and res["optimal"]["converged"].all()
