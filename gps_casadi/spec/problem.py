"""Problem specs: one validation pass over a problem YAML, errors that cite ``file:line``.

A problem names a model and sets the horizon, boundary conditions, cost, PTR / GPS / evaluation
settings, the initial-state sets and execution settings. ``load_problem(path)`` returns a
:class:`Problem` with the built :class:`~gps_casadi.spec.model.Model`; every issue in the file is
reported at once (``problems/rocket.yaml:14: horizon.K: must be an integer in [2, 2000], got 1.5``),
and unknown keys are refused with the list of allowed ones. The settings sections are the typed
records of :mod:`gps_casadi.spec.settings`, whose fields are the schema.

A problem remembers the contents of every file it was read from (:attr:`Problem.sources`):
:func:`load_problem` accepts those contents as well as a path, which is how workers and run
directories rebuild exactly the same problem.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import posixpath
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ..errors import InputError, SpecError, SpecIssue
from ..util.yamlio import Located, load_yaml_text, merge_overlay
from .cost import CostTerm, parse_cost
from .expr import ExprError, parse_expression
from .model import Model, build_model
from .settings import (
    SETTINGS_SECTIONS,
    Bad,
    FreeFinalTime,
    Settings,
    integer,
    nonneg,
    number,
    optional_string,
    parse_section,
)
from .sources import SourceFile, Sources
from .states import EULER, grid_states, parse_states_csv, uniform_states

EULER_COLUMNS = EULER
TOP_KEYS = (
    "model",
    "parameters",
    "horizon",
    "boundary",
    "cost",
    "ptr",
    "initial_states",
    "gps",
    "evaluation",
    "execution",
    "extends",  # merged away before validation (load_problem_document); listed for the messages
)
REQUIRED_KEYS = ("model", "horizon", "cost")
MAX_SET_STATES = 100_000  # states per set: beyond this a set is a typo, and (n, nx) would not fit memory


@dataclass
class StateSet:
    """A set of initial states: a grid, seeded uniform samples, or a CSV file."""

    name: str
    states: np.ndarray  # (n, nx)


@dataclass
class Problem:
    file: str  # the problem file's name in messages
    model: Model
    settings: Settings
    final_fixed: dict[int, float]  # state index -> fixed final value
    cost_terminal: np.ndarray  # c_f: the affine terminal terms c_f' x_{K-1} (+ const)
    cost_running: tuple[np.ndarray, np.ndarray]  # (c_x, c_u): Σ_{k<K-1} Δt (c_x' x_k + c_u' u_k)
    input_guess: ca.Function  # u_guess(x) of ptr.guess_input (zero without one)
    sources: Sources  # the contents of every file read
    sets: dict[str, StateSet] = field(default_factory=dict)
    raw: dict[str, Any] = field(default_factory=dict)
    cost_terms: tuple[CostTerm, ...] = ()  # the quadratic and norm terms (spec/cost.py)
    # Σ w c of the affine running terms' constants: with a free final time Σ_k Δt c = c t_f is
    # a cost (``running: 1`` is minimum time); with a fixed one a constant, dropped
    running_constant: float = 0.0
    chain: tuple[str, ...] = ()  # the keys of the problem file and the files it extends, root first

    @property
    def K(self) -> int:
        return self.settings.horizon.K

    @property
    def free_t_f(self) -> FreeFinalTime | None:
        """The bounds and guess of a free final time (None: t_f is fixed)."""
        t_f = self.settings.horizon.t_f
        return t_f if isinstance(t_f, FreeFinalTime) else None

    @property
    def t_f(self) -> float:
        """The fixed final time, or the guess of a free one (where PTR starts)."""
        t_f = self.settings.horizon.t_f
        return t_f.guess if isinstance(t_f, FreeFinalTime) else t_f

    def node_times(self, t_f: float | None = None) -> np.ndarray:
        """t_k = k t_f / (K − 1) for the final time ``t_f`` (default :attr:`t_f`)."""
        return np.linspace(0.0, self.t_f if t_f is None else float(t_f), self.K)

    @property
    def substeps(self) -> int:
        return self.settings.horizon.substeps

    @property
    def ptr(self):  # -> PTRSettings
        return self.settings.ptr

    @property
    def gps(self):  # -> GPSSettings
        return self.settings.gps

    @property
    def times(self) -> np.ndarray:
        return self.node_times()

    def with_settings(self, **sections: Any) -> Problem:
        """A copy with settings sections replaced (``ptr=``, ``gps=``, ``evaluation=``,
        ``execution=``). The horizon is part of what the problem's files declare and cannot be
        replaced: workers rebuild the problem from those files."""
        if "horizon" in sections:
            raise ValueError("the horizon is declared by the problem file; edit the file instead")
        return dataclasses.replace(self, settings=dataclasses.replace(self.settings, **sections))

    def final_state_target(self) -> np.ndarray:
        """x_f with NaN where the final state is free."""
        xf = np.full(self.model.nx, np.nan)
        for i, v in self.final_fixed.items():
            xf[i] = v
        return xf

    @property
    def dt(self) -> float:
        """Δt = t_f / (K − 1), the running cost's quadrature weight (the guess's with a free t_f)."""
        return self.t_f / (self.K - 1)

    def running_dt(self, t_f: float | None = None) -> float:
        """The running cost's Δt at the final time ``t_f``: t_f / (K − 1) with a free final time
        (the guess's when ``t_f`` is None), :attr:`dt` with a fixed one (``t_f`` ignored)."""
        if self.free_t_f is None or t_f is None:
            return self.dt
        return float(t_f) / (self.K - 1)

    def cost(self, X: np.ndarray, U: np.ndarray, t_f: float | None = None) -> float:
        """J = c_f' x_{K-1} + Σ_{k=0}^{K-2} Δt (c_x' x_k + c_u' u_k) + the other terms (terminal
        at (x_{K-1}, t_f); running on k = 0..K-2 with Δt) for one trajectory; constant terms of
        the affine part dropped (they do not move the optimum). ``t_f``: a free final time's
        value, which sets Δt = t_f / (K − 1): the true cost at that time (then the running
        constants count, Σ_k Δt c = c t_f)."""
        cx, cu = self.cost_running
        dt = self.running_dt(t_f)
        J = float(self.cost_terminal @ X[-1] + dt * (X[:-1] @ cx).sum() + dt * (U[:-1] @ cu).sum())
        for term in self.cost_terms:
            J += float(np.sum(self.term_values(term, X, U, t_f)))
        if self.free_t_f is not None and self.running_constant != 0.0:
            J += dt * (self.K - 1) * self.running_constant
        return J

    def term_values(self, term: CostTerm, X: np.ndarray, U: np.ndarray, t_f: float | None = None) -> np.ndarray:
        """A term's contributions: [φ(x_{K-1}, t_f)] or Δt ℓ(x_k, u_k), k = 0..K-2 (Δt at ``t_f``)."""
        dt = self.running_dt(t_f)
        t_f = self.t_f if t_f is None else float(t_f)
        if term.stage == "terminal":
            v = np.concatenate([X[-1], U[-1], [t_f]])[None, :]
            return term.value(v)
        v = np.hstack([X[:-1], U[:-1], np.full((self.K - 1, 1), t_f)])
        return dt * term.value(v)

    @property
    def has_running_cost(self) -> bool:
        """Whether any running term is not identically zero (affine, constant, quadratic or norm)."""
        cx, cu = self.cost_running
        return bool(
            np.any(cx != 0)
            or np.any(cu != 0)
            or self.running_constant != 0.0
            or any(t.stage == "running" for t in self.cost_terms)
        )

    def running_sum(self, X: np.ndarray, U: np.ndarray) -> float:
        """R(X, U) = Σ_{k=0}^{K-2} Σ_running ℓ(x_k, u_k), the running cost without its Δt, the
        constants included (the running terms of a free-final-time problem never depend on t_f)."""
        cx, cu = self.cost_running
        R = float((X[:-1] @ cx).sum() + (U[:-1] @ cu).sum()) + (self.K - 1) * self.running_constant
        v = np.hstack([X[:-1], U[:-1], np.full((self.K - 1, 1), self.t_f)])
        for term in self.cost_terms:
            if term.stage == "running":
                R += float(np.sum(term.value(v)))
        return R

    def linearized_cost(
        self, X: np.ndarray, U: np.ndarray, t_f: float | None, X_ref: np.ndarray, U_ref: np.ndarray, t_ref: float | None
    ) -> float:
        """The cost the convex subproblem minimizes about the reference (X̄, Ū, t̄_f) (spec/cost.py):
        with a free final time Δt · R(z) is replaced by its linearization in (Δt, z),

            Δt̄ R(z) + R(z̄) (Δt − Δt̄),    Δt̄ = t̄_f / (K − 1),

        exact at the reference; with a fixed one it is :meth:`cost` itself."""
        if self.free_t_f is None or t_f is None or t_ref is None or not self.has_running_cost:
            return self.cost(X, U, t_f)
        dt, dt_ref = self.running_dt(t_f), self.running_dt(t_ref)
        return (
            self.terminal_cost(X, t_f)
            + dt_ref * self.running_sum(X, U)
            + self.running_sum(X_ref, U_ref) * (dt - dt_ref)
        )

    def terminal_cost(self, X: np.ndarray, t_f: float | None = None) -> float:
        """Σ_terminal φ(x_{K-1}, t_f) (affine constants dropped, as in :meth:`cost`)."""
        t = self.t_f if t_f is None else float(t_f)
        v = np.concatenate([X[-1], np.zeros(self.model.nu), [t]])[None, :]
        J = float(self.cost_terminal @ X[-1])
        for term in self.cost_terms:
            if term.stage == "terminal":
                J += float(np.sum(term.value(v)))
        return J


def load_problem(source: str | Path | Sources, allow_python: bool = True) -> Problem:
    """Read and validate a problem (a path, or the contents of its files) and its model; all
    issues at once. A model's ``python:`` module runs only with ``allow_python``. A problem file
    with ``extends:`` is merged onto the file it names first (:func:`load_problem_document`)."""
    sources = source if isinstance(source, Sources) else Sources.from_disk(source)
    data, loc, chain = load_problem_document(sources, sources.root)
    root_name = loc.file
    issues: list[SpecIssue] = []
    _check_top_keys(data, loc, issues)
    sections = {
        name: parse_section(cls, data.get(name), (name,), loc, issues)
        for name, cls in SETTINGS_SECTIONS.items()
        if name in data or name != "horizon"
    }
    model_key = _model_key(data, sources, loc, issues)
    overrides = _parameter_overrides(data, loc, issues)
    try:
        model = build_model(sources, model_key, overrides, loc, allow_python)
    except SpecError as exc:
        raise SpecError(issues + exc.issues) from None
    # go on validating the rest of the file, so that one pass reports every issue

    final_fixed = _final_conditions(data.get("boundary"), model, loc, issues)
    horizon = sections.get("horizon")
    t_f = horizon.t_f if horizon else 1.0
    if isinstance(t_f, FreeFinalTime):  # the final time is a decision variable: a symbol in the cost
        t_f = ca.SX.sym("t_f")
    # a missing cost is already reported (as missing, or as the typo it is): nothing more to say
    cost_data = data["cost"] if "cost" in data else {"terminal": 0}
    cost_terminal, cost_running, cost_terms, running_constant = _cost(cost_data, model, t_f, loc, issues)
    ptr = sections.get("ptr")
    input_guess = _input_guess(ptr.guess_input if ptr is not None else None, model, loc, issues)
    horizon = sections.get("horizon")
    if any(v is None for v in sections.values()) or horizon is None:
        _check_gps_names(data.get("gps"), model, loc, issues)
        raise SpecError(issues or [loc.issue(("horizon",), "missing required key 'horizon'")])
    settings = Settings(**sections)
    problem = Problem(
        root_name,
        model,
        settings,
        final_fixed,
        cost_terminal,
        cost_running,
        input_guess,
        sources,
        raw=data,
        cost_terms=cost_terms,
        running_constant=running_constant,
        chain=chain,
    )
    problem.sets = _state_sets(data.get("initial_states"), problem, loc, issues, sources)
    _check_where_nodes(problem, root_name, issues)
    _check_gps_names(data.get("gps"), model, loc, issues)
    _check_train_set(data, problem, loc, issues)
    _check_scaling_names(ptr, model, loc, issues)
    _check_unused_ptr_keys(data, problem, loc, issues)
    _check_ensemble_schedule(data, problem, loc, issues)
    _check_polish_loss(data, problem, loc, issues)
    _check_polish_weights(problem, loc, issues)
    _check_on_policy(problem, loc, issues)
    _check_optimal_curvature(data, problem, loc, issues)
    if issues:
        raise SpecError(issues)
    problem.sources = sources.frozen()
    return problem


def reference_problem(problem: Problem) -> Problem:
    """The problem GPS's references are solved with: ``gps.reference_parameters`` written over
    its ``parameters:`` by an overlay of its own file (``extends:`` it, the setting removed), so a
    worker rebuilds it from its contents as it rebuilds any problem; ``problem`` itself without
    the setting. A model bound moved this way leaves the data sets, the deployed projection and
    the evaluation at the problem's own bound (decision record 0052)."""
    overrides = dict(problem.gps.reference_parameters)
    if not overrides:
        return problem
    key = (problem.sources.digest(), json.dumps(overrides, sort_keys=True))
    if key not in _REFERENCE_PROBLEMS:  # a run asks three times (its start checks, GPS's start)
        _REFERENCE_PROBLEMS[key] = _load_reference_problem(problem, overrides)
    return _REFERENCE_PROBLEMS[key]


_REFERENCE_PROBLEMS: dict[tuple[str, str], Problem] = {}  # by (sources digest, overrides)


def tail_problem(problem: Problem, k: int) -> Problem:
    """The problem of the remaining horizon from node ``k``: nodes k..K−1 of ``problem`` as a
    problem of their own, K' = K − k nodes over t_f' = t_f (K − 1 − k)/(K − 1), so every interval
    keeps its Δt and its RK4 substeps, and the final conditions, costs and constraints are the
    problem's (``where:`` resolved against K': ``all_but_last`` still leaves out the last node; a
    constraint placed by counting from the start, ``first``, ``all_but_first`` or a node index
    ≥ 0, is refused, its nodes would move). Built as :func:`reference_problem` builds its
    problem, by an overlay of the problem's own file in its sources. By Bellman's principle the
    tail of an optimum is the tail problem's optimum from that optimum's state at node k (decision
    record 0062). Fixed final time only."""
    if problem.free_t_f is not None:
        raise InputError(f"{problem.file}: the remaining horizon of a free final time is not defined (fixed t_f only)")
    if not 0 <= k <= problem.K - 2:
        raise InputError(f"tail from node {k}: expected a node in 0..{problem.K - 2} (K = {problem.K})")
    if k == 0:
        return problem
    K_tail = problem.K - k
    for c in problem.model.constraints:  # a node counted from the start would move with the tail's start
        w = c.where
        if not (
            w in ("all", "all_but_last", "last") or (isinstance(w, tuple) and all(-K_tail <= int(i) < 0 for i in w))
        ):
            raise InputError(
                f"{problem.file}: constraint {c.name!r} applies at where: {w!r}; the remaining horizon from node {k} "
                "keeps only all, all_but_last, last or nodes counted from the end (-1, -2, ...)"
            )
    horizon = {"t_f": problem.t_f * (K_tail - 1) / (problem.K - 1), "K": K_tail}
    return _overlay_problem(problem, f"tail_{k}", {"horizon": horizon}, f"from node {k}")


def _load_reference_problem(problem: Problem, overrides: dict) -> Problem:
    """The overlay of :func:`reference_problem`, built and loaded."""
    keys = {"parameters": overrides, "gps": {"reference_parameters": None}}
    return _overlay_problem(problem, "reference_parameters", keys, "with its gps.reference_parameters")


def _overlay_problem(problem: Problem, suffix: str, keys: dict, label: str) -> Problem:
    """``problem`` with ``keys`` written over its file: an overlay ``<root>.<suffix>.yaml`` that
    ``extends:`` the problem's own file, added to its sources and loaded from them, so a worker
    rebuilds it from its contents as it rebuilds any problem. ``label`` follows the file's name
    in messages."""
    src = problem.sources
    folder, name = posixpath.split(src.root)
    key = posixpath.join(folder, f"{name}.{suffix}.yaml")
    text = json.dumps({"extends": name, **keys}, sort_keys=True)  # JSON is YAML: exact floats, no quoting questions
    files = {**src.files, key: SourceFile(f"{src.display_name(src.root)} {label}", text)}
    return load_problem(
        Sources(key, files, src.base)
    )  # as a worker loads it (workspace_of): the model was accepted already


def load_problem_document(
    sources: Sources, key: str | None = None, below: tuple[str, ...] = ()
) -> tuple[dict, Located, tuple[str, ...]]:
    """The problem file ``key`` as one mapping: its ``extends:`` chain merged, base first.

    ``extends: PATH`` (relative to the file that says it) names a problem file this one is
    merged onto (:func:`~gps_casadi.util.yamlio.merge_overlay`: mappings merge recursively, a
    null removes a key, any other value replaces); the base may extend another. Every file of
    the chain is read through ``sources``, so it is part of the problem's contents, digest and
    run-directory copy. Returns the merged data, its locations (each key at the file and line
    that set it) and the chain's keys, ``key`` first. A cycle, a missing file or a value that
    is not a path is refused in one line. ``key``: the file (default the problem file);
    ``below``: the keys that extend it (for cycles). Tools that read a problem's keys without
    building it (``tools/outside_box.py``) read them here, so an overlay reads as its merge.
    """
    key = sources.root if key is None else key
    f = sources.read(key)
    data, loc = load_yaml_text(f.text, f.name, key)
    if not isinstance(data, dict):
        raise SpecError(loc.issue((), f"a problem file must be a mapping, got {type(data).__name__}"))
    if "extends" not in data:
        return data, loc, (key,)
    ref = data.pop("extends")
    if not isinstance(ref, str) or not ref.strip():
        raise SpecError(loc.issue(("extends",), f"must be the path of a problem file, got {ref!r}"))
    base_key = Sources.join(key, ref)
    if base_key in below + (key,):
        cycle = " -> ".join(sources.display_name(k) for k in below + (key, base_key))
        raise SpecError(loc.issue(("extends",), f"the files extend each other in a cycle: {cycle}"))
    if not sources.exists(base_key):
        raise SpecError(loc.issue(("extends",), f"problem file not found: {sources.display_name(base_key)}"))
    base, base_loc, chain = load_problem_document(sources, base_key, below + (key,))
    merged, merged_loc = merge_overlay(base, base_loc, data, loc)
    return merged, merged_loc, (key,) + chain


def _check_unused_ptr_keys(data: dict, problem: Problem, loc: Located, issues: list[SpecIssue]) -> None:
    """A ``ptr`` key the file sets that no code path would read is refused, not dropped: the
    adaptive trust region's settings (``adaptive``, ``optimal.stall_*``) with ``trust_region:
    fixed`` (no flag switches it), ``quaternion_final`` with no unit quaternion fixed at t_f,
    ``max_restarts`` where ``restart`` resolves off (and ``restart: on`` with none), ``buffers: true`` with no non-convex row to
    buffer."""
    given: dict = data["ptr"] if isinstance(data.get("ptr"), dict) else {}
    optimal: dict = given["optimal"] if isinstance(given.get("optimal"), dict) else {}
    ptr, model = problem.ptr, problem.model
    unused: list[tuple[tuple, str]] = []
    if ptr.trust_region == "fixed":
        adaptive: list[tuple] = [("ptr", "adaptive")] if "adaptive" in given else []
        adaptive += [("ptr", "optimal", k) for k in ("stall_window", "stall_tol") if k in optimal]
        unused += [(path, "a setting of the adaptive trust region, but ptr.trust_region is fixed") for path in adaptive]
    fixed_q = [
        g
        for g in model.states
        if g.quaternion and all(i in problem.final_fixed for i in range(g.slice.start, g.slice.stop))
    ]
    if "quaternion_final" in given and not fixed_q:
        unused.append((("ptr", "quaternion_final"), "no unit quaternion is fixed at t_f (boundary.final)"))
    if "max_restarts" in given and ptr.restarts == 0 and ptr.max_restarts > 0:
        off = "off" if ptr.restart == "off" else "auto, off with the fixed trust region"
        unused.append((("ptr", "max_restarts"), f"ptr.restart is {off}, so PTR never restarts"))
    if "restart" in given and ptr.restart == "on" and ptr.max_restarts == 0:
        unused.append((("ptr", "restart"), "ptr.max_restarts is 0, so PTR never restarts"))
    if ptr.curvature == "lagrangian" and problem.free_t_f is not None:
        issues.append(
            loc.issue(
                ("ptr", "curvature"),
                "lagrangian is built for a fixed final time: expected none with horizon.t_f free, got lagrangian",
            )
        )
    if "buffers" in given and ptr.buffers == "on":
        if not any(c.kind == "nonconvex" or c.continuous > 0 for c in model.constraints):
            unused.append((("ptr", "buffers"), "the model has no non-convex constraint, so no row to buffer"))
    issues += [loc.issue(path, f"{why}: it would be unused") for path, why in unused]


def _check_ensemble_schedule(data: dict, problem: Problem, loc: Located, issues: list[SpecIssue]) -> None:
    """``gps.ensemble_schedule`` given for one network would be unused; ``lockstep`` runs each
    fit on one CPU thread of a worker, so it is refused with ``execution.fit_threads`` > 1 or
    ``execution.device: cuda`` (``fit_threads: 0`` resolves at the start of the run; ``auto`` is one
    thread there)."""
    given = data["gps"] if isinstance(data.get("gps"), dict) else {}
    if "ensemble_schedule" not in given:
        return
    g, ex = problem.settings.gps, problem.settings.execution
    path = ("gps", "ensemble_schedule")
    if g.ensemble == 1:
        issues.append(loc.issue(path, "gps.ensemble is 1 (one network): it would be unused"))
    elif g.ensemble_schedule == "lockstep" and (
        (isinstance(ex.fit_threads, int) and ex.fit_threads > 1) or ex.device == "cuda"
    ):
        issues.append(
            loc.issue(
                path,
                "lockstep runs each member's fit on one CPU thread of a worker process: expected "
                f"execution.fit_threads 1 and device cpu or auto, got {ex.fit_threads} and {ex.device}",
            )
        )


def _check_polish_loss(data: dict, problem: Problem, loc: Located, issues: list[SpecIssue]) -> None:
    """``gps.train.polish_loss`` other than ``raw`` fits through the deployed projection: refused where
    there is none (``gps.network.project_inputs`` off, no constraint on the inputs alone) or no
    polish to apply it to. Whether the projection has the closed form the torch loss needs is
    decided by the learning layer at the start of the run (gps_casadi/learning/projection_torch.py)."""
    g = problem.settings.gps
    if g.train.polish_loss == "raw":
        return
    model = problem.model
    input_only = [
        c
        for c in model.constraints
        if (not ca.depends_on(c.expr, model.x) if c.kind == "nonconvex" else not np.any(c.G_x))
    ]
    why = (
        "gps.network.project_inputs is off (the deployed policy is the raw network)"
        if not g.network.project_inputs
        else "the model has no constraint on the inputs alone, nothing to project onto"
        if not input_only
        else "gps.train.polish_steps is 0 (no polish)"
        if not g.train.polish_steps
        else "gps.train.polish_steps is auto, none with ptr.scaling: none (no polish)"
        if not g.train.polish_steps_at(g.max_iterations - 1, problem.settings.ptr.scaling != "none")
        else None
    )
    if why:
        issues.append(loc.issue(("gps", "train", "polish_loss"), f"expected raw, got {g.train.polish_loss}: {why}"))


def _check_polish_weights(problem: Problem, loc: Located, issues: list[SpecIssue]) -> None:
    """``gps.train.polish_weights`` other than ``uniform`` weights the polish's rows: refused when
    there is no polish to weight (polish_steps 0, or auto under ptr.scaling: none)."""
    g = problem.settings.gps
    if g.train.polish_weights == "uniform":
        return
    if not g.train.polish_steps_at(g.max_iterations - 1, problem.settings.ptr.scaling != "none"):
        why = "polish_steps is 0" if not g.train.polish_steps else "polish_steps is auto, none with ptr.scaling: none"
        issues.append(
            loc.issue(
                ("gps", "train", "polish_weights"), f"expected uniform, got {g.train.polish_weights}: {why} (no polish)"
            )
        )


def _check_on_policy(problem: Problem, loc: Located, issues: list[SpecIssue]) -> None:
    """``gps.on_policy: n`` rolls the policy out from each training state and the first n − 1
    perturbed starts of its ``gps.samples`` LQR samples: at most samples + 1 rollouts exist (a
    larger n was accepted and broke the run at its second iteration)."""
    g = problem.settings.gps
    if isinstance(g.on_policy, int) and g.on_policy > g.samples + 1:
        issues.append(
            loc.issue(
                ("gps", "on_policy"),
                f"expected at most gps.samples + 1 = {g.samples + 1} (the training state and its samples' "
                f"perturbed starts), got {g.on_policy}",
            )
        )


def gps_mode(problem: Problem) -> str:
    """``gps.mode`` resolved: ``auto`` is ``optimal`` under a scaled PTR, ``paper`` with
    ``ptr.scaling: none``. Why: in paper mode the references after the first iteration are one
    penalized SCP step toward the policy, a step that leaves the optimum the imitation baseline
    trains on; the optimal mode's plain PTR steps bring them back (and hold a free t_f at the
    optimum's, where the paper mode let it drift by seconds: records 0034, 0036)."""
    mode = problem.gps.mode
    if mode == "auto":
        return "paper" if problem.ptr.scaling == "none" else "optimal"
    return mode


def optimal_curvature(problem: Problem) -> str:
    """``gps.optimal_curvature`` resolved: ``auto`` is ``ptr.curvature``."""
    c = problem.gps.optimal_curvature
    return problem.ptr.curvature if c == "auto" else c


def _check_optimal_curvature(data: dict, problem: Problem, loc: Located, issues: list[SpecIssue]) -> None:
    """``gps.optimal_curvature: lagrangian`` (the Lagrangian's term in the optimal mode's steps) has
    the limits of ``ptr.curvature: lagrangian`` (a fixed final time), and it and ``optimal_guard:
    merit`` are read by the optimal mode's steps only: given under the paper mode they are refused."""
    raw = data.get("gps")
    given: dict = raw if isinstance(raw, dict) else {}
    if "optimal_curvature" in given and optimal_curvature(problem) == "lagrangian" and problem.free_t_f is not None:
        issues.append(
            loc.issue(
                ("gps", "optimal_curvature"),
                "lagrangian is built for a fixed final time: expected none or auto with horizon.t_f free, got lagrangian",
            )
        )
    if gps_mode(problem) == "paper":
        for key in ("optimal_curvature", "optimal_guard"):
            if key in given and str(given[key]) in ("lagrangian", "merit"):
                issues.append(
                    loc.issue(
                        ("gps", key),
                        f"{given[key]} is read by the optimal mode's steps, and gps.mode resolves to paper: it would be unused",
                    )
                )


def _check_top_keys(data: dict, loc: Located, issues: list[SpecIssue]) -> None:
    """Unknown top-level keys (with the closest allowed key), then missing required ones; a
    required key that an unknown one is a typo of is reported once, as the typo."""
    suggested: set[str] = set()
    for key in data:
        if key not in TOP_KEYS:
            close = difflib.get_close_matches(str(key), TOP_KEYS, n=1, cutoff=0.6)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            suggested.update(close)
            issues.append(loc.issue((key,), f"unknown key {key!r}{hint}; allowed keys: {', '.join(TOP_KEYS)}"))
    for key in REQUIRED_KEYS:
        if key not in data and key not in suggested:
            issues.append(loc.issue((), f"missing required key {key!r}"))


def _model_key(data: dict, sources: Sources, loc: Located, issues: list[SpecIssue]) -> str:
    """The key of the model file in ``sources``; without a model file, stop with the issues."""
    try:
        model_ref = optional_string(data.get("model"))
    except Bad as exc:
        issues.append(loc.issue(("model",), str(exc)))
        model_ref = None
    if not model_ref:
        raise SpecError(issues or [loc.issue(("model",), "missing the model file")])
    model_key = Sources.join(loc.origin(("model",))[1], model_ref)  # relative to the file that set it
    if not sources.exists(model_key):
        issues.append(loc.issue(("model",), f"model file not found: {sources.display_name(model_key)}"))
        raise SpecError(issues)
    _refuse_model_extends(sources, model_key)
    return model_key


def _refuse_model_extends(sources: Sources, model_key: str) -> None:
    """A model file cannot extend another: one line, before the model's own checks list every
    key it then misses."""
    f = sources.read(model_key)
    try:
        data, mloc = load_yaml_text(f.text, f.name, model_key)
    except SpecError:
        return  # malformed: build_model reports it
    if isinstance(data, dict) and "extends" in data:
        raise SpecError(
            mloc.issue(("extends",), "a model file cannot extend another (extends: is for problem files); write it out")
        )


def _parameter_overrides(data: dict, loc: Located, issues: list[SpecIssue]) -> dict:
    """The problem's ``parameters:`` overrides of the model's (a mapping, else none)."""
    overrides = data.get("parameters") or {}
    if not isinstance(overrides, dict):
        issues.append(loc.issue(("parameters",), f"expected a mapping, got {type(overrides).__name__}"))
        overrides = {}
    return overrides


def _check_where_nodes(problem: Problem, root_name: str, issues: list[SpecIssue]) -> None:
    """The node indices of the model's constraints' and violations' ``where`` lie in [0, K-1]
    (reported at the model file)."""
    model = problem.model
    for section_name, items in (("constraints", model.constraints), ("violations", model.violations)):
        for c in items:
            if isinstance(c.where, tuple) and any(not -problem.K <= k < problem.K for k in c.where):
                mloc = load_yaml_text(model.source_text, model.file)[1]
                issues.append(
                    mloc.issue(
                        (section_name, c.name, "where"),
                        f"node indices must lie in [0, K-1] = "
                        f"[0, {problem.K - 1}] for K = {problem.K} ({Path(root_name).name}), "
                        f"got {list(c.where)}",
                    )
                )


def _check_train_set(data: dict, problem: Problem, loc: Located, issues: list[SpecIssue]) -> None:
    """An explicit ``gps.train_set`` names one of the problem's initial-state sets."""
    train_set = problem.settings.gps.train_set
    if train_set not in problem.sets and isinstance(data.get("gps"), dict) and "train_set" in data["gps"]:
        issues.append(
            loc.issue(
                ("gps", "train_set"),
                f"no initial-state set {train_set!r}; the problem defines: {', '.join(problem.sets) or 'none'}",
            )
        )


def _input_guess(src: Any, model: Model, loc: Located, issues: list[SpecIssue]) -> ca.Function:
    """u_guess(x) from ``ptr.guess_input`` (an expression in the state; zero when not given)."""
    zero = ca.Function("u_guess", [model.x], [ca.DM.zeros(model.nu)])
    if src is None:
        return zero
    path = ("ptr", "guess_input")
    try:
        e = parse_expression(src, model.symbols())
    except ExprError as exc:
        issues.append(loc.issue(path, str(exc)))
        return zero
    if e.shape != (model.nu, 1):
        issues.append(loc.issue(path, f"must have length nu = {model.nu}, got {e.shape[0]}"))
        return zero
    if ca.depends_on(e, model.u):
        issues.append(loc.issue(path, "may depend on the state only (it is evaluated at the state guess)"))
        return zero
    return ca.Function("u_guess", [model.x], [e])


def _final_conditions(data: Any, model: Model, loc: Located, issues: list[SpecIssue]) -> dict[int, float]:
    if data is None:
        return {}
    if not isinstance(data, dict):
        issues.append(loc.issue(("boundary",), f"expected a mapping, got {type(data).__name__}"))
        return {}
    for key in data:
        if key != "final":
            issues.append(
                loc.issue(
                    ("boundary", key),
                    f"unknown key {key!r}; allowed keys: final (initial states come from initial_states)",
                )
            )
    final = data.get("final") or {}
    if not isinstance(final, dict):
        issues.append(loc.issue(("boundary", "final"), f"expected a mapping of state names, got {final!r}"))
        return {}
    out: dict[int, float] = {}
    names = model.state_names
    for key, value in final.items():
        p = ("boundary", "final", key)
        if key in names:
            try:
                out[names.index(key)] = number(value)
            except Bad as exc:
                issues.append(loc.issue(p, str(exc)))
            continue
        group = next((g for g in model.states if g.name == key), None)
        if group is None:
            issues.append(loc.issue(p, f"unknown state {key!r}; states: {', '.join(names)}"))
            continue
        if not isinstance(value, list) or len(value) != group.size:
            issues.append(loc.issue(p, f"{key} must be a list of length {group.size}, got {value!r}"))
            continue
        for i, v in enumerate(value):
            try:
                out[group.start + i] = number(v)
            except Bad as exc:
                issues.append(loc.issue(p, str(exc)))
    return out


def _cost(
    data: Any, model: Model, t_f: Any, loc: Located, issues: list[SpecIssue]
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray], tuple[CostTerm, ...], float]:
    """The verified cost terms (:mod:`gps_casadi.spec.cost`): the affine ones folded into
    (c_f, (c_x, c_u)) as before, the quadratic and norm terms returned as they are, and the
    running affine terms' constants Σ w c (a cost c t_f with a free final time). Terminal
    constants are dropped."""
    running_constant = 0.0
    cf = np.zeros(model.nx)
    cx, cu = np.zeros(model.nx), np.zeros(model.nu)
    nx, nu = model.nx, model.nu
    others: list[CostTerm] = []
    for term in parse_cost(data, model.symbols(), model.x, model.u, t_f, loc, issues):
        if term.kind != "affine" or term.gradient()[-1] != 0:  # t_f in a term: handled with the t_f variable
            others.append(term)
            continue
        g = term.gradient()
        if term.stage == "terminal":
            cf = cf + term.weight * g[:nx]
        else:
            cx, cu = cx + term.weight * g[:nx], cu + term.weight * g[nx : nx + nu]
            running_constant += term.weight * term.c
    return cf, (cx, cu), tuple(others), running_constant


