"""The imitation baseline fitted on a spare worker while GPS's polish runs on one thread
(``Experiment._alongside_polish``, ``LocalExecutor.background``): the same baseline bit for
bit as fitted after the polish, nothing written by a run that fails meanwhile."""

from __future__ import annotations

import json
import operator
import os
import time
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

    def failing_polish(self, it, threads=None, spare_busy=None):
        raise RunError("the polish failed")

    monkeypatch.setattr(GPSRun, "polish", failing_polish)
    seen: list = []
    with pytest.raises(RunError, match="the polish failed"):
        run_experiment(tiny_with_polish(tmp_path), tmp_path / "run", workers=2, evaluate=False, on_event=seen.append)
    assert "imitation: fitting on a spare worker alongside the polish" in said(seen)
    assert not RunDir(tmp_path / "run").imitation.is_file()


def test_background_tasks_run_one_at_a_time_in_order():
    """Two background tasks on a two-worker pool take one core: the second starts after the first."""
    ex = LocalExecutor(2)
    try:
        ex.map(abs, [1, -2])  # the workers are up: what follows times the tasks, not the spawn
        t0 = time.perf_counter()
        first, second = ex.background(time.sleep, 0.4), ex.background(time.sleep, 0.4)
        assert first is not None and second is not None
        second.result()
        assert first.done() and time.perf_counter() - t0 >= 0.8
    finally:
        ex.close()


def without_seconds(value):
    """A metrics.json value without its wall-time entries (the one thing a schedule may change)."""
    if isinstance(value, dict):
        return {k: without_seconds(v) for k, v in value.items() if "seconds" not in k}
    if isinstance(value, list):
        return [without_seconds(v) for v in value]
    return value


def test_straight_line_rows_computed_alongside_the_polish_are_the_evaluations(tmp_path, monkeypatch):
    """Table 3's straight-line PTR, run on the spare worker after the baseline's fit, gives the
    evaluation the numbers it computes itself when nothing runs alongside."""
    from gps_casadi.evaluation import sweep
    from gps_casadi.pipeline import experiment, run_experiment

    computed: list[str] = []  # the initializers whose rows the evaluation itself computes
    own_rows = sweep.initializer_rows

    def recorded_rows(problem, states, name, *args, **kwargs):
        computed.append(name)
        return own_rows(problem, states, name, *args, **kwargs)

    monkeypatch.setattr(sweep, "initializer_rows", recorded_rows)  # this process only, not the workers
    problem = tiny_with_polish(tmp_path)
    seen: list = []
    run_experiment(problem, tmp_path / "alongside", workers=2, on_event=seen.append)
    assert "evaluation: PTR from straight-line on a spare worker alongside the polish" in said(seen)
    assert computed == ["gps", "imitation"]  # straight-line's came from the worker
    computed.clear()

    monkeypatch.setattr(experiment, "background_straight_line", lambda *args: None)
    after: list = []
    run_experiment(problem, tmp_path / "after", workers=2, on_event=after.append)
    assert not any("straight-line on a spare worker" in text for text in said(after))
    assert computed == ["gps", "imitation", "straight-line"]

    a, b = (json.loads((RunDir(tmp_path / n).evaluation / "metrics.json").read_text()) for n in ("alongside", "after"))
    assert without_seconds(a["table3"]) == without_seconds(b["table3"])
    assert a["table3"]["optimal"]["straight-line"]["iterations"]  # the rows are there, not empty
    assert without_seconds(a["table2"]) == without_seconds(b["table2"])


def test_straight_line_rows_are_used_only_for_their_problem_and_states():
    """Rows computed for other test states (or another problem's sources) are not the evaluation's."""
    from gps_casadi.evaluation.run import StraightLineRows
    from gps_casadi.scp.workspace import ProblemRef
    from gps_casadi.spec.problem import load_problem

    problem = load_problem(TINY)
    X0 = problem.sets["test"].states
    rows = StraightLineRows(ProblemRef.of(problem).digest, X0, rows=None)  # type: ignore[arg-type]
    assert rows.fits(problem, X0.copy())
    assert not rows.fits(problem, X0[:-1])
    assert not rows.fits(problem, X0 + 1e-12)
    assert not StraightLineRows("another digest", X0, rows=None).fits(problem, X0)  # type: ignore[arg-type]


