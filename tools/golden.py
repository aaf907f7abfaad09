"""Regenerate the golden PTR iterates of ``tests/test_golden.py`` (on purpose only).

    python tools/golden.py            # writes tests/golden/quick_iterates.npz and environment.json
    python tools/golden.py --gps      # also tests/golden/tiny_gps_policy.npz and gps_environment.json

Ten fixed initial states of ``problems/rocket_quick.yaml`` (its 8 training corners and the first
2 test states, written to ``tests/golden/states.csv``) are solved by PTR from straight-line, with
the paper's stop and with the optimal stop, through the CLI (``gps-casadi solve``, one worker).
The result files record (X, U, iterations, paper-rule iterations, status, cost) and the
environment they were made in: library versions, compiler, CPU. The test compares at 1e-12, and
bitwise when its environment equals the recorded one.

With ``--gps`` it also trains ``tests/data/rocket_tiny.yaml`` (2 GPS iterations of 300 Adam
steps, one worker) and records the policy's weights, compared by ``tests/test_cli_pipeline.py``.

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
    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "casadi": casadi.__version__,
        "clarabel": clarabel.__version__,
        "compiler": cc[0] if cc else "none",
        "cpu": cpu,
        "machine": platform.machine(),
        "system": platform.system(),
    }


def gps_environment() -> dict[str, str]:
    """The environment of the GPS golden file: the PTR one and torch's version."""
    import torch

    return {**environment(), "torch": torch.__version__}


def train_tiny(out_dir: Path) -> dict[str, np.ndarray]:
    """The policy weights of a `run` of tests/data/rocket_tiny.yaml."""
    import torch
    from tiny import tiny_run

    run = tiny_run(out_dir)
    state = torch.load(run / "policy.pt", weights_only=True)["state_dict"]
    return {k: v.numpy() for k, v in state.items()}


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
        code = main(
            [
                "--quiet",
                "solve",
                str(PROBLEM),
                "--states",
                str(states),
                "--stop",
                stop,
                "--workers",
                "1",
                "--out",
                str(out),
            ]
        )
        if code != 0:
            raise SystemExit(f"gps-casadi solve --stop {stop} exited {code}")
        with np.load(out) as f:
            res[stop] = {k: f[k] for k in FIELDS}
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gps", action="store_true", help="also regenerate the tiny GPS policy")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        res = solve_all(Path(tmp))
        if args.gps:
            np.savez_compressed(GOLDEN / "tiny_gps_policy.npz", **train_tiny(Path(tmp)))
            (GOLDEN / "gps_environment.json").write_text(json.dumps(gps_environment(), indent=2) + "\n")
            print(f"wrote {GOLDEN / 'tiny_gps_policy.npz'} and gps_environment.json")
    arrays = {f"{stop}_{k}": v for stop, r in res.items() for k, v in r.items()}
    np.savez_compressed(GOLDEN / "quick_iterates.npz", **arrays)
    (GOLDEN / "environment.json").write_text(json.dumps(environment(), indent=2) + "\n")
    for stop, r in res.items():
        print(
            f"{stop}: converged {int(r['converged'].sum())}/{r['converged'].size}, "
            f"iterations {r['iterations'].tolist()}"
        )
    print(f"wrote {GOLDEN / 'quick_iterates.npz'} and environment.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
