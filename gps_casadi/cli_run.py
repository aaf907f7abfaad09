"""``gps-casadi run`` (the GPS pipeline) and ``gps-casadi rollout``."""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import yaml
from rich.table import Table

from .cli_solve import out, progress_bar
from .errors import InputError


def _run_table() -> Table:
    t = Table(title="guided policy search")
    for c in ("iter", "update [s]", "samples", "train loss", "train [s]", "val cost", "ΔJ", "val max c", "val |Δr_f|"):
        t.add_column(c, justify="right")
    return t


def _cmd_run(args: argparse.Namespace) -> int:
    from .evaluate import policy_rollout_ivp, rollout_metrics
    from .executor import make_executor
    from .gps import GPSRun
    from .spec import load_problem

    problem = load_problem(args.problem)
    run_dir = Path(args.out) if args.out else Path("runs") / Path(args.problem).stem
    if run_dir.exists() and any(run_dir.glob("checkpoints/iter_*.pt")) and not args.resume:
        raise InputError(f"{run_dir}: holds checkpoints of an earlier run; pass --resume to continue it "
                         "or --out for a new directory")
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(yaml.safe_dump({"problem": str(Path(args.problem).resolve()),
                                                         "model": problem.model.file,
                                                         "settings": problem.settings}, sort_keys=False))
    ex = make_executor(args.workers if args.workers is not None else problem.settings["execution"]["workers"],
                       args.scheduler or problem.settings["execution"]["scheduler"])
    t_start = time.perf_counter()
    t_imitation = 0.0
    table = _run_table()
    try:
        with progress_bar(args.quiet) as bar:
            def progress(desc: str, total: int):
                task = bar.add_task(desc, total=total)
                return lambda n: bar.advance(task, n)

            run = GPSRun(problem, run_dir, ex, say=lambda s: bar.console.print(s, markup=False), progress=progress)

            def on_iteration(log) -> None:
                vm = log.val_metrics
                table.add_row(str(log.iteration), f"{log.t_update:.1f}", str(log.n_samples), f"{log.train_loss:.2e}",
                              f"{log.t_train:.1f}", f"{log.val_cost:.5f}", f"{log.dJ:+.2e}",
                              f"{vm.get('max_violation', float('nan')):.4f}", f"{vm.get('final_r', float('nan')):.4f}")
                bar.console.print(f"GPS iteration {log.iteration}: update {log.t_update:.1f} s, train {log.t_train:.1f} s "
                                  f"(loss {log.train_loss:.2e}), validation cost {log.val_cost:.5f} (ΔJ {log.dJ:+.2e})",
                                  markup=False)

            state = run.run(resume=args.resume, stop_after=args.stop_after, on_iteration=on_iteration)
            if problem.gps["baseline"] == "imitation" and not (run_dir / "imitation.pt").is_file():
                from .evaluation.imitation import train_imitation

                t_imitation = time.perf_counter()
                train_imitation(problem, run_dir, run.datasets(), ex, progress=progress,
                                say=lambda s: bar.console.print(s, markup=False))
                t_imitation = time.perf_counter() - t_imitation
    finally:
        ex.close()
    t_gps = time.perf_counter() - t_start - t_imitation
    if not args.quiet:
        out.print(table)
    # Independent evaluation: closed-loop rollouts integrated by solve_ivp (DOP853)
    t0 = time.perf_counter()
    data = run.datasets()
    metrics: dict = {"gps_iterations": state.iteration, "stopped_by_eps_J": state.stopped,
                     "train_states": len(data["train"]), "train_grid": len(data["train_all"]),
                     "iterations": state.logs, "seconds_gps": t_gps}
    # the deployed policy (network + input projection), and the network alone for comparison
    variants = [("_ivp", run.projection)] + ([("_ivp_network", None)] if run.projection is not None else [])
    for suffix, proj in variants:
        for name in ("validation", "test"):
            Xr, Ur = policy_rollout_ivp(problem, run.policy, data[name], proj)
            metrics[name + suffix] = rollout_metrics(problem, Xr, Ur)
    metrics["seconds_evaluation"] = time.perf_counter() - t0
    phases = {"trajectory_update+samples": sum(lg["t_update"] for lg in state.logs),
              "training": sum(lg["t_train"] for lg in state.logs),
              "validation": sum(lg["t_validate"] for lg in state.logs)}
    metrics["seconds_phases"] = phases
    (run_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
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
        out.print(f"GPS: {state.iteration} iterations in {t_gps:.1f} s (" +
                  ", ".join(f"{k} {v:.1f} s" for k, v in phases.items()) + f"); wrote {run_dir}", markup=False)
    from .cli_evaluate import evaluate_with_progress

    evaluate_with_progress(run_dir, None, None, (2, 3), args.workers, args.quiet)
    if not args.quiet:
        out.print(f"run: {time.perf_counter() - t_start:.1f} s in total", markup=False)
    return 0


def _cmd_rollout(args: argparse.Namespace) -> int:
    from .evaluate import policy_rollout_ivp, rollout_metrics
    from .policy import deployed_projection, load_policy
    from .spec import load_problem
    from .states import read_states_csv
    from .trajectories import save_trajectories

    run = Path(args.run_dir)
    cfg_path = run / "config.yaml"
    if not cfg_path.is_file():
        raise InputError(f"{run}: not a run directory (no config.yaml); create one with `gps-casadi run`")
    cfg = yaml.safe_load(cfg_path.read_text())
    problem = load_problem(cfg["problem"])
    policy, _ = load_policy(run / "policy.pt")
    X0 = read_states_csv(args.states, problem.model)
    X, U = policy_rollout_ivp(problem, policy, X0, deployed_projection(problem))
    save_trajectories(args.out, problem, X, U)
    m = rollout_metrics(problem, X, U)
    out.print_json(json.dumps(m)) if args.json else out.print(
        ", ".join(f"{k} {v:.5f}" for k, v in m.items()) + f"; wrote {args.out}", markup=False)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser("run", help="the whole pipeline: data sets, GPS training, evaluation")
    r.add_argument("problem", type=Path)
    r.add_argument("--out", type=Path, help="run directory (default runs/<problem name>)")
    r.add_argument("--resume", action="store_true", help="continue from the last checkpoint")
    r.add_argument("--workers", type=int, help="processes (0 = all cores)")
    r.add_argument("--scheduler", help="Dask scheduler address (tcp://host:port)")
    r.add_argument("--stop-after", type=int, dest="stop_after", help=argparse.SUPPRESS)
    r.set_defaults(fn=_cmd_run)
    ro = sub.add_parser("rollout", help="roll a trained policy out through the nonlinear dynamics")
    ro.add_argument("run_dir", type=Path)
    ro.add_argument("--states", type=Path, required=True)
    ro.add_argument("--out", type=Path, required=True)
    ro.add_argument("--json", action="store_true")
    ro.set_defaults(fn=_cmd_rollout)
