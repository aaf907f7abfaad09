"""Regenerate the golden PTR iterates of ``tests/test_golden.py`` (on purpose only).

    python tools/golden.py            # writes tests/golden/quick_iterates.npz and environment.json
    python tools/golden.py --gps      # also tests/golden/tiny_gps_policy.npz and gps_environment.json

Ten fixed states of ``problems/rocket_quick.yaml`` (its 8 training corners and the first 2 test
states, written to ``tests/golden/states.csv``) are solved by PTR from straight-line with the
paper's stop and with the optimal stop, through ``gps-casadi solve`` with one worker
(gps_casadi.cli.golden). The files record (X, U, iterations, paper-rule iterations, status, cost)
and the environment they were made in (gps_casadi.util.environment). The test compares at 1e-12,
and bitwise when its environment equals the recorded one.

With ``--gps`` it also trains ``tests/data/rocket_tiny.yaml`` (2 GPS iterations of 300 Adam
steps, one worker) and records the policy's weights, compared by ``tests/test_cli_pipeline.py``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
from common import REPO, tiny_run

from gps_casadi.cli.golden import solve_golden, write_golden_states
from gps_casadi.util.environment import library_environment

GOLDEN = REPO / "tests" / "golden"
PROBLEM = REPO / "problems" / "rocket_quick.yaml"


def train_tiny(out_dir: Path) -> dict[str, np.ndarray]:
    """The policy weights of a `run` of tests/data/rocket_tiny.yaml."""
    import torch

    run = tiny_run(out_dir)
    state = torch.load(run / "policy.pt", weights_only=True)["state_dict"]
    return {k: v.numpy() for k, v in state.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gps", action="store_true", help="also regenerate the tiny GPS policy")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        res = solve_golden(PROBLEM, write_golden_states(PROBLEM, GOLDEN / "states.csv"), Path(tmp))
        if args.gps:
            np.savez_compressed(GOLDEN / "tiny_gps_policy.npz", **train_tiny(Path(tmp)))
            env = library_environment(torch=True)
            (GOLDEN / "gps_environment.json").write_text(json.dumps(env, indent=2) + "\n")
            print(f"wrote {GOLDEN / 'tiny_gps_policy.npz'} and gps_environment.json")
    arrays = {f"{stop}_{k}": v for stop, r in res.items() for k, v in r.items()}
    np.savez_compressed(GOLDEN / "quick_iterates.npz", **arrays)
    (GOLDEN / "environment.json").write_text(json.dumps(library_environment(), indent=2) + "\n")
    for stop, r in res.items():
        print(
            f"{stop}: converged {int(r['converged'].sum())}/{r['converged'].size}, "
            f"iterations {r['iterations'].tolist()}"
        )
    print(f"wrote {GOLDEN / 'quick_iterates.npz'} and environment.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
