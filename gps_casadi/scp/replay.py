"""Replay a subproblem that a failed PTR iteration saved (``*_failures/subproblem_*.json``).

A fresh Clarabel solver is built from the saved P, q, A, b, cones and settings (optionally with
other settings) and solved; the outcome and, where the file names its rows, which constraint
rows (by name and node) are infeasible, violated or active (:func:`diagnose`). The command is
``python tools/replay_subproblem.py FILE [--set NAME=VALUE ...]``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import clarabel
import numpy as np

from ..errors import InputError
from .solver import clarabel_settings
from .subproblem import diagnose, format_diagnosis, load_saved, load_saved_rows

# fixed by clarabel_settings: the saved pattern needs them off, whatever the file says
_FIXED = ("presolve_enable", "input_sparse_dropzeros")


@dataclass(frozen=True)
class Replay:
    """The replayed solve: Clarabel's status, iterations and objective, the largest |x|, the
    problem's size, and the diagnosis by named rows (empty when the file names none)."""

    status: str
    iterations: int
    objective: float
    max_abs_x: float
    variables: int
    rows: int
    diagnosis: str

    def summary(self) -> str:
        return (
            f"status {self.status}, {self.iterations} iterations, objective {self.objective:.10g}, "
            f"max |x| {self.max_abs_x:.3g}, {self.variables} variables, {self.rows} rows"
        )


def setting_overrides(saved: dict, items: Sequence[str]) -> dict:
    """The saved Clarabel settings with ``NAME=VALUE`` items applied: ``true``/``false`` as
    booleans, anything else as a number of the saved setting's type (float when unsaved)."""
    out = {k: v for k, v in saved.items() if k not in _FIXED}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise InputError(f"--set {item!r}: expected NAME=VALUE, e.g. tol_feas=1e-7")
        if value in ("true", "false"):
            out[name] = value == "true"
            continue
        try:
            out[name] = type(out.get(name, 0.0))(float(value))
        except ValueError:
            raise InputError(f"--set {item!r}: expected a number, true or false, got {value!r}") from None
    return out


def replay_saved(path: str | Path, settings: Sequence[str] = (), verbose: bool = False) -> Replay:
    """Solve the subproblem saved at ``path`` again with a new solver (``settings``: ``NAME=VALUE``
    overrides of its Clarabel settings; ``verbose``: Clarabel's iteration log)."""
    P, q, A, b, cones, saved = load_saved(path)
    solver = clarabel.DefaultSolver(
        P, q, A, b, cones, clarabel_settings(verbose=verbose, **setting_overrides(saved, settings))
    )
    sol = solver.solve()
    x = np.asarray(sol.x)
    blocks, _ = load_saved_rows(path)
    diagnosis = ""
    if blocks:
        diag = diagnose(str(sol.status), x, np.asarray(sol.z), np.asarray(sol.s), A, b, blocks)
        diagnosis = format_diagnosis(diag)
    return Replay(
        status=str(sol.status),
        iterations=int(sol.iterations),
        objective=float(sol.obj_val),
        max_abs_x=float(np.abs(x).max()) if x.size else 0.0,
        variables=int(A.shape[1]),
        rows=int(A.shape[0]),
        diagnosis=diagnosis,
    )
