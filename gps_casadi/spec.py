"""Problem specs: one validation pass over a problem YAML, errors that cite ``file:line``.

A problem names a model and sets the horizon, boundary conditions, cost, PTR / GPS / evaluation
settings, the initial-state sets and execution settings. ``load_problem(path)`` returns a
:class:`Problem` with the built :class:`~gps_casadi.model.Model`; every issue in the file is
reported at once (``problems/rocket.yaml:14: horizon.K: must be an integer >= 2, got 1.5``), and
unknown keys are refused with the list of allowed ones.
"""
from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .errors import InputError, SpecError, SpecIssue
from .expr import ExprError, parse_expression
from .model import Model, build_model
from .yamlio import Located, load_yaml

EULER_COLUMNS = ("roll_deg", "pitch_deg", "yaw_deg")

# ---------------------------------------------------------------------------------------------
# A small schema language: every leaf is (checker, default). A checker returns the cleaned value
# or raises _Bad(message).
# ---------------------------------------------------------------------------------------------


class _Bad(Exception):
    pass


Checker = Callable[[Any], Any]


def _num(x: Any) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise _Bad(f"must be a number, got {x!r}")
    if not np.isfinite(x):
        raise _Bad(f"must be finite, got {x!r}")
    return float(x)


def positive(x: Any) -> float:
    v = _num(x)
    if v <= 0:
        raise _Bad(f"must be a number > 0, got {x!r}")
    return v


def nonneg(x: Any) -> float:
    v = _num(x)
    if v < 0:
        raise _Bad(f"must be a number >= 0, got {x!r}")
    return v


def number(x: Any) -> float:
    return _num(x)


def fraction(x: Any) -> float:
    v = _num(x)
    if not 0 < v <= 1:
        raise _Bad(f"must be a number in (0, 1], got {x!r}")
    return v


def integer(lo: int) -> Checker:
    def check(x: Any) -> int:
        if isinstance(x, bool) or not isinstance(x, int) or x < lo:
            raise _Bad(f"must be an integer >= {lo}, got {x!r}")
        return int(x)

    return check


def boolean(x: Any) -> bool:
    if not isinstance(x, bool):
        raise _Bad(f"must be true or false, got {x!r}")
    return x


def choice(*options: str) -> Checker:
    def check(x: Any) -> str:
        if x not in options:
            raise _Bad(f"must be one of {', '.join(options)}, got {x!r}")
        return str(x)

    return check


def positive_list(x: Any) -> list[float]:
    if not isinstance(x, list) or not x:
        raise _Bad(f"must be a non-empty list of numbers > 0, got {x!r}")
    return [positive(v) for v in x]


def int_list(x: Any) -> list[int]:
    if not isinstance(x, list) or not x:
        raise _Bad(f"must be a non-empty list of integers >= 1, got {x!r}")
    return [integer(1)(v) for v in x]


def steps_schedule(x: Any) -> int | list[int]:
    """An integer, or a list of integers per GPS iteration (the last one repeats)."""
    if isinstance(x, list):
        return int_list(x)
    return integer(1)(x)


def string_list(x: Any) -> list[str]:
    if not isinstance(x, list) or not all(isinstance(v, str) for v in x):
        raise _Bad(f"must be a list of names, got {x!r}")
    return list(x)


def optional_string(x: Any) -> str | None:
    if x is not None and not isinstance(x, str):
        raise _Bad(f"must be a string or null, got {x!r}")
    return x


CLARABEL_KEYS = ("max_iter", "tol_gap_abs", "tol_gap_rel", "tol_feas", "tol_ktratio", "equilibrate_enable",
                 "equilibrate_max_iter", "static_regularization_enable", "static_regularization_constant",
                 "iterative_refinement_enable", "iterative_refinement_reltol", "iterative_refinement_abstol",
                 "iterative_refinement_max_iter", "direct_solve_method", "max_step_fraction")


def clarabel_overrides(x: Any) -> dict:
    """Clarabel settings by name (presolve and zero-dropping stay off: see socp.clarabel_settings)."""
    if not isinstance(x, dict):
        raise _Bad(f"must be a mapping of Clarabel settings, got {x!r}")
    bad = [k for k in x if k not in CLARABEL_KEYS]
    if bad:
        raise _Bad(f"unknown Clarabel setting(s) {', '.join(bad)}; allowed: {', '.join(CLARABEL_KEYS)}")
    return dict(x)


