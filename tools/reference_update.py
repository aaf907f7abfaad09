"""One more GPS trajectory update from a run's checkpoint, with other optimal-mode settings.

From checkpoint ``iter_<i>.pt`` of a standalone run (its references and network), the next GPS
iteration's trajectory update (``_update_task``: one policy-penalized PTR step, then the guarded
optimal steps) is run on the first ``--count`` training states, once per variant of
``gps.optimal_steps`` and ``gps.w_trp``; printed per variant: the updated references' gap
J(X̂) − J_opt to PTR's optimal stop started at the checkpoint's own references (mean / max,
share within ``evaluation.gap_tol``), the steps taken and the seconds per trajectory (wall
time × workers; with ``--workers 1`` also this process's CPU seconds, which the machine's
other load inflates far less). The run directory is only read: its problem, data sets and the
checkpoint are copied into ``--work`` first.

    python tools/reference_update.py /tmp/rk/full3 --iteration 6 --work /tmp/rp/upd \
        --variants 5:10,10:10,20:10,5:3
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from common import recording_console, write_record

from gps_casadi.errors import GpsCasadiError
from gps_casadi.formats.rundir import load_run_problem
from gps_casadi.learning.gps import GPSRun, _update_task
from gps_casadi.scp.batch import solve_batch
from gps_casadi.util.parallel import make_executor


def copy_run(run_dir: Path, work: Path, iteration: int) -> None:
    """The files GPSRun resumes from (problem copies, data sets, manifest, one checkpoint)."""
    (work / "checkpoints").mkdir(parents=True, exist_ok=True)
    for name in ("manifest.json", "config.yaml", "datasets.npz"):
        shutil.copy2(run_dir / name, work / name)
    shutil.copytree(run_dir / "spec", work / "spec", dirs_exist_ok=True)
    for suffix in ("", ".sha256"):
        name = f"iter_{iteration:03d}.pt{suffix}"
        shutil.copy2(run_dir / "checkpoints" / name, work / "checkpoints" / name)


def parse_variants(text: str) -> list[tuple[int, float]]:
    """``steps:w_trp,...`` → [(optimal_steps, w_trp), ...]."""
    out = []
    for part in text.split(","):
        steps, w = part.split(":")
        out.append((int(steps), float(w)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--iteration", type=int, required=True, help="the checkpoint to start from (1-based)")
    ap.add_argument("--work", type=Path, required=True, help="a new folder for the copies")
    ap.add_argument("--count", type=int, default=30)
    ap.add_argument("--variants", default="5:10,10:10,20:10", help="optimal_steps:w_trp pairs")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--record", help="write docs/results/<today>/<RECORD>.md")
    args = ap.parse_args(argv)
    console = recording_console()
    try:
        if args.work.exists():
            raise GpsCasadiError(f"--work {args.work}: exists; give a new folder")
        copy_run(args.run_dir, args.work, args.iteration)
        problem = load_run_problem(args.work)
        variants = parse_variants(args.variants)
    except (GpsCasadiError, OSError, ValueError) as exc:
        print(exc, file=sys.stderr)
        return 2
    ex = make_executor(args.workers)
    try:
        run = GPSRun(problem, args.work, ex, say=lambda s: None)
        st = run.start(resume=True)
        n = args.count
        items = run.update_items(st)[:n]
        X0 = run.loop.X0[:n]
        settings = problem.ptr.with_overrides(stop="optimal")
        opt = solve_batch(problem, X0, list(zip(st.X[:n], st.U[:n], strict=True)), settings, ex)
        J_opt = np.where(opt.converged, opt.cost, np.inf)
        J_ref = np.array([problem.cost(x, u, None) for x, u in zip(st.X[:n], st.U[:n], strict=True)])
        tol = problem.settings.evaluation.gap_tol
        console.print(
            f"{args.run_dir}, iteration {st.iteration}'s references, first {n} training states: gap to the optimum "
            f"{(J_ref - J_opt).mean():.2e} mean / {(J_ref - J_opt).max():.2e} max, "
            f"{np.mean(J_ref - J_opt <= tol):.0%} within {tol:g} (optimal stop converged {opt.converged.sum()}/{n})"
        )
        console.print(
            f"| optimal_steps | w_trp | gap mean / max | within {tol:g} | steps taken | s per trajectory | "
            "CPU s per trajectory (one process) |"
        )
        console.print("|---|---|---|---|---|---|---|")
        for steps, w in variants:
            its = [replace(it, optimal_steps=steps, w_trp=w) for it in items]
            t0, c0 = time.perf_counter(), time.process_time()
            res = ex.map(_update_task, its)
            sec = (time.perf_counter() - t0) / n * max(1, args.workers)
            # CPU seconds of this process: the trajectories' own with one worker (serial), not
            # the machine's other load; with more workers they run elsewhere ("–")
            cpu = f"{(time.process_time() - c0) / n:.3f}" if args.workers == 1 else "–"
            J = np.array([problem.cost(r["X"], r["U"], None) for r in res])
            gap = J - J_opt
            taken = np.mean([r.get("optimal_steps", 0) for r in res])
            console.print(
                f"| {steps} | {w:g} | {gap.mean():.2e} / {gap.max():.2e} | {np.mean(gap <= tol):.0%} | "
                f"{taken:.1f} | {sec:.2f} | {cpu} |"
            )
    finally:
        ex.close()
    if args.record:
        write_record(console, args.record)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
