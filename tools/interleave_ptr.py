"""One PTR iteration of two checkouts, timed in alternation: before/after on a shared machine.

    python tools/interleave_ptr.py OLD_CHECKOUT NEW_CHECKOUT [--pairs 10] [--rounds 6] [--record NAME]

Each pair runs the old checkout, then the new one, each in its own process (``PYTHONPATH`` and the
working directory set to the checkout, one thread): PTR from straight-line on 3 training states
of ``--problem`` (0, the middle and the last of the grid, as tools/bench_ptr.py), ``--rounds``
times after one warm-up round, recording per iteration the discretize, write and solve times of
PTR's own records and the process CPU time of the whole iteration (records, stop test included).
CPU time is what a busy machine perturbs least; the sequential wall times of two bench_ptr runs
minutes apart differ by 20-25 % on this machine with no code change. The table gives the medians
of the per-run medians, the median of the paired ratios new/old and the load average before each
run; both sides must make the same IPM iterations and the same final cost (the same iterates).

Checkouts older than the package's layering (commit c6c3021: ``gps_casadi.socp``,
``gps_casadi.ptr``) are run through their own API. The compile cache of the old checkout is
``$GPS_CASADI_CACHE_OLD`` (default /tmp/gcache-old), of the new one ``$GPS_CASADI_CACHE``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

from common import recording_console, write_record
from rich.table import Table

CHILD = r"""
import gc, json, sys, time
import numpy as np
try:
    from gps_casadi.spec.problem import load_problem
    from gps_casadi.dynamics.discretize import load_discretizer
    from gps_casadi.scp.subproblem import Subproblem
    from gps_casadi.scp.ptr import solve_ptr
    from gps_casadi.scp.initial import Interpolation
    settings_of = lambda p: p.ptr
except ImportError:  # before the layering (c6c3021)
    from gps_casadi.spec import load_problem
    from gps_casadi.discretize import load_discretizer
    from gps_casadi.socp import Subproblem
    from gps_casadi.ptr import solve_ptr, PTRSettings
    from gps_casadi.initial import Interpolation
    settings_of = lambda p: PTRSettings.from_problem(p.ptr)
problem, rounds = sys.argv[1], int(sys.argv[2])
p = load_problem(problem)
d, _ = load_discretizer(p.model, p.t_f, p.K, p.substeps)
settings, init, sub = settings_of(p), Interpolation(p), Subproblem(p, d.sym)
n = p.sets["train"].states.shape[0]
states = sorted(set(np.linspace(0, n - 1, 3).round().astype(int).tolist()))
recs, cpu, costs = [], [], []
for rnd in range(rounds + 1):
    for i in states:
        x0 = p.sets["train"].states[i]
        X, U = init.guess(x0)
        gc.collect()
        c0 = time.process_time()
        r = solve_ptr(p, d, sub, x0, X, U, settings)
        c1 = time.process_time()
        if rnd:
            cpu.append((c1 - c0) / len(r.records))
            recs += r.records
            costs.append(float(p.cost(r.X, r.U)))
med = lambda a: float(np.median(a)) * 1e3
print(json.dumps({
    "discretize": med([q.t_discretize for q in recs]),
    "write": med([q.t_write for q in recs]),
    "solve": med([q.t_solve for q in recs]),
    "sum": med([q.t_discretize + q.t_write + q.t_solve for q in recs]),
    "cpu": med(cpu),
    "ipm": int(sum(q.ipm_iterations for q in recs)),
    "iterations": len(recs),
    "costs": costs,
}))
"""

KEYS = ("discretize", "write", "solve", "sum", "cpu")


def run(checkout: Path, problem: str, rounds: int, cache: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(checkout), GPS_CASADI_CACHE=cache, OMP_NUM_THREADS="1")
    env.update(OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    load = Path("/proc/loadavg").read_text().split()[0] if Path("/proc/loadavg").exists() else "?"
    out = subprocess.run(
        [sys.executable, "-c", CHILD, problem, str(rounds)],
        cwd=checkout,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res["load"] = load
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--problem", default="problems/rocket.yaml", help="relative to each checkout")
    ap.add_argument("--pairs", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--record", help="write docs/results/<today>/<name>.md")
    args = ap.parse_args()
    caches = {
        "old": os.environ.get("GPS_CASADI_CACHE_OLD", "/tmp/gcache-old"),
        "new": os.environ.get("GPS_CASADI_CACHE", "/tmp/gcache"),
    }
    runs: dict[str, list[dict]] = {"old": [], "new": []}
    for _ in range(args.pairs):
        for tag, checkout in (("old", args.old), ("new", args.new)):
            runs[tag].append(run(checkout.resolve(), args.problem, args.rounds, caches[tag]))
    con = recording_console(160)
    same = all(o["ipm"] == n["ipm"] and o["costs"] == n["costs"] for o, n in zip(runs["old"], runs["new"], strict=True))
    t = Table(
        title=(
            f"{args.problem}: {args.pairs} pairs old/new, {args.rounds} rounds of 3 states each "
            f"({runs['new'][0]['iterations']} iterations per run); ms per iteration, medians"
        )
    )
    t.add_column("")
    for k in KEYS:
        t.add_column(k if k != "cpu" else "CPU per iteration", justify="right")
    for tag in ("old", "new"):
        t.add_row(tag, *[f"{statistics.median(r[k] for r in runs[tag]):.3f}" for k in KEYS])
    ratios = {k: statistics.median(n[k] / o[k] for o, n in zip(runs["old"], runs["new"], strict=True)) for k in KEYS}
    t.add_row("paired new/old", *[f"{ratios[k]:.3f}" for k in KEYS])
    con.print(t)
    con.print(
        "load average (1 min) before each run, old/new: "
        + ", ".join(f"{o['load']}/{n['load']}" for o, n in zip(runs["old"], runs["new"], strict=True))
    )
    con.print(
        "per run, sum old: "
        + ", ".join(f"{r['sum']:.2f}" for r in runs["old"])
        + "; new: "
        + ", ".join(f"{r['sum']:.2f}" for r in runs["new"])
    )
    con.print(f"same IPM iterations and final costs on both sides: {same}")
    if args.record:
        write_record(con, args.record)


if __name__ == "__main__":
    main()
