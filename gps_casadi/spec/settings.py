"""Typed, frozen settings with one source of defaults; the problem file's schema is derived here.

Every settings section of a problem file is a frozen dataclass below. A field's default is *the*
default (nowhere else in the code repeats it) and its ``check`` metadata is the validator that
turns a YAML value into the field's value or says, in one line, what was expected and what came.
:func:`parse_section` walks a dataclass and a YAML mapping together, reporting every issue with
its ``file:line`` and the allowed keys; nested dataclasses are nested mappings.

Settings are replaced, never mutated: ``dataclasses.replace(settings.ptr, w_tr=0.1)`` or
:meth:`PTRSettings.with_overrides`, which ignores ``None`` (a CLI flag that was not given).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from ..errors import SpecIssue
from ..util.yamlio import Located


class Bad(Exception):
    """A value that does not fit its field (the message says what was expected and what came)."""


Checker = Callable[[Any], Any]


# ---------------------------------------------------------------------------------------------
# Checkers: value in, cleaned value out, or Bad("must be ..., got ...")
# ---------------------------------------------------------------------------------------------


def _num(x: Any) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise Bad(f"must be a number, got {x!r}")
    if not math.isfinite(x):
        raise Bad(f"must be finite, got {x!r}")
    return float(x)


def number(x: Any) -> float:
    return _num(x)


def positive(x: Any) -> float:
    v = _num(x)
    if v <= 0:
        raise Bad(f"must be a number > 0, got {x!r}")
    return v


def nonneg(x: Any) -> float:
    v = _num(x)
    if v < 0:
        raise Bad(f"must be a number >= 0, got {x!r}")
    return v


def fraction(x: Any) -> float:
    v = _num(x)
    if not 0 < v <= 1:
        raise Bad(f"must be a number in (0, 1], got {x!r}")
    return v


def integer(lo: int, hi: int | None = None) -> Checker:
    def check(x: Any) -> int:
        if isinstance(x, bool) or not isinstance(x, int) or x < lo:
            raise Bad(f"must be an integer >= {lo}, got {x!r}")
        if hi is not None and x > hi:
            raise Bad(f"must be an integer <= {hi}, got {x!r}")
        return int(x)

    return check


def boolean(x: Any) -> bool:
    if not isinstance(x, bool):
        raise Bad(f"must be true or false, got {x!r}")
    return x


def choice(*options: str) -> Checker:
    def check(x: Any) -> str:
        if x not in options:
            raise Bad(f"must be one of {', '.join(options)}, got {x!r}")
        return str(x)

    return check


def on_off_auto(x: Any) -> str:
    """``auto``, or a switch: true/false (YAML also reads on/off as booleans), kept as on | off | auto."""
    if isinstance(x, bool):
        return "on" if x else "off"
    if x not in ("auto", "on", "off"):
        raise Bad(f"must be true, false or auto, got {x!r}")
    return str(x)


def positive_list(x: Any) -> tuple[float, ...]:
    if not isinstance(x, list) or not x:
        raise Bad(f"must be a non-empty list of numbers > 0, got {x!r}")
    return tuple(positive(v) for v in x)


def int_list(hi: int | None = None, lo: int = 1) -> Checker:
    def check(x: Any) -> tuple[int, ...]:
        if not isinstance(x, list) or not x:
            raise Bad(f"must be a non-empty list of integers >= {lo}, got {x!r}")
        return tuple(integer(lo, hi)(v) for v in x)

    return check


def steps_schedule(x: Any) -> int | tuple[int, ...]:
    """An integer, or a list of integers per GPS iteration (the last one repeats)."""
    if isinstance(x, list):
        return int_list()(x)
    return integer(1)(x)


def count_schedule(x: Any) -> int | tuple[int, ...]:
    """As :func:`steps_schedule`, but 0 is allowed (none at that iteration)."""
    if isinstance(x, list):
        return int_list(lo=0)(x)
    return integer(0)(x)


def schedule_at(schedule: int | tuple[int, ...], iteration: int) -> int:
    """The entry of GPS iteration ``iteration`` (0-based) of a schedule; its last entry repeats."""
    if isinstance(schedule, int):
        return schedule
    return schedule[min(iteration, len(schedule) - 1)]


def string_list(x: Any) -> tuple[str, ...]:
    if not isinstance(x, list) or not all(isinstance(v, str) for v in x):
        raise Bad(f"must be a list of names, got {x!r}")
    return tuple(x)


def str_name(x: Any) -> str:
    """A name (of an initial-state set, checked against the problem later); null means the default."""
    if x is None:
        return "train"
    if not isinstance(x, str) or not x:
        raise Bad(f"must be a name, got {x!r}")
    return x


def optional_string(x: Any) -> str | None:
    if x is not None and not isinstance(x, str):
        raise Bad(f"must be a string or null, got {x!r}")
    return x


@dataclass(frozen=True)
class FreeFinalTime:
    """A free final time t_f ∈ [min, max], starting PTR from ``guess`` (time dilation t = t_f τ)."""

    min: float
    max: float
    guess: float


def final_time(x: Any) -> float | FreeFinalTime:
    """A number (a fixed t_f > 0) or a mapping {min, max, guess} with 0 < min <= guess <= max."""
    if not isinstance(x, dict):
        try:
            return positive(x)
        except Bad:
            raise Bad(
                f"must be a number > 0 (a fixed final time) or a mapping {{min, max, guess}} (a free one), got {x!r}"
            ) from None
    keys = ("min", "max", "guess")
    unknown = [k for k in x if k not in keys]
    missing = [k for k in keys if k not in x]
    if unknown or missing:
        raise Bad(f"a free final time is a mapping with exactly the keys min, max, guess; got {sorted(x)}")
    lo, hi, g = positive(x["min"]), positive(x["max"]), positive(x["guess"])
    if not lo <= g <= hi:
        raise Bad(f"needs 0 < min <= guess <= max, got min={lo:g}, guess={g:g}, max={hi:g}")
    return FreeFinalTime(lo, hi, g)


def number_map(x: Any) -> tuple[tuple[str, float], ...]:
    """A mapping of names to numbers >= 0 (validated against the model later), kept sorted."""
    if not isinstance(x, dict):
        raise Bad(f"expected a mapping of state name -> number, got {x!r}")
    return tuple(sorted((str(k), v) for k, v in x.items()))


def expression_source(x: Any) -> str | list | int | float | None:
    """An expression in the expression language (parsed against the model later)."""
    if x is not None and not isinstance(x, (str, list, int, float)):
        raise Bad(f"must be an expression (a string or a list), got {x!r}")
    return x


def scaling_setting(x: Any) -> str | tuple:
    """``none``, ``auto``, or ``{x: {column or group: scale}, u: {...}, cost: σ_J}`` (auto with
    overrides, names checked against the model when the problem loads), kept as sorted pairs."""
    if x in ("none", "auto"):
        return str(x)
    if not isinstance(x, dict):
        raise Bad(f"must be none, auto or a mapping with x, u and/or cost, got {x!r}")
    bad = [k for k in x if k not in ("x", "u", "cost")]
    if bad:
        raise Bad(f"unknown key(s) {', '.join(map(str, bad))}; allowed: x, u, cost")
    out: list[tuple[str, Any]] = []
    for k, v in x.items():
        if k == "cost":
            try:
                out.append((k, positive(v)))
            except Bad as exc:
                raise Bad(f"cost {exc}") from None
            continue
        if not isinstance(v, dict):
            raise Bad(f"{k} must be a mapping of column or group -> scale > 0, got {v!r}")
        try:
            out.append((k, tuple(sorted((str(n), positive(s)) for n, s in v.items()))))
        except Bad as exc:
            raise Bad(f"{k}: {exc}") from None
    return tuple(sorted(out))


CLARABEL_TYPES: dict[str, Checker] = {
    "max_iter": integer(1),
    "tol_gap_abs": positive,
    "tol_gap_rel": positive,
    "tol_feas": positive,
    "tol_ktratio": positive,
    "equilibrate_enable": boolean,
    "equilibrate_max_iter": integer(0),
    "static_regularization_enable": boolean,
    "static_regularization_constant": positive,
    "iterative_refinement_enable": boolean,
    "iterative_refinement_reltol": positive,
    "iterative_refinement_abstol": positive,
    "iterative_refinement_max_iter": integer(0),
    "direct_solve_method": choice("qdldl", "faer"),
    "max_step_fraction": fraction,
}


def clarabel_overrides(x: Any) -> tuple[tuple[str, Any], ...]:
    """Clarabel settings by name, each of its type (presolve and zero-dropping stay off: see
    :func:`gps_casadi.scp.solver.clarabel_settings`)."""
    if not isinstance(x, dict):
        raise Bad(f"must be a mapping of Clarabel settings, got {x!r}")
    bad = [k for k in x if k not in CLARABEL_TYPES]
    if bad:
        raise Bad(f"unknown Clarabel setting(s) {', '.join(map(str, bad))}; allowed: {', '.join(CLARABEL_TYPES)}")
    out = []
    for k, v in x.items():
        try:
            out.append((k, CLARABEL_TYPES[k](v)))
        except Bad as exc:
            raise Bad(f"{k} {exc}") from None
    return tuple(sorted(out))


def setting(default: Any, check: Checker, doc: str) -> Any:
    """A settings field: its one default, its checker, and what it means (units in brackets)."""
    return field(default=default, metadata={"check": check, "doc": doc})


def required(check: Checker, doc: str) -> Any:
    return field(metadata={"check": check, "doc": doc})


def section(cls: type, doc: str) -> Any:
    """A nested section (a mapping in the file) defaulting to its own defaults."""
    return field(default_factory=cls, metadata={"doc": doc})


# ---------------------------------------------------------------------------------------------
# The settings
# ---------------------------------------------------------------------------------------------

MAX_K = 2000  # nodes: beyond this the subproblem would not fit a reasonable memory budget
MAX_SUBSTEPS = 100  # RK4 substeps per interval: the unrolled C grows with it
MAX_WIDTH = 4096  # hidden units per layer


@dataclass(frozen=True)
class Horizon:
    t_f: float | FreeFinalTime = required(
        final_time, "[time unit] final time: a number (fixed) or {min, max, guess} (free, by time dilation)"
    )
    K: int = required(integer(2, MAX_K), "nodes t_k = k t_f / (K - 1)")
    substeps: int = setting(7, integer(1, MAX_SUBSTEPS), "RK4 substeps per interval")


@dataclass(frozen=True)
class OptimalStop:
    rel_cost_tol: float = setting(1e-6, positive, "stop once |J_i − J_{i−1}| ≤ rel_cost_tol |J_i| ...")
    patience: int = setting(5, integer(1), "... for this many consecutive iterations")
    w_tr_factor: float = setting(0.25, fraction, "continuation: w_tr ← max(w_tr_min, factor · w_tr) per iteration")
    w_tr_min: float = setting(1e-3, positive, "floor of the continuation")
    # 3e-6 since record 0033 (was 1e-4): the returned iterate's scaled defect; under the adaptive
    # trust region's Lagrangian merit defects are not priced beyond their multipliers, and 1e-4
    # (1e-5) returned the lander at a solve_ivp defect of 1.9e-4 (2.0e-5); the rocket files pin 1e-4
    defect_tol: float = setting(3e-6, positive, "an iterate with a larger nonlinear defect tightens w_tr again")
    retries: int = setting(3, integer(0), "retries of a subproblem Clarabel cannot finish in the continuation")
    max_iterations: int = setting(300, integer(1), "iteration limit of the optimal stop")
    stall_window: int = setting(20, integer(1), "adaptive trust region: stop when the best feasible accepted J ...")
    stall_tol: float = setting(1e-3, positive, "... improved by ≤ stall_tol |J| over stall_window iterations")


@dataclass(frozen=True)
class AdaptiveTrustRegion:
    """``trust_region: adaptive``: w_tr from the ratio ρ of actual to predicted decrease of the
    penalized cost (gps_casadi.scp.trust_region)."""

    reject_below: float = setting(0.0, number, "ρ below this: the step is rejected, w_tr ← grow · w_tr")
    tighten_below: float = setting(0.25, number, "ρ below this: accepted, w_tr ← grow · w_tr")
    relax_above: float = setting(0.75, number, "ρ above this: accepted, w_tr ← w_tr / grow")
    grow: float = setting(2.0, positive, "factor of a change of w_tr (> 1)")
    w_tr_min: float = setting(1e-3, positive, "floor of w_tr")
    w_tr_max: float = setting(1e6, positive, "ceiling of w_tr")
    # Record 0033: `lagrangian` (was `multipliers`): a feasible step's defects priced by its own
    # dynamics multipliers, signed, so that ρ measures the Lagrangian's curvature; μ |defect| held
    # w_tr where ρ = 1 − a / w_tr and the swing-ups crept (0.5 % of J per iteration)
    merit: str = setting(
        "lagrangian",
        choice("lagrangian", "multipliers", "w_nu"),
        "the ratio test's price of defects: lagrangian (a feasible step's multipliers y, signed: yᵀd; "
        "else as multipliers) | multipliers (2 max |λ|, at most w_ν, on ‖d‖₁) | w_nu",
    )
    # Record 0033: the paper rule's step at w_tr > w_tr,0 counts as Σ‖Δ‖² · w_tr / w_tr,0 up to
    # 16 w_tr,0 (squared / 16 above), no longer · (w_tr / w_tr,0)², which a weight held up by the
    # merit made unreachable; `first_weight` is record 0022's rule (trust_region.step_measure).
    step_measure: str = setting(
        "weighted",
        choice("weighted", "first_weight"),
        "the paper rule's Σ‖Δ‖² at w_tr > w_tr,0: weighted (× w_tr / w_tr,0 to 16) | first_weight (× (w_tr / w_tr,0)²)",
    )
    # Record 0033: after this many accepted steps in a row at an unchanged w_tr (ρ between
    # tighten_below and relax_above), before the paper rule holds, w_tr is relaxed by grow, so
    # that it cannot settle next to a threshold; 0: never (record 0022).
    # Record 0033: a run that has not met the paper rule after creep_after iterations has its
    # floor lowered to creep_floor: the planar quadrotor's steps sat at w_tr_min with ρ ≈ 1.00
    # (the model right, the weight the only limit) and Σ‖Δ‖² fell ~1 % per iteration
    creep_floor: float = setting(
        1e-5, positive, "w_tr's floor once creep_after iterations passed without the paper rule"
    )
    creep_after: int = setting(20, integer(0), "iterations without the paper rule after which the floor is creep_floor")
    probe_after: int = setting(3, integer(0), "accepted steps in a row at one w_tr before it is relaxed; 0: never")


@dataclass(frozen=True)
class PTRSettings:
    """PTR (paper section 2.B): weights, the stop rule (eq. 14) and the subproblem's scaling."""

    w_nu: float = setting(1e4, positive, "virtual-control weight w_ν")
    w_tr: float = setting(1.0, positive, "trust-region weight w_tr")
    eps_nu: float = setting(1e-6, positive, "stop: Σ‖ν_k‖₁ ≤ ε_ν")
    eps_tr: float = setting(1e-3, positive, "stop: Σ‖Δx_k‖² + ‖Δu_k‖² ≤ ε_tr")
    max_iterations: int = setting(50, integer(1), "iteration limit of the paper's rule")
    stop: str = setting("paper", choice("paper", "optimal"), "paper | optimal (continue to the optimum)")
    optimal: OptimalStop = section(OptimalStop, "the optimal stop (after the paper's rule holds)")
    # `auto` scaling with the `adaptive` trust region converges from straight-line on every test
    # and validation state of every vehicle in models/ but the rocket, in both stops, with these
    # default weights; the fixed w_tr does not (decision record 0022 in docs/decisions/). The
    # rocket's files pin `none` and `fixed`: the paper's algorithm, its golden iterates.
    trust_region: str = setting(
        "adaptive",
        choice("fixed", "adaptive"),
        "fixed (w_tr, and the optimal stop's continuation) | adaptive (ratio test)",
    )
    adaptive: AdaptiveTrustRegion = section(AdaptiveTrustRegion, "the adaptive trust region's ratio test")
    guess_input: str | list | int | float | None = setting(
        None, expression_source, "input guess u(x) at every node of an interpolated state guess"
    )
    nu_scale: float = setting(1.0, positive, "ν = nu_scale (ν⁺ − ν⁻): scaling of the virtual control")
    buffers: str = setting(
        "auto",
        on_off_auto,
        "virtual buffers on the linearized non-convex rows: true | false | auto (on when a "
        "non-convex constraint involves the state; the rocket's thrust_min does not)",
    )
    # A unit quaternion fixed at t_f: `vector` fixes three components and leaves the fourth (the
    # largest in the target: the scalar part of the identity) to the unit norm; `all` fixes the
    # four (the paper's formulation), whose fourth row the linearization cannot meet from a guess
    # off the final attitude, so ν pays ≈ ‖q̄_v‖²/2 and a policy's rollout more than 0.16° off is
    # never confirmed by the first subproblem (decision record 0027 in docs/decisions/). The
    # rocket's paper-mode files pin `all`: their golden iterates and records.
    quaternion_final: str = setting(
        "vector",
        choice("vector", "all"),
        "a unit quaternion fixed at t_f: vector (three components; the norm fixes the fourth) | all",
    )
    scaling: str | tuple = setting(
        "auto",
        scaling_setting,
        "w_tr, w_ν and the stop tolerances in the vehicle's units: none | auto | "
        "{x: {...}, u: {...}, cost: σ_J} (auto with overrides; gps_casadi.scp.scaling)",
    )
    clarabel: tuple[tuple[str, Any], ...] = setting((), clarabel_overrides, "Clarabel settings by name")

    def with_overrides(self, **overrides: Any) -> PTRSettings:
        """A copy with the given fields replaced; ``None`` values (flags not given) are ignored."""
        return dataclasses.replace(self, **{k: v for k, v in overrides.items() if v is not None})

    @property
    def limit(self) -> int:
        """The iteration limit of the chosen stop."""
        return self.max_iterations if self.stop == "paper" else self.optimal.max_iterations


