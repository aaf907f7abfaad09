"""The pipeline as a library: docs/library.md's example runs as written (on the tiny problem),
its stages report events in order and are skipped when their outputs are valid."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import numpy as np

from gps_casadi.formats.rundir import RunDir
from gps_casadi.pipeline import events as ev

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "tests" / "data" / "rocket_tiny.yaml"


def library_example() -> str:
    """The first Python block of docs/library.md, on the tiny problem instead of the quick one."""
    text = (REPO / "docs" / "library.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S)
    assert code is not None
    src = code.group(1)
    assert src.count('"problems/rocket_quick.yaml"') == 2
    return src.replace('"problems/rocket_quick.yaml"', repr(str(TINY)))


def test_the_library_example_runs_as_documented(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    printed = io.StringIO()
    scope: dict = {"__name__": "library_example"}
    with contextlib.redirect_stdout(printed):
        exec(compile(library_example(), "docs/library.md", "exec"), scope)
    lines = printed.getvalue().splitlines()
    stages = [ln.split(":")[0] for ln in lines if re.match(r"^[a-z_]+: [0-9.]+ s", ln)]
    first = ["datasets", "gps", "imitation", "ivp_check", "metrics", "evaluation"]
    assert stages == first + first
    skipped = [ln.split(":")[0] for ln in lines if ln.endswith("(skipped: its outputs are valid)")]
    assert skipped == first  # every stage of the second call
    assert sum(bool(re.match(r"GPS iteration \d", ln)) for ln in lines) == 2  # the tiny problem's 2, none on resume
    assert "GPS iterations: 2" in lines
    assert "Table 3 policies: ['gps', 'imitation', 'straight-line']" in lines
    assert "Table 2 sets: ['test', 'validation']" in lines
    run = RunDir(tmp_path / "runs" / "quick")
    for path in (run.manifest, run.datasets, run.policy, run.imitation, run.metrics, run.log, run.lock):
        assert path.is_file(), path
    assert (run.evaluation / "report.md").is_file() and (tmp_path / "runs" / "quick-table2" / "table2.csv").is_file()
    assert scope["result"].run_dir.root.resolve() == run.root


def test_stage_events_come_in_order_and_the_gps_rows_carry_the_log(tmp_path):
    from gps_casadi.pipeline import run_experiment

    seen: list = []
    result = run_experiment(TINY, tmp_path / "run", workers=1, evaluate=False, on_event=seen.append)
    kinds = [type(e).__name__ for e in seen]
    assert kinds[0] == "RunStarted" and kinds[-1] == "RunFinished"
    started = [e.stage for e in seen if isinstance(e, ev.StageStarted)]
    finished = [(e.stage, e.skipped) for e in seen if isinstance(e, ev.StageFinished)]
    assert started == ["datasets", "gps", "imitation", "ivp_check", "metrics"]
    assert finished == [(s, False) for s in started]
    rows = [e for e in seen if isinstance(e, ev.GPSIterationDone)]
    assert [r.iteration for r in rows] == [1, 2]
    logged = result.metrics["iterations"]
    assert [r.val_cost for r in rows] == [lg["val_cost"] for lg in logged]
    assert all(r.member is None for r in rows)
    # every ProgressAdvanced refers to a started task and no task advances past its total
    totals = {e.task: e.total for e in seen if isinstance(e, ev.ProgressStarted)}
    done: dict[int, int] = {}
    for e in seen:
        if isinstance(e, ev.ProgressAdvanced):
            done[e.task] = done.get(e.task, 0) + e.n
    assert done.keys() <= totals.keys() and all(done[t] <= totals[t] for t in done)
    checked = next(e for e in seen if isinstance(e, ev.PolicyChecked))
    assert checked.metrics_file == RunDir(tmp_path / "run").metrics and checked.iterations == 2


def _skipped(seen: list) -> dict[str, bool]:
    return {e.stage: e.skipped for e in seen if isinstance(e, ev.StageFinished)}


def test_a_recorded_stage_runs_again_when_its_output_changed(tmp_path):
    """The check and the metrics are skipped on a resume while the manifest's record of them
    holds; an edited metrics.json (or another policy) makes them run again, to the same numbers."""
    from gps_casadi.pipeline import run_experiment

    out = tmp_path / "run"
    first = run_experiment(TINY, out, workers=1, evaluate=False)
    seen: list = []
    run_experiment(TINY, out, resume=True, workers=1, evaluate=False, on_event=seen.append)
    assert _skipped(seen) == dict.fromkeys(("datasets", "gps", "imitation", "ivp_check", "metrics"), True)
    run = RunDir(out)
    run.metrics.write_text(run.metrics.read_text().replace('"train_states": 8', '"train_states": 9'))
    seen.clear()
    again = run_experiment(TINY, out, resume=True, workers=1, evaluate=False, on_event=seen.append)
    assert _skipped(seen)["ivp_check"] is False and _skipped(seen)["metrics"] is False
    assert again.metrics["train_states"] == 8
    assert again.metrics["test_ivp"] == first.metrics["test_ivp"]


def test_a_changed_datasets_file_is_computed_again_on_resume(tmp_path):
    """The manifest's sha256 of datasets.npz is checked when the run is resumed: a file that no
    longer matches is named in one warning and the stage runs again (to the same arrays)."""
    from gps_casadi.pipeline import run_experiment

    out = tmp_path / "run"
    run_experiment(TINY, out, workers=1, evaluate=False, stop_after=1)
    run = RunDir(out)
    with np.load(run.datasets) as f:
        original = {k: f[k] for k in f.files}
    np.savez(run.datasets, **{**original, "validation": original["validation"] + 1.0})
    seen: list = []
    run_experiment(TINY, out, resume=True, workers=1, evaluate=False, on_event=seen.append)
    warnings = [e.text for e in seen if isinstance(e, ev.WarningLine)]
    assert len(warnings) == 1 and "differs from the manifest's" in warnings[0] and str(run.datasets) in warnings[0]
    assert [e.skipped for e in seen if isinstance(e, ev.StageFinished) and e.stage == "datasets"] == [False]
    with np.load(run.datasets) as f:
        for k, v in original.items():
            np.testing.assert_array_equal(f[k], v, err_msg=k)
