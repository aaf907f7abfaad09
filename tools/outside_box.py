"""States outside a problem's uniform set's box, as a CSV for ``gps-casadi evaluate --states``.

The box of a ``uniform`` initial-state set (by default ``test``: uniform inside the training
box) is widened by ``--widen`` of its width on each side of every axis; states are drawn
uniformly in the widened box and kept only when at least one coordinate lies outside the
original box. Every other column is the set's base value. So the states are at most 10 %
(``--widen 0.1``) beyond some bound, and beyond at least one.

    python tools/outside_box.py problems/rocket.yaml --out outside.csv
    gps-casadi evaluate runs/rocket --states outside.csv --out runs/rocket/outside
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from gps_casadi.spec.problem import load_problem_document
from gps_casadi.spec.sources import Sources


def box_of(problem_file: Path, set_name: str) -> tuple[dict[str, float], dict[str, tuple[float, float]]]:
    """The base state and the ``uniform`` box of the problem file's set ``set_name``."""
    data = load_problem_document(Sources.from_disk(problem_file))[0]  # an overlay's keys merged onto its base
    sets = (data or {}).get("initial_states") or {}
    spec = sets.get(set_name)
    if not isinstance(spec, dict) or not isinstance(spec.get("uniform"), dict):
        sys.exit(f"{problem_file}: initial_states.{set_name} has no uniform box (expected a 'uniform' mapping)")
    base = {str(k): float(v) for k, v in (spec.get("base") or {}).items()}
    box = {str(k): (float(v[0]), float(v[1])) for k, v in spec["uniform"].items()}
    return base, box


def outside_states(
    box: dict[str, tuple[float, float]], widen: float, count: int, seed: int
) -> tuple[list[str], np.ndarray]:
    """``count`` draws, uniform in the box widened by ``widen`` · width per side, outside the box.

    Rejection sampling: the fraction of the widened box outside the box is
    1 − Π_i 1 / (1 + 2 widen) (67 % for 6 axes at 10 %), so few rounds are needed."""
    keys = list(box)
    lo = np.array([box[k][0] for k in keys])
    hi = np.array([box[k][1] for k in keys])
    pad = widen * (hi - lo)
    rng = np.random.default_rng(seed)
    kept: list[np.ndarray] = []
    n = 0
    while n < count:
        draws = rng.uniform(lo - pad, hi + pad, size=(4 * count, len(keys)))
        out = draws[np.any((draws < lo) | (draws > hi), axis=1)]
        kept.append(out)
        n += len(out)
    return keys, np.concatenate(kept)[:count]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("problem", type=Path)
    ap.add_argument("--set", default="test", help="the uniform set whose box is widened (default: test)")
    ap.add_argument("--widen", type=float, default=0.1, help="fraction of each axis' width added per side")
    ap.add_argument("--count", type=int, default=100)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    if not args.widen > 0:
        sys.exit(f"--widen must be > 0, got {args.widen}")
    base, box = box_of(args.problem, args.set)
    keys, draws = outside_states(box, args.widen, args.count, args.seed)
    columns = [k for k in base if k not in box] + keys
    with open(args.out, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for d in draws:
            row = {**base, **dict(zip(keys, d, strict=True))}
            w.writerow([repr(float(row[c])) for c in columns])
    print(
        f"{args.out}: {len(draws)} states outside the {args.set} box of {args.problem}, at most {args.widen:g} beyond"
    )


if __name__ == "__main__":
    main()
