"""The console: one place for output streams, progress bars and the tables the verbs print."""

from __future__ import annotations

import sys

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table
from rich.text import Text

from ..scp.batch import BatchResult
from ..scp.ptr import IterationRecord

# results go to stdout; progress, warnings and errors to stderr
out = Console(highlight=False, soft_wrap=True, width=None if sys.stdout.isatty() else 160)
err = Console(stderr=True, highlight=False, soft_wrap=True)


def print_error(message: str) -> None:
    err.print(Text("error: ", style="bold red") + Text(message), highlight=False, soft_wrap=True)


def warn_line(message: str) -> None:
    """``warning: message`` in one line on stderr."""
    text = message.removeprefix("gps-casadi: ")
    err.print(Text("warning: ", style="bold yellow") + Text(text), highlight=False, soft_wrap=True)


def print_warning(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ANN001
    """``warnings.showwarning`` for the CLI: one line, no source line (the library's warnings are
    written for the user, not for a developer)."""
    warn_line(str(message))


def progress_bar(quiet: bool) -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        disable=quiet,
        transient=False,
    )


def summary_table(title: str, res: BatchResult, seconds: float) -> Table:
    """Converged count, iterations mean/median/std (converged only), final mass, time per iteration."""
    t = Table(title=title)
    for c in (
        "converged",
        "iter mean",
        "iter median",
        "iter std",
        "paper-rule iter mean",
        "cost mean",
        "time / iteration",
        "in Clarabel",
        "wall",
    ):
        t.add_column(c, justify="right")
    ok = res.converged
    its = res.iterations[ok]
    pit = res.paper_iterations[res.paper_iterations > 0]
    n_it = sum(len(r) for r in res.records)
    total = sum(r["t_discretize"] + r["t_write"] + r["t_solve"] for rs in res.records for r in rs)
    per_it = total / max(n_it, 1)
    in_clarabel = (
        sum(r.get("t_in_clarabel", float("nan")) for rs in res.records for r in rs) / total if total else float("nan")
    )
    t.add_row(
        f"{ok.sum()}/{ok.size}",
        f"{its.mean():.2f}" if its.size else "-",
        f"{np.median(its):.1f}" if its.size else "-",
        f"{its.std():.2f}" if its.size else "-",
        f"{pit.mean():.2f}" if pit.size else "-",
        f"{res.cost[ok].mean():.6f}" if ok.any() else "-",
        f"{per_it * 1e3:.1f} ms",
        f"{in_clarabel:.0%}" if np.isfinite(in_clarabel) else "-",
        f"{seconds:.1f} s",
    )
    return t


ITERATION_COLUMNS = (
    ("iteration", "it", "{:d}"),
    ("cost", "cost", "{:.6f}"),
    ("J_vc", "J_vc", "{:.2e}"),
    ("J_tr", "J_tr", "{:.2e}"),
    ("vb", "Σ vb", "{:.1e}"),
    ("max_defect", "defect", "{:.1e}"),
    ("w_tr", "w_tr", "{:.3g}"),
    ("status", "status", "{}"),
    ("ipm_iterations", "IPM", "{:d}"),
    ("t_discretize", "disc [ms]", "{:.2f}"),
    ("t_write", "write [ms]", "{:.2f}"),
    ("t_solve", "solve [ms]", "{:.2f}"),
)


def iteration_table(title: str) -> Table:
    """The per-iteration PTR table; its columns are IterationRecord fields (as in the JSON log)."""
    t = Table(title=title)
    for _, head, _ in ITERATION_COLUMNS:
        t.add_column(head, justify="right")
    return t


def add_iteration_row(t: Table, rec: IterationRecord) -> None:
    vals = []
    for field, _, fmt in ITERATION_COLUMNS:
        v = getattr(rec, field)
        vals.append(fmt.format(v * 1e3 if field.startswith("t_") else v))
    t.add_row(*vals)
