"""The imitation baseline fitted on a spare worker while GPS's polish runs on one thread
(``Experiment._imitation_alongside``, ``LocalExecutor.background``): the same baseline bit for
bit as fitted after the polish, nothing written by a run that fails meanwhile."""

from __future__ import annotations

import operator
from pathlib import Path

import pytest

from gps_casadi.errors import RunError
from gps_casadi.formats.rundir import RunDir
from gps_casadi.learning.network import policy_fingerprint
from gps_casadi.pipeline import events as ev
from gps_casadi.util.parallel import LocalExecutor, SerialExecutor

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "tests" / "data" / "rocket_tiny.yaml"


def tiny_with_polish(tmp_path: Path) -> Path:
    """The tiny problem with a polish (its paper settings have none): a phase on one thread."""
    f = tmp_path / "tiny_polish.yaml"
    f.write_text(f"extends: {TINY}\ngps:\n  train: {{polish_steps: 300}}\n")
    return f


def said(events: list) -> list[str]:
    return [e.text for e in events if isinstance(e, ev.Message)]


def test_background_is_a_spare_worker_of_a_local_pool_only():
    assert SerialExecutor().background(abs, -3) is None
    ex = LocalExecutor(2)
    try:
        pending = ex.background(operator.neg, 3)
        assert pending is not None and pending.result() == -3
    finally:
        ex.close()


def test_the_baseline_fitted_alongside_the_polish_is_the_one_fitted_after_it(tmp_path, monkeypatch):
    from gps_casadi.pipeline import experiment, run_experiment

    problem = tiny_with_polish(tmp_path)
    seen: list = []
    run_experiment(problem, tmp_path / "alongside", workers=2, evaluate=False, on_event=seen.append)
    assert "imitation: fitting on a spare worker alongside the polish" in said(seen)

    monkeypatch.setattr(experiment, "background_imitation", lambda *args: None)
    after: list = []
    run_experiment(problem, tmp_path / "after", workers=2, evaluate=False, on_event=after.append)
    assert not any("alongside" in text for text in said(after))

    a, b = RunDir(tmp_path / "alongside"), RunDir(tmp_path / "after")
    assert policy_fingerprint(a.imitation) == policy_fingerprint(b.imitation)
    assert a.imitation_log.read_bytes() == b.imitation_log.read_bytes()
    assert policy_fingerprint(a.policy) == policy_fingerprint(b.policy)  # GPS's own result untouched
    summary = [t.split(" in ")[0] for t in said(seen) + said(after) if t.startswith("imitation: ") and "pairs" in t]
    assert len(summary) == 2 and summary[0] == summary[1]  # the same pairs and kept step, but for the seconds


def test_a_run_that_fails_during_the_polish_writes_no_baseline(tmp_path, monkeypatch):
    from gps_casadi.learning.gps import GPSRun
    from gps_casadi.pipeline import run_experiment

    def failing_polish(self, it):
        raise RunError("the polish failed")

    monkeypatch.setattr(GPSRun, "polish", failing_polish)
    seen: list = []
    with pytest.raises(RunError, match="the polish failed"):
        run_experiment(tiny_with_polish(tmp_path), tmp_path / "run", workers=2, evaluate=False, on_event=seen.append)
    assert "imitation: fitting on a spare worker alongside the polish" in said(seen)
    assert not RunDir(tmp_path / "run").imitation.is_file()