def _state_sets(
    data: Any, problem: Problem, loc: Located, issues: list[SpecIssue], sources: Sources
) -> dict[str, StateSet]:
    """The named initial-state sets of ``initial_states:``, each checked (a set with issues is
    left out)."""
    sets: dict[str, StateSet] = {}
    if data is None:
        return sets
    if not isinstance(data, dict):
        issues.append(loc.issue(("initial_states",), f"expected a mapping of named sets, got {data!r}"))
        return sets
    model = problem.model
    allowed_cols = set(model.state_names) | (set(EULER_COLUMNS) if model.quaternion_slice else set())
    for name, spec in data.items():
        state_set = _state_set(name, spec, model, allowed_cols, loc, issues, sources)
        if state_set is not None:
            sets[name] = state_set
    return sets


def _state_set(
    name: str,
    spec: Any,
    model: Model,
    allowed_cols: set[str],
    loc: Located,
    issues: list[SpecIssue],
    sources: Sources,
) -> StateSet | None:
    """One initial-state set: its keys and kind, then a CSV file or a grid or uniform sample."""
    p = ("initial_states", name)
    if not isinstance(spec, dict):
        issues.append(loc.issue(p, f"expected a mapping with base and grid/uniform/csv, got {spec!r}"))
        return None
    kind = _state_set_kind(spec, p, loc, issues)
    if kind is None:
        return None
    if kind == "csv":
        return _csv_state_set(name, spec, model, p, loc, issues, sources)
    return _sampled_state_set(name, spec, kind, model, allowed_cols, p, loc, issues)


