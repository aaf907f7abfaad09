"""Replay a subproblem that a failed PTR iteration saved (``*_failures/subproblem_*.json``).

Builds a fresh Clarabel solver from the saved P, q, A, b, cones and settings, solves it
verbosely, and prints the status, iterations and objective, optionally with other settings, and
which constraint rows (by name and node) are infeasible, violated or active in the replay
(``gps_casadi.scp.subproblem.diagnose``):

    python tools/replay_subproblem.py runs/x_failures/subproblem_00012_it003.json [--set tol_feas=1e-7]
"""

from __future__ import annotations

import argparse

import numpy as np

from gps_casadi.scp.solver import clarabel_settings
from gps_casadi.scp.subproblem import diagnose, format_diagnosis, load_saved, load_saved_rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file")
    ap.add_argument(
        "--set", action="append", default=[], metavar="NAME=VALUE", help="override a Clarabel setting (repeatable)"
    )
    ap.add_argument("--quiet", action="store_true", help="no Clarabel iteration log")
    args = ap.parse_args()
    P, q, A, b, cones, saved = load_saved(args.file)
    overrides = {k: v for k, v in saved.items() if k not in ("presolve_enable", "input_sparse_dropzeros")}
    for item in args.set:
        name, _, value = item.partition("=")
        overrides[name] = (
            type(overrides.get(name, 0.0))(float(value)) if value not in ("true", "false") else value == "true"
        )
    import clarabel

    solver = clarabel.DefaultSolver(P, q, A, b, cones, clarabel_settings(verbose=not args.quiet, **overrides))
    sol = solver.solve()
    x = np.asarray(sol.x)
    print(
        f"status {sol.status}, {sol.iterations} iterations, objective {sol.obj_val:.10g}, "
        f"max |x| {np.abs(x).max() if x.size else 0:.3g}, {A.shape[1]} variables, {A.shape[0]} rows"
    )
    blocks, _ = load_saved_rows(args.file)
    if blocks:
        print(format_diagnosis(diagnose(str(sol.status), x, np.asarray(sol.z), np.asarray(sol.s), A, b, blocks)))


if __name__ == "__main__":
    main()