def anything(x: Any) -> Any:
    return x


REQUIRED = object()

PTR_OPTIMAL_SCHEMA = {
    "rel_cost_tol": (positive, 1e-6),
    "patience": (integer(1), 5),
    "w_tr_factor": (fraction, 0.25),
    "w_tr_min": (positive, 1e-3),
    "defect_tol": (positive, 1e-4),
    "retries": (integer(0), 3),
    "max_iterations": (integer(1), 300),
}
PTR_SCHEMA = {
    "w_nu": (positive, 1e4),
    "w_tr": (positive, 1.0),
    "eps_nu": (positive, 1e-6),
    "eps_tr": (positive, 1e-3),
    "max_iterations": (integer(1), 50),
    "stop": (choice("paper", "optimal"), "paper"),
    "optimal": (PTR_OPTIMAL_SCHEMA, {}),
    "guess_input": (anything, None),
    "nu_scale": (positive, 1.0),
    "clarabel": (clarabel_overrides, {}),
}
GPS_SCHEMA = {
    "w_trp": (positive, 10.0),
    "samples": (integer(0), 20),
    "sigma": (anything, {}),
    "sigma_decay": (fraction, 0.7),
    "lqr": ({"Q": (positive, 1.0), "R": (positive, 1.0), "Q_f_factor": (positive, 10.0),
             "skip_states": (string_list, [])}, {}),
    "network": ({"hidden": (int_list, [50, 50, 50]), "activation": (choice("relu", "tanh"), "relu"),
                 "project_inputs": (boolean, True)}, {}),
    "train": ({"batch": (integer(1), 512), "lr": (positive, 1e-3), "lr_final": (positive, 1e-4),
               "steps": (steps_schedule, 40000), "samples_from": (choice("latest", "all"), "latest")}, {}),
    "eps_J": (positive, 1e-4),
    "max_iterations": (integer(1), 8),
    "min_iterations": (integer(1), 1),
    "mode": (choice("paper", "optimal"), "paper"),
    "optimal_steps": (integer(0), 10),
    "optimal_w_tr": (positive, 1e-3),
    "seed": (integer(0), 0),
    "train_set": (optional_string, "train"),       # the initial-state set GPS (and imitation) train on
    "baseline": (choice("imitation", "none"), "imitation"),
    "imitation": ({"samples": (integer(1), 100), "steps": (integer(1), 20000), "check_every": (integer(1), 500)}, {}),
}
TOP_SCHEMA = {
    "model": (optional_string, REQUIRED),
    "parameters": (anything, {}),
    "horizon": ({"t_f": (positive, REQUIRED), "K": (integer(2), REQUIRED), "substeps": (integer(1), 7)}, REQUIRED),
    "boundary": (anything, {}),
    "cost": (anything, REQUIRED),
    "ptr": (PTR_SCHEMA, {}),
    "initial_states": (anything, {}),
    "gps": (GPS_SCHEMA, {}),
    "evaluation": ({"w_nu": (positive_list, [1e3, 1e4, 1e5]),
                    "w_tr": (positive_list, [1e-2, 1e-1, 1.0, 1e1, 1e2, 1e3])}, {}),
    "execution": ({"workers": (integer(0), 0), "scheduler": (optional_string, None)}, {}),
}


def _apply_schema(schema: dict, data: Any, path: tuple, loc: Located, issues: list[SpecIssue]) -> dict:
    if data is None:
        data = {}
    if not isinstance(data, dict):
        issues.append(loc.issue(path, f"expected a mapping, got {type(data).__name__}"))
        return {}
    out: dict[str, Any] = {}
    for key in data:
        if key not in schema:
            issues.append(loc.issue(path + (key,), f"unknown key {key!r}; allowed keys: {', '.join(schema)}"))
    for key, (check, default) in schema.items():
        if key not in data:
            if default is REQUIRED:
                issues.append(loc.issue(path, f"missing required key {key!r}"))
                continue
            if isinstance(check, dict):
                out[key] = _apply_schema(check, default, path + (key,), loc, issues)
            else:
                out[key] = copy.deepcopy(default)
            continue
        if isinstance(check, dict):
            out[key] = _apply_schema(check, data[key], path + (key,), loc, issues)
            continue
        try:
            out[key] = check(data[key])
        except _Bad as exc:
            issues.append(loc.issue(path + (key,), str(exc)))
    return out