def _state_set_kind(spec: dict, p: tuple, loc: Located, issues: list[SpecIssue]) -> str | None:
    """Unknown keys of a set, then its kind: exactly one of grid, uniform, csv (None otherwise)."""
    allowed = ("base", "grid", "uniform", "count", "seed", "csv")
    bad_keys = [k for k in spec if k not in allowed]
    for k in bad_keys:
        issues.append(loc.issue(p + (k,), f"unknown key {k!r}; allowed keys: {', '.join(allowed)}"))
    kinds = [k for k in ("grid", "uniform", "csv") if k in spec]
    if kinds == ["grid", "uniform"]:  # the grid's states, then `count` uniform draws
        return "grid+uniform"
    if len(kinds) != 1:
        issues.append(
            loc.issue(p, f"needs one of grid, uniform, csv (or grid and uniform together); got {kinds or 'none'}")
        )
        return None
    return kinds[0]


def _csv_state_set(
    name: str, spec: dict, model: Model, p: tuple, loc: Located, issues: list[SpecIssue], sources: Sources
) -> StateSet | None:
    """A set read from a CSV file next to the problem (None after an issue)."""
    try:
        key = Sources.join(loc.origin(p + ("csv",))[1], str(spec["csv"]))  # relative to the file that set it
        csv_file = sources.read(key)
        return StateSet(name, parse_states_csv(csv_file.text, csv_file.name, model))
    except InputError as exc:  # carries the CSV's file:line already
        issues.append(loc.issue(p + ("csv",), str(exc)))
    except SpecError as exc:  # the file could not be read
        issues.append(loc.issue(p + ("csv",), "; ".join(str(i) for i in exc.issues)))
    return None


