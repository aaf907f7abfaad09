"""Initial-state sets: grids, seeded uniform samples, and the state-set CSV of docs/formats.md.

A CSV has a header row of model state names (any order, all states present); for a model with a
quaternion group, the columns ``roll_deg, pitch_deg, yaw_deg`` may replace the four quaternion
columns (converted with the convention of :mod:`gps_casadi.util.attitude`).
"""

from __future__ import annotations

import csv
import io
import itertools
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..util.attitude import euler_to_quat, quat_to_euler
from ..util.files import limit, over_limit, read_text
from .model import DEFAULT_ENVELOPE, Model

EULER = ("roll_deg", "pitch_deg", "yaw_deg")


def _rows_to_states(model: Model, rows: Sequence[Mapping[str, float]]) -> np.ndarray:
    """Turn column dicts (state names and/or roll/pitch/yaw in degrees) into (n, nx) states."""
    names = model.state_names
    qs = model.quaternion_slice
    out = np.zeros((len(rows), model.nx))
    for i, row in enumerate(rows):
        for j, n in enumerate(names):
            out[i, j] = float(row.get(n, 0.0))
        if qs is not None and any(e in row for e in EULER):
            ang = np.deg2rad([float(row.get(e, 0.0)) for e in EULER])
            out[i, qs] = euler_to_quat(*ang)
    return out


def grid_states(model: Model, base: Mapping[str, float], axes: Mapping[str, list[float]]) -> np.ndarray:
    """The Cartesian product of ``axes`` on top of ``base`` (first axis varies slowest)."""
    keys = list(axes)
    rows = [{**base, **dict(zip(keys, combo, strict=False))} for combo in itertools.product(*(axes[k] for k in keys))]
    return _rows_to_states(model, rows)


def uniform_states(
    model: Model, base: Mapping[str, float], box: Mapping[str, list[float]], count: int, seed: int
) -> np.ndarray:
    """``count`` states drawn uniformly in ``box`` with ``numpy.random.default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    keys = list(box)
    lo = np.array([box[k][0] for k in keys], dtype=float)
    hi = np.array([box[k][1] for k in keys], dtype=float)
    draws = rng.uniform(lo, hi, size=(count, len(keys)))
    rows = [{**base, **dict(zip(keys, d, strict=False))} for d in draws]
    return _rows_to_states(model, rows)


def read_states_csv(path: str | Path, model: Model) -> np.ndarray:
    """Read a state-set CSV given on the command line (a regular file within the text limit, at
    most ``limit("states")`` rows); errors name the file, line and column."""
    return parse_states_csv(read_text(path, "text"), str(path), model, max_rows=limit("states"))


# A problem's own sets are bounded by the schema (initial_states.<set>.count <= 100,000).
SET_ROWS = 100_000


def parse_states_csv(text: str, path: str, model: Model, max_rows: int | None = None) -> np.ndarray:
    """States from the text of a state-set CSV named ``path`` in errors: finite numbers inside
    the model's envelope (:meth:`Model.state_envelope`), at most ``max_rows`` of them (default
    :data:`SET_ROWS`, a problem's own set)."""
    cap = SET_ROWS if max_rows is None else max_rows
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise InputError(f"{path}:1: empty file; expected a header row of state names") from None
    names = model.state_names
    qs = model.quaternion_slice
    qnames = set(names[qs]) if qs is not None else set()
    allowed = set(names) | (set(EULER) if qs is not None else set())
    unknown = [h for h in header if h not in allowed]
    if unknown:
        raise InputError(
            f"{path}:1: unknown column(s) {', '.join(unknown)}; expected the state names "
            f"{', '.join(names)}" + (" (roll_deg, pitch_deg, yaw_deg may replace the quaternion)" if qs else "")
        )
    if len(set(header)) != len(header):
        raise InputError(f"{path}:1: duplicate column names in header {header}")
    has_euler = any(h in EULER for h in header)
    if has_euler and qnames & set(header):
        raise InputError(f"{path}:1: give either the quaternion columns or roll/pitch/yaw, not both")
    need = set(names) - (qnames if has_euler else set())
    missing = [n for n in names if n in need and n not in header]
    # the attitude comes whole, like every other column: roll, pitch and yaw all, or none
    missing += [e for e in EULER if has_euler and e not in header]
    if missing:
        raise InputError(f"{path}:1: missing column(s) {', '.join(missing)}")
    rows: list[dict[str, float]] = []
    linenos = []
    ranges = column_ranges(model, header)
    for rec in reader:
        lineno = reader.line_num
        if not rec or all(not c.strip() for c in rec):
            continue
        if len(rows) == cap:
            words = over_limit("states", len(rows) + 1) if max_rows is not None else f"more than {cap:,} states"
            raise InputError(f"{path}:{lineno}: {words}")
        if len(rec) != len(header):
            raise InputError(f"{path}:{lineno}: expected {len(header)} values, got {len(rec)}")
        try:
            vals = [float(c) for c in rec]
        except ValueError:
            bad = next(c for c in rec if not _is_float(c))
            raise InputError(f"{path}:{lineno}: not a number: {bad!r}") from None
        if not np.all(np.isfinite(vals)):
            raise InputError(f"{path}:{lineno}: non-finite value in {rec}")
        _check_envelope(ranges, header, vals, path, lineno)
        rows.append(dict(zip(header, vals, strict=False)))
        linenos.append(lineno)
    if not rows:
        raise InputError(f"{path}: no states after the header")
    X = _rows_to_states(model, rows)
    if qs is not None:
        nrm = np.linalg.norm(X[:, qs], axis=1)
        off = np.flatnonzero(np.abs(nrm - 1) > 1e-6)
        if off.size:
            raise InputError(f"{path}:{linenos[off[0]]}: quaternion norm must be 1, got {nrm[off[0]]:.6g}")
    return X