# ---------------------------------------------------------------------------------------------
# The problem
# ---------------------------------------------------------------------------------------------


@dataclass
class StateSet:
    """A set of initial states: a grid, seeded uniform samples, or a CSV file."""

    name: str
    states: np.ndarray  # (n, nx)


@dataclass
class Problem:
    file: str
    model: Model
    settings: dict[str, Any]
    final_fixed: dict[int, float]          # state index -> fixed final value
    cost_terminal: np.ndarray              # c_f with J_f = c_f' x_{K-1} + const
    cost_running: tuple[np.ndarray, np.ndarray]  # (c_x, c_u), J_run = sum_k c_x' x_k + c_u' u_k
    sets: dict[str, StateSet] = field(default_factory=dict)
    raw: dict[str, Any] = field(default_factory=dict)

    @property
    def K(self) -> int:
        return int(self.settings["horizon"]["K"])

    @property
    def t_f(self) -> float:
        return float(self.settings["horizon"]["t_f"])

    @property
    def substeps(self) -> int:
        return int(self.settings["horizon"]["substeps"])

    @property
    def ptr(self) -> dict[str, Any]:
        return self.settings["ptr"]

    @property
    def gps(self) -> dict[str, Any]:
        return self.settings["gps"]

    @property
    def times(self) -> np.ndarray:
        return np.linspace(0.0, self.t_f, self.K)

    def final_state_target(self) -> np.ndarray:
        """x_f with NaN where the final state is free."""
        xf = np.full(self.model.nx, np.nan)
        for i, v in self.final_fixed.items():
            xf[i] = v
        return xf

    def cost(self, X: np.ndarray, U: np.ndarray) -> float:
        """J = c_f' x_{K-1} + sum_k (c_x' x_k + c_u' u_k) for one trajectory (constant terms dropped)."""
        cx, cu = self.cost_running
        return float(self.cost_terminal @ X[-1] + (X @ cx).sum() + (U @ cu).sum())


def load_problem(path: str | Path) -> Problem:
    """Read and validate a problem YAML and the model it names; all issues at once."""
    path = Path(path)
    data, loc = load_yaml(path)
    issues: list[SpecIssue] = []
    if not isinstance(data, dict):
        raise SpecError(loc.issue((), f"a problem file must be a mapping, got {type(data).__name__}"))
    settings = _apply_schema(TOP_SCHEMA, data, (), loc, issues)
    if "model" not in settings or not settings["model"]:
        raise SpecError(issues or [loc.issue(("model",), "missing the model file")])
    model_path = (path.parent / settings["model"]).resolve()
    if not model_path.is_file():
        issues.append(loc.issue(("model",), f"model file not found: {model_path}"))
        raise SpecError(issues)
    overrides = data.get("parameters") or {}
    if not isinstance(overrides, dict):
        issues.append(loc.issue(("parameters",), f"expected a mapping, got {type(overrides).__name__}"))
        overrides = {}
    mdata, mloc = load_yaml(model_path)
    try:
        model = build_model(mdata, mloc, model_path, overrides, loc)
    except SpecError as exc:
        raise SpecError(issues + exc.issues) from None
    # go on validating the rest of the file, so that one pass reports every issue

    final_fixed = _final_conditions(data.get("boundary"), model, loc, issues)
    cost_terminal, cost_running = _cost(data.get("cost"), model, loc, issues)
    problem = Problem(str(path), model, settings, final_fixed, cost_terminal, cost_running, raw=data)
    horizon = settings.get("horizon", {})
    if isinstance(horizon.get("K"), int) and isinstance(horizon.get("t_f"), float):
        problem.sets = _state_sets(data.get("initial_states"), problem, loc, issues, path.parent)
        for section, items in (("constraints", model.constraints), ("violations", model.violations)):
            for c in items:
                if isinstance(c.where, tuple) and any(not -problem.K <= k < problem.K for k in c.where):
                    issues.append(mloc.issue((section, c.name, "where"), f"node indices must lie in [0, K-1] = "
                                             f"[0, {problem.K - 1}] for K = {problem.K} ({path.name}), got {list(c.where)}"))
    _check_gps(settings, model, loc, issues)
    train_set = settings.get("gps", {}).get("train_set")
    if isinstance(data.get("gps"), dict) and "train_set" in data["gps"] and train_set not in (None, *problem.sets):
        issues.append(loc.issue(("gps", "train_set"), f"no initial-state set {train_set!r}; the problem defines: "
                                f"{', '.join(problem.sets) or 'none'}"))
    if settings.get("ptr", {}).get("guess_input") is not None:
        from .initial import input_guess_function  # (initial imports this module)

        try:
            input_guess_function(problem)
        except SpecError as exc:
            issues.extend(exc.issues)
    if issues:
        raise SpecError(issues)
    return problem