def _sampled_state_set(
    name: str,
    spec: dict,
    kind: str,
    model: Model,
    allowed_cols: set[str],
    p: tuple,
    loc: Located,
    issues: list[SpecIssue],
) -> StateSet | None:
    """A grid or uniform set about its base state (None after an issue)."""
    base = spec.get("base", {})
    n_before = len(issues)
    if not isinstance(base, dict):
        issues.append(loc.issue(p + ("base",), f"expected a mapping of state values, got {base!r}"))
        return None
    _check_base(base, allowed_cols, p, loc, issues)
    parts = kind.split("+")
    for part in parts:
        axes = spec[part]
        if not isinstance(axes, dict) or not axes:
            issues.append(loc.issue(p + (part,), f"expected a mapping of state column -> values, got {axes!r}"))
            return None
        _check_axes(axes, part, allowed_cols, p, loc, issues)
    if "uniform" in parts:
        _check_count_seed(spec, p, loc, issues)
    if len(issues) > n_before:
        return None
    size = (math.prod(len(v) for v in spec["grid"].values()) if "grid" in parts else 0) + int(spec.get("count", 0))
    if size > MAX_SET_STATES:
        issues.append(loc.issue(p + (parts[0],), f"the set has {size} states; at most {MAX_SET_STATES}"))
        return None
    blocks = []
    if "grid" in parts:
        blocks.append(grid_states(model, base, spec["grid"]))
    if "uniform" in parts:
        blocks.append(uniform_states(model, base, spec["uniform"], int(spec["count"]), int(spec.get("seed", 0))))
    states = np.concatenate(blocks)
    env = model.state_envelope()  # like a state CSV's rows: inside the model's physical range, NaN refused
    outside = np.argwhere(~((states >= env[:, 0]) & (states <= env[:, 1])))
    if outside.size:
        i, j = outside[0].tolist()
        issues.append(
            loc.issue(
                p,
                f"state {i} has {model.state_names[j]} = {states[i, j]:g}, outside the model's envelope "
                f"[{env[j, 0]:g}, {env[j, 1]:g}]",
            )
        )
        return None
    return StateSet(name, states)