@dataclass(frozen=True)
class LQRSettings:
    Q: float = setting(1.0, positive, "Q = Q·I (state weight of the LTV-LQR)")
    R: float = setting(1.0, positive, "R = R·I (input weight)")
    Q_f_factor: float = setting(10.0, positive, "Q_f = Q_f_factor · Q")
    skip_states: tuple[str, ...] = setting((), string_list, "states with zero weight (e.g. the mass)")
    Q_states: tuple[tuple[str, float], ...] = setting(
        (), number_map, "state components or groups with their own weight instead of Q, e.g. {q: 10, w: 10}"
    )
    Q_f_states: tuple[tuple[str, float], ...] = setting(
        (),
        number_map,
        "state components or groups with their own terminal weight: Q_f = Q_f_factor · diag(q_f), q_f the "
        "weights of Q with these in their places, e.g. {q: 30, w: 10}",
    )


@dataclass(frozen=True)
class NetworkSettings:
    hidden: tuple[int, ...] = setting((50, 50, 50), int_list(MAX_WIDTH), "hidden layer widths")
    activation: str = setting("relu", choice("relu", "tanh"), "activation")
    project_inputs: bool = setting(True, boolean, "deployed policy projects onto the input-only constraints")


@dataclass(frozen=True)
class TrainSettings:
    batch: int = setting(512, integer(1), "Adam batch size")
    lr: float = setting(1e-3, positive, "initial learning rate")
    lr_final: float = setting(1e-4, positive, "final learning rate (geometric decay)")
    steps: int | tuple[int, ...] = setting(40000, steps_schedule, "Adam steps per GPS iteration (or a list)")
    samples_from: str = setting("latest", choice("latest", "all"), "train on this iteration's samples or all")
    polish_steps: int = setting(
        0,
        integer(0),
        "after the last GPS iteration, Adam steps of one more fit on its samples, lr → polish_lr_final; 0: none",
    )
    polish_lr_final: float = setting(1e-5, positive, "final learning rate of the polish fit")

    def steps_at(self, iteration: int) -> int:
        """Adam steps of GPS iteration ``iteration`` (0-based; a schedule's last entry repeats)."""
        return schedule_at(self.steps, iteration)


