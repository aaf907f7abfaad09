"""Replay a subproblem that a failed PTR iteration saved (``*_failures/subproblem_*.json``).

Builds a fresh Clarabel solver from the saved P, q, A, b, cones and settings, solves it
verbosely, and prints the status, iterations and objective, optionally with other settings, and
which constraint rows (by name and node) are infeasible, violated or active in the replay
(``gps_casadi.scp.replay``):

    python tools/replay_subproblem.py runs/x_failures/subproblem_00012_it003.json [--set tol_feas=1e-7]
"""

from __future__ import annotations

import argparse
import sys

from gps_casadi.errors import GpsCasadiError
from gps_casadi.scp.replay import replay_saved


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file")
    ap.add_argument(
        "--set", action="append", default=[], metavar="NAME=VALUE", help="override a Clarabel setting (repeatable)"
    )
    ap.add_argument("--quiet", action="store_true", help="no Clarabel iteration log")
    args = ap.parse_args(argv)
    try:
        replay = replay_saved(args.file, args.set, verbose=not args.quiet)
    except GpsCasadiError as exc:
        print(exc, file=sys.stderr)
        return exc.exit_code
    print(replay.summary())
    if replay.diagnosis:
        print(replay.diagnosis)
    return 0


if __name__ == "__main__":
    sys.exit(main())
