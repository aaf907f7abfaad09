"""The golden PTR iterates: the run whose answers tests/test_golden.py keeps from drifting.

Ten fixed initial states of a problem (``tools/golden.py`` takes ``problems/rocket_quick.yaml``'s
8 training corners and its first 2 test states) are solved by PTR from straight-line, with the
paper's stop and with the optimal stop, through the command line (``gps-casadi solve``, one
worker), and the fields of :data:`FIELDS` are kept per stop. Going through the command line keeps
the golden run independent of the package's internal layout: the same command produced the
iterates before and after a restructuring. ``tools/golden.py`` writes the files; the test runs
:func:`solve_golden` again and compares.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..spec.problem import load_problem
from ..spec.states import write_states_csv
from .main import main

STOPS = ("paper", "optimal")
FIELDS = ("X", "U", "iterations", "paper_iterations", "status", "cost", "converged")


def write_golden_states(problem_file: Path, path: Path, test_states: int = 2) -> Path:
    """Write the CSV of the golden states, the problem's training set and its first
    ``test_states`` test states, to ``path`` (kept if it exists: the states never change)."""
    if not path.is_file():
        p = load_problem(problem_file)
        X0 = np.concatenate([p.sets["train"].states, p.sets["test"].states[:test_states]])
        path.parent.mkdir(parents=True, exist_ok=True)
        write_states_csv(path, p.model, X0)
    return path


def solve_golden(problem_file: Path, states_csv: Path, out_dir: Path) -> dict[str, dict[str, np.ndarray]]:
    """``{stop: {field: array}}``: ``gps-casadi solve PROBLEM --states CSV --stop STOP --workers 1``
    for each stop of :data:`STOPS`, its output written under ``out_dir``."""
    res = {}
    for stop in STOPS:
        out = out_dir / f"{stop}.npz"
        argv = ["--quiet", "solve", str(problem_file), "--states", str(states_csv), "--stop", stop]
        code = main([*argv, "--workers", "1", "--out", str(out)])
        if code != 0:
            raise SystemExit(f"gps-casadi solve --stop {stop} exited {code}")
        with np.load(out) as f:
            res[stop] = {k: f[k] for k in FIELDS}
    return res
