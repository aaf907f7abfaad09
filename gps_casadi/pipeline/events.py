"""What a run reports while it works: small typed records passed to an ``on_event`` callback.

The pipeline renders nothing. ``gps-casadi run`` and ``evaluate`` turn these events into the
console's tables and progress bars (``cli/run.py``, ``cli/evaluate.py``); a library user may
print them, log them or ignore them. Every field is plain data (paths, numbers, mappings) except
the problem, which the tables need for their columns.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ..spec.problem import Problem


@dataclass(frozen=True)
class RunStarted:
    """The run directory is claimed (locked, its copies and manifest written)."""

    run_dir: Path
    problem: Problem
    resume: bool


@dataclass(frozen=True)
class StageStarted:
    stage: str


@dataclass(frozen=True)
class StageFinished:
    """A stage ended; ``skipped`` when its outputs existed and were valid, so it did nothing."""

    stage: str
    seconds: float
    skipped: bool = False


@dataclass(frozen=True)
class GPSIterationDone:
    """One iteration of Algorithm 1 (``member``: the ensemble member's 0-based index, or None)."""

    iteration: int
    member: int | None
    n_samples: int
    train_loss: float
    val_cost: float
    dJ: float
    t_update: float
    t_train: float
    val_metrics: Mapping[str, float] = field(default_factory=dict)
    optimal_steps: float | None = None  # optimal mode: the mean plain PTR steps per trajectory


@dataclass(frozen=True)
class ProgressStarted:
    """A unit of work of ``total`` steps begins; ``task`` names it in later ProgressAdvanced."""

    task: int
    description: str
    total: int


@dataclass(frozen=True)
class ProgressAdvanced:
    task: int
    n: int


@dataclass(frozen=True)
class Message:
    """A line for the user (what a stage found or decided)."""

    text: str


@dataclass(frozen=True)
class WarningLine:
    """A line the user should not miss (a file recomputed, a result written elsewhere)."""

    text: str


@dataclass(frozen=True)
class PolicyChecked:
    """GPS, the baseline and the solve_ivp check are done and ``metrics.json`` is written.

    ``metrics`` is its content; ``iterations`` the GPS iterations of the (last) policy trained,
    ``seconds_gps`` the wall time from the claim through the check, the baseline's excluded."""

    run_dir: Path
    metrics_file: Path
    metrics: Mapping[str, Any]
    iterations: int
    seconds_gps: float


@dataclass(frozen=True)
class EvaluationWritten:
    """``evaluate``'s files are written into ``out_dir``; ``result`` is its metrics.json."""

    out_dir: Path
    problem: Problem
    result: Mapping[str, Any]


@dataclass(frozen=True)
class RunFinished:
    run_dir: Path
    seconds: float


Event = (
    RunStarted
    | StageStarted
    | StageFinished
    | GPSIterationDone
    | ProgressStarted
    | ProgressAdvanced
    | Message
    | WarningLine
    | PolicyChecked
    | EvaluationWritten
    | RunFinished
)
OnEvent = Callable[[Event], None]


def ignore(event: Event) -> None:
    """The default callback: a run that reports to nobody."""


class Reporter:
    """The callbacks the lower layers take (``say``, ``progress(description, total)``), as events."""

    def __init__(self, on_event: OnEvent | None):
        self._on_event: OnEvent = on_event or ignore
        self._tasks = 0
        self._counts: dict[type, int] = {}

    def emit(self, event: Event) -> None:
        self._counts[type(event)] = self._counts.get(type(event), 0) + 1
        self._on_event(event)

    def count(self, kind: type) -> int:
        """How many events of ``kind`` were emitted (a stage that emitted none did nothing)."""
        return self._counts.get(kind, 0)

    def say(self, text: str) -> None:
        self.emit(Message(text))

    def warn(self, text: str) -> None:
        self.emit(WarningLine(text))

    def progress(self, description: str, total: int) -> Callable[[int], None]:
        """A new task of ``total`` steps; returns its ``advance(n)``."""
        self._tasks += 1
        task = self._tasks
        self.emit(ProgressStarted(task, description, total))

        def advance(n: int) -> None:
            self.emit(ProgressAdvanced(task, n))

        return advance
