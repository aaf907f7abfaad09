"""``gps-casadi evaluate RUN_DIR``: the paper's Tables 2 and 3 for a run, beside the published numbers."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from rich.progress import Progress, TaskID
from rich.table import Table

from ..errors import InputError
from ..pipeline import events as ev
from ..spec.settings import ExecutionSettings
from .console import out, progress_bar, warn_line
from .flags import setting_flag


def _f(v, digits: int = 4) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def table2_rich(problem, result: dict) -> list[Table]:
    from ..evaluation import paper
    from ..evaluation.metrics import columns

    tables = []
    on_paper = paper.applies_to(problem.model.name)
    for set_name, pols in result.get("table2", {}).items():
        t = Table(
            title=f"Table 2, {set_name} ({result['sets'][set_name]} states): means, deployed [median / p95 / max]"
        )
        t.add_column("metric")
        for p in pols:
            for v in pols[p]:
                t.add_column(f"{p} ({v})", justify="right")
        if on_paper:
            t.add_column("paper GPS", justify="right")
            t.add_column("paper imitation", justify="right")
        for c in columns(problem):
            cells = []
            for p in pols:
                for v in pols[p]:
                    d = pols[p][v][c.key]
                    cells.append(
                        _f(d["mean"])
                        + (f" [{_f(d['median'])} / {_f(d['p95'])} / {_f(d['max'])}]" if v == "deployed" else "")
                    )
            if on_paper:
                cells += [
                    _f(paper.TABLE2[set_name][k].get(c.key, float("nan"))) if set_name in paper.TABLE2 else "–"
                    for k in ("gps", "imitation")
                ]
            t.add_row(f"{c.label} [{c.unit}]", *cells)
        tables.append(t)
    return tables


def table3_rich(problem, result: dict) -> list[Table]:
    from ..evaluation.report import table3_rows

    t3 = result.get("table3")
    if not t3:
        return []
    t = Table(
        title=f"Table 3: PTR iterations on {result['sets']['test']} test states "
        f"(best of {len(t3['weights'])} weight pairs / default {tuple(t3['default'])}; success: the paper's stop "
        f"within {t3.get('max_iterations', problem.ptr.max_iterations)} iterations)"
    )
    for c in (
        "initializer",
        "selection",
        "success",
        "mean",
        "median",
        "std",
        "1st subproblem",
        "paper",
        "to optimum: iter",
        "ms",
        "J gap",
    ):
        t.add_column(c, justify="right")
    for r in table3_rows(problem, result):
        paper_cell = (
            f"{r['paper_success_rate']:.0%} {r['paper_mean']:.2f} / {r['paper_median']:.0f} / {r['paper_std']:.2f}"
            if np.isfinite(r["paper_mean"])
            else "–"
        )
        best = r["selection"] == "best"
        t.add_row(
            r["initializer"],
            r["selection"],
            f"{r['n_success']}/{r['n']} ({r['success_rate']:.0%})",
            _f(r["mean"], 2),
            _f(r["median"], 1),
            _f(r["std"], 2),
            f"{r['confirmed_fraction']:.0%}",
            paper_cell,
            _f(r["optimal_iterations_mean"], 1) if best else "",
            _f(r["optimal_seconds_mean"] * 1e3, 1) if best else "",
            f"{r['gap_mean']:.1e}" if best else "",
        )
    tables = [t]
    ro = t3.get("rollout_optimality")
    if ro:
        first = next(iter(ro.values()))
        tol, final_tol = first["tol"], first["final_tol"]
        g = Table(
            title=f"Deployed rollouts against the optimum on the {result['sets']['test']} test states: a hit meets "
            f"the final conditions within {final_tol:g} S_x, the gap J_rollout − J_opt is over the hits"
        )
        for c in ("policy", "states", "hits", "misses", "gap mean", "median", "max", f"within {tol:g}"):
            g.add_column(c, justify="right")
        for name, v in ro.items():
            g.add_row(
                name,
                str(v["n"]),
                str(v["n_hit"]),
                str(v["n_miss"]),
                f"{v['gap_mean']:.2e}",
                f"{v['gap_median']:.2e}",
                f"{v['gap_max']:.2e}",
                f"{v['n_within']}/{v['n']} ({v['within_tol']:.0%})",
            )
        tables.append(g)
    return tables


class EvaluationConsole:
    """Renders the pipeline's events: progress bars and messages on stderr while a stage works,
    Tables 2 and 3 on stdout once the evaluation is written (none with ``--quiet``)."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.bar: Progress | None = None
        self.tasks: dict[int, TaskID] = {}

    def open_bar(self) -> Progress:
        if self.bar is None:
            self.bar = progress_bar(self.quiet)
            self.bar.start()
        return self.bar

    def close_bar(self) -> None:
        if self.bar is not None:
            self.bar.stop()
            self.bar = None

    def __call__(self, event: ev.Event) -> None:
        if isinstance(event, ev.StageStarted) and event.stage == "evaluation":
            self.open_bar()
        elif isinstance(event, ev.ProgressStarted):
            self.tasks[event.task] = self.open_bar().add_task(event.description, total=event.total)
        elif isinstance(event, ev.ProgressAdvanced):
            self.open_bar().advance(self.tasks[event.task], event.n)
        elif isinstance(event, ev.Message):
            self.open_bar().console.print(event.text, markup=False)
        elif isinstance(event, ev.WarningLine):
            warn_line(event.text)
        elif isinstance(event, ev.EvaluationWritten):
            self.close_bar()
            if not self.quiet:
                for t in table2_rich(event.problem, dict(event.result)) + table3_rich(
                    event.problem, dict(event.result)
                ):
                    out.print(t)

    def __enter__(self) -> EvaluationConsole:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close_bar()  # a refused or failed stage ends its bar too


def _cmd_evaluate(args: argparse.Namespace) -> int:
    # the evaluation rolls policies out (the learning layer, torch): imported by the verbs that need it
    from ..pipeline import evaluate_experiment

    try:
        tables = tuple(int(x) for x in str(args.tables).split(",") if x.strip())
    except ValueError:
        raise InputError(f"--tables {args.tables!r}: expected a comma-separated list of 2 and 3") from None
    if not tables or set(tables) - {2, 3}:
        raise InputError(f"--tables {args.tables!r}: expected a comma-separated list of 2 and 3")
    with EvaluationConsole(args.quiet) as console:
        evaluate_experiment(
            args.run_dir,
            args.out,
            states=args.states,
            tables=tables,
            workers=args.workers,
            trust_code=args.trust_code,
            on_event=console,
        )
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser("evaluate", help="Tables 2 and 3 of the paper for a run directory, with a report")
    e.add_argument("run_dir", type=Path)
    e.add_argument("--states", type=Path, help="CSV of test states (default: the run's test set)")
    e.add_argument("--tables", default="2,3", help="which tables, e.g. 2 or 2,3 (default 2,3)")
    e.add_argument(
        "--workers", type=setting_flag(ExecutionSettings, "workers"), help="processes (0 = all cores, 1 = in-process)"
    )
    e.add_argument("--out", type=Path, help="output directory (default RUN_DIR/evaluation)")
    e.set_defaults(fn=_cmd_evaluate)