@dataclass(frozen=True)
class ImitationSettings:
    """The imitation-learning baseline (paper section 4): the same network fit to LQR samples
    around full PTR solutions, the checkpoint with the lowest validation objective kept."""

    samples: int = setting(100, integer(1), "LQR-perturbed samples per training trajectory")
    steps: int = setting(20000, integer(1), "Adam steps of the supervised fit")
    check_every: int = setting(500, integer(1), "validation rollouts every this many steps")


@dataclass(frozen=True)
class GPSSettings:
    """Guided policy search (the paper's Algorithm 1)."""

    w_trp: float = setting(10.0, positive, "policy trust-region weight w_trp (paper eq. 16)")
    samples: int = setting(20, integer(0), "S: LQR-perturbed samples per trajectory and iteration")
    sigma: tuple[tuple[str, float], ...] = setting((), number_map, "σ of the initial-state noise per state column")
    sigma_decay: float = setting(0.7, fraction, "σ ← σ · decay every iteration")
    lqr: LQRSettings = section(LQRSettings, "the LTV-LQR of the samples")
    network: NetworkSettings = section(NetworkSettings, "the policy network")
    train: TrainSettings = section(TrainSettings, "the supervised fit (paper eq. 18)")
    eps_J: float = setting(1e-4, positive, "stop when |ΔJ_val| < ε_J")
    max_iterations: int = setting(8, integer(1), "GPS iteration limit")
    min_iterations: int = setting(1, integer(1), "no ε_J stop before this many iterations")
    mode: str = setting("paper", choice("paper", "optimal"), "paper | optimal references")
    optimal_steps: int | tuple[int, ...] = setting(
        10, count_schedule, "optimal mode: PTR steps after the penalized step (or a list per iteration) ..."
    )
    optimal_w_tr: float = setting(1e-3, positive, "... with this trust-region weight")
    seed: int = setting(0, integer(0), "seed of every random draw")
    train_set: str = setting("train", str_name, "the initial-state set GPS (and imitation) train on")
    baseline: str = setting("imitation", choice("imitation", "none"), "train the imitation baseline beside GPS")
    on_policy: int = setting(
        0,
        integer(0),
        "on-policy samples per trajectory (DAgger-style): the deployed policy's rollouts from x_init and "
        "from the first n − 1 perturbed initial states, labelled by the reference's LQR feedback; 0: the paper's",
    )
    project_labels: bool = setting(
        False,
        boolean,
        "fit the samples' labels projected onto the input-only constraints (the inputs the deployed "
        "policy can apply); false: the paper's raw LQR labels",
    )
    ensemble: int = setting(
        1,
        integer(1),
        "independent GPS runs with seeds seed, seed + 1, …; the deployed policy is the mean of their "
        "networks, merged into one (members in RUN/members/m<j>/); 1: one run, the paper's",
    )
    imitation: ImitationSettings = section(ImitationSettings, "the imitation baseline")

    @property
    def sigma_map(self) -> dict[str, float]:
        return dict(self.sigma)

    def optimal_steps_at(self, iteration: int) -> int:
        """Optimal mode's PTR steps at GPS iteration ``iteration`` (0-based; a list's last entry repeats)."""
        return schedule_at(self.optimal_steps, iteration)


