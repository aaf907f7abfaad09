"""An ensemble's two schedules side by side: the same members trained sequentially and in lockstep.

    python tools/bench_ensemble.py [--problem problems/rocket_quick.yaml] [--workers 2] [--members 2]
                                   [--iterations 2] [--steps 2000] [--rounds 1] [--record NAME]

The problem (default the quick rocket) is overlaid with ``gps.ensemble: --members``,
``--iterations`` GPS iterations (min = max, so no ε_J stop) of ``--steps`` Adam steps, on a
training set of 3 × 3 × 3 = 27 states of the paper's grid (rx, rz, roll). The data sets
(straight-line PTR on them) are computed once, outside the timings, and copied into both run
directories. Then ``run_ensemble`` trains the members with ``gps.ensemble_schedule:
sequential`` and then ``lockstep`` on the same ``--workers`` local processes.

The table gives the wall time of each run and of its phases, from the members' logs: the
trajectory updates + samples and the fits (sequential: the members' sum; lockstep: the shared
phases, one per GPS iteration), the validation rollouts (the members' sum in both) and the rest
(the policy targets, checkpoints, merge). ``--rounds`` repeats both, in alternating order. The ratios sequential / lockstep come from the same
run of the tool, the 1-minute load average is printed before and after each schedule: the
machine is shared; a last line measures how much a second process gains on it (two CPU-bound
loops side by side against one alone). Last, the two schedules' member policies and merged policy are compared
bit for bit.

Writes docs/results/<date>/<NAME>.md (default ``ensemble-lockstep``) with the command, the
commit and the environment.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from common import REPO, recording_console, write_record
from rich.table import Table

from gps_casadi.formats.rundir import RunDir
from gps_casadi.learning.ensemble import member_dir, run_ensemble
from gps_casadi.learning.gps import GPSRun, GPSState
from gps_casadi.learning.network import load_policy
from gps_casadi.spec.problem import Problem, load_problem
from gps_casadi.util.parallel import LocalExecutor

BENCH_SET = """
initial_states:
  bench_train:                 # 3 x 3 x 3 = 27 states of the paper's grid
    base: {m: 2.0, rx: 0.0, ry: 0.0, rz: 0.0, vx: 0.0, vy: 0.0, vz: -1.0,
           roll_deg: 0.0, pitch_deg: 0.0, yaw_deg: 0.0, wx: 0.0, wy: 0.0, wz: 0.0}
    grid:
      rx: [2.0, 2.5, 3.0]
      rz: [2.0, 2.5, 3.0]
      roll_deg: [-15.0, 0.0, 15.0]
