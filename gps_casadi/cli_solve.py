"""CLI verbs that solve and learn: ``solve`` (PTR), ``run`` (GPS), ``rollout``."""
from __future__ import annotations

import argparse
import json
import sys
from contextlib import nullcontext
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
              "time / iteration", "in Clarabel", "wall"):
        t.add_column(c, justify="right")
    ok = res.converged
    its = res.iterations[ok]
    pit = res.paper_iterations[res.paper_iterations > 0]
    n_it = sum(len(r) for r in res.records)
    total = sum(r["t_discretize"] + r["t_write"] + r["t_solve"] for rs in res.records for r in rs)
    per_it = total / max(n_it, 1)
    in_clarabel = sum(r.get("t_in_clarabel", float("nan")) for rs in res.records for r in rs) / total if total else float("nan")
    t.add_row(f"{ok.sum()}/{ok.size}", f"{its.mean():.2f}" if its.size else "-",
              f"{np.median(its):.1f}" if its.size else "-", f"{its.std():.2f}" if its.size else "-",
              f"{pit.mean():.2f}" if pit.size else "-",
              f"{res.cost[ok].mean():.6f}" if ok.any() else "-",
              f"{per_it * 1e3:.1f} ms", f"{in_clarabel:.0%}" if np.isfinite(in_clarabel) else "-",
              f"{seconds:.1f} s")
    return t


ITERATION_COLUMNS = (("iteration", "it", "{:d}"), ("cost", "cost", "{:.6f}"), ("J_vc", "J_vc", "{:.2e}"),
                     ("J_tr", "J_tr", "{:.2e}"), ("max_defect", "defect", "{:.1e}"), ("w_tr", "w_tr", "{:.3g}"),
                     ("status", "status", "{}"), ("ipm_iterations", "IPM", "{:d}"),
                     ("t_discretize", "disc [ms]", "{:.2f}"), ("t_write", "write [ms]", "{:.2f}"),
                     ("t_solve", "solve [ms]", "{:.2f}"))


def iteration_table(title: str) -> Table:
    """The per-iteration PTR table; its columns are IterationRecord fields (as in the JSON log)."""
    t = Table(title=title)
    for _, head, _ in ITERATION_COLUMNS:
        t.add_column(head, justify="right")
    return t


def add_iteration_row(t: Table, rec) -> None:
    vals = []
    for field, _, fmt in ITERATION_COLUMNS:
        v = getattr(rec, field)
        vals.append(fmt.format(v * 1e3 if field.startswith("t_") else v))
    t.add_row(*vals)


def _solve_one_live(problem, x0, guess, settings, out_path: Path, quiet: bool):
    """A single state: solve in this process and show the iterations as a live table."""
    from rich.live import Live

    from .discretize import load_discretizer
    from .ptr import BatchResult, check_reference, solve_ptr
    from .socp import Subproblem

    disc, _ = load_discretizer(problem.model, problem.t_f, problem.K, problem.substeps)
    sub = Subproblem(problem, disc.sym)
    check_reference(guess[0], guess[1], problem.K, problem.model.nx, problem.model.nu)
    table = iteration_table(f"PTR ({settings.stop} stop)")
    failures = out_path.with_suffix("").as_posix() + "_failures"

    def on_failure(s, it: int) -> None:
        Path(failures).mkdir(parents=True, exist_ok=True)
        s.save(Path(failures) / f"subproblem_00000_it{it:03d}.json")

    import time

    t0 = time.perf_counter()
    with Live(table, console=out, refresh_per_second=8, transient=False) if not quiet else nullcontext():
        r = solve_ptr(problem, disc, sub, x0, guess[0], guess[1], settings,
                      on_iteration=lambda rec: add_iteration_row(table, rec), on_failure=on_failure)
    if not quiet:
        out.print()
    nan = lambda a: np.full_like(a, np.nan)
    return BatchResult(r.X[None], r.U[None], np.array([r.converged]), np.array([r.iterations]),
                       np.array([r.paper_iterations]), np.array([r.status]), np.array([problem.cost(r.X, r.U)]),
                       (r.X_paper if r.X_paper is not None else nan(r.X))[None],
                       (r.U_paper if r.U_paper is not None else nan(r.U))[None], [r.log()],
                       time.perf_counter() - t0)


def _cmd_solve(args: argparse.Namespace) -> int:
    from .executor import make_executor
    from .initial import make_initializer
    from .ptr import PTRSettings, solve_batch
    from .spec import load_problem

    problem = load_problem(args.problem)
    X0 = _states(problem, args.states, args.set, args.limit)
    settings = PTRSettings.from_problem(problem.ptr, w_nu=args.w_nu, w_tr=args.w_tr, stop=args.stop)
    init = make_initializer(problem, args.init)
    guesses = [init.guess(x0) for x0 in X0]
    overrides = tuple((("ptr", k), v) for k, v in (("w_nu", args.w_nu), ("w_tr", args.w_tr)) if v is not None)
    ex = make_executor(args.workers if args.workers is not None else problem.settings["execution"]["workers"],
                       args.scheduler or problem.settings["execution"]["scheduler"])
    out_path = Path(args.out)
    if len(X0) == 1 and not args.scheduler:
        ex.close()
        res = _solve_one_live(problem, X0[0], guesses[0], settings, out_path, args.quiet)
        return _finish_solve(args, problem, init, settings, X0, res, out_path)
    try:
        with progress_bar(args.quiet) as bar:
            task = bar.add_task(f"PTR ({settings.stop} stop, {init.name})", total=len(X0))
            res = solve_batch(problem, X0, guesses, settings, ex, overrides,
                              failure_dir=str(out_path.with_suffix("")) + "_failures",
                              progress=lambda n: bar.advance(task, n))
    finally:
        ex.close()
    return _finish_solve(args, problem, init, settings, X0, res, out_path)


def _finish_solve(args, problem, init, settings, X0, res, out_path: Path) -> int:
    from .trajectories import save_trajectories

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
