"""A run as named stages over one run directory: what ``gps-casadi run`` does, as a library call.

    claim        check everything that can refuse the run, lock the directory, copy the problem
    datasets     straight-line PTR on the training set (skipped: datasets.npz valid)
    gps          Algorithm 1, or the ``gps.ensemble`` members (resumed from their checkpoints)
    imitation    the imitation baseline (``gps.baseline: imitation``; skipped: imitation.pt exists)
    ivp_check    closed-loop solve_ivp rollouts of policy.pt from the validation and test states
    metrics      metrics.json                  (both skipped: recorded for these inputs)
    evaluation   Tables 2 and 3 into evaluation/ (skipped: recorded for these inputs)

A stage whose outputs exist and are valid does nothing (``StageFinished(skipped=True)``): the
data sets when their definition and the manifest's sha256 match, GPS when its last checkpoint
is final (``--resume``), the baseline when ``imitation.pt`` exists. The solve_ivp check with
the metrics, and the evaluation, leave no fingerprint in their own files: the manifest's
``stages`` records what each was computed from (the problem's digest and settings, the sha256
of datasets.npz, the content of the policies) and the sha256 of what it wrote, and they are
skipped when both still hold. Progress goes to ``on_event`` as :mod:`.events`.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..dynamics.metrics import rollout_metrics
from ..errors import InputError
from ..evaluation.run import StraightLineRows, background_straight_line, evaluate_run, ivp_rollouts, load_run
from ..formats.rundir import (
    METRICS,
    POLICIES,
    RunDir,
    check_resumable,
    check_run_target,
    datasets_problem,
    folder_sha256,
    load_run_problem,
    lock_run_dir,
    read_manifest,
    record_datasets,
    record_stage,
    refuse_links,
    run_sets,
    sha256_file,
    stage_inputs,
    write_run_spec,
)
from ..learning.ensemble import ensemble_schedule, run_ensemble
from ..learning.gps import GPSRun, GPSState, IterationLog
from ..learning.imitation import background_imitation, train_imitation, write_imitation
from ..learning.network import policy_fingerprint, problem_fit_plan
from ..spec.problem import Problem, load_problem, reference_problem
from ..util.atomic import atomic_text
from ..util.files import check_output_dir, fallback_path, read_text
from ..util.parallel import make_executor
from .events import (
    EvaluationWritten,
    GPSIterationDone,
    OnEvent,
    PolicyChecked,
    Reporter,
    RunFinished,
    RunStarted,
    StageFinished,
    StageStarted,
)

STAGES = ("datasets", "gps", "imitation", "ivp_check", "metrics", "evaluation")
_NO_LINKS = "a run directory holds no links (a run writes only inside it)"


@dataclass(frozen=True)
class RunResult:
    """What :func:`run_experiment` made: the directory, metrics.json's and the evaluation's content."""

    run_dir: RunDir
    problem: Problem
    metrics: dict[str, Any]
    evaluation: dict[str, Any] | None
    seconds: float


def default_run_dir(problem_file: str | Path) -> Path:
    """``runs/<problem name>``, where ``run`` writes without ``--out``."""
    return Path("runs") / Path(problem_file).stem


def check_run_start(problem: Problem, run: RunDir, resume: bool) -> None:
    """Everything that can refuse a run, checked before anything is written or solved: the sets
    the pipeline needs, a writable directory that is new, empty or a run directory (no link
    inside), and one that is new, or resumed with the problem it was made from; a fit device
    this machine has."""
    needed = run_sets(problem)
    missing = [name for name in needed if name not in problem.sets]
    if missing:
        raise InputError(
            f"{problem.file}: `run` needs the initial-state sets {', '.join(needed)}; "
            f"missing: {', '.join(missing)} (under initial_states)"
        )
    check_output_dir(run.root)
    check_run_target(run)
    if run.root.is_dir():
        refuse_links(run.root, _NO_LINKS, root_too=False)
    has_checkpoints = run.root.is_dir() and run.has_checkpoints()
    if has_checkpoints and not resume:
        raise InputError(
            f"{run.root}: holds checkpoints of an earlier run; pass --resume to continue it or --out for a new directory"
        )
    if resume and (has_checkpoints or run.manifest.is_file()):
        check_resumable(run.root, problem)
    problem_fit_plan(problem)  # refuses execution.device: cuda where torch finds no CUDA device
    reference_problem(problem)  # refuses a gps.reference_parameters value its parameter cannot take


def _policy_hash(path: Path) -> str:
    """A policy's content fingerprint (GPS saves policy.pt again on every resume, with other bytes)."""
    try:
        return policy_fingerprint(path)
    except Exception as exc:  # noqa: BLE001 - torch.load fails in many ways on a damaged file
        return f"unreadable ({type(exc).__name__})"


