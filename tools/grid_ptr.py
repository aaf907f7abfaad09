"""PTR from straight-line on a problem's training grid for several trust-region weights.

Prints, per w_tr: converged count, iterations (mean / median / std over converged states), mean
final mass, time per iteration; optionally also the gap of the paper's stop to the optimum
(``--optimal N``: the first N states solved with the optimal stop as well). Used for the README's
table next to the paper's 707/729.

    python tools/grid_ptr.py --problem problems/rocket_paper.yaml --w-tr 0.1 1 10 --optimal 36
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from common import recording_console, write_record
from rich.table import Table

from gps_casadi.cli.solve import make_initializer
from gps_casadi.scp.batch import solve_batch
from gps_casadi.spec.problem import load_problem
from gps_casadi.util.parallel import make_executor

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", type=Path, default=REPO / "problems" / "rocket_paper.yaml")
    ap.add_argument("--set", default="train")
    ap.add_argument("--w-nu", type=float, default=1e4)
    ap.add_argument("--w-tr", type=float, nargs="+", default=[0.1, 1.0, 10.0])
    ap.add_argument("--scaling", choices=("none", "auto"), help="ptr.scaling instead of the problem's")
    ap.add_argument("--trust-region", choices=("fixed", "adaptive"), help="ptr.trust_region instead of the problem's")
    ap.add_argument("--optimal", type=int, default=0, help="also solve the first N states with the optimal stop")
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    p = load_problem(args.problem)
    p = p.with_settings(ptr=p.ptr.with_overrides(scaling=args.scaling, trust_region=args.trust_region))
    X0 = p.sets[args.set].states
    init = make_initializer(p, "straight-line")
    guesses = [init.guess(x) for x in X0]
    ex = make_executor(args.workers)
    con = recording_console(140)
    table = Table(title=f"PTR from straight-line on {args.set} ({len(X0)} states), w_nu = {args.w_nu:g}, paper stop")
    for c in (
        "w_tr",
        "converged",
        "iter mean",
        "iter median",
        "iter std",
        "final mass mean",
        "ms / iteration",
        "wall [s]",
    ):
        table.add_column(c, justify="right")
    report: dict = {"problem": str(args.problem), "n": len(X0), "runs": []}
    try:
        for w in args.w_tr:
            s = p.ptr.with_overrides(w_nu=args.w_nu, w_tr=w, stop="paper")
            t0 = time.perf_counter()
            r = solve_batch(p, X0, guesses, s, ex)
            wall = time.perf_counter() - t0
            ok = r.converged
            its = r.iterations[ok]
            recs = [q for rs in r.records for q in rs]
            per_it = np.mean([q["t_discretize"] + q["t_write"] + q["t_solve"] for q in recs]) * 1e3
            mass = -r.cost[ok]
            table.add_row(
                f"{w:g}",
                f"{ok.sum()}/{ok.size}",
                f"{its.mean():.2f}",
                f"{np.median(its):.0f}",
                f"{its.std():.2f}",
                f"{mass.mean():.5f}",
                f"{per_it:.1f}",
                f"{wall:.1f}",
            )
            report["runs"].append(
                {
                    "w_tr": w,
                    "converged": int(ok.sum()),
                    "iter_mean": float(its.mean()),
                    "iter_median": float(np.median(its)),
                    "iter_std": float(its.std()),
                    "final_mass_mean": float(mass.mean()),
                    "ms_per_iteration": float(per_it),
                    "wall_s": wall,
                    "failed_states": np.flatnonzero(~ok).tolist(),
                    "failed_status": r.status[~ok].tolist(),
                }
            )
        con.print(table)
        if args.optimal:
            n = min(args.optimal, len(X0))
            s = p.ptr.with_overrides(w_nu=args.w_nu, stop="optimal")
            t0 = time.perf_counter()
            r = solve_batch(p, X0[:n], guesses[:n], s, ex)
            wall = time.perf_counter() - t0
            ok = r.converged & (r.paper_iterations > 0)
            if not ok.any():  # nothing to average: say so instead of failing on empty arrays
                con.print(f"optimal stop: 0/{n} converged (status {', '.join(sorted(set(r.status.tolist())))})")
                report["optimal"] = {"n": n, "converged": 0}
                return finish(con, args, report)
            m_opt = -r.cost[ok]
            m_paper = np.array([-p.cost(x, u) for x, u in zip(r.X_paper[ok], r.U_paper[ok], strict=False)])
            gap = m_opt - m_paper
            t2 = Table(
                title=f"gap of the paper's stop to the optimum (w_tr = {p.ptr.w_tr:g} then continuation), "
                f"first {n} states"
            )
            for c in (
                "converged",
                "paper-rule mass",
                "optimal mass",
                "gap mean",
                "gap max",
                "paper iter mean",
                "optimal iter mean",
                "wall [s]",
            ):
                t2.add_column(c, justify="right")
            t2.add_row(
                f"{ok.sum()}/{n}",
                f"{m_paper.mean():.5f}",
                f"{m_opt.mean():.5f}",
                f"{gap.mean():.5f}",
                f"{gap.max():.5f}",
                f"{r.paper_iterations[ok].mean():.1f}",
                f"{r.iterations[ok].mean():.1f}",
                f"{wall:.1f}",
            )
            con.print(t2)
            report["optimal"] = {
                "n": n,
                "converged": int(ok.sum()),
                "paper_mass_mean": float(m_paper.mean()),
                "optimal_mass_mean": float(m_opt.mean()),
                "gap_mean": float(gap.mean()),
                "gap_max": float(gap.max()),
                "optimal_iter_mean": float(r.iterations[ok].mean()),
            }
    finally:
        ex.close()
    finish(con, args, report)


def finish(con, args: argparse.Namespace, report: dict) -> None:
    """The dated record, and the JSON report when asked for."""
    variant = "".join(f"-{v}" for v in (args.scaling, args.trust_region) if v)
    write_record(con, f"ptr-grid-{args.set}{variant}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
