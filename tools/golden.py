"""Regenerate the golden PTR iterates of ``tests/test_golden.py`` (on purpose only).

    python tools/golden.py            # writes tests/golden/quick_iterates.npz and environment.json

Ten fixed initial states of ``problems/rocket_quick.yaml`` (its 8 training corners and the first
2 test states, written to ``tests/golden/states.csv``) are solved by PTR from straight-line, with
the paper's stop and with the optimal stop, through the CLI (``gps-casadi solve``, one worker).
The result files record (X, U, iterations, paper-rule iterations, status, cost) and the
environment they were made in: library versions, compiler, CPU. The test compares at 1e-12, and
bitwise when its environment equals the recorded one.

Going through the CLI keeps the golden run independent of the package's internal layout: the
same command produced the iterates before and after a restructuring.
"""
from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
GOLDEN = REPO / "tests" / "golden"
PROBLEM = REPO / "problems" / "rocket_quick.yaml"
STOPS = ("paper", "optimal")
FIELDS = ("X", "U", "iterations", "paper_iterations", "status", "cost", "converged")


def environment() -> dict[str, str]:
    """What decides the bits: library versions, the compiler, the CPU and the platform."""
    import casadi
    import clarabel
    import scipy

    cc = subprocess.run(["cc", "--version"], capture_output=True, text=True, check=False).stdout.splitlines()
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
            "casadi": casadi.__version__, "clarabel": clarabel.__version__,
            "compiler": cc[0] if cc else "none", "cpu": cpu, "machine": platform.machine(),
            "system": platform.system()}


def golden_states() -> Path:
    """Write (once) the CSV of the ten fixed states and return its path."""
    from gps_casadi.spec.problem import load_problem
    from gps_casadi.spec.states import write_states_csv

    path = GOLDEN / "states.csv"
    if not path.is_file():
        p = load_problem(PROBLEM)
        X0 = np.concatenate([p.sets["train"].states, p.sets["test"].states[:2]])
        GOLDEN.mkdir(parents=True, exist_ok=True)
        write_states_csv(path, p.model, X0)
    return path


def solve_all(out_dir: Path) -> dict[str, dict[str, np.ndarray]]:
    """PTR from straight-line on the golden states, per stop rule, via ``gps-casadi solve``."""
    from gps_casadi.cli.main import main

    states = golden_states()
    res = {}
    for stop in STOPS:
        out = out_dir / f"{stop}.npz"
        code = main(["--quiet", "solve", str(PROBLEM), "--states", str(states), "--stop", stop,
                     "--workers", "1", "--out", str(out)])
        if code != 0:
            raise SystemExit(f"gps-casadi solve --stop {stop} exited {code}")
        with np.load(out) as f:
            res[stop] = {k: f[k] for k in FIELDS}
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        res = solve_all(Path(tmp))
    arrays = {f"{stop}_{k}": v for stop, r in res.items() for k, v in r.items()}
    np.savez_compressed(GOLDEN / "quick_iterates.npz", **arrays)
    (GOLDEN / "environment.json").write_text(json.dumps(environment(), indent=2) + "\n")
    for stop, r in res.items():
        print(f"{stop}: converged {int(r['converged'].sum())}/{r['converged'].size}, "
              f"iterations {r['iterations'].tolist()}")
    print(f"wrote {GOLDEN / 'quick_iterates.npz'} and environment.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
