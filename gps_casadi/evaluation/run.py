"""``gps-casadi evaluate``: Tables 2 and 3 (and what lies beyond them) for a run directory.

Reads the problem from the run's own copies (``spec/``, checked against the manifest),
``policy.pt`` (GPS) and, when present, ``imitation.pt``; the validation and test states are
those of the run's data sets (``datasets.npz``, checked against the sha256 the manifest records),
or the problem's, and ``--states CSV`` replaces the test states. Writes ``metrics.json``,
``table2.csv``, ``table3.csv``, ``report.md`` and the figures (see :mod:`.report`) into the
output folder, which is checked before any work (:func:`check_evaluation_out`).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..formats.rundir import METRICS, RunDir, load_run_problem, read_datasets, read_manifest, refuse_links, sha256_file
from ..learning.deploy import PolicyInitializer, deployed_projection, final_times, policy_rollout_ivp
from ..learning.fastpolicy import FastPolicyInitializer
from ..learning.network import Policy, load_policy
from ..learning.projection import InputProjection
from ..scp.initial import interpolation
from ..scp.workspace import ProblemRef, workspace_of
from ..spec.problem import Problem
from ..spec.states import read_states_csv
from ..util.atomic import atomic_text
from ..util.files import check_output_dir
from ..util.parallel import SerialExecutor, make_executor
from . import metrics as M
from . import report
from . import sweep as S

_POLICIES: dict[str, Policy] = {}  # by the policy file's sha256
_PROJECTIONS: dict[str, InputProjection | None] = {}  # by the problem's digest (None: nothing to project)


def _ivp_task(item: dict) -> dict:
    """One closed-loop solve_ivp rollout (worker side). The policy travels as its file's contents
    (the tensors), keyed by their sha256, and is built once per process, like the problem."""
    ctx = workspace_of(item["problem"])
    key = item["policy_sha256"]
    if key not in _POLICIES:
        _POLICIES[key] = Policy.from_file(item["policy_data"], ctx.problem.model.nx, ctx.problem.model.nu)
    pkey = item["problem"].digest
    if item["project"] and pkey not in _PROJECTIONS:
        _PROJECTIONS[pkey] = deployed_projection(ctx.problem)
    proj = _PROJECTIONS[pkey] if item["project"] else None
    X, U = policy_rollout_ivp(ctx.problem, _POLICIES[key], item["x0"][None, :], proj)
    T = final_times(_POLICIES[key], ctx.problem, item["x0"][None, :])
    return {"X": X[0], "U": U[0], "t_f": None if T is None else float(T[0])}


def ivp_rollouts(
    problem: Problem,
    policy_file: Path,
    X0: np.ndarray,
    project: bool,
    executor,
    progress: Callable[[int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """solve_ivp rollouts of a stored policy from every row of X0, one task per state, and
    their final times (the policy's time head; None with a fixed final time)."""
    _, data = load_policy(policy_file, problem.model.nx, problem.model.nu)
    ref, digest = ProblemRef.of(problem), sha256_file(Path(policy_file))
    items = [
        {"problem": ref, "policy_sha256": digest, "policy_data": data, "project": project, "x0": np.asarray(x0, float)}
        for x0 in X0
    ]
    res = executor.map(_ivp_task, items, progress)
    T = np.array([r["t_f"] for r in res], dtype=float) if problem.free_t_f is not None else None
    return np.stack([r["X"] for r in res]), np.stack([r["U"] for r in res]), T


def load_run(
    run_dir: Path, states_csv: Path | None = None, trust_code: bool = False, problem: Problem | None = None
) -> tuple[Problem, dict[str, np.ndarray], dict[str, Path]]:
    """(problem, {set name: states}, {policy name: file}) of a run directory, the problem from
    the run's own copies (its Python model module runs only with ``trust_code``; ``problem``:
    those copies as :func:`load_run_problem` loaded them already, not read again)."""
    run = RunDir(run_dir)
    if problem is None:
        problem = load_run_problem(run.root, trust_code=trust_code)
    sets = read_datasets(run, read_manifest(run.root), ("validation", "test"))
    for k in ("validation", "test"):
        if k not in sets and k in problem.sets:
            sets[k] = problem.sets[k].states
    if states_csv is not None:
        sets["test"] = read_states_csv(states_csv, problem.model)
    policies = {name: f for name, f in (("gps", run.policy), ("imitation", run.imitation)) if f.is_file()}
    if "gps" not in policies:
        raise InputError(f"{run.root}: no policy.pt (a run directory holds it after `gps-casadi run`)")
    for f in policies.values():  # the recorded sha256, shapes and values, before any output is made
        load_policy(f, problem.model.nx, problem.model.nu)
    return problem, sets, policies


def table2_metrics(
    problem, sets: dict[str, np.ndarray], policies: dict[str, Path], executor, progress=None
) -> tuple[dict, dict, dict]:
    """{set: {policy: {variant: {metric: distribution}}}}, the test rollouts kept for the figures,
    and {(set, policy): (per-state cost, whether it meets the final conditions, which fixed final
    components it misses)} of the deployed rollouts (for their gap to the optimum:
    :func:`.sweep.rollout_gaps`).

    Variants: ``deployed`` (network + input projection, when the problem projects) and
    ``network`` (the raw network)."""
    project = deployed_projection(problem) is not None
    variants = [("deployed", True), ("network", False)] if project else [("deployed", False)]
    out: dict = {}
    kept: dict = {}
    costs: dict = {}
    tolerances = M.final_tolerances(problem, M.state_scales(problem), problem.settings.evaluation.final_tol)
    for set_name, X0 in sets.items():
        for pol, f in policies.items():
            for var, proj in variants:
                adv = progress(f"Table 2: {pol} ({var}) rollouts, {set_name}", len(X0)) if progress else None
                X, U, T = ivp_rollouts(problem, f, X0, proj, executor, adv)
                per = M.per_trajectory(problem, X, U, T)
                out.setdefault(set_name, {}).setdefault(pol, {})[var] = M.summarize(per)
                if var == "deployed":
                    kept[(set_name, pol)] = (X, U)
                    names, missed = M.final_misses(problem, X, tolerances)
                    costs[(set_name, pol)] = (per["cost"], ~missed.any(axis=1), (names, missed))
                kept[(set_name, pol, var)] = (X, U)
    return out, kept, costs


def straight_line_guesses(problem: Problem, X0: np.ndarray) -> S.Guesses:
    """Table 3's straight-line initializer (:func:`gps_casadi.scp.initial.interpolation`)."""
    line = interpolation(problem, "straight-line")
    return [line.guess(x) for x in X0]


def initial_guesses(
    problem: Problem, X0: np.ndarray, policies: dict[str, Path]
) -> tuple[dict[str, S.Guesses], dict[str, np.ndarray | None]]:
    """Table 3's initializers: every policy's deployed rollout (compiled RK4) and straight-line,
    and with a free final time each policy's predicted t_f (None: the problem's guess)."""
    guesses: dict[str, S.Guesses] = {}
    T: dict[str, np.ndarray | None] = {}
    for name, f in policies.items():
        policy = load_policy(f, problem.model.nx, problem.model.nu)[0]
        if problem.free_t_f is None:
            guesses[name], T[name] = FastPolicyInitializer(problem, policy, name).guesses(X0), None
        else:  # (the compiled rollout has a fixed horizon)
            init = PolicyInitializer(problem, policy, name)
            guesses[name] = [init.guess(x) for x in X0]
            T[name] = np.array([init.guess_t_f(x) for x in X0])
    guesses["straight-line"], T["straight-line"] = straight_line_guesses(problem, X0), None
    return guesses, T


def table3_metrics(
    problem,
    X0: np.ndarray,
    policies: dict[str, Path],
    executor,
    progress=None,
    done: dict[str, S.InitializerRows] | None = None,
) -> tuple[dict, dict]:
    """The sweep, the default pair, the optimal stop and the gaps; plus the optimal-stop results.

    With a free final time a policy's PTR starts from its rollout on its own predicted t_f (as
    ``solve --init RUN_DIR`` does); straight-line from the problem's guess. ``done``: rows of
    initializers computed already (on these states, for this problem), not run again."""
    guesses, T = initial_guesses(problem, X0, policies)
    rows = {
        name: (done or {}).get(name) or S.initializer_rows(problem, X0, name, g, executor, progress, T[name])
        for name, g in guesses.items()
    }
    default = (float(problem.ptr.w_nu), float(problem.ptr.w_tr))
    own = {name: r.default for name, r in rows.items() if r.default is not None}
    table = S.table3({name: r.sweep for name, r in rows.items()}, default, own)
    results = {name: r.optimal for name, r in rows.items()}
    optimal = S.optimal_summary(problem, results)
    weights = S.weight_grid(problem)
    extra = {
        "weights": weights,
        "default": list(default),
        "optimal": optimal,
        "optimality": S.optimality_gaps(table, optimal),
        "sweep_iterations": {n: r.sweep.iterations.tolist() for n, r in rows.items()},
        "sweep_converged": {n: r.sweep.converged.tolist() for n, r in rows.items()},
        "sweep": problem.settings.evaluation.sweep,
        "sweep_limit": {n: r.sweep.limit.tolist() for n, r in rows.items()},
        "max_iterations": problem.ptr.max_iterations,  # the paper rule's limit: a success is within it
        "optimal_max_iterations": problem.ptr.optimal.max_iterations,
    }
    return {"per_initializer": table, **extra}, results


@dataclass(frozen=True)
class StraightLineRows:
    """Table 3's straight-line rows computed before the evaluation (on a spare worker during
    GPS's polish, :func:`background_straight_line`), with what they were computed for."""

    digest: str  # the problem's sources (ProblemRef.digest)
    states: np.ndarray  # the test states
    rows: S.InitializerRows

    def fits(self, problem: Problem, X0: np.ndarray) -> bool:
        """Computed for this problem's sources and exactly these states."""
        return self.digest == ProblemRef.of(problem).digest and np.array_equal(self.states, X0)


def straight_line_task(item: dict) -> StraightLineRows:
    """(worker side) PTR from straight-line on the item's states, in this process."""
    problem = workspace_of(item["problem"]).problem
    X0 = item["states"]
    rows = S.initializer_rows(problem, X0, "straight-line", straight_line_guesses(problem, X0), SerialExecutor())
    return StraightLineRows(item["problem"].digest, X0, rows)


def background_straight_line(problem: Problem, X0: np.ndarray, executor) -> Future | None:
    """Straight-line's Table 3 rows on a spare worker of ``executor`` (None: none to spare).
    They need no policy, so they can run while the policy is still being fitted; ``problem``
    is the one the evaluation will load (the run directory's copies), whose digest it checks."""
    return executor.background(straight_line_task, {"problem": ProblemRef.of(problem), "states": np.asarray(X0)})


def _within(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def check_evaluation_out(run: RunDir, out_dir: Path | None, states_csv: Path | None = None) -> Path:
    """The output folder of ``evaluate`` (``RUN_DIR/evaluation`` by default), refused before any
    work when it could not be written (a file, an unwritable folder), when it is the run
    directory or equal to or inside one of the command's inputs (the run's files, the states
    CSV), or when it holds a symbolic link (writing through it would change a file elsewhere)."""
    flag = "--out"
    out = Path(out_dir) if out_dir is not None else run.evaluation
    check_output_dir(out, flag)
    resolved = out.resolve()
    if resolved == run.root.resolve():
        raise InputError(f"{flag} {out}: is the run directory; evaluate would replace the run's metrics.json")
    inputs = [*run.inputs(), *([Path(states_csv)] if states_csv is not None else [])]
    for path in inputs:
        if _within(resolved, path.resolve()):
            raise InputError(
                f"{flag} {out}: is {'inside ' if resolved != path.resolve() else ''}{path}, an input of evaluate"
            )
    refuse_links(out, "evaluate writes only into its output folder, never through a link")
    return out


def evaluate_run(
    run_dir: Path,
    out_dir: Path | None = None,
    states_csv: Path | None = None,
    tables: tuple[int, ...] = (2, 3),
    workers: int | None = None,
    progress=None,
    say: Callable[[str], None] = print,
    trust_code: bool = False,
    straight_line: StraightLineRows | None = None,
    loaded: tuple[Problem, dict[str, np.ndarray], dict[str, Path]] | None = None,
) -> dict:
    """Compute the tables, write the files, return metrics.json's content. ``straight_line``:
    Table 3's straight-line rows computed already, used when they were computed for this
    problem and these test states (else computed here). ``loaded``: what :func:`load_run`
    returned for these arguments (the caller's, so that the run is read and checked once)."""
    run_dir = Path(run_dir)
    out_dir = check_evaluation_out(RunDir(run_dir), out_dir, states_csv)
    problem, sets, policies = loaded if loaded is not None else load_run(run_dir, states_csv, trust_code)
    out_dir.mkdir(parents=True, exist_ok=True)
    execution = problem.settings.execution
    ex = make_executor(workers if workers is not None else execution.workers, execution.scheduler)
    result: dict = {
        "run_dir": str(run_dir),
        "problem": str(problem.file),
        "model": problem.model.name,
        "sets": {k: len(v) for k, v in sets.items()},
        "policies": sorted(policies),
        "columns": [c.__dict__ for c in M.columns(problem)],
        "seconds": {},
    }
    kept: dict = {}
    costs: dict = {}
    optimum = None
    try:
        if 2 in tables:
            t0 = time.perf_counter()
            result["table2"], kept, costs = table2_metrics(problem, sets, policies, ex, progress)
            result["seconds"]["table2"] = time.perf_counter() - t0
        if 3 in tables and "test" in sets:
            t0 = time.perf_counter()
            X0 = sets["test"]
            done = {"straight-line": straight_line.rows} if straight_line and straight_line.fits(problem, X0) else None
            result["table3"], optimum = table3_metrics(problem, X0, policies, ex, progress, done)
            result["seconds"]["table3"] = time.perf_counter() - t0
            test = {pol: c for (set_name, pol), c in costs.items() if set_name == "test"}
            if test:  # the deployed rollouts' cost against the optimum PTR reaches, hits only
                ev = problem.settings.evaluation
                result["table3"]["rollout_optimality"] = S.rollout_gaps(
                    {pol: c for pol, (c, _, _) in test.items()},
                    {pol: h for pol, (_, h, _) in test.items()},
                    result["table3"]["optimal"],
                    ev.gap_tol,
                    ev.final_tol,
                    {pol: m for pol, (_, _, m) in test.items()},
                )
                tolerances = M.final_tolerances(problem, M.state_scales(problem), ev.final_tol)
                result["table3"]["final_tolerances"] = M.group_tolerances(problem, tolerances)
    finally:
        ex.close()
    t0 = time.perf_counter()
    report.write_all(out_dir, problem, result, kept, optimum, run_dir)
    result["seconds"]["report"] = time.perf_counter() - t0
    atomic_text(out_dir / METRICS, json.dumps(result, indent=2, default=_json_default))
    say(f"evaluation: wrote {out_dir} ({', '.join(f'{k} {v:.1f} s' for k, v in result['seconds'].items())})")
    return result


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)
