"""``gps-casadi run``: the GPS pipeline (data sets, Algorithm 1, the independent evaluation).

The stages are :func:`gps_casadi.pipeline.run_experiment`'s; this verb renders their events:
the GPS table and the solve_ivp table on stdout, progress bars and messages on stderr.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.table import Table

from ..dynamics.metrics import final_error_keys
from ..pipeline import events as ev
from ..spec.settings import ExecutionSettings
from .console import out
from .evaluate import EvaluationConsole
from .flags import count_flag, setting_flag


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


def _ivp_table(run_dir: Path, metrics: dict) -> Table:
    """The solve_ivp check's metrics per set, the network alone beside the deployed policy."""
    t = Table(title=f"policy rollouts (solve_ivp DOP853), run {run_dir}")
    t.add_column("set")
    keys = list(metrics["validation_ivp"])
    for k in keys:
        t.add_column(k, justify="right")
    for key in [k for k in metrics if k.endswith(("_ivp", "_ivp_network"))]:
        label = key.replace("_ivp_network", " (network alone, no input projection)").replace("_ivp", "")
        t.add_row(label, *[f"{metrics[key][k]:.4f}" for k in keys])
    return t


class RunConsole(EvaluationConsole):
    """The evaluation's rendering, plus the GPS table (a row per iteration, printed with the
    solve_ivp table once metrics.json is written), a line per iteration and the totals."""

    def __init__(self, quiet: bool):
        super().__init__(quiet)
        self.table: Table | None = None
        self.final_keys: list[str] = []

    def __call__(self, event: ev.Event) -> None:
        if isinstance(event, ev.RunStarted):
            self.final_keys = final_error_keys(event.problem)
            self.table = _run_table(self.final_keys)
            self.open_bar()
        elif isinstance(event, ev.GPSIterationDone):
            self._iteration(event)
        elif isinstance(event, ev.PolicyChecked):
            self.close_bar()
            self._checked(event)
        elif isinstance(event, ev.RunFinished):
            if not self.quiet:
                out.print(f"run: {event.seconds:.1f} s in total", markup=False)
        else:
            super().__call__(event)

    def _iteration(self, e: ev.GPSIterationDone) -> None:
        member = "" if e.member is None else f"{e.member + 1}."
        vm = e.val_metrics
        assert self.table is not None
        self.table.add_row(
            f"{member}{e.iteration}",
            f"{e.t_update:.1f}",
            str(e.n_samples),
            f"{e.train_loss:.2e}",
            f"{e.t_train:.1f}",
            f"{e.val_cost:.5f}",
            f"{e.dJ:+.2e}",
            f"{vm.get('max_violation', float('nan')):.4f}",
            *(f"{vm.get('final_' + k, float('nan')):.4f}" for k in self.final_keys),
        )
        steps = "" if e.optimal_steps is None else f" ({e.optimal_steps:.1f} optimal steps per trajectory)"
        self.open_bar().console.print(
            f"GPS iteration {member}{e.iteration}: update {e.t_update:.1f} s{steps}, train {e.t_train:.1f} s "
            f"(loss {e.train_loss:.2e}), validation cost {e.val_cost:.5f} (ΔJ {e.dJ:+.2e})",
            markup=False,
        )

    def _checked(self, e: ev.PolicyChecked) -> None:
        if self.quiet:
            return
        metrics = dict(e.metrics)
        if self.table is not None:
            out.print(self.table)
        out.print(_ivp_table(e.run_dir, metrics))
        out.print(
            f"GPS: {e.iterations} iterations in {e.seconds_gps:.1f} s ("
            + ", ".join(f"{k} {v:.1f} s" for k, v in metrics["seconds_phases"].items())
            + f"); wrote {e.run_dir}",
            markup=False,
        )


def _cmd_run(args: argparse.Namespace) -> int:
    # torch lives in the learning layer: the pipeline's stages are imported only by the verbs that learn
    from ..pipeline import run_experiment

    with RunConsole(args.quiet) as console:
        run_experiment(
            args.problem,
            args.out,
            resume=args.resume,
            workers=args.workers,
            scheduler=args.scheduler,
            stop_after=args.stop_after,
            on_event=console,
        )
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
