"""States outside a problem's uniform set's box, as a CSV for ``gps-casadi evaluate --states``.

The box of a ``uniform`` initial-state set (by default ``test``: uniform inside the training
box) is widened by ``--widen`` of its width on each side of every axis; states are drawn
uniformly in the widened box and kept only when at least one coordinate lies outside the
original box (gps_casadi.spec.outside). Every other column is the set's base value.

    python tools/outside_box.py problems/rocket.yaml --out outside.csv
    gps-casadi evaluate runs/rocket --states outside.csv --out runs/rocket/outside
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gps_casadi.errors import GpsCasadiError
from gps_casadi.spec.outside import write_outside_csv


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("problem", type=Path)
    ap.add_argument("--set", default="test", help="the uniform set whose box is widened (default: test)")
    ap.add_argument("--widen", type=float, default=0.1, help="fraction of each axis' width added per side")
    ap.add_argument("--count", type=int, default=100)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    try:
        n = write_outside_csv(args.problem, args.out, args.set, args.widen, args.count, args.seed)
    except GpsCasadiError as exc:
        print(exc, file=sys.stderr)
        return exc.exit_code
    print(f"{args.out}: {n} states outside the {args.set} box of {args.problem}, at most {args.widen:g} beyond")
    return 0


if __name__ == "__main__":
    sys.exit(main())