"""


def bench_problem(base: Path, folder: Path, members: int, iterations: int, steps: int) -> Problem:
    """The overlay of ``base``: the members, iterations and steps, trained on the 27 states."""
    text = (
        f"extends: {base.resolve()}\n{BENCH_SET}\ngps:\n  train_set: bench_train\n  ensemble: {members}\n"
        f"  max_iterations: {iterations}\n  min_iterations: {iterations}\n  train: {{steps: {steps}}}\n"
    )
    path = folder / "bench_ensemble.yaml"
    path.write_text(text)
    return load_problem(path)


def phases(states: list[GPSState], shared: bool) -> dict[str, float]:
    """Seconds per phase from the members' logs; ``shared``: lockstep, whose update and fit
    phases every member logs with the same wall time (counted once per GPS iteration)."""
    out = {"updates": 0.0, "fits": 0.0, "validation": 0.0}
    if shared:
        by_iteration: dict[int, tuple[float, float]] = {}
        for st in states:
            for lg in st.logs:
                u, f = by_iteration.get(lg["iteration"], (0.0, 0.0))
                by_iteration[lg["iteration"]] = (max(u, lg["t_update"]), max(f, lg["t_train"]))
        out["updates"] = sum(u for u, _ in by_iteration.values())
        out["fits"] = sum(f for _, f in by_iteration.values())
    else:
        out["updates"] = sum(lg["t_update"] for st in states for lg in st.logs)
        out["fits"] = sum(lg["t_train"] for st in states for lg in st.logs)
    out["validation"] = sum(lg["t_validate"] for st in states for lg in st.logs)
    return out


def timed_run(problem: Problem, tmp: Path, ex: LocalExecutor, schedule: str, name: str) -> dict[str, float]:
    """``run_ensemble`` under ``schedule`` into ``tmp/name`` (the data sets copied in first):
    the wall time, the phases and the 1-minute load average before and after."""
    out = tmp / name
    out.mkdir()
    shutil.copy(RunDir(tmp / "data").datasets, RunDir(out).datasets)
    p = problem.with_settings(gps=dataclasses.replace(problem.gps, ensemble_schedule=schedule))
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    states = run_ensemble(p, out, ex, say=lambda s: None)
    wall = time.perf_counter() - t0
    ph = phases(states, shared=schedule == "lockstep")
    return {
        "wall": wall,
        **ph,
        "rest": wall - sum(ph.values()),
        "load_before": load_before,
        "load_after": os.getloadavg()[0],
    }


def _spin(_: int) -> float:
    """Seconds of a fixed CPU-bound loop in pure Python (no library threads)."""
    t0 = time.perf_counter()
    total = 0
    for i in range(15_000_000):
        total += i
    return time.perf_counter() - t0


def headroom(ex: LocalExecutor) -> tuple[float, float]:
    """(one loop alone, two loops side by side) in seconds on the pool: how much the second
    core gives while the machine is shared (2x the work in the same time: a free core)."""
    t0 = time.perf_counter()
    ex.map(_spin, [0])
    one = time.perf_counter() - t0
    t0 = time.perf_counter()
    ex.map(_spin, [0, 1])
    return one, time.perf_counter() - t0


def same_policies(a: Path, b: Path, members: int) -> bool:
    """The members' policy.pt and the merged policy.pt of two runs hold the same weights."""
    files = [Path("policy.pt")] + [member_dir(Path(""), j) / "policy.pt" for j in range(members)]
    for rel in files:
        la, lb = load_policy(a / rel)[0].layers(), load_policy(b / rel)[0].layers()
        if len(la) != len(lb) or not all(
            np.array_equal(Wa, Wb) and np.array_equal(ba, bb) for (Wa, ba), (Wb, bb) in zip(la, lb, strict=True)
        ):
            return False
    return True


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--problem", type=Path, default=REPO / "problems" / "rocket_quick.yaml")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--members", type=int, default=2)
    ap.add_argument("--iterations", type=int, default=2)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=1, help="repeat both schedules, in alternating order")
    ap.add_argument("--record", default="ensemble-lockstep")
    args = ap.parse_args()
    console = recording_console()
    tmp = Path(tempfile.mkdtemp(prefix="bench_ensemble_"))
    ex = LocalExecutor(args.workers)
    try:
        problem = bench_problem(args.problem, tmp, args.members, args.iterations, args.steps)
        console.print(
            f"{args.problem.name} overlaid: gps.ensemble {args.members}, {args.iterations} GPS iterations of "
            f"{args.steps} Adam steps, --workers {args.workers}, os.cpu_count() {os.cpu_count()}"
        )
        t0 = time.perf_counter()
        data = GPSRun(problem, tmp / "data", ex, say=lambda s: None).datasets()
        console.print(
            f"data sets: {len(data['train'])} of {len(data['train_all'])} training states converged "
            f"({time.perf_counter() - t0:.1f} s, not timed below)"
        )
        rows: list[tuple[int, str, dict[str, float]]] = []
        for rnd in range(args.rounds):
            order = ("sequential", "lockstep") if rnd % 2 == 0 else ("lockstep", "sequential")
            for schedule in order:
                rows.append((rnd + 1, schedule, timed_run(problem, tmp, ex, schedule, f"{schedule}{rnd}")))
        table = Table(title=f"{args.members}-member ensemble, {args.iterations} GPS iterations: seconds")
        table.add_column("round")
        table.add_column("schedule")
        keys = ["wall", "updates", "fits", "validation", "rest"]
        for k in keys:
            table.add_column(k, justify="right")
        table.add_column("load avg (1 min) before / after", justify="right")
        for rnd, schedule, r in rows:
            table.add_row(
                str(rnd), schedule, *[f"{r[k]:.1f}" for k in keys], f"{r['load_before']:.2f} / {r['load_after']:.2f}"
            )
        for rnd in range(1, args.rounds + 1):
            seq = next(r for n, s, r in rows if n == rnd and s == "sequential")
            lock = next(r for n, s, r in rows if n == rnd and s == "lockstep")
            table.add_row(
                str(rnd),
                "sequential / lockstep",
                *[f"{seq[k] / lock[k]:.2f}x" if lock[k] > 0 else "-" for k in keys],
                "",
            )
        console.print(table)
        one, two = headroom(ex)
        console.print(
            f"headroom: a CPU-bound Python loop alone {one:.2f} s, two side by side {two:.2f} s on the pool "
            f"(throughput {2 * one / two:.2f}x of one; 2x = a free second core)"
        )
        same = all(same_policies(tmp / "sequential0", tmp / f"{s}{n - 1}", args.members) for n, s, _ in rows)
        console.print(f"members' policy.pt and the merged policy.pt bitwise equal across the schedules: {same}")
    finally:
        ex.close()
        shutil.rmtree(tmp, ignore_errors=True)
    write_record(console, args.record)


if __name__ == "__main__":
    main()
