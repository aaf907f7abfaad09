"""``gps-casadi run``: the GPS pipeline (data sets, Algorithm 1, the independent evaluation)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from rich.table import Table

from ..errors import InputError
from ..formats.rundir import MANIFEST, check_resumable, run_sets, write_run_spec
from ..spec.problem import Problem, load_problem
from ..spec.settings import ExecutionSettings
from ..util.atomic import atomic_text
from ..util.files import check_output_dir
from ..util.parallel import make_executor
from .console import out, progress_bar
from .evaluate import evaluate_with_progress
from .flags import count_flag, setting_flag
from .output import write_with_fallback


def _run_table(final_keys: list[str]) -> Table:
    """The GPS table: one final-error column per state group with fixed final values, named after
    the model's own groups (``val |Δr_f|`` on the rocket)."""
    t = Table(title="guided policy search")
    for c in (
        "iter",
        "update [s]",
        "samples",
        "train loss",
        "train [s]",
        "val cost",
        "ΔJ",
        "val max c",
        *(f"val |Δ{k}_f|" for k in final_keys),
    ):
        t.add_column(c, justify="right")
    return t


def check_run_start(problem: Problem, run_dir: Path, resume: bool) -> None:
    """Everything that can refuse a run, checked before anything is written or solved: the sets
    the pipeline needs, a writable directory, and a directory that is new, or resumed with the
    problem it was made from."""
    needed = run_sets(problem)
    missing = [name for name in needed if name not in problem.sets]
    if missing:
        raise InputError(
            f"{problem.file}: `run` needs the initial-state sets {', '.join(needed)}; "
            f"missing: {', '.join(missing)} (under initial_states)"
        )
    check_output_dir(run_dir)
    has_checkpoints = run_dir.is_dir() and (
        any(run_dir.glob("checkpoints/iter_*.pt")) or any(run_dir.glob("members/*/checkpoints/iter_*.pt"))
    )
    if has_checkpoints and not resume:
        raise InputError(
            f"{run_dir}: holds checkpoints of an earlier run; pass --resume to continue it or --out for a new directory"
        )
    if resume and (has_checkpoints or (run_dir / MANIFEST).is_file()):
        check_resumable(run_dir, problem)


def _ivp_check(problem, run_dir: Path, data: dict, project: bool, ex, progress) -> dict:
    """The independent check of the policy: closed-loop rollouts integrated by solve_ivp
    (DOP853, ZOH inputs) from the validation and test states, one task per state on the
    executor, for the deployed policy (network + input projection) and the network alone."""
    from ..dynamics.metrics import rollout_metrics
    from ..evaluation.run import ivp_rollouts

    out: dict = {}
    variants = [("_ivp", project)] + ([("_ivp_network", False)] if project else [])
    for suffix, proj in variants:
        for name in ("validation", "test"):
            adv = progress(f"solve_ivp check: policy{suffix.replace('_ivp', '')}, {name}", len(data[name]))
            X, U, T = ivp_rollouts(problem, run_dir / "policy.pt", data[name], proj, ex, adv)
            out[name + suffix] = rollout_metrics(problem, X, U, T)
    return out


