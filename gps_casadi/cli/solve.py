"""``gps-casadi solve``: PTR from an initial guess for many initial states."""

from __future__ import annotations

import argparse
import json
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np
from rich.live import Live

from ..errors import InputError
from ..formats.trajectories import save_trajectories
from ..scp.batch import BatchResult, solve_batch
from ..scp.initial import INTERPOLATIONS, GuessFile, Initializer, interpolation
from ..scp.ptr import check_reference, solve_ptr
from ..scp.workspace import compile_problem
from ..spec.problem import Problem, load_problem
from ..spec.settings import ExecutionSettings, PTRSettings, choices_of
from ..spec.states import read_states_csv
from ..util.atomic import atomic_text
from ..util.files import check_not_inputs, check_output_file
from ..util.parallel import make_executor
from . import why
from .console import add_iteration_row, iteration_table, out, progress_bar, summary_table
from .flags import count_flag, setting_flag
from .output import write_with_fallback


def _states(problem: Problem, csv: Path | None, which: str, limit: int | None) -> np.ndarray:
    if csv is not None:
        X0 = read_states_csv(csv, problem.model)
    else:
        if which not in problem.sets:
            raise InputError(
                f"{problem.file}: no initial-state set {which!r}; the problem defines: "
                f"{', '.join(problem.sets) or 'none'} (or pass --states CSV)"
            )
        X0 = problem.sets[which].states
    return X0[:limit] if limit else X0


def _solve_one_live(
    problem: Problem,
    x0: np.ndarray,
    guess: tuple[np.ndarray, np.ndarray],
    settings: PTRSettings,
    out_path: Path,
    quiet: bool,
    t_f: float | None = None,
) -> BatchResult:
    """A single state: solve in this process and show the iterations as a live table."""
    ws = compile_problem(problem, settings)
    disc, sub = ws.disc, ws.sub
    check_reference(guess[0], guess[1], problem.K, problem.model.nx, problem.model.nu)
    table = iteration_table(f"PTR ({settings.stop} stop)")
    failures = out_path.with_suffix("").as_posix() + "_failures"

    def on_failure(s, it: int) -> None:
        Path(failures).mkdir(parents=True, exist_ok=True)
        s.save(Path(failures) / f"subproblem_00000_it{it:03d}.json")

    t0 = time.perf_counter()
    with Live(table, console=out, refresh_per_second=8, transient=False) if not quiet else nullcontext():
        r = solve_ptr(
            problem,
            disc,
            sub,
            x0,
            guess[0],
            guess[1],
            settings,
            on_iteration=lambda rec: add_iteration_row(table, rec),
            on_failure=on_failure,
            t_f=t_f,
        )
    if not quiet:
        out.print()

    def nan(a):
        return np.full_like(a, np.nan)

    return BatchResult(
        X=r.X[None],
        U=r.U[None],
        converged=np.array([r.converged]),
        iterations=np.array([r.iterations]),
        paper_iterations=np.array([r.paper_iterations]),
        status=np.array([r.status]),
        cost=np.array([problem.cost(r.X, r.U, r.t_f)]),
        X_paper=(r.X_paper if r.X_paper is not None else nan(r.X))[None],
        U_paper=(r.U_paper if r.U_paper is not None else nan(r.U))[None],
        records=[r.log()],
        seconds=time.perf_counter() - t0,
        t_f=None if r.t_f is None else np.array([r.t_f]),
    )


def make_initializer(problem: Problem, name: str, X0: np.ndarray | None = None) -> Initializer:
    """``straight-line``, ``slerp``, a guess file (``.npz`` trajectory, ``.csv`` waypoints; bound
    to the states ``X0`` solved), or a run directory holding a trained policy."""
    if name in INTERPOLATIONS:
        return interpolation(problem, name)
    if Path(name).suffix.lower() in (".npz", ".csv") or Path(name).is_file():
        init = GuessFile(problem, name)
        if X0 is not None:
            init.bind(X0)
        return init
    # The learning layer (and torch) only when a policy starts PTR: `build` and a straight-line
    # `solve` never import torch.
    from ..learning.deploy import PolicyInitializer

    return PolicyInitializer.from_run(problem, name)


def initial_final_times(problem: Problem, init: Initializer, X0: np.ndarray) -> np.ndarray | None:
    """The final time each PTR run starts from (free final time): the initializer's own when it
    has one (a policy's time head, a guess file), else the problem's guess."""
    if problem.free_t_f is None:
        return None
    guess_t_f = getattr(init, "guess_t_f", None)
    return np.array([guess_t_f(x0) if guess_t_f is not None else problem.t_f for x0 in X0], dtype=float)


def solve_outputs(out_path: Path) -> list[Path]:
    """What ``solve --out OUT.npz`` writes: OUT.npz, OUT.jsonl and OUT_failures/."""
    return [out_path, out_path.with_suffix(".jsonl"), Path(str(out_path.with_suffix("")) + "_failures")]


def solve_inputs(args: argparse.Namespace, problem: Problem) -> list[Path]:
    """What ``solve`` reads: the problem's files, the states CSV and an --init file or run."""
    files = [Path(args.problem)] + [Path(f.name) for f in problem.sources.files.values()]  # as read from disk
    if args.states is not None:
        files.append(Path(args.states))
    if args.init not in INTERPOLATIONS:
        files.append(Path(args.init))
    return files