def _iteration_event(log: IterationLog, member: int | None) -> GPSIterationDone:
    return GPSIterationDone(
        iteration=log.iteration,
        member=member,
        n_samples=log.n_samples,
        train_loss=log.train_loss,
        val_cost=log.val_cost,
        dJ=log.dJ,
        t_update=log.t_update,
        t_train=log.t_train,
        val_metrics=dict(log.val_metrics),
        optimal_steps=log.optimal_steps,
    )


class Experiment:
    """One run's stages, in order, over a claimed run directory and one executor."""

    def __init__(
        self,
        problem: Problem,
        run: RunDir,
        executor,
        report: Reporter,
        resume: bool,
        stop_after: int | None,
        evaluate: bool = False,
    ):
        self.problem = problem
        self.run = run
        self.ex = executor
        self.report = report
        self.resume = resume
        self.stop_after = stop_after
        self.gps = GPSRun(problem, run.root, executor, say=report.say, progress=report.progress)
        self.state: GPSState | None = None
        self.members: list[GPSState] | None = None
        self.seconds_imitation = 0.0
        self.pending_imitation: Future | None = None  # the baseline's fit on a spare worker
        self.evaluate = evaluate
        self.pending_straight_line: Future | None = None  # Table 3's straight-line rows, likewise
        self._run_problem: Problem | None = None  # the run copies' problem, loaded once (polish, evaluation)
        self.data: dict[str, np.ndarray] = {}

    def stage(self, name: str, work) -> Any:
        """Run ``work()`` -> (result, skipped) between StageStarted and StageFinished events."""
        self.report.emit(StageStarted(name))
        t0 = time.perf_counter()
        result, skipped = work()
        self.report.emit(StageFinished(name, time.perf_counter() - t0, skipped))
        return result

    # -- the stages ------------------------------------------------------------------------------
    def datasets(self) -> tuple[dict[str, np.ndarray], bool]:
        """datasets.npz: kept when its definition and the manifest's sha256 match, else solved."""
        path = self.run.datasets
        why = datasets_problem(self.run, read_manifest(self.run.root))
        if why is not None:
            self.report.warn(f"{path}: {why}; computing the data sets again")
            path.unlink()
        before = sha256_file(path) if path.is_file() else None
        self.data = self.gps.datasets()
        after = sha256_file(path)
        if read_manifest(self.run.root).get("datasets_sha256") != after:
            record_datasets(self.run.root, path)  # reused after a fresh claim: the manifest names it again
        return self.data, before == after

    def train(self) -> tuple[GPSState, bool]:
        """Algorithm 1 (or the ensemble's members, each from its own checkpoints); skipped when
        resumed from a final checkpoint (no iteration left to run)."""
        g = self.problem.gps
        ran_before = self.report.count(GPSIterationDone)
        if g.ensemble > 1:
            self.members = run_ensemble(
                self.problem,
                self.run.root,
                self.ex,
                say=self.report.say,
                progress=self.report.progress,
                stop_after=self.stop_after,
                on_iteration=lambda j, log: self.report.emit(_iteration_event(log, j)),
            )
            state = self.members[-1]
        else:
            state = self.gps.run(
                resume=self.resume,
                stop_after=self.stop_after,
                on_iteration=lambda log: self.report.emit(_iteration_event(log, None)),
                before_polish=self._alongside_polish,
            )
        self.state = state
        return state, self.report.count(GPSIterationDone) == ran_before

    def _imitation_due(self) -> bool:
        return self.problem.gps.baseline == "imitation" and not self.run.imitation.is_file()

    def _alongside_polish(self) -> Callable[[], bool] | None:
        """Before GPS's polish, a fit on one CPU thread, a spare worker takes the work that needs
        no GPS policy, one task after the other: the imitation baseline
        (:func:`background_imitation`; the rocket's 78 s against its polish's 203 s), then the
        evaluation's PTR from straight-line (:func:`background_straight_line`, about half of
        Table 3's PTR). Both are the sequential results bit for bit; nothing is written until
        their stages collect them. Returns a probe of whether a task still runs on the spare
        worker (the polish leaves its core until then), or None when none was started."""
        if self._imitation_due() and self.pending_imitation is None:
            self.pending_imitation = background_imitation(self.problem, self.data, self.ex)
            if self.pending_imitation is not None:
                self.report.say("imitation: fitting on a spare worker alongside the polish")
        if self.evaluate and self.pending_straight_line is None and len(self.data.get("test", ())):
            # the problem as the evaluation loads it (the run's copies): its digest is checked there
            self._run_problem = load_run_problem(self.run.root, trust_code=True)
            self.pending_straight_line = background_straight_line(self._run_problem, self.data["test"], self.ex)
            if self.pending_straight_line is not None:
                self.report.say("evaluation: PTR from straight-line on a spare worker alongside the polish")
        pending = [f for f in (self.pending_imitation, self.pending_straight_line) if f is not None]
        if not pending:
            return None

        def busy() -> bool:
            return not all(f.done() for f in pending)

        return busy

    def abandon_background(self) -> None:
        """A stage failed (or was interrupted) while a spare worker runs the baseline or the
        straight-line rows: the workers are stopped rather than waited for (the executor's close
        would wait out the task); neither wrote anything, a resumed run computes them again."""
        pending = [f for f in (self.pending_imitation, self.pending_straight_line) if f is not None]
        self.pending_imitation = self.pending_straight_line = None
        if any(not f.done() for f in pending):
            self.ex.abort()

    def straight_line_rows(self) -> StraightLineRows | None:
        """The straight-line rows computed alongside the polish (waited for), or None: none were
        started, or their task failed (the evaluation then runs them itself and meets the same
        error, if any, in its own stage)."""
        pending, self.pending_straight_line = self.pending_straight_line, None
        if pending is None:
            return None
        try:
            return pending.result()
        except Exception as exc:  # noqa: BLE001 - recomputed by the evaluation, which reports it
            self.report.warn(f"evaluation: the straight-line rows computed alongside the polish failed ({exc})")
            return None

    def imitation(self) -> tuple[None, bool]:
        """The imitation baseline (``gps.baseline: imitation``), unless imitation.pt exists:
        collected from the worker that fitted it alongside the polish, else fitted here."""
        if not self._imitation_due():
            return None, True
        t0 = time.perf_counter()
        pending, self.pending_imitation = self.pending_imitation, None
        if pending is not None:
            write_imitation(self.problem, self.run.root, pending.result(), say=self.report.say)
        else:
            train_imitation(
                self.problem, self.run.root, self.data, self.ex, progress=self.report.progress, say=self.report.say
            )
        self.seconds_imitation = time.perf_counter() - t0
        return None, False

    def ivp_check(self) -> tuple[dict[str, dict[str, float]], bool]:
        """The independent check of the policy: closed-loop rollouts integrated by solve_ivp
        (DOP853, ZOH inputs) from the validation and test states, one task per state on the
        executor, for the deployed policy (network + input projection) and the network alone."""
        data = self.data
        project = self.gps.projection is not None
        out: dict[str, dict[str, float]] = {}
        variants = [("_ivp", project)] + ([("_ivp_network", False)] if project else [])
        for suffix, proj in variants:
            for name in ("validation", "test"):
                adv = self.report.progress(
                    f"solve_ivp check: policy{suffix.replace('_ivp', '')}, {name}", len(data[name])
                )
                X, U, T = ivp_rollouts(self.problem, self.run.policy, data[name], proj, self.ex, adv)
                out[name + suffix] = rollout_metrics(self.problem, X, U, T)
        return out, False

    def metrics(self, ivp: dict, seconds_gps: float, seconds_ivp: float) -> dict[str, Any]:
        """metrics.json: the GPS iterations (every member's), the data sets' sizes, the check's
        metrics and the wall time of the phases."""
        assert self.state is not None
        state, members, data = self.state, self.members, self.data
        metrics: dict[str, Any] = {
            "gps_iterations": state.iteration,
            "stopped_by_eps_J": state.stopped,
            "train_states": len(data["train"]),
            "train_grid": len(data["train_all"]),
            "iterations": state.logs,
            "seconds_gps": seconds_gps,
        }
        if self.gps.polish_log is not None:
            metrics["polish"] = self.gps.polish_log
        if members is not None:  # gps.ensemble: every member's iterations; the totals below add them up
            metrics["members"] = [
                {"seed": self.problem.gps.seed + j, "gps_iterations": st.iteration, "iterations": st.logs}
                for j, st in enumerate(members)
            ]
            metrics["gps_iterations"] = sum(st.iteration for st in members)
        metrics.update(ivp)
        metrics["seconds_evaluation"] = seconds_ivp
        all_logs = [lg for st in (members or [state]) for lg in st.logs]
        metrics["seconds_phases"] = {
            "trajectory_update+samples": sum(lg["t_update"] for lg in all_logs),
            "training": sum(lg["t_train"] for lg in all_logs),
            "validation": sum(lg["t_validate"] for lg in all_logs),
        }
        return metrics

    # -- records of the stages that leave no fingerprint in their own files -----------------------
    def _record(self, outputs: list[Path]) -> dict[str, Any]:
        inputs = stage_inputs(self.run, read_manifest(self.run.root), _policy_hash)
        return {"inputs": inputs, "outputs": folder_sha256(outputs)}

    def record(self, stage: str, outputs: list[Path]) -> None:
        """Note in the manifest what ``stage`` was computed from and what it wrote."""
        record_stage(self.run.root, stage, self._record(outputs))

    def recorded(self, stage: str, outputs: list[Path]) -> dict[str, Any] | None:
        """The stage's JSON outputs ({name: content}) when the manifest's record of it names the
        inputs there are now and the outputs are the files it wrote; None: compute it again."""
        stages = read_manifest(self.run.root).get("stages")
        record = stages.get(stage) if isinstance(stages, dict) else None
        if not outputs or not all(p.is_file() for p in outputs) or record != self._record(outputs):
            return None
        try:
            return {p.name: json.loads(read_text(p)) for p in outputs if p.suffix == ".json"}
        except (InputError, json.JSONDecodeError):
            return None

    def evaluation(self, workers: int | None) -> dict[str, Any]:
        """Tables 2 and 3 into evaluation/, unless the manifest records them for these inputs."""
        folder = self.run.evaluation
        files = (
            sorted(p for p in folder.iterdir() if p.is_file()) if folder.is_dir() and not folder.is_symlink() else []
        )
        stored = self.recorded("evaluation", files) if any(p.name == METRICS for p in files) else None
        if stored is None:
            rows = self.straight_line_rows()
            result = _evaluate(self.run.root, None, None, (2, 3), workers, True, self.report, rows, self._run_problem)
            self.record("evaluation", sorted(p for p in folder.iterdir() if p.is_file()))
            return result
        self.report.emit(StageStarted("evaluation"))
        result = stored[METRICS]
        self.report.emit(EvaluationWritten(folder, self.problem, result))
        self.report.emit(StageFinished("evaluation", 0.0, True))
        return result

    def write_metrics(self, metrics: dict[str, Any]) -> Path:
        """metrics.json; if that write fails (a full disk), a fresh file in the temporary folder."""
        text = json.dumps(metrics, indent=2)
        try:
            atomic_text(self.run.metrics, text)
            return self.run.metrics
        except OSError as exc:
            alt = fallback_path(self.run.metrics)
            atomic_text(alt, text)
            self.report.warn(
                f"cannot write {self.run.metrics} ({exc.strerror or exc}); the results were written to {alt} instead"
            )
            return alt