def _cmd_run(args: argparse.Namespace) -> int:
    # torch lives in the learning layer: imported only by the verbs that learn
    from ..dynamics.metrics import final_error_keys
    from ..learning.gps import GPSRun

    problem = load_problem(args.problem)
    run_dir = Path(args.out) if args.out else Path("runs") / Path(args.problem).stem
    check_run_start(problem, run_dir, args.resume)
    execution = problem.settings.execution
    # the executor (a scheduler connection) before the directory claims the problem: a refused
    # start leaves an existing run directory as it was
    ex = make_executor(
        args.workers if args.workers is not None else execution.workers, args.scheduler or execution.scheduler
    )
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        write_run_spec(run_dir, problem)
    except BaseException:
        ex.close()
        raise
    t_start = time.perf_counter()
    final_keys = final_error_keys(problem)
    table = _run_table(final_keys)
    t_imitation = 0.0
    try:
        with progress_bar(args.quiet) as bar:

            def progress(desc: str, total: int):
                task = bar.add_task(desc, total=total)
                return lambda n: bar.advance(task, n)

            run = GPSRun(problem, run_dir, ex, say=lambda s: bar.console.print(s, markup=False), progress=progress)

            def on_iteration(log, member: str = "") -> None:
                vm = log.val_metrics
                table.add_row(
                    f"{member}{log.iteration}",
                    f"{log.t_update:.1f}",
                    str(log.n_samples),
                    f"{log.train_loss:.2e}",
                    f"{log.t_train:.1f}",
                    f"{log.val_cost:.5f}",
                    f"{log.dJ:+.2e}",
                    f"{vm.get('max_violation', float('nan')):.4f}",
                    *(f"{vm.get('final_' + k, float('nan')):.4f}" for k in final_keys),
                )
                bar.console.print(
                    f"GPS iteration {member}{log.iteration}: update {log.t_update:.1f} s, train {log.t_train:.1f} s "
                    f"(loss {log.train_loss:.2e}), validation cost {log.val_cost:.5f} (ΔJ {log.dJ:+.2e})",
                    markup=False,
                )

            members = None
            if problem.gps.ensemble > 1:
                from ..learning.ensemble import run_ensemble

                run.datasets()  # once, shared by the members
                members = run_ensemble(
                    problem,
                    run_dir,
                    ex,
                    say=lambda s: bar.console.print(s, markup=False),
                    progress=progress,
                    stop_after=args.stop_after,
                    on_iteration=lambda j, log: on_iteration(log, f"{j + 1}."),
                )
                state = members[-1]
            else:
                state = run.run(resume=args.resume, stop_after=args.stop_after, on_iteration=on_iteration)
            if problem.gps.baseline == "imitation" and not (run_dir / "imitation.pt").is_file():
                from ..learning.imitation import train_imitation

                t_imitation = time.perf_counter()
                train_imitation(
                    problem,
                    run_dir,
                    run.datasets(),
                    ex,
                    progress=progress,
                    say=lambda s: bar.console.print(s, markup=False),
                )
                t_imitation = time.perf_counter() - t_imitation
            t0 = time.perf_counter()
            ivp = _ivp_check(problem, run_dir, run.datasets(), run.projection is not None, ex, progress)
            t_ivp = time.perf_counter() - t0
    finally:
        ex.close()
    t_gps = time.perf_counter() - t_start - t_imitation
    if not args.quiet:
        out.print(table)
    data = run.datasets()
    metrics: dict = {
        "gps_iterations": state.iteration,
        "stopped_by_eps_J": state.stopped,
        "train_states": len(data["train"]),
        "train_grid": len(data["train_all"]),
        "iterations": state.logs,
        "seconds_gps": t_gps,
    }
    if run.polish_log is not None:
        metrics["polish"] = run.polish_log
    if members is not None:  # gps.ensemble: every member's iterations; the totals below add them up
        metrics["members"] = [
            {"seed": problem.gps.seed + j, "gps_iterations": st.iteration, "iterations": st.logs}
            for j, st in enumerate(members)
        ]
        metrics["gps_iterations"] = sum(st.iteration for st in members)
    metrics.update(ivp)
    metrics["seconds_evaluation"] = t_ivp
    all_logs = [lg for st in (members or [state]) for lg in st.logs]
    phases = {
        "trajectory_update+samples": sum(lg["t_update"] for lg in all_logs),
        "training": sum(lg["t_train"] for lg in all_logs),
        "validation": sum(lg["t_validate"] for lg in all_logs),
    }
    metrics["seconds_phases"] = phases
    write_with_fallback(run_dir / "metrics.json", lambda path: atomic_text(path, json.dumps(metrics, indent=2)))
    t = Table(title=f"policy rollouts (solve_ivp DOP853), run {run_dir}")
    t.add_column("set")
    keys = list(metrics["validation_ivp"])
    for k in keys:
        t.add_column(k, justify="right")
    for key in [k for k in metrics if k.endswith(("_ivp", "_ivp_network"))]:
        label = key.replace("_ivp_network", " (network alone, no input projection)").replace("_ivp", "")
        t.add_row(label, *[f"{metrics[key][k]:.4f}" for k in keys])
    if not args.quiet:
        out.print(t)
        out.print(
            f"GPS: {state.iteration} iterations in {t_gps:.1f} s ("
            + ", ".join(f"{k} {v:.1f} s" for k, v in phases.items())
            + f"); wrote {run_dir}",
            markup=False,
        )
    evaluate_with_progress(run_dir, None, None, (2, 3), args.workers, args.quiet, trust_code=True)  # our own run
    if not args.quiet:
        out.print(f"run: {time.perf_counter() - t_start:.1f} s in total", markup=False)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser("run", help="the whole pipeline: data sets, GPS training, evaluation")
    r.add_argument("problem", type=Path)
    r.add_argument("--out", type=Path, help="run directory (default runs/<problem name>)")
    r.add_argument("--resume", action="store_true", help="continue from the last checkpoint")
    r.add_argument("--workers", type=setting_flag(ExecutionSettings, "workers"), help="processes (0 = all cores)")
    r.add_argument("--scheduler", help="Dask scheduler address (tcp://host:port)")
    r.add_argument("--stop-after", type=count_flag(1), dest="stop_after", help=argparse.SUPPRESS)
    r.set_defaults(fn=_cmd_run)