def _final_conditions(data: Any, model: Model, loc: Located, issues: list[SpecIssue]) -> dict[int, float]:
    if data is None:
        return {}
    if not isinstance(data, dict):
        issues.append(loc.issue(("boundary",), f"expected a mapping, got {type(data).__name__}"))
        return {}
    for key in data:
        if key != "final":
            issues.append(loc.issue(("boundary", key), f"unknown key {key!r}; allowed keys: final "
                                    "(initial states come from initial_states)"))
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
            except _Bad as exc:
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
            except _Bad as exc:
                issues.append(loc.issue(p, str(exc)))
    return out


def _cost(data: Any, model: Model, loc: Located, issues: list[SpecIssue]
          ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    cf = np.zeros(model.nx)
    cx, cu = np.zeros(model.nx), np.zeros(model.nu)
    if not isinstance(data, dict):
        issues.append(loc.issue(("cost",), f"expected a mapping with 'terminal' and/or 'running', got {data!r}"))
        return cf, (cx, cu)
    for key in data:
        if key not in ("terminal", "running"):
            issues.append(loc.issue(("cost", key), f"unknown key {key!r}; allowed keys: terminal, running"))
    if not set(data) & {"terminal", "running"}:
        issues.append(loc.issue(("cost",), "needs 'terminal' and/or 'running'"))
    symbols = model.symbols()
    z = ca.vertcat(model.x, model.u)
    for key in ("terminal", "running"):
        if key not in data:
            continue
        try:
            e = parse_expression(data[key], symbols)
        except ExprError as exc:
            issues.append(loc.issue(("cost", key), str(exc)))
            continue
        if e.shape != (1, 1):
            issues.append(loc.issue(("cost", key), f"must be a scalar, got shape {e.shape[0]}x{e.shape[1]}"))
            continue
        jac = ca.jacobian(e, z)
        bad = [s.name() for s in ca.symvar(z) if ca.depends_on(jac, s)]
        if bad:
            issues.append(loc.issue(("cost", key), "the cost must be affine in (x, u) for the convex subproblem; "
                                    f"it depends nonlinearly on {', '.join(bad)}"))
            continue
        g = np.array(ca.Function("g", [model.x, model.u], [jac])(np.zeros(model.nx), np.zeros(model.nu))).ravel()
        if key == "terminal":
            if np.any(g[model.nx:] != 0):
                issues.append(loc.issue(("cost", key), "a terminal cost may depend on the state only"))
            cf = g[:model.nx]
        else:
            cx, cu = g[:model.nx], g[model.nx:]
    return cf, (cx, cu)


def _state_sets(data: Any, problem: Problem, loc: Located, issues: list[SpecIssue], base_dir: Path
                ) -> dict[str, StateSet]:
    from .states import grid_states, read_states_csv, uniform_states

    sets: dict[str, StateSet] = {}
    if data is None:
        return sets
    if not isinstance(data, dict):
        issues.append(loc.issue(("initial_states",), f"expected a mapping of named sets, got {data!r}"))
        return sets
    model = problem.model
    allowed_cols = set(model.state_names) | (set(EULER_COLUMNS) if model.quaternion_slice else set())
    for name, spec in data.items():
        p = ("initial_states", name)
        if not isinstance(spec, dict):
            issues.append(loc.issue(p, f"expected a mapping with base and grid/uniform/csv, got {spec!r}"))
            continue
        allowed = ("base", "grid", "uniform", "count", "seed", "csv")
        bad_keys = [k for k in spec if k not in allowed]
        for k in bad_keys:
            issues.append(loc.issue(p + (k,), f"unknown key {k!r}; allowed keys: {', '.join(allowed)}"))
        kinds = [k for k in ("grid", "uniform", "csv") if k in spec]
        if len(kinds) != 1:
            issues.append(loc.issue(p, f"needs exactly one of grid, uniform, csv; got {kinds or 'none'}"))
            continue
        if "csv" in spec:
            try:
                sets[name] = StateSet(name, read_states_csv(base_dir / str(spec["csv"]), model))
            except InputError as exc:  # carries the CSV's file:line already
                issues.append(loc.issue(p + ("csv",), str(exc)))
            continue
        base = spec.get("base", {})
        n_before = len(issues)
        if not isinstance(base, dict):
            issues.append(loc.issue(p + ("base",), f"expected a mapping of state values, got {base!r}"))
            continue
        for col, v in base.items():
            if col not in allowed_cols:
                issues.append(loc.issue(p + ("base", col), f"unknown state column {col!r}; allowed: {', '.join(sorted(allowed_cols))}"))
            elif isinstance(v, bool) or not isinstance(v, (int, float)):
                issues.append(loc.issue(p + ("base", col), f"must be a number, got {v!r}"))
        kind = kinds[0]
        axes = spec[kind]
        if not isinstance(axes, dict) or not axes:
            issues.append(loc.issue(p + (kind,), f"expected a mapping of state column -> values, got {axes!r}"))
            continue
        for col, vals in axes.items():
            pc = p + (kind, col)
            if col not in allowed_cols:
                issues.append(loc.issue(pc, f"unknown state column {col!r}; allowed: {', '.join(sorted(allowed_cols))}"))
            elif not isinstance(vals, list) or not vals or not all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
                issues.append(loc.issue(pc, f"must be a non-empty list of numbers, got {vals!r}"))
            elif kind == "uniform" and (len(vals) != 2 or vals[0] > vals[1]):
                issues.append(loc.issue(pc, f"must be [low, high] with low <= high, got {vals!r}"))
        if kind == "uniform":
            for k, lo in (("count", 1), ("seed", 0)):
                try:
                    integer(lo)(spec.get(k, REQUIRED if k == "count" else 0))
                except _Bad as exc:
                    issues.append(loc.issue(p + (k,), str(exc) if k in spec else f"missing required key {k!r}"))
        if len(issues) > n_before:
            continue
        if kind == "grid":
            sets[name] = StateSet(name, grid_states(model, base, axes))
        else:
            sets[name] = StateSet(name, uniform_states(model, base, axes, int(spec["count"]), int(spec.get("seed", 0))))
    return sets


def _check_gps(settings: dict, model: Model, loc: Located, issues: list[SpecIssue]) -> None:
    gps = settings.get("gps", {})
    cols = set(model.state_names) | set(EULER_COLUMNS)
    sigma = gps.get("sigma", {})
    if not isinstance(sigma, dict):
        issues.append(loc.issue(("gps", "sigma"), f"expected a mapping of state column -> std, got {sigma!r}"))
        return
    for k, v in sigma.items():
        if k not in cols:
            issues.append(loc.issue(("gps", "sigma", k), f"unknown state column {k!r}; allowed: {', '.join(sorted(cols))}"))
        else:
            try:
                nonneg(v)
            except _Bad as exc:
                issues.append(loc.issue(("gps", "sigma", k), str(exc)))
    for s in gps.get("lqr", {}).get("skip_states", []):
        if s not in model.state_names:
            issues.append(loc.issue(("gps", "lqr", "skip_states"), f"unknown state {s!r}; states: {', '.join(model.state_names)}"))
