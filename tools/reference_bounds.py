"""Which input bounds a run's references ride, node by node.

    python tools/reference_bounds.py RUN_DIR [--tol 1e-3] [--record NAME]

The references of the run's last checkpoint (GPS's trajectory updates, solved with
``gps.reference_parameters`` when the problem sets them) against every input-only constraint of
the model those references were solved with (the rows of
:class:`gps_casadi.learning.projection.InputProjection`). A row is active at u when its signed
margin is within ``--tol`` · ‖u‖ (every constraint of the rocket is homogeneous of degree one
in the thrust):

    linear     G_u u + g_0 ≤ 0          margin −max_i (G_u u + g_0)_i
    soc        ‖v_{1:}‖ ≤ v_0, v = G_u u + g_0     margin v_0 − ‖v_{1:}‖
    nonconvex  s(u) ≤ 0                 margin −s(u)

Printed per node: the share of the references active on each row, and on any. Where the share is
high, the deployed policy's corrections about its reference are cut on one side (decision records
0046, 0052, 0062). Writes docs/results/<date>/<NAME>.md when ``--record`` is given.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from common import record_if_asked, recording_console
from rich.table import Table

from gps_casadi.formats.rundir import load_run_problem
from gps_casadi.learning.projection import InputProjection
from gps_casadi.learning.teacher import last_references
from gps_casadi.spec.problem import reference_problem


def margins(proj: InputProjection, U: np.ndarray) -> np.ndarray:
    """(rows, n) signed margins of every input-only row at the inputs U (n, nu)."""
    out = np.empty((len(proj.rows), len(U)))
    for i, r in enumerate(proj.rows):
        if r.kind == "nonconvex":
            out[i] = -r.s_rows(U).max(axis=0)
            continue
        v = U @ np.atleast_2d(r.G_u).T + np.atleast_1d(r.g_0)
        out[i] = v[:, 0] - np.linalg.norm(v[:, 1:], axis=1) if r.kind == "soc" else -v.max(axis=1)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a GPS run directory")
    ap.add_argument("--tol", type=float, default=1e-3, help="active within tol · ‖u‖ of the bound")
    ap.add_argument("--record", help="write docs/results/<date>/RECORD.md")
    args = ap.parse_args()
    console = recording_console()
    run_problem = load_run_problem(args.run)
    problem = reference_problem(run_problem)
    name, _, Ur = last_references(args.run)
    proj = InputProjection(problem.model, problem.K)
    params = dict(run_problem.gps.reference_parameters) or "the model's own"
    console.print(f"{args.run}: {len(Ur)} references of {name}; parameters {params}; tolerance {args.tol:g} · ‖u‖")
    table = Table(title="share of the references on each input-only constraint, by node")
    table.add_column("node", justify="right")
    for r in proj.rows:
        table.add_column(f"{r.name} ({r.kind})", justify="right")
    table.add_column("any", justify="right")
    for k in range(problem.K):
        U = Ur[:, k]
        scale = np.maximum(np.linalg.norm(U, axis=1), 1e-12)
        applies = proj.nodes[:, k].astype(bool)
        active = (margins(proj, U) <= args.tol * scale) & applies[:, None]
        table.add_row(
            str(k),
            *[f"{a:.2f}" if ok else "-" for a, ok in zip(active.mean(axis=1), applies, strict=True)],
            f"{active.any(axis=0).mean():.2f}",
        )
    console.print(table)
    record_if_asked(console, args.record)


if __name__ == "__main__":
    main()