def _check_base(base: dict, allowed_cols: set[str], p: tuple, loc: Located, issues: list[SpecIssue]) -> None:
    """The base state's columns are known and its values numbers."""
    for col, v in base.items():
        if col not in allowed_cols:
            issues.append(
                loc.issue(
                    p + ("base", col), f"unknown state column {col!r}; allowed: {', '.join(sorted(allowed_cols))}"
                )
            )
        elif isinstance(v, bool) or not isinstance(v, (int, float)):
            issues.append(loc.issue(p + ("base", col), f"must be a number, got {v!r}"))


def _check_axes(axes: dict, kind: str, allowed_cols: set[str], p: tuple, loc: Located, issues: list[SpecIssue]) -> None:
    """Each axis of a grid or uniform set: a known column with a non-empty list of numbers
    ([low, high] for uniform)."""
    for col, vals in axes.items():
        pc = p + (kind, col)
        if col not in allowed_cols:
            issues.append(loc.issue(pc, f"unknown state column {col!r}; allowed: {', '.join(sorted(allowed_cols))}"))
        elif (
            not isinstance(vals, list)
            or not vals
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in vals)
        ):  # (a NaN bound made numpy's uniform draw raise OverflowError)
            issues.append(loc.issue(pc, f"must be a non-empty list of finite numbers, got {vals!r}"))
        elif kind == "uniform" and (len(vals) != 2 or vals[0] > vals[1]):
            issues.append(loc.issue(pc, f"must be [low, high] with low <= high, got {vals!r}"))