def test_a_run_that_fails_after_the_baseline_stops_the_straight_line_task(tmp_path, monkeypatch):
    """A stage failing while the spare worker still runs the straight-line rows (here a task that
    would take a minute) stops the workers instead of waiting the task out."""
    from gps_casadi.pipeline import experiment, run_experiment

    def slow_rows(problem, X0, executor):
        return executor.background(time.sleep, 60.0)

    def failing_check(self):
        raise RunError("the solve_ivp check failed")

    aborted: list[bool] = []
    own_abort = LocalExecutor.abort

    def recorded_abort(self):
        aborted.append(True)
        own_abort(self)

    monkeypatch.setattr(experiment, "background_straight_line", slow_rows)
    monkeypatch.setattr(experiment.Experiment, "ivp_check", failing_check)
    monkeypatch.setattr(LocalExecutor, "abort", recorded_abort)
    with pytest.raises(RunError, match="the solve_ivp check failed"):
        run_experiment(tiny_with_polish(tmp_path), tmp_path / "run", workers=2)
    assert aborted


def test_a_run_reads_its_copies_problem_and_policies_once_for_the_polish_and_the_evaluation(tmp_path, monkeypatch):
    """The problem the straight-line rows alongside the polish were computed for is the one the
    evaluation reads its data sets and policies with: the run's copies are loaded once, the run
    directory read and its policies checked once (they were loaded twice, for the evaluation's
    event). Without a spare worker the evaluation loads them itself, once."""
    from gps_casadi.evaluation import run as evaluation_run
    from gps_casadi.pipeline import experiment, run_experiment

    problems: list = []  # the Problem objects loaded from the run's copies
    runs: list[Path] = []
    for module in (experiment, evaluation_run):
        own = module.load_run_problem

        def counted(d, *a, _own=own, **k):
            problems.append(_own(d, *a, **k))
            return problems[-1]

        monkeypatch.setattr(module, "load_run_problem", counted)
    own_load_run = experiment.load_run
    monkeypatch.setattr(experiment, "load_run", lambda d, *a, **k: runs.append(d) or own_load_run(d, *a, **k))
    for name, workers in (("alongside", 2), ("serial", 1)):
        problems.clear(), runs.clear()
        seen: list = []
        run_experiment(tiny_with_polish(tmp_path), tmp_path / name, workers=workers, on_event=seen.append)
        assert (len(problems), len(runs)) == (1, 1), name
        written = [e for e in seen if isinstance(e, ev.EvaluationWritten)]
        assert len(written) == 1 and written[0].problem is problems[0]


def test_the_polish_leaves_the_spare_workers_core_to_the_task_it_runs(tmp_path):
    """With ``execution.fit_threads: 0`` the fits take the cores the 2 workers leave idle; the
    polish takes one fewer while the evaluation's PTR from straight-line runs on a spare worker
    beside it (the imitation baseline stays in this process with a threaded plan), so the two
    never share a core (a second thread on a shared core made a step 2-84× slower, record 0037),
    and all of them when nothing runs beside it."""
    from gps_casadi.pipeline import run_experiment

    problem = tmp_path / "tiny_threads.yaml"
    problem.write_text(f"extends: {tiny_with_polish(tmp_path)}\nexecution:\n  fit_threads: 0\n")
    seen: list = []
    run_experiment(problem, tmp_path / "alongside", workers=2, evaluate=True, on_event=seen.append)
    assert "evaluation: PTR from straight-line on a spare worker alongside the polish" in said(seen)
    run_experiment(problem, tmp_path / "alone", workers=2, evaluate=False)
    threads = {
        name: json.loads(RunDir(tmp_path / name).polish.read_text())["threads"] for name in ("alongside", "alone")
    }
    cores = min(2, os.cpu_count() or 1)
    assert threads == {"alongside": max(1, cores - 1), "alone": cores}