def column_ranges(model: Model, header: Sequence[str]) -> list[tuple[float, float]]:
    """The envelope [lo, hi] of every column of a state CSV (Euler angles: ±DEFAULT_ENVELOPE
    degrees, the quaternion they become is checked by its norm)."""
    env = model.state_envelope()
    index = {n: i for i, n in enumerate(model.state_names)}
    return [
        (float(env[index[h], 0]), float(env[index[h], 1])) if h in index else (-DEFAULT_ENVELOPE, DEFAULT_ENVELOPE)
        for h in header
    ]


def _check_envelope(
    ranges: Sequence[tuple[float, float]], header: Sequence[str], vals: Sequence[float], path: str, lineno: int
) -> None:
    """Every value inside its column's range (:func:`column_ranges`): a finite but absurd state
    (vx = 1e200) is refused naming the file, line and column, before an integrator spends
    forever on it."""
    for col, (name, v, (lo, hi)) in enumerate(zip(header, vals, ranges, strict=True), start=1):
        if not lo <= v <= hi:
            raise InputError(
                f"{path}:{lineno}: column {col} ({name}): {v:g} is outside the model's envelope [{lo:g}, {hi:g}]"
                " (the `envelope:` key of the model file)"
            )


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def write_states_csv(path: str | Path, model: Model, X: np.ndarray, euler: bool = False) -> None:
    """Write states as CSV (quaternion columns, or roll/pitch/yaw in degrees with ``euler``)."""
    names = model.state_names
    qs = model.quaternion_slice
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        if euler and qs is not None:
            keep = [i for i in range(model.nx) if not (qs.start <= i < qs.stop)]
            w.writerow([names[i] for i in keep] + list(EULER))
            ang = np.rad2deg(quat_to_euler(X[:, qs]))
            for x, a in zip(X, ang, strict=False):
                w.writerow([repr(float(x[i])) for i in keep] + [repr(float(v)) for v in a])
        else:
            w.writerow(names)
            for x in X:
                w.writerow([repr(float(v)) for v in x])
