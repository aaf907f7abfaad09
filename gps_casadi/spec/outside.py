"""States outside a problem's uniform box: how a policy does beyond the box it was trained in.

The box of a ``uniform`` initial-state set (the rocket's ``test`` set: uniform inside the
training box) is widened by ``widen`` of its width on each side of every axis; states are drawn
uniformly in the widened box and kept only when at least one coordinate lies outside the
original box. Every other column is the set's base value. So the states are at most ``widen``
beyond some bound, and beyond at least one. They are written as a state-set CSV for
``gps-casadi evaluate --states`` (``python tools/outside_box.py``).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..errors import InputError
from .problem import load_problem_document
from .sources import Sources

Box = dict[str, tuple[float, float]]


def uniform_box(problem_file: Path, set_name: str) -> tuple[dict[str, float], Box]:
    """The base state and the ``uniform`` box of the set ``set_name`` of the problem file (as
    written in it, before the sets are drawn; an overlay's keys merged onto its base)."""
    data = load_problem_document(Sources.from_disk(Path(problem_file)))[0]
    sets = (data or {}).get("initial_states") or {}
    spec = sets.get(set_name)
    if not isinstance(spec, dict) or not isinstance(spec.get("uniform"), dict):
        raise InputError(f"{problem_file}: initial_states.{set_name} has no uniform box (expected a 'uniform' mapping)")
    base = {str(k): float(v) for k, v in (spec.get("base") or {}).items()}
    box = {str(k): (float(v[0]), float(v[1])) for k, v in spec["uniform"].items()}
    return base, box


def outside_states(box: Box, widen: float, count: int, seed: int) -> tuple[list[str], np.ndarray]:
    """``count`` draws, uniform in the box widened by ``widen`` · width per side, outside the box.

    Rejection sampling: the fraction of the widened box outside the box is
    1 − Π_i 1 / (1 + 2 widen) (67 % for 6 axes at 10 %), so few rounds are needed."""
    if not widen > 0:
        raise InputError(f"--widen must be > 0, got {widen}")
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


def write_outside_csv(
    problem_file: Path, out: Path, set_name: str = "test", widen: float = 0.1, count: int = 100, seed: int = 7
) -> int:
    """Write :func:`outside_states` of the set's box, completed by its base, as a state-set CSV
    (the base's other columns first, then the box's); returns the number of states."""
    base, box = uniform_box(problem_file, set_name)
    keys, draws = outside_states(box, widen, count, seed)
    columns = [k for k in base if k not in box] + keys
    with open(out, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for d in draws:
            row = {**base, **dict(zip(keys, d, strict=True))}
            w.writerow([repr(float(row[c])) for c in columns])
    return len(draws)