def _cmd_solve(args: argparse.Namespace) -> int:
    problem = load_problem(args.problem)
    out_path = check_output_file(args.out)  # before the work, not after the whole batch
    check_not_inputs(solve_outputs(out_path), solve_inputs(args, problem))
    if out_path.suffix.lower() == ".jsonl":
        raise InputError(f"--out {out_path}: the iteration log goes to OUT.jsonl; name the trajectories OUT.npz")
    X0 = _states(problem, args.states, args.set, args.limit)
    settings = problem.ptr.with_overrides(
        w_nu=args.w_nu, w_tr=args.w_tr, stop=args.stop, max_iterations=args.max_iterations
    )
    init = make_initializer(problem, args.init, X0)
    guesses = [init.guess(x0) for x0 in X0]
    t_f = initial_final_times(problem, init, X0)
    execution = problem.settings.execution
    ex = make_executor(
        args.workers if args.workers is not None else execution.workers, args.scheduler or execution.scheduler
    )
    if len(X0) == 1 and not args.scheduler:
        ex.close()
        res = _solve_one_live(
            problem, X0[0], guesses[0], settings, out_path, args.quiet, None if t_f is None else float(t_f[0])
        )
        return _finish_solve(args, problem, init, settings, X0, res, out_path)
    try:
        with progress_bar(args.quiet) as bar:
            task = bar.add_task(f"PTR ({settings.stop} stop, {init.name})", total=len(X0))
            res = solve_batch(
                problem,
                X0,
                guesses,
                settings,
                ex,
                failure_dir=str(out_path.with_suffix("")) + "_failures",
                progress=lambda n: bar.advance(task, n),
                t_f=t_f,
            )
    finally:
        ex.close()
    return _finish_solve(args, problem, init, settings, X0, res, out_path)


def _finish_solve(
    args: argparse.Namespace,
    problem: Problem,
    init: Initializer,
    settings: PTRSettings,
    X0: np.ndarray,
    res: BatchResult,
    out_path: Path,
) -> int:
    out_path, _ = write_with_fallback(
        out_path, lambda path: save_trajectories(path, problem, res.X, res.U, **res.arrays())
    )
    lines = "".join(json.dumps({"trajectory": i, **r}) + "\n" for i, recs in enumerate(res.records) for r in recs)
    log, _ = write_with_fallback(out_path.with_suffix(".jsonl"), lambda path: atomic_text(path, lines))
    held = why.explain(problem, settings, res, str(out_path.with_suffix("")) + "_failures")
    singular = why.singular_summary(res.records)
    restarted = why.restart_summary(res)
    if args.json:
        ok = res.converged
        out.print_json(
            json.dumps(
                {
                    "converged": int(ok.sum()),
                    "n": int(ok.size),
                    "iterations_mean": float(res.iterations[ok].mean()) if ok.any() else None,
                    "cost_mean": float(res.cost[ok].mean()) if ok.any() else None,
                    "seconds": res.seconds,
                    "out": str(out_path),
                    "unconverged": [h.as_dict() for h in held],
                    "singular": singular,
                    "restarts": restarted,
                }
            )
        )
    else:
        out.print(
            summary_table(
                f"PTR from {init.name} on {len(X0)} states (w_nu={settings.w_nu:g}, "
                f"w_tr={settings.w_tr:g}, stop={settings.stop})",
                res,
                res.seconds,
            )
        )
        failed = np.flatnonzero(~res.converged)
        if failed.size:
            out.print(
                f"{failed.size} not converged: "
                + ", ".join(f"#{i} ({res.status[i]})" for i in failed[:10])
                + (" ..." if failed.size > 10 else ""),
                markup=False,
            )
        for h in held[: why.MAX_EXPLAINED]:
            for line in h.lines(settings):
                out.print(line, markup=False)
        if singular is not None:
            out.print(singular, markup=False)
        if restarted is not None:
            out.print(restarted, markup=False)
        out.print(f"wrote {out_path} and {log}", markup=False)
    return 0 if res.converged.any() else 1


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("solve", help="PTR from an initial guess for many initial states")
    s.add_argument("problem", type=Path)
    s.add_argument("--states", type=Path, help="CSV of initial states (default: a set of the problem)")
    s.add_argument("--set", default="train", help="which initial-state set of the problem (default: train)")
    s.add_argument("--limit", type=count_flag(1), help="only the first N states")
    s.add_argument(
        "--init",
        default="straight-line",
        help="straight-line | slerp | RUN_DIR (a trained policy) | "
        "FILE.npz (X, U [, t_f]) | FILE.csv (waypoints: t,<state>,..., t in seconds; with a free "
        "t_f the guess spans the later of t_f.guess and the last waypoint, at most t_f.max)",
    )
    s.add_argument("--w-nu", type=setting_flag(PTRSettings, "w_nu"), dest="w_nu")
    s.add_argument("--w-tr", type=setting_flag(PTRSettings, "w_tr"), dest="w_tr")
    s.add_argument("--stop", choices=choices_of(PTRSettings, "stop"))  # the Literal type's values
    s.add_argument(
        "--max-iterations",
        type=setting_flag(PTRSettings, "max_iterations"),
        dest="max_iterations",
        metavar="N",
        help="ptr.max_iterations: the paper rule's iteration limit (also the optimal stop's for the rule to hold)",
    )
    s.add_argument(
        "--workers", type=setting_flag(ExecutionSettings, "workers"), help="processes (0 = all cores, 1 = in-process)"
    )
    s.add_argument("--scheduler", help="Dask scheduler address")
    s.add_argument("--out", type=Path, required=True, help="output .npz")
    s.set_defaults(fn=_cmd_solve)
