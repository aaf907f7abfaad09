#!/usr/bin/env python
"""Table 3's weight sweep, full against bounded, side by side in one process.

For every initializer of a run directory (its policies and straight-line) on the first
``--states`` test states, the 18-pair sweep runs twice on the same executor: ``full`` (every
pair to the paper's stop or 50 iterations) and ``bounded`` (the default pair first, then every
pair only while it can beat the state's best: ``gps_casadi.evaluation.sweep.run_sweep``). The
tool checks that both give the same Table 3 (best-of-grid and default-pair statistics, per-state
best iterations) and prints the wall time and PTR iterations of each, and their ratio; the result
is written to docs/results/<date>/sweep-bounded.md.

    python tools/bench_sweep.py RUN_DIR [--states 20] [--workers 1]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from common import recording_console, write_record
from rich.table import Table

from gps_casadi.evaluation import sweep as S
from gps_casadi.evaluation.run import initial_guesses, load_run
from gps_casadi.util.parallel import make_executor


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--states", type=int, default=20)
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    console = recording_console()
    problem, sets, policies = load_run(args.run_dir, trust_code=True)
    X0 = sets["test"][: args.states]
    guesses, T = initial_guesses(problem, X0, policies)
    weights = S.weight_grid(problem)
    default = (float(problem.ptr.w_nu), float(problem.ptr.w_tr))
    first = S.column_of(weights, default)
    table = Table(title=f"Table 3 sweep on {len(X0)} test states of {args.run_dir}, {len(weights)} pairs")
    for col in (
        "initializer",
        "full \\[s]",
        "bounded \\[s]",
        "full / bounded",
        "iterations full",
        "iterations bounded",
    ):
        table.add_column(col, justify="right")
    total = {"full": 0.0, "bounded": 0.0}
    ex = make_executor(args.workers, None)
    try:
        for name, g in guesses.items():
            t, res = {}, {}
            for mode in ("full", "bounded"):
                t0 = time.perf_counter()
                res[mode] = S.run_sweep(
                    problem, X0, g, weights, ex, first=first, bounded=mode == "bounded", t_f=T[name]
                )
                t[mode] = time.perf_counter() - t0
                total[mode] += t[mode]
            a, b = (S.table3({name: res[m]}, default)[name] for m in ("full", "bounded"))
            same = (a["best"], a["default"], a["best_iterations"]) == (b["best"], b["default"], b["best_iterations"])
            if not same:
                console.print(f"[red]{name}: the bounded sweep's Table 3 differs from the full sweep's[/red]")
                return 1
            table.add_row(
                name,
                f"{t['full']:.1f}",
                f"{t['bounded']:.1f}",
                f"{t['full'] / t['bounded']:.2f}x",
                str(int(res["full"].iterations.sum())),
                str(int(res["bounded"].iterations.sum())),
            )
    finally:
        ex.close()
    table.add_row("all", f"{total['full']:.1f}", f"{total['bounded']:.1f}", f"{total['full'] / total['bounded']:.2f}x")
    console.print(table)
    console.print("Table 3 (best of grid, default pair, per-state best) identical in both modes for every initializer.")
    print(write_record(console, "sweep-bounded"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