def _claim(problem: Problem, run: RunDir) -> None:
    """Copy the problem into the directory and write its manifest, keeping the sha256 of a
    datasets.npz already there, of the policies, and the records of finished stages (each
    checked by its stage or reader, not forgotten by the claim)."""
    extra: dict[str, Any] = {}
    if run.manifest.is_file():
        try:
            old = read_manifest(run.root)
        except InputError:
            old = {}
        if isinstance(old.get("datasets_sha256"), str) and run.datasets.is_file():
            extra["datasets_sha256"] = old["datasets_sha256"]
        if isinstance(old.get("stages"), dict):  # checked against the new claim's inputs when used
            extra["stages"] = old["stages"]
        if isinstance(old.get(POLICIES), dict):  # the policies' sha256, checked where they are read
            extra[POLICIES] = old[POLICIES]
    write_run_spec(run.root, problem, extra or None)


def run_experiment(
    problem: str | Path | Problem,
    out: str | Path | None = None,
    *,
    resume: bool = False,
    workers: int | None = None,
    scheduler: str | None = None,
    evaluate: bool = True,
    stop_after: int | None = None,
    on_event: OnEvent | None = None,
) -> RunResult:
    """Train and evaluate: the data sets, GPS (or the ensemble), the baseline, the solve_ivp
    check, metrics.json and the evaluation, into ``out`` (default ``runs/<problem name>``).

    ``problem``: a problem file or a loaded Problem. ``resume`` continues from the last
    checkpoint (the directory must have been made from the same problem). ``workers`` and
    ``scheduler`` replace ``execution.workers`` and ``execution.scheduler``. Every refusal (an
    :class:`~gps_casadi.errors.InputError`) comes before anything is written."""
    if not isinstance(problem, Problem):
        problem = load_problem(problem)
    run = RunDir(Path(out) if out is not None else default_run_dir(problem.file))
    report = Reporter(on_event)
    check_run_start(problem, run, resume)
    execution = problem.settings.execution
    # the executor (a scheduler connection) before the directory claims the problem: a refused
    # start leaves an existing run directory as it was
    ex = make_executor(workers if workers is not None else execution.workers, scheduler or execution.scheduler)
    try:
        if problem.gps.ensemble > 1:
            ensemble_schedule(problem, ex)  # lockstep under Dask is refused before anything is written
        with lock_run_dir(run):
            check_run_start(problem, run, resume)  # again, under the lock: nobody wrote in between
            return _run_stages(problem, run, ex, report, resume, stop_after, workers, evaluate)
    finally:
        ex.close()


