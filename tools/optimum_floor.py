"""How many iterations does PTR's optimal stop take from the optimum itself?  A floor for any initializer.

On the first ``--count`` test states of a run (its data sets), PTR with the optimal stop
(the problem's settings, default pair) runs from straight-line and from the run's deployed GPS
policy, then ``--restarts`` more times, each from the previous run's converged result (the
optimum itself, up to the stop's tolerance). Printed per start: the optimal stop's iterations
(mean / median / min), the first iteration at the optimum (``gps_casadi.evaluation.sweep.
reached_iteration``: the first accepted iterate with Σ‖ν‖₁, buffers ≤ ε_ν, scaled defect ≤
``ptr.optimal.defect_tol`` and J_i − J_opt ≤ ``evaluation.gap_tol``, J_opt the lowest cost of
any of these runs for the state), and how far the result's cost moved from the start's.

    python tools/optimum_floor.py /tmp/rk/full3 --count 20
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from common import recording_console, write_record

from gps_casadi.errors import GpsCasadiError
from gps_casadi.evaluation.run import initial_guesses, load_run
from gps_casadi.evaluation.sweep import reached_iteration
from gps_casadi.scp.batch import BatchResult, solve_batch
from gps_casadi.util.parallel import make_executor


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--count", type=int, default=20, help="first N test states (default 20)")
    ap.add_argument("--restarts", type=int, default=2, help="runs from the previous optimum (default 2)")
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--record", help="write docs/results/<today>/<RECORD>.md")
    args = ap.parse_args(argv)
    console = recording_console()
    try:
        problem, sets, policies = load_run(args.run_dir)
    except GpsCasadiError as exc:
        print(exc, file=sys.stderr)
        return exc.exit_code
    X0 = sets["test"][: args.count]
    guesses, T = initial_guesses(problem, X0, {"gps": policies["gps"]})
    settings = problem.ptr.with_overrides(stop="optimal")
    ex = make_executor(args.workers)
    runs: list[tuple[str, BatchResult]] = []
    try:
        for name in ("straight-line", "gps"):
            # a free final time starts from the policy's predicted t_f (None: the problem's guess)
            runs.append((name, solve_batch(problem, X0, guesses[name], settings, ex, t_f=T.get(name))))
        prev = runs[-1][1]
        for j in range(args.restarts):
            # from the previous optimum itself: its trajectory and, free, its final time
            res = solve_batch(problem, X0, list(zip(prev.X, prev.U, strict=True)), settings, ex, t_f=prev.t_f)
            runs.append((f"the optimum of the previous run ({j + 1})", res))
            prev = res
    finally:
        ex.close()
    J_opt = np.min([np.where(r.converged, r.cost, np.inf) for _, r in runs], axis=0)
    tol = problem.settings.evaluation.gap_tol
    console.print(
        f"{args.run_dir}: first {len(X0)} test states, PTR optimal stop (patience {settings.optimal.patience}, "
        f"rel_cost_tol {settings.optimal.rel_cost_tol:g}), J_opt the lowest cost of the runs below"
    )
    console.print(
        f"| start | converged | stop's iterations mean / median / min | first iterate within {tol:g} of J_opt, "
        "mean / max | J − J_opt mean / max |"
    )
    console.print("|---|---|---|---|---|")
    for name, r in runs:
        reached = np.array(
            [
                reached_iteration(rec, float(b), tol, settings.eps_nu, settings.optimal.defect_tol)
                for rec, b in zip(r.records, J_opt, strict=True)
            ]
        )
        ok = reached > 0
        gap = r.cost - J_opt
        console.print(
            f"| {name} | {r.converged.sum()}/{len(X0)} | {r.iterations.mean():.1f} / {np.median(r.iterations):.0f} / "
            f"{r.iterations.min()} | {reached[ok].mean():.1f} / {reached[ok].max()} ({ok.sum()}/{len(X0)}) | "
            f"{gap.mean():.1e} / {gap.max():.1e} |"
        )
    if args.record:
        write_record(console, args.record)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