def _check_count_seed(spec: dict, p: tuple, loc: Located, issues: list[SpecIssue]) -> None:
    """A uniform set's ``count`` (required, 1 to MAX_SET_STATES) and ``seed`` (optional, ≥ 0)."""
    for k, lo in (("count", 1), ("seed", 0)):
        try:
            if k not in spec and k == "count":
                raise Bad("missing")
            integer(lo, MAX_SET_STATES if k == "count" else None)(spec.get(k, 0))
        except Bad as exc:
            issues.append(loc.issue(p + (k,), str(exc) if k in spec else f"missing required key {k!r}"))


def _check_scaling_names(ptr: Any, model: Model, loc: Located, issues: list[SpecIssue]) -> None:
    """``ptr.scaling``'s overrides name state (x) and input (u) columns or groups of the model."""
    if ptr is None or isinstance(ptr.scaling, str):
        return
    for key, groups, cols in (("x", model.states, model.state_names), ("u", model.inputs, model.input_names)):
        allowed = [g.name for g in groups] + [c for c in cols if c not in {g.name for g in groups}]
        for name, _ in dict(ptr.scaling).get(key, ()):
            if name not in allowed:
                issues.append(
                    loc.issue(
                        ("ptr", "scaling", key, name),
                        f"unknown {'state' if key == 'x' else 'input'} column or group {name!r}; "
                        f"allowed: {', '.join(allowed)}",
                    )
                )


