"""CLI verbs that solve and learn: ``solve`` (PTR), ``run`` (GPS), ``rollout``."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from .errors import InputError

out = Console(highlight=False, soft_wrap=True, width=None if sys.stdout.isatty() else 160)


def progress_bar(quiet: bool) -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TimeRemainingColumn(), console=Console(stderr=True), disable=quiet, transient=False)


def _states(problem, csv: Path | None, which: str, limit: int | None) -> np.ndarray:
    from .states import read_states_csv

    if csv is not None:
        X0 = read_states_csv(csv, problem.model)
    else:
        if which not in problem.sets:
            raise InputError(f"{problem.file}: no initial-state set {which!r}; the problem defines: "
                             f"{', '.join(problem.sets) or 'none'} (or pass --states CSV)")
        X0 = problem.sets[which].states
    return X0[:limit] if limit else X0


def summary_table(title: str, res, seconds: float) -> Table:
    """Converged count, iterations mean/median/std (converged only), final mass, time per iteration."""
    t = Table(title=title)
    for c in ("converged", "iter mean", "iter median", "iter std", "paper-rule iter mean", "cost mean",
              "time / iteration", "wall"):
        t.add_column(c, justify="right")
    ok = res.converged
    its = res.iterations[ok]
    pit = res.paper_iterations[res.paper_iterations > 0]
    n_it = sum(len(r) for r in res.records)
    per_it = sum(r["t_discretize"] + r["t_write"] + r["t_solve"] for rs in res.records for r in rs) / max(n_it, 1)
    t.add_row(f"{ok.sum()}/{ok.size}", f"{its.mean():.2f}" if its.size else "-",
              f"{np.median(its):.1f}" if its.size else "-", f"{its.std():.2f}" if its.size else "-",
              f"{pit.mean():.2f}" if pit.size else "-",
              f"{res.cost[ok].mean():.6f}" if ok.any() else "-",
              f"{per_it * 1e3:.1f} ms", f"{seconds:.1f} s")
    return t


def _cmd_solve(args: argparse.Namespace) -> int:
    from .executor import make_executor
    from .initial import make_initializer
    from .ptr import PTRSettings, solve_batch
    from .spec import load_problem
    from .trajectories import save_trajectories

    problem = load_problem(args.problem)
    X0 = _states(problem, args.states, args.set, args.limit)
    settings = PTRSettings.from_problem(problem.ptr, w_nu=args.w_nu, w_tr=args.w_tr, stop=args.stop)
    init = make_initializer(problem, args.init)
    guesses = [init.guess(x0) for x0 in X0]
    overrides = tuple((("ptr", k), v) for k, v in (("w_nu", args.w_nu), ("w_tr", args.w_tr)) if v is not None)
    ex = make_executor(args.workers if args.workers is not None else problem.settings["execution"]["workers"],
                       args.scheduler or problem.settings["execution"]["scheduler"])
    out_path = Path(args.out)
    try:
        with progress_bar(args.quiet) as bar:
            task = bar.add_task(f"PTR ({settings.stop} stop, {init.name})", total=len(X0))
            res = solve_batch(problem, X0, guesses, settings, ex, overrides,
                              failure_dir=str(out_path.with_suffix("")) + "_failures",
                              progress=lambda n: bar.advance(task, n))
    finally:
        ex.close()
    save_trajectories(out_path, problem, res.X, res.U, **res.arrays())
    log = out_path.with_suffix(".jsonl")
    with open(log, "w") as fh:
        for i, recs in enumerate(res.records):
            fh.writelines(json.dumps({"trajectory": i, **r}) + "\n" for r in recs)
    if args.json:
        ok = res.converged
        out.print_json(json.dumps({"converged": int(ok.sum()), "n": int(ok.size),
                                   "iterations_mean": float(res.iterations[ok].mean()) if ok.any() else None,
                                   "cost_mean": float(res.cost[ok].mean()) if ok.any() else None,
                                   "seconds": res.seconds, "out": str(out_path)}))
    else:
        out.print(summary_table(f"PTR from {init.name} on {len(X0)} states (w_nu={settings.w_nu:g}, "
                                f"w_tr={settings.w_tr:g}, stop={settings.stop})", res, res.seconds))
        failed = np.flatnonzero(~res.converged)
        if failed.size:
            out.print(f"{failed.size} not converged: " + ", ".join(f"#{i} ({res.status[i]})" for i in failed[:10])
                      + (" ..." if failed.size > 10 else ""), markup=False)
        out.print(f"wrote {out_path} and {log}", markup=False)
    return 0 if res.converged.any() else 1


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("solve", help="PTR from an initial guess for many initial states")
    s.add_argument("problem", type=Path)
    s.add_argument("--states", type=Path, help="CSV of initial states (default: a set of the problem)")
    s.add_argument("--set", default="train", help="which initial-state set of the problem (default: train)")
    s.add_argument("--limit", type=int, help="only the first N states")
    s.add_argument("--init", default="straight-line", help="straight-line | slerp | RUN_DIR (a trained policy)")
    s.add_argument("--w-nu", type=float, dest="w_nu")
    s.add_argument("--w-tr", type=float, dest="w_tr")
    s.add_argument("--stop", choices=("paper", "optimal"))
    s.add_argument("--workers", type=int, help="processes (0 = all cores, 1 = in-process)")
    s.add_argument("--scheduler", help="Dask scheduler address")
    s.add_argument("--out", type=Path, required=True, help="output .npz")
    s.set_defaults(fn=_cmd_solve)
    try:
        from . import cli_run
    except ImportError:  # the GPS room is optional until it lands
        return
    cli_run.register(sub)