def _run_stages(
    problem: Problem,
    run: RunDir,
    ex,
    report: Reporter,
    resume: bool,
    stop_after: int | None,
    workers: int | None,
    evaluate: bool,
) -> RunResult:
    """The stages of a claimed run directory, in order."""
    _claim(problem, run)
    report.emit(RunStarted(run.root, problem, resume))
    t_start = time.perf_counter()
    exp = Experiment(problem, run, ex, report, resume, stop_after, evaluate)
    try:
        return _stages(exp, t_start, workers, evaluate)
    except BaseException:  # up to the evaluation a spare worker may still run a task
        exp.abandon_background()
        raise


def _stages(exp: Experiment, t_start: float, workers: int | None, evaluate: bool) -> RunResult:
    """Data sets, GPS, the baseline, the solve_ivp check, metrics.json and the evaluation."""
    problem, run, report = exp.problem, exp.run, exp.report
    exp.stage("datasets", exp.datasets)
    state = exp.stage("gps", exp.train)
    exp.stage("imitation", exp.imitation)
    stored = exp.recorded("metrics", [run.metrics])
    if stored is not None:  # the check and the metrics of this very policy and data
        for name in ("ivp_check", "metrics"):
            exp.stage(name, lambda: (None, True))
        metrics, written, seconds_gps = (
            stored[run.metrics.name],
            run.metrics,
            float(stored[run.metrics.name]["seconds_gps"]),
        )
    else:
        t0 = time.perf_counter()
        ivp = exp.stage("ivp_check", exp.ivp_check)
        seconds_ivp = time.perf_counter() - t0
        seconds_gps = time.perf_counter() - t_start - exp.seconds_imitation

        def write() -> tuple[tuple[dict, Path], bool]:
            metrics = exp.metrics(ivp, seconds_gps, seconds_ivp)
            return (metrics, exp.write_metrics(metrics)), False

        metrics, written = exp.stage("metrics", write)
        if written == run.metrics:
            exp.record("metrics", [run.metrics])
    report.emit(PolicyChecked(run.root, written, metrics, state.iteration, seconds_gps))
    evaluation = None
    if evaluate:
        evaluation = exp.evaluation(workers)
    seconds = time.perf_counter() - t_start
    report.emit(RunFinished(run.root, seconds))
    return RunResult(run, problem, metrics, evaluation, seconds)