def _check_gps_names(gps: Any, model: Model, loc: Located, issues: list[SpecIssue]) -> None:
    """The GPS settings that name states: σ columns (and their values), LQR Q_states, Q_f_states and
    skip_states."""
    if not isinstance(gps, dict):
        return
    # roll/pitch/yaw columns only exist on a model with a quaternion group
    cols = set(model.state_names) | (set(EULER_COLUMNS) if model.quaternion_slice else set())
    sigma = gps.get("sigma", {})
    if isinstance(sigma, dict):
        for k, v in sigma.items():
            if k not in cols:
                issues.append(
                    loc.issue(("gps", "sigma", k), f"unknown state column {k!r}; allowed: {', '.join(sorted(cols))}")
                )
            else:
                try:
                    nonneg(v)
                except Bad as exc:
                    issues.append(loc.issue(("gps", "sigma", k), str(exc)))
    refs = gps.get("reference_parameters", {})
    for k in refs if isinstance(refs, dict) else ():
        if k not in model.params:
            issues.append(
                loc.issue(
                    ("gps", "reference_parameters", k),
                    f"unknown parameter {k!r}; the model defines: {', '.join(model.params)}",
                )
            )
    lqr = gps.get("lqr", {})
    names = set(model.state_names) | {g.name for g in model.states}
    for key in ("Q_states", "Q_f_states"):
        weights = lqr.get(key, {}) if isinstance(lqr, dict) else {}
        for k, v in weights.items() if isinstance(weights, dict) else ():
            if k not in names:
                issues.append(
                    loc.issue(
                        ("gps", "lqr", key, k),
                        f"unknown state or state group {k!r}; allowed: {', '.join(sorted(names))}",
                    )
                )
            else:
                try:
                    nonneg(v)
                except Bad as exc:
                    issues.append(loc.issue(("gps", "lqr", key, k), str(exc)))
    skip = lqr.get("skip_states", []) if isinstance(lqr, dict) else []
    for s in skip if isinstance(skip, list) else []:
        if s not in model.state_names:
            issues.append(
                loc.issue(("gps", "lqr", "skip_states"), f"unknown state {s!r}; states: {', '.join(model.state_names)}")
            )
