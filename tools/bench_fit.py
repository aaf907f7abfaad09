"""The policy fit's levers side by side: precision (float64, float32) and torch threads (1, 2).

    python tools/bench_fit.py [RUN_DIR] [--widths 50 128 256] [--batches 512 2048] [--budget 1.0]
                              [--rounds 3] [--quality-steps 6000] [--record NAME]

Data: the last iteration's samples of RUN_DIR (a GPS run, e.g. of problems/rocket_quick.yaml:
729 trajectories x 21 samples x 31 nodes), or of tests/data/rocket_tiny.yaml trained into a
temporary directory first.

Speed: for every hidden width w (3 layers of w) and batch, each variant's
:class:`gps_casadi.learning.network.Trainer` takes Adam steps on the same rows for ``--budget``
seconds (after 10 warm-up steps), the variants in alternation, ``--rounds`` times; the table
gives the median seconds per 1000 steps and each variant's ratio to float64 on 1 thread (the
paper's fit). The whole table is measured twice: with the machine as it is (its load average
printed), and with one more process spinning on a core, the case a second OpenMP thread meets
whenever another job shares the machine.

Quality: at each width, float64 and float32 fit the same network from the same initial
weights for ``--quality-steps`` steps (the run's batch and learning rates); the table gives the
final training loss (mean of the last 200 steps, normalized MSE), the largest difference of the
two deployed policies' outputs on the samples, and the validation rollouts' metrics (RK4 map,
the deployed policy with its projection, the run's validation states).

Writes docs/results/<date>/<NAME>.md (default ``fit-levers``) with the command, the commit and
the environment.
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from common import last_samples, recording_console, tiny_run, write_record
from rich.table import Table

from gps_casadi.dynamics.metrics import rollout_metrics
from gps_casadi.formats.rundir import DATASET_ARRAYS, RunDir, load_run_problem
from gps_casadi.learning.deploy import deployed_projection, final_times, rollout
from gps_casadi.learning.network import FitPlan, Policy, Trainer
from gps_casadi.scp.workspace import problem_discretizer
from gps_casadi.util.files import read_npz

VARIANTS = [
    FitPlan("float64", "cpu", 1),
    FitPlan("float64", "cpu", 2),
    FitPlan("float32", "cpu", 1),
    FitPlan("float32", "cpu", 2),
]


def label(plan: FitPlan) -> str:
    return f"{plan.precision}/{plan.threads}t"


def fresh_policy(nx: int, nu: int, width: int, x: np.ndarray, u: np.ndarray, seed: int = 0) -> Policy:
    torch.manual_seed(seed)
    pol = Policy(nx, nu, [width] * 3)
    pol.set_normalization(x, u)
    return pol


def seconds_per_1000(trainer: Trainer, x: np.ndarray, u: np.ndarray, batch: int, budget: float, seed: int) -> float:
    """Steps in chunks of 20 until ``budget`` seconds have passed; seconds per 1000 steps."""
    trainer.fit(x, u, 10, batch, 1e-3, 1e-3, seed)  # warm-up: allocations, the thread pool
    steps, spent = 0, 0.0
    while spent < budget or steps < 20:
        spent += trainer.fit(x, u, 20, batch, 1e-3, 1e-3, seed + steps).seconds
        steps += 20
    return 1000.0 * spent / steps


def speed_table(console, x, u, nx, nu, widths, batches, budget, rounds, load: str) -> None:
    la = os.getloadavg()
    table = Table(title=f"seconds per 1000 Adam steps, median of {rounds} ({load}; load average {la[0]:.2f} at start)")
    table.add_column("width")
    table.add_column("batch")
    for v in VARIANTS:
        table.add_column(label(v), justify="right")
    for v in VARIANTS[1:]:
        table.add_column(f"float64/1t ÷ {label(v)}", justify="right")
    for w in widths:
        for b in batches:
            base = fresh_policy(nx, nu, w, x, u)
            trainers = [Trainer(copy.deepcopy(base), 1e-3, v) for v in VARIANTS]
            times: list[list[float]] = [[] for _ in VARIANTS]
            for r in range(rounds):
                order = list(range(len(VARIANTS)))
                order = order[r % len(order) :] + order[: r % len(order)]  # rotate: no variant always first
                for j in order:
                    times[j].append(seconds_per_1000(trainers[j], x, u, b, budget, 100 * r))
            med = [statistics.median(t) for t in times]
            table.add_row(f"3×{w}", str(b), *[f"{m:.2f}" for m in med], *[f"{med[0] / m:.2f}" for m in med[1:]])
    console.print(table)
    console.print(f"load average at the end: {os.getloadavg()[0]:.2f}")


def quality_table(console, run: Path, x, u, widths, steps: int) -> None:
    p = load_run_problem(run)
    val = RunDir(run).datasets
    Xv0 = read_npz(val, DATASET_ARRAYS, "data sets file", DATASET_ARRAYS - {"definition"})["validation"]
    disc, _ = problem_discretizer(p)
    projection = deployed_projection(p)
    tr = p.gps.train
    table = Table(
        title=f"the fitted policy: {steps} Adam steps from the same weights (batch {tr.batch}, lr {tr.lr:g} → {tr.lr_final:g}), {len(Xv0)} validation rollouts"
    )
    for c in ("width", "variant", "s", "final loss", "max |Δu| vs float64", "val cost", "val max viol."):
        table.add_column(c, justify="right")
    finals: list[str] = []
    for w in widths:
        base = fresh_policy(p.model.nx, p.model.nu, w, x, u)
        ref_out = None
        for plan in (FitPlan("float64", "cpu", 1), FitPlan("float32", "cpu", 1)):
            pol = copy.deepcopy(base)
            res = Trainer(pol, tr.lr, plan).fit(x, u, steps, tr.batch, tr.lr, tr.lr_final, seed=7)
            out = pol(x[:: max(1, len(x) // 20000)])
            du = "" if ref_out is None else f"{np.abs(out - ref_out).max():.2e}"
            ref_out = out if ref_out is None else ref_out
            Xv, Uv = rollout(pol, p, disc, Xv0, projection)
            vm = rollout_metrics(p, Xv, Uv, final_times(pol, p, Xv0))
            finals = sorted(k for k in vm if k.startswith("final_"))
            table.add_row(
                f"3×{w}",
                label(plan),
                f"{res.seconds:.1f}",
                f"{res.loss_last:.3e}",
                du,
                f"{vm['cost']:.6g}",
                f"{vm['max_violation']:.2e}",
            )
            console.print(f"3×{w} {label(plan)}: " + ", ".join(f"{k} {vm[k]:.4g}" for k in finals))
    console.print(table)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", nargs="?", type=Path, help="a GPS run directory (default: train rocket_tiny)")
    ap.add_argument("--widths", type=int, nargs="+", default=[50, 128, 256])
    ap.add_argument("--batches", type=int, nargs="+", default=[512, 2048])
    ap.add_argument("--budget", type=float, default=1.0, help="seconds per variant and round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--quality-steps", type=int, default=6000)
    ap.add_argument("--no-busy", action="store_true", help="skip the table with one busy process")
    ap.add_argument("--record", default="fit-levers")
    args = ap.parse_args()
    console = recording_console()
    with tempfile.TemporaryDirectory() as tmp:
        run = args.run if args.run is not None else tiny_run(Path(tmp))
        x, u, _ = last_samples(run)
        nx, nu = x.shape[1], u.shape[1]
        console.print(
            f"data: {run}, {len(x)} (x, u) rows of its last samples; nx {nx}, nu {nu}; torch {torch.__version__}"
        )
        speed_table(console, x, u, nx, nu, args.widths, args.batches, args.budget, args.rounds, "the machine as it is")
        if not args.no_busy:
            busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
            try:
                time.sleep(0.5)
                speed_table(
                    console, x, u, nx, nu, args.widths, args.batches, args.budget, args.rounds, "+ 1 busy process"
                )
            finally:
                busy.kill()
                busy.wait()
        quality_table(console, run, x, u, args.widths, args.quality_steps)
    write_record(console, args.record)


if __name__ == "__main__":
    main()