@dataclass(frozen=True)
class EvaluationSettings:
    w_nu: tuple[float, ...] = setting((1e3, 1e4, 1e5), positive_list, "Table 3 sweep: w_ν values")
    w_tr: tuple[float, ...] = setting((1e-2, 1e-1, 1.0, 1e1, 1e2, 1e3), positive_list, "Table 3 sweep: w_tr values")
    sweep: str = setting(
        "bounded",
        choice("bounded", "full"),
        "bounded: a pair runs only while it can still beat the state's best (the same Table 3); full: every run to the end",
    )


@dataclass(frozen=True)
class ExecutionSettings:
    workers: int = setting(0, integer(0), "processes (0 = all cores, 1 = in this process)")
    scheduler: str | None = setting(None, optional_string, "a Dask scheduler address, tcp://host:port")


@dataclass(frozen=True)
class Settings:
    """The settings sections of a problem file (model, parameters, boundary, cost and initial
    states are declarations, parsed by :mod:`gps_casadi.spec.problem`)."""

    horizon: Horizon
    ptr: PTRSettings = field(default_factory=PTRSettings)
    gps: GPSSettings = field(default_factory=GPSSettings)
    evaluation: EvaluationSettings = field(default_factory=EvaluationSettings)
    execution: ExecutionSettings = field(default_factory=ExecutionSettings)