def _evaluate(
    run_dir: Path,
    out: Path | None,
    states: Path | None,
    tables: tuple[int, ...],
    workers: int | None,
    trust_code: bool,
    report: Reporter,
    straight_line: StraightLineRows | None = None,
    run_problem: Problem | None = None,
) -> dict[str, Any]:
    """The evaluation stage: the run read once (``run_problem``: its copies' problem, loaded
    already), the tables written, the EvaluationWritten event with that problem."""
    report.emit(StageStarted("evaluation"))
    t0 = time.perf_counter()
    loaded = load_run(run_dir, states, trust_code, run_problem)  # once: the event names its problem
    result = evaluate_run(
        run_dir,
        out,
        states,
        tables,
        workers,
        report.progress,
        say=report.say,
        trust_code=trust_code,
        straight_line=straight_line,
        loaded=loaded,
    )
    report.emit(EvaluationWritten(Path(out) if out is not None else RunDir(run_dir).evaluation, loaded[0], result))
    report.emit(StageFinished("evaluation", time.perf_counter() - t0))
    return result


def evaluate_experiment(
    run_dir: str | Path,
    out: str | Path | None = None,
    *,
    states: str | Path | None = None,
    tables: tuple[int, ...] = (2, 3),
    workers: int | None = None,
    trust_code: bool = False,
    on_event: OnEvent | None = None,
) -> dict[str, Any]:
    """Tables 2 and 3 of a run directory into ``out`` (default ``RUN_DIR/evaluation``); returns
    the evaluation's metrics.json content. ``states``: a CSV replacing the test states;
    ``trust_code`` lets a Python model module in the run's copies run."""
    return _evaluate(
        Path(run_dir),
        Path(out) if out is not None else None,
        Path(states) if states is not None else None,
        tables,
        workers,
        trust_code,
        Reporter(on_event),
    )
