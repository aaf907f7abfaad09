"""The pipeline as a library: a run's named, resumable stages over one run directory.

    from gps_casadi.pipeline import run_experiment
    result = run_experiment("problems/rocket_quick.yaml", out="runs/q", on_event=print)

Progress is reported as the typed events of :mod:`.events`; the stages are in
:mod:`.experiment` (docs/library.md). The events import nothing heavy; the stages import the
learning layer (torch), so they are loaded on first use: ``build`` and ``solve``, which import
the command line and with it this package's events, never load torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .events import (
    EvaluationWritten,
    Event,
    GPSIterationDone,
    Message,
    OnEvent,
    PolicyChecked,
    ProgressAdvanced,
    ProgressStarted,
    RunFinished,
    RunStarted,
    StageFinished,
    StageStarted,
    WarningLine,
)

if TYPE_CHECKING:
    from .experiment import STAGES, RunResult, evaluate_experiment, run_experiment

_STAGE_NAMES = ("STAGES", "RunResult", "evaluate_experiment", "run_experiment")

__all__ = [
    "STAGES",
    "Event",
    "EvaluationWritten",
    "GPSIterationDone",
    "Message",
    "OnEvent",
    "PolicyChecked",
    "ProgressAdvanced",
    "ProgressStarted",
    "RunFinished",
    "RunResult",
    "RunStarted",
    "StageFinished",
    "StageStarted",
    "WarningLine",
    "evaluate_experiment",
    "run_experiment",
]


def __getattr__(name: str) -> Any:
    """The stages (and torch with them) on first use."""
    if name in _STAGE_NAMES:
        from . import experiment

        return getattr(experiment, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