SETTINGS_SECTIONS: dict[str, type] = {
    "horizon": Horizon,
    "ptr": PTRSettings,
    "gps": GPSSettings,
    "evaluation": EvaluationSettings,
    "execution": ExecutionSettings,
}


def parse_section(cls: type, data: Any, path: tuple, loc: Located, issues: list[SpecIssue]) -> Any:
    """An instance of the settings dataclass ``cls`` from ``data`` (a YAML mapping or None).

    Unknown keys, missing required keys and bad values are appended to ``issues``; the result
    is None when any issue was found inside this section.
    """
    if data is None:
        data = {}
    if not isinstance(data, dict):
        issues.append(loc.issue(path, f"expected a mapping, got {type(data).__name__}"))
        return None
    n_before = len(issues)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            issues.append(loc.issue(path + (key,), f"unknown key {key!r}; allowed keys: {', '.join(fields)}"))
    values: dict[str, Any] = {}
    for name, f in fields.items():
        sub = SECTION_TYPES.get((cls.__name__, name))
        if sub is not None:
            values[name] = parse_section(sub, data.get(name), path + (name,), loc, issues)
            continue
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                issues.append(loc.issue(path, f"missing required key {name!r}"))
            continue
        try:
            values[name] = f.metadata["check"](data[name])
        except Bad as exc:
            issues.append(loc.issue(path + (name,), str(exc)))
    if len(issues) > n_before:
        return None
    return cls(**values)


# Nested sections by (owner class, field): explicit, since annotations are strings here.
SECTION_TYPES: dict[tuple[str, str], type] = {
    ("PTRSettings", "optimal"): OptimalStop,
    ("PTRSettings", "adaptive"): AdaptiveTrustRegion,
    ("GPSSettings", "lqr"): LQRSettings,
    ("GPSSettings", "network"): NetworkSettings,
    ("GPSSettings", "train"): TrainSettings,
    ("GPSSettings", "imitation"): ImitationSettings,
}


def checker_of(cls: type, name: str) -> Checker:
    """The checker of field ``name`` of settings class ``cls``: what the CLI runs a flag's value
    through, so a flag accepts exactly what the problem file accepts."""
    for f in dataclasses.fields(cls):
        if f.name == name and "check" in f.metadata:
            return f.metadata["check"]
    raise KeyError(f"{cls.__name__} has no checked field {name!r}")


def field_docs(cls: type, prefix: str = "") -> list[tuple[str, Any, str]]:
    """(dotted key, default, meaning) of every field, nested sections expanded (for the docs)."""
    out: list[tuple[str, Any, str]] = []
    for f in dataclasses.fields(cls):
        sub = SECTION_TYPES.get((cls.__name__, f.name))
        key = prefix + f.name
        if sub is not None:
            out += field_docs(sub, key + ".")
        else:
            default = "required" if f.default is dataclasses.MISSING else f.default
            out.append((key, default, f.metadata.get("doc", "")))
    return out


def as_plain(obj: Any) -> Any:
    """Settings as plain YAML/JSON data (tuples of pairs back to mappings), for config.yaml."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: as_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        if obj and all(isinstance(v, tuple) and len(v) == 2 and isinstance(v[0], str) for v in obj):
            return {k: as_plain(v) for k, v in obj}
        return [as_plain(v) for v in obj]
    if isinstance(obj, Mapping):
        return {k: as_plain(v) for k, v in obj.items()}
    return obj
