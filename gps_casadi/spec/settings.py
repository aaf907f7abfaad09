"""Typed, frozen settings with one source of defaults; the problem file's schema is derived here.

Every settings section of a problem file is a frozen dataclass below. A field's default is *the*
default (nowhere else in the code repeats it) and its ``check`` metadata is the validator that
turns a YAML value into the field's value or says, in one line, what was expected and what came.
:func:`parse_section` walks a dataclass and a YAML mapping together, reporting every issue with
its ``file:line`` and the allowed keys; nested dataclasses are nested mappings.

A mode switch is typed ``Literal[...]`` and declared with :func:`switch`: its checker takes the
allowed values from the annotation (``typing.get_args``), so the type and the check cannot
disagree. Every field also carries its tier (``day-to-day``: what a problem file sets for its
vehicle and experiment; ``expert``: solver and algorithm internals whose defaults are measured)
and its meaning; the settings reference in docs/model-language.md is generated from them
(:mod:`gps_casadi.spec.reference`).

Settings are replaced, never mutated: ``dataclasses.replace(settings.ptr, w_tr=0.1)`` or
:meth:`PTRSettings.with_overrides`, which ignores ``None`` (a CLI flag that was not given).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, get_args, get_type_hints

from ..errors import SpecIssue
from ..util.yamlio import Located


class Bad(Exception):
    """A value that does not fit its field (the message says what was expected and what came)."""


Checker = Callable[[Any], Any]

# What each checker accepts, in the words of the settings reference (docs/model-language.md).
KINDS: dict[Checker, str] = {}


def kind(text: str) -> Callable[[Checker], Checker]:
    """Register what a checker accepts (``number > 0``), for the generated reference."""

    def register(check: Checker) -> Checker:
        KINDS[check] = text
        return check

    return register


def kind_of(check: Checker) -> str:
    return KINDS.get(check, "")


# ---------------------------------------------------------------------------------------------
# Checkers: value in, cleaned value out, or Bad("must be ..., got ...")
# ---------------------------------------------------------------------------------------------


def _num(x: Any) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise Bad(f"must be a number, got {x!r}")
    if not math.isfinite(x):
        raise Bad(f"must be finite, got {x!r}")
    return float(x)


@kind("number")
def number(x: Any) -> float:
    return _num(x)


@kind("number > 0")
def positive(x: Any) -> float:
    v = _num(x)
    if v <= 0:
        raise Bad(f"must be a number > 0, got {x!r}")
    return v


@kind("number ≥ 0")
def nonneg(x: Any) -> float:
    v = _num(x)
    if v < 0:
        raise Bad(f"must be a number >= 0, got {x!r}")
    return v


@kind("number ≥ 1")
def at_least_one(x: Any) -> float:
    v = _num(x)
    if v < 1:
        raise Bad(f"must be a number >= 1, got {x!r}")
    return v


@kind("number in (0, 1]")
def fraction(x: Any) -> float:
    v = _num(x)
    if not 0 < v <= 1:
        raise Bad(f"must be a number in (0, 1], got {x!r}")
    return v


def integer(lo: int, hi: int | None = None) -> Checker:
    @kind(f"integer ≥ {lo}" if hi is None else f"integer in [{lo}, {hi}]")
    def check(x: Any) -> int:
        if isinstance(x, bool) or not isinstance(x, int) or x < lo:
            raise Bad(f"must be an integer >= {lo}, got {x!r}")
        if hi is not None and x > hi:
            raise Bad(f"must be an integer <= {hi}, got {x!r}")
        return int(x)

    return check


@kind("boolean")
def boolean(x: Any) -> bool:
    if not isinstance(x, bool):
        raise Bad(f"must be true or false, got {x!r}")
    return x


def literal_choice(literal: Any, booleans: tuple[str, str] | None = None) -> Checker:
    """The checker of a ``Literal[...]`` type: one of its values (``typing.get_args``). With
    ``booleans`` = (on, off), YAML's true / false (which it also reads for on / off) stand for
    those two values."""
    options = tuple(get_args(literal))
    if not options or not all(isinstance(o, str) for o in options):
        raise TypeError(f"expected a Literal of strings, got {literal!r}")
    named = [o for o in options if booleans is None or o not in booleans]
    expected = f"true, false or {' or '.join(named)}" if booleans else f"one of {', '.join(options)}"

    shown = (["`true`", "`false`"] if booleans else []) + [f"`{o}`" for o in named]

    @kind(" | ".join(shown))
    def check(x: Any) -> str:
        if booleans is not None and isinstance(x, bool):
            return booleans[0] if x else booleans[1]
        if not isinstance(x, str) or x not in options:
            raise Bad(f"must be {expected}, got {x!r}")
        return x

    return check


@kind("non-empty list of numbers > 0")
def positive_list(x: Any) -> tuple[float, ...]:
    if not isinstance(x, list) or not x:
        raise Bad(f"must be a non-empty list of numbers > 0, got {x!r}")
    return tuple(positive(v) for v in x)


def int_list(hi: int | None = None, lo: int = 1) -> Checker:
    @kind(f"non-empty list of integers ≥ {lo}" if hi is None else f"non-empty list of integers in [{lo}, {hi}]")
    def check(x: Any) -> tuple[int, ...]:
        if not isinstance(x, list) or not x:
            raise Bad(f"must be a non-empty list of integers >= {lo}, got {x!r}")
        return tuple(integer(lo, hi)(v) for v in x)

    return check


@kind("integer ≥ 1, or a list of them")
def steps_schedule(x: Any) -> int | tuple[int, ...]:
    """An integer, or a list of integers per GPS iteration (the last one repeats)."""
    if isinstance(x, list):
        return int_list()(x)
    return integer(1)(x)


@kind("integer ≥ 0, or a list of them")
def count_schedule(x: Any) -> int | tuple[int, ...]:
    """As :func:`steps_schedule`, but 0 is allowed (none at that iteration)."""
    if isinstance(x, list):
        return int_list(lo=0)(x)
    return integer(0)(x)


@kind("integer ≥ 0, a list of them, or `auto`")
def count_schedule_or_auto(x: Any) -> int | tuple[int, ...] | str:
    """A :func:`count_schedule`, or ``auto`` (gps.optimal_steps: steps until the reference settles)."""
    if x == "auto":
        return "auto"
    if isinstance(x, str):
        raise Bad(f"must be an integer >= 0, a list of them, or auto, got {x!r}")
    return count_schedule(x)


@kind("integer ≥ 0, or `auto`")
def count_or_auto(x: Any) -> int | str:
    """A count, or ``auto`` (resolved from the problem where it is used)."""
    if x == "auto":
        return "auto"
    return integer(0)(x)


def schedule_at(schedule: int | tuple[int, ...], iteration: int) -> int:
    """The entry of GPS iteration ``iteration`` (0-based) of a schedule; its last entry repeats."""
    if isinstance(schedule, int):
        return schedule
    return schedule[min(iteration, len(schedule) - 1)]


@kind("list of state names")
def string_list(x: Any) -> tuple[str, ...]:
    if not isinstance(x, list) or not all(isinstance(v, str) for v in x):
        raise Bad(f"must be a list of names, got {x!r}")
    return tuple(x)


@kind("name of an initial-state set")
def str_name(x: Any) -> str:
    """A name (of an initial-state set, checked against the problem later); null means the default."""
    if x is None:
        return "train"
    if not isinstance(x, str) or not x:
        raise Bad(f"must be a name, got {x!r}")
    return x


@kind("string or null")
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


@kind("number > 0, or {min, max, guess}")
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


@kind("mapping name → number ≥ 0")
def number_map(x: Any) -> tuple[tuple[str, float], ...]:
    """A mapping of names to numbers >= 0 (validated against the model later), kept sorted."""
    if not isinstance(x, dict):
        raise Bad(f"expected a mapping of state name -> number, got {x!r}")
    return tuple(sorted((str(k), v) for k, v in x.items()))


@kind("expression in the state (length nu)")
def expression_source(x: Any) -> str | list | int | float | None:
    """An expression in the expression language (parsed against the model later)."""
    if x is not None and not isinstance(x, (str, list, int, float)):
        raise Bad(f"must be an expression (a string or a list), got {x!r}")
    return x


ScalingMode = Literal["none", "auto"]


@kind("`none` | `auto` | mapping {x, u, cost}")
def scaling_setting(x: Any) -> ScalingMode | tuple:
    """``none``, ``auto``, or ``{x: {column or group: scale}, u: {...}, cost: σ_J}`` (auto with
    overrides, names checked against the model when the problem loads), kept as sorted pairs."""
    if isinstance(x, str) and x in get_args(ScalingMode):
        return x  # type: ignore[return-value]  # one of ScalingMode's values, checked
    if not isinstance(x, dict):
        raise Bad(f"must be {', '.join(get_args(ScalingMode))} or a mapping with x, u and/or cost, got {x!r}")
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


DirectSolveMethod = Literal["qdldl", "faer"]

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
    "direct_solve_method": literal_choice(DirectSolveMethod),
    "max_step_fraction": fraction,
    "time_limit": positive,
}


@kind("mapping of Clarabel settings")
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


Tier = Literal["day-to-day", "expert"]
TIERS: tuple[str, ...] = get_args(Tier)


def setting(default: Any, check: Checker, doc: str, *, tier: Tier) -> Any:
    """A settings field: its one default, its checker, its tier and what it means (units in
    brackets)."""
    return field(default=default, metadata={"check": check, "doc": doc, "tier": tier})


def switch(default: str, doc: str, *, tier: Tier, booleans: tuple[str, str] | None = None) -> Any:
    """A mode switch: a field typed ``Literal[...]`` whose checker :func:`schema` derives from
    the annotation (``booleans``: see :func:`literal_choice`)."""
    return field(default=default, metadata={"literal": True, "booleans": booleans, "doc": doc, "tier": tier})


def required(check: Checker, doc: str, *, tier: Tier) -> Any:
    return field(metadata={"check": check, "doc": doc, "tier": tier})


def section(cls: type, doc: str, *, tier: Tier) -> Any:
    """A nested section (a mapping in the file) defaulting to its own defaults."""
    return field(default_factory=cls, metadata={"doc": doc, "tier": tier})


# The checker of every field and the nested sections, by (class, field), filled by @schema.
CHECKS: dict[tuple[type, str], Checker] = {}
SECTION_TYPES: dict[tuple[type, str], type] = {}


def schema(cls: type) -> type:
    """Register a settings dataclass: each field's checker (a :func:`switch`'s derived from its
    ``Literal`` annotation, whose values must include the default), each nested section (a field
    annotated with a dataclass), and the check that every field has a tier and a meaning."""
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        where = f"{cls.__name__}.{f.name}"
        if f.metadata.get("tier") not in TIERS or not f.metadata.get("doc"):
            raise TypeError(f"{where}: every setting needs a tier ({' or '.join(TIERS)}) and a meaning")
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            SECTION_TYPES[(cls, f.name)] = hint  # type: ignore[assignment]  # a dataclass type
        elif f.metadata.get("literal"):
            # a switch with on and off takes YAML's true / false for them: PyYAML reads a bare
            # `off` as false, and "must be one of auto, on, off, got False" was all a user saw
            booleans = f.metadata["booleans"]
            if booleans is None and {"on", "off"} <= set(get_args(hint)):
                booleans = ("on", "off")
            CHECKS[(cls, f.name)] = literal_choice(hint, booleans)
            if f.default not in get_args(hint):
                raise TypeError(f"{where}: default {f.default!r} is not one of {get_args(hint)}")
        else:
            CHECKS[(cls, f.name)] = f.metadata["check"]
    return cls


# ---------------------------------------------------------------------------------------------
# The settings
# ---------------------------------------------------------------------------------------------

MAX_K = 2000  # nodes: beyond this the subproblem would not fit a reasonable memory budget
MAX_SUBSTEPS = 100  # RK4 substeps per interval: the unrolled C grows with it
MAX_WIDTH = 4096  # hidden units per layer

Stop = Literal["paper", "optimal"]
TrustRegion = Literal["fixed", "adaptive"]
Curvature = Literal["none", "lagrangian"]
Merit = Literal["lagrangian", "multipliers", "w_nu"]
RejectWeight = Literal["binding", "streak"]
StepMeasure = Literal["weighted", "first_weight"]
Switch = Literal["auto", "on", "off"]
QuaternionFinal = Literal["vector", "all"]
Activation = Literal["relu", "tanh"]
SamplesFrom = Literal["latest", "all"]
GPSMode = Literal["auto", "paper", "optimal"]
Baseline = Literal["imitation", "none"]
Sweep = Literal["bounded", "full"]
GPSScaling = Literal["auto", "none"]
LQRWeights = Literal["auto", "given"]
GPSStart = Literal["auto", "straight-line", "solutions"]
GPSGuard = Literal["auto", "on", "merit", "off"]
OptimalCurvature = Literal["auto", "none", "lagrangian"]
EnsembleSchedule = Literal["sequential", "lockstep"]
FitPrecision = Literal["auto", "float64", "float32"]
Device = Literal["auto", "cpu", "cuda"]
GPSKeep = Literal["auto", "last", "best"]
OnPolicyReach = Literal["auto", "all", "inputs"]
PolishLoss = Literal["raw", "projected", "both"]
PolishWeights = Literal["uniform", "sensitivity", "applied"]
LastNode = Literal["fit", "skip", "hold"]


@schema
@dataclass(frozen=True)
class Horizon:
    t_f: float | FreeFinalTime = required(
        final_time,
        "[time unit] final time: a number (fixed) or {min, max, guess} (free, by time dilation t = t_f τ; "
        "[below](#free-final-time))",
        tier="day-to-day",
    )
    K: int = required(integer(2, MAX_K), "nodes t_k = k t_f / (K − 1)", tier="day-to-day")
    substeps: int = setting(7, integer(1, MAX_SUBSTEPS), "RK4 substeps per interval", tier="day-to-day")


@schema
@dataclass(frozen=True)
class OptimalStop:
    """``stop: optimal``: after the paper rule holds, continue to the optimum."""

    rel_cost_tol: float = setting(
        1e-6, positive, "converged once |J_i − J_{i−1}| ≤ rel_cost_tol |J_i| …", tier="expert"
    )
    patience: int = setting(5, integer(1), "… for this many consecutive iterations (with Σ‖ν‖₁ ≤ ε_ν)", tier="expert")
    w_tr_factor: float = setting(
        0.25,
        fraction,
        "continuation (fixed trust region): w_tr ← max(w_tr_min, factor · w_tr) every iteration",
        tier="expert",
    )
    w_tr_min: float = setting(1e-3, positive, "floor of the continuation", tier="expert")
    # 3e-6 since record 0033 (was 1e-4): the returned iterate's scaled defect; under the adaptive
    # trust region's Lagrangian merit defects are not priced beyond their multipliers, and 1e-4
    # (1e-5) returned the lander at a solve_ivp defect of 1.9e-4 (2.0e-5); the rocket files pin 1e-4
    defect_tol: float = setting(
        3e-6,
        positive,
        "an iterate whose nonlinear defect max |x_{k+1} − F(x_k, u_k)| (scaled: ‖S_x⁻¹ (…)‖) exceeds this "
        "tightens w_tr again (w_tr / factor², at most the starting w_tr); every iterate of the streak must be within it",
        tier="expert",
    )
    retries: int = setting(
        3,
        integer(0),
        "a subproblem Clarabel cannot finish (also after a new solver, decision record 0047) is retried from the "
        "same reference with a tighter w_tr, at most this often per run (a restart starts the count again): "
        "in the continuation, and with the adaptive trust region also before the paper rule",
        tier="expert",
    )
    max_iterations: int = setting(300, integer(1), "total iteration limit of the optimal stop", tier="day-to-day")
    stall_window: int = setting(
        20,
        integer(1),
        "adaptive trust region only: converged when the best accepted iterate that meets ν, the non-convex rows "
        "(not just their linearization) and `defect_tol` improved J by ≤ stall_tol |J| over this many "
        "iterations; that iterate is returned (a between-node row is blind while satisfied, and the ratio test "
        "then cycles)",
        tier="expert",
    )
    stall_tol: float = setting(1e-3, positive, "the relative improvement of `stall_window`", tier="expert")


@schema
@dataclass(frozen=True)
class AdaptiveTrustRegion:
    """``trust_region: adaptive``: w_tr from the ratio ρ of actual to predicted decrease of the
    penalized cost (gps_casadi.scp.trust_region)."""

    reject_below: float = setting(
        0.0,
        number,
        "ρ below this: the step is rejected (solved again from its reference), w_tr ← grow · w_tr",
        tier="expert",
    )
    tighten_below: float = setting(0.25, number, "ρ below this: accepted, w_tr ← grow · w_tr", tier="expert")
    relax_above: float = setting(0.75, number, "ρ above this: accepted, w_tr ← w_tr / grow", tier="expert")
    grow: float = setting(
        2.0,
        positive,
        "factor of a change of w_tr (> 1); the n-th change in the same direction in a row is by grow^n",
        tier="expert",
    )
    w_tr_min: float = setting(1e-3, positive, "floor of w_tr", tier="expert")
    w_tr_max: float = setting(1e6, positive, "ceiling of w_tr", tier="expert")
    # Record 0033: `lagrangian` (was `multipliers`): a feasible step's defects priced by its own
    # dynamics multipliers, signed, so that ρ measures the Lagrangian's curvature; μ |defect| held
    # w_tr where ρ = 1 − a / w_tr and the swing-ups crept (0.5 % of J per iteration)
    merit: Merit = switch(
        "lagrangian",
        "the price of defects and violations in the ratio test's merit φ: `lagrangian` (a feasible step's own "
        "multipliers y of the dynamics rows, signed: yᵀd; otherwise as `multipliers`), `multipliers` (μ = 2 × the "
        "step subproblem's largest multiplier of a dynamics or non-convex row, in scaled units, within [1, w_ν], "
        "on ‖d‖₁) or `w_nu` (μ = w_ν)",
        tier="expert",
    )
    # Record 0033: the paper rule's step at w_tr > w_tr,0 counts as Σ‖Δ‖² · w_tr / w_tr,0 up to
    # 16 w_tr,0 (squared / 16 above), no longer · (w_tr / w_tr,0)², which a weight held up by the
    # merit made unreachable; `first_weight` is record 0022's rule (trust_region.step_measure).
    step_measure: StepMeasure = switch(
        "weighted",
        "the paper rule's Σ‖Δ‖² at w_tr > w_tr,0: `weighted` (× w_tr / w_tr,0 up to 16, × (w_tr / w_tr,0)² / 16 "
        "above) or `first_weight` (× (w_tr / w_tr,0)², record 0022)",
        tier="expert",
    )
    # Record 0033: after this many accepted steps in a row at an unchanged w_tr (ρ between
    # tighten_below and relax_above), before the paper rule holds, w_tr is relaxed by grow, so
    # that it cannot settle next to a threshold; 0: never (record 0022).
    # Record 0033: a run that has not met the paper rule after creep_after iterations has its
    # floor lowered to creep_floor: the planar quadrotor's steps sat at w_tr_min with ρ ≈ 1.00
    # (the model right, the weight the only limit) and Σ‖Δ‖² fell ~1 % per iteration
    creep_floor: float = setting(
        1e-5, positive, "w_tr's floor once `creep_after` iterations passed without the paper rule", tier="expert"
    )
    creep_after: int = setting(
        20, integer(0), "iterations without the paper rule after which the floor is `creep_floor`", tier="expert"
    )
    # Record 0035: before the paper rule, a rejected step's weight is raised at least to where
    # the trust-region term of that very step is grow × its predicted decrease, so the subproblem
    # cannot return it again; `streak` (record 0033): grow^n only, 5 rejections to leave 1e-5
    reject_weight: RejectWeight = switch(
        "binding",
        "w_tr after a rejected step, before the paper rule: `binding` (at least grow · w_tr · P / T, P the step's "
        "predicted decrease and T its trust-region term, so the rejected step is excluded) or `streak` (grow^n only)",
        tier="expert",
    )
    # Record 0035: the first rejected step of a run is taken on trial (a watchdog): kept if the
    # merit falls below its reference's within this many iterations, else the run returns there;
    # the straight line's merit is the interpolation's defect, not a trajectory's
    watchdog: int = setting(
        1,
        integer(0),
        "iterations a run's first rejected step is kept on trial: kept if the merit (at the rejected step's price) "
        "falls below its reference's within them, else the run returns to the reference with the larger w_tr; 0: never",
        tier="expert",
    )
    # Record 0035: where w_tr is at its floor and ρ > relax_above, the step is limited by the
    # model's own curvature, which ρ says is 1 / (2 − ρ) times too large along it: the iterate is
    # moved to x̄ + α Δ, α = min(extrapolate, 1 / (2 − ρ)), if the merit there is lower
    extrapolate: float = setting(
        4.0,
        at_least_one,
        "largest α of the extrapolated iterate x̄ + α Δ after an accepted step with ρ > relax_above at the floor "
        "of w_tr (α = min(this, 1 / (2 − ρ)), taken where its merit is below the step's and no model constraint "
        "is violated more); 1: never",
        tier="expert",
    )
    probe_after: int = setting(
        3,
        integer(0),
        "accepted steps in a row at one w_tr (ρ between the thresholds), before the paper rule holds, after which "
        "w_tr is relaxed by `grow`; 0: never",
        tier="expert",
    )


@schema
@dataclass(frozen=True)
class PTRSettings:
    """PTR (paper section 2.B): weights, the stop rule (eq. 14) and the subproblem's scaling."""

    w_nu: float = setting(
        1e4, positive, "virtual-control weight w_ν (penalty w_ν Σ‖ν_k‖₁); `solve --w-nu` overrides", tier="day-to-day"
    )
    w_tr: float = setting(
        1.0,
        positive,
        "trust-region weight w_tr (penalty w_tr Σ ‖x_k − x̄_k‖² + ‖u_k − ū_k‖², scaled as `scaling` says); with "
        "the adaptive trust region the first iteration's weight; `solve --w-tr` overrides",
        tier="day-to-day",
    )
    eps_nu: float = setting(1e-6, positive, "paper stop: Σ‖ν_k‖₁ ≤ ε_ν …", tier="day-to-day")
    eps_tr: float = setting(1e-3, positive, "… and Σ ‖Δx_k‖² + ‖Δu_k‖² ≤ ε_tr", tier="day-to-day")
    max_iterations: int = setting(
        50,
        integer(1),
        "iteration limit of the paper stop; with the optimal stop, the paper rule must still hold within it",
        tier="day-to-day",
    )
    stop: Stop = switch(
        "paper",
        "`paper`: the paper's rule (eq. 14); `optimal`: continue after it holds, to the optimum (`optimal.*`); "
        "`solve --stop` overrides",
        tier="day-to-day",
    )
    optimal: OptimalStop = section(OptimalStop, "the optimal stop's settings", tier="expert")
    # `auto` scaling with the `adaptive` trust region converges from straight-line on every test
    # and validation state of every vehicle in models/ but the rocket, in both stops, with these
    # default weights; the fixed w_tr does not (decision record 0022 in docs/decisions/). The
    # rocket's files pin `none` and `fixed`: the paper's algorithm, its golden iterates.
    trust_region: TrustRegion = switch(
        "adaptive",
        "`adaptive`: w_tr from the ratio ρ of actual to predicted decrease of the penalized cost (`w_tr` is the "
        "first iteration's weight; a rejected step is solved again from its reference), also in the optimal stop; "
        "a step taken at w_tr above the first weight counts in the paper rule as `adaptive.step_measure` says "
        "(decision record 0033); `fixed`: the paper's constant w_tr and the optimal stop's continuation "
        "(the rocket problems pin it)",
        tier="expert",
    )
    adaptive: AdaptiveTrustRegion = section(
        AdaptiveTrustRegion, "the adaptive trust region's ratio test", tier="expert"
    )
    guess_input: str | list | int | float | None = setting(
        None,
        expression_source,
        "input guess u(x) at every node of the straight-line/slerp state guess (null: zero input)",
        tier="day-to-day",
    )
    # Record 0040: an infeasible stall (Σν > ε_ν constant to 1 % for 3 iterations with the step
    # within ε_tr and ν the iterate's own defect: the linearization's least residual) restarts
    # from the rollout of the iterate's inputs; the pendulum's test state 5 stalled at Σν = 0.03
    # from any guess on the straight line. Off with the fixed trust region: the paper's algorithm.
    # Record 0049: so does a subproblem that fails with the retries spent (the planar quadrotor
    # from a GPS policy, NumericalError at the creep floor from a feasible iterate)
    restart: Switch = switch(
        "auto",
        "after an infeasible stall before the paper rule (Σ‖ν‖₁ + Σ vb > ε_ν, unchanged to 1 % over 3 iterations "
        "whose steps are within ε_tr, and equal to the iterate's own defect: the linearization's least residual) "
        "PTR restarts from the rollout x_{k+1} = F(x_k, u_k) of the iterate's inputs from x_0, w_tr back at `w_tr` "
        "(gps_casadi/scp/trust_region.py `infeasible_stall`, decision record 0040), and so after a subproblem "
        "the solver fails before the paper rule with `optimal.retries` spent, from the last accepted iterate's "
        "inputs (record 0049); the iterations before count in the limit; `auto`: on with the adaptive trust "
        "region, off with the fixed one (the rocket problems)",
        tier="expert",
        booleans=("on", "off"),
    )
    max_restarts: int = setting(
        2,
        integer(0),
        "the most restarts of `restart` in one run (each counted in `max_iterations`); refused where `restart` resolves off",
        tier="expert",
    )
    nu_scale: float = setting(
        1.0, positive, "ν = nu_scale (ν⁺ − ν⁻) inside the SOCP (the rocket problems use 0.01)", tier="expert"
    )
    # Record 0059: near the optimum of a linear cost the first-order subproblem's steps are held
    # by the trust region alone and creep; the Lagrangian's curvature makes them SQP steps
    curvature: Curvature = switch(
        "none",
        "`lagrangian`: the subproblem adds ½ Σ_k Δ_kᵀ H_k⁺ Δ_k, the Lagrangian's second derivatives in (x_k, u_k) "
        "of the dynamics and non-convex rows at the last subproblem's multipliers (when it needed no virtual "
        "control), projected onto the PSD cone in scaled units: sequential quadratic programming steps, the "
        "same converged iterates (gps_casadi/scp/curvature.py, decision record 0059); a fixed final time only; "
        "`none`: the paper's first-order subproblem",
        tier="expert",
    )
    buffers: Switch = switch(
        "auto",
        "virtual buffers vb ≥ 0 on the linearized non-convex rows, priced like ν, so no linearization makes a "
        "subproblem infeasible; the paper stop also needs Σ vb ≤ ε_ν; `auto`: on when a non-convex constraint "
        "involves the state (the rocket's thrust_min does not)",
        tier="expert",
        booleans=("on", "off"),
    )
    # A unit quaternion fixed at t_f: `vector` fixes three components and leaves the fourth (the
    # largest in the target: the scalar part of the identity) to the unit norm; `all` fixes the
    # four (the paper's formulation), whose fourth row the linearization cannot meet from a guess
    # off the final attitude, so ν pays ≈ ‖q̄_v‖²/2 and a policy's rollout more than 0.16° off is
    # never confirmed by the first subproblem (decision record 0027 in docs/decisions/). The
    # rocket's paper-mode files pin `all`: their golden iterates and records.
    quaternion_final: QuaternionFinal = switch(
        "vector",
        "a unit quaternion fixed by `boundary.final`: `vector` fixes three of its components and leaves the "
        "fourth, the largest in the target (the scalar part of the identity), to the unit norm (the dynamics "
        "keep it); `all` fixes the four, the paper's formulation, whose fourth row the linearization cannot meet "
        "from a guess off the final attitude: ν then pays 1 − q̄ · q_f ≈ ‖q̄_v‖²/2, and a guess more than 0.16° "
        "off is never confirmed by the first subproblem (decision record 0027). The rocket's paper-mode files "
        "pin `all`",
        tier="expert",
    )
    scaling: ScalingMode | tuple = setting(
        "auto",
        scaling_setting,
        "w_tr, w_ν and the tolerances in the vehicle's units: the trust region σ_J w_tr ‖S⁻¹Δ‖², the price "
        "σ_J w_ν ‖S_x⁻¹ν‖₁, and the stop's Σ‖ν‖, Σ vb, Σ‖Δ‖², defect in the same units; S_x from the "
        "initial-state sets, final conditions, the bounds of convex constraints on the states alone and "
        "kinematic chains, S_u from input bounds and chains, S_t = a free final time's guess, σ_J the cost's "
        "affine and norm terms at those magnitudes (gps_casadi/scp/scaling.py; decision records 0020 and 0022). "
        "A mapping `{x: {px: 10, v: 2}, u: {a: 1}, cost: 20}` overrides columns or groups on top of `auto`; "
        "`none` is the paper's units (the rocket problems pin it)",
        tier="expert",
    )
    clarabel: tuple[tuple[str, Any], ...] = setting(
        (),
        clarabel_overrides,
        "Clarabel settings by name: " + ", ".join(f"`{k}`" for k in CLARABEL_TYPES) + ". Presolve and "
        "zero-dropping are always off, one thread; `time_limit` [s] defaults to 60 (a solve that reaches it "
        "ends as a failed subproblem, status MaxTime)",
        tier="expert",
    )

    def with_overrides(self, **overrides: Any) -> PTRSettings:
        """A copy with the given fields replaced; ``None`` values (flags not given) are ignored."""
        return dataclasses.replace(self, **{k: v for k, v in overrides.items() if v is not None})

    @property
    def limit(self) -> int:
        """The iteration limit of the chosen stop."""
        return self.max_iterations if self.stop == "paper" else self.optimal.max_iterations

    @property
    def restarts(self) -> int:
        """How many restarts (after an infeasible stall or a failed subproblem) a run may make: ``max_restarts`` where
        ``restart`` is on (``auto``: with the adaptive trust region), else 0."""
        on = self.restart == "on" or (self.restart == "auto" and self.trust_region == "adaptive")
        return self.max_restarts if on else 0


@schema
@dataclass(frozen=True)
class LQRSettings:
    Q: float = setting(1.0, positive, "Q = Q · I (state weight of the samples' LTV-LQR)", tier="expert")
    R: float = setting(1.0, positive, "R = R · I (input weight)", tier="expert")
    Q_f_factor: float = setting(10.0, positive, "Q_f = Q_f_factor · Q (terminal weight)", tier="expert")
    skip_states: tuple[str, ...] = setting(
        (), string_list, "state components with zero weight in Q and Q_f (the rocket: `[m]`)", tier="expert"
    )
    Q_states: tuple[tuple[str, float], ...] = setting(
        (),
        number_map,
        "state components or groups with their own weight in Q instead of `Q` (a group's on all its "
        "components), e.g. `{q: 10, w: 10}`; `skip_states` still zeroes",
        tier="expert",
    )
    Q_f_states: tuple[tuple[str, float], ...] = setting(
        (),
        number_map,
        "state components or groups with their own terminal weight: Q_f = `Q_f_factor` · diag(q_f), q_f the "
        "weights of Q with these in their places, e.g. `{q: 30, w: 10}`; `skip_states` still zeroes",
        tier="expert",
    )
    weights: LQRWeights = switch(
        "auto",
        "auto: under a scaled PTR (ptr.scaling other than none) the weights are derived from the problem, "
        "Q = diag(f_j Q / S_x,j²), R = R diag(S_u⁻²), Q_f = Q_f_factor diag(f_j q_f,j / S_x,j²), S the magnitudes of "
        "ptr.scaling, f_j = 1 where the final conditions fix x_j(t_f) and 0 where it is free (Q, R, Q_f_factor, "
        "Q_states and Q_f_states are then multipliers of one magnitude); with ptr.scaling: none, and given: the "
        "numbers as written, in the states' and inputs' own units (decision record 0034)",
        tier="expert",
    )


@schema
@dataclass(frozen=True)
class NetworkSettings:
    hidden: tuple[int, ...] = setting(
        (50, 50, 50), int_list(MAX_WIDTH), "hidden layer widths of the MLP", tier="day-to-day"
    )
    activation: Activation = switch("relu", "activation of the hidden layers", tier="day-to-day")
    project_inputs: bool = setting(
        True,
        boolean,
        "the deployed policy projects the network's output onto the input-only constraints "
        "(gps_casadi/learning/projection.py)",
        tier="expert",
    )


# gps.train.polish_steps: auto, the polish's steps per step of the iteration it polishes: 2 × (2000
# steps after 1000-step iterations) lifted the quick suite's bar from 14 to 17 of 22 pairs and lost
# none; 3 × and 4 × cut PTR's mean iterations further but lost the quadrotor's seed 1, trained on a
# 4-state grid (decision record 0048)
AUTO_POLISH_FACTOR = 2


@schema
@dataclass(frozen=True)
class TrainSettings:
    batch: int = setting(512, integer(1), "Adam batch size", tier="expert")
    lr: float = setting(1e-3, positive, "initial learning rate", tier="expert")
    lr_final: float = setting(1e-4, positive, "learning rate at the last step (geometric decay)", tier="expert")
    steps: int | tuple[int, ...] = setting(
        40000,
        steps_schedule,
        "Adam steps per GPS iteration (warm-started); a list gives one entry per iteration, the last repeating",
        tier="day-to-day",
    )
    samples_from: SamplesFrom = switch(
        "latest", "fit this iteration's samples (`latest`) or all iterations' so far (`all`)", tier="expert"
    )
    polish_steps: int | Literal["auto"] = setting(
        "auto",
        count_or_auto,
        "after the last GPS iteration, one more fit of this many Adam steps on its training data, from its "
        "network and optimizer, the learning rate decaying from `lr` to `polish_lr_final`; written to "
        "`RUN/polish.json` (loss, validation before and after). Every iteration's fit ends after a fixed number "
        "of steps, so the last network is one noisy draw; 0: none (the paper). auto: 2 × the `steps` of the "
        "iteration it polishes under a scaled PTR (ptr.scaling other than none), 0 with ptr.scaling: none "
        "(decision record 0048)",
        tier="expert",
    )
    polish_lr_final: float = setting(1e-5, positive, "the polish fit's last learning rate", tier="expert")
    polish_loss: PolishLoss = switch(
        "raw",
        "the polish fit's loss: `raw`, the network against the labels, mean ‖(π_θ(x) − u)/σ_u‖² (the fits of "
        "every GPS iteration); `projected`, the deployed policy against them, mean ‖(Proj(π_θ(x)) − u)/σ_u‖², "
        "Proj the projection onto the input-only constraints in torch (gps_casadi/learning/projection_torch.py); "
        "`both`, the mean of the two. "
        "Refused with gps.network.project_inputs off, no input-only constraint, polish_steps 0, or a projection "
        "without the closed form, the same at every node (decision record 0046)",
        tier="expert",
    )
    polish_weights: PolishWeights = switch(
        "uniform",
        "the polish fit's weight of each node's rows: `uniform`, every node alike (the fits of every GPS "
        "iteration); `sensitivity`, w_k = ½ + ½ K σ_k, σ_k node k's share of the closed-loop sensitivity of the "
        "fixed final components (in the state magnitudes) to an input error, under the samples' LQR law along "
        "the references (gps_casadi/learning/sensitivity.py); `applied`, every node but the last, whose input "
        "the zero-order hold never applies. Refused with polish_steps 0; measured on the rocket within the "
        "polish's seed-to-seed spread (decision record 0056)",
        tier="expert",
    )
    last_node: LastNode = switch(
        "fit",
        "the rows of the last node, whose input the zero-order hold never applies and no cost weighs: `fit` "
        "(every node, the paper's flattening), `skip` (every fit leaves them out: GPS's, the polish and the "
        "imitation baseline) or `hold` (fitted with the label of the node before, u_{K-1} := u_{K-2} in every "
        "row). Where that input is free between its bounds its value in a solution is whatever the solver "
        "leaves, and so is the label; on the quick suite without refinement `skip` mended the quadrotor's "
        "landing but not the suite (decision records 0065, 0066)",
        tier="expert",
    )
    precision: FitPrecision = switch(
        "auto",
        "the floating-point type the fit trains in (GPS, the polish and the imitation baseline); the deployed "
        "policy (policy.pt) is float64 either way, the trained weights widened exactly; Adam's state is kept "
        "across iterations and in the checkpoints. auto: float32 under a scaled PTR (ptr.scaling other than "
        "none; 1.5-2.4× fewer seconds per step, the same loss), float64 with ptr.scaling: none, the paper's fit "
        "bit for bit (decision record 0037)",
        tier="expert",
    )

    def steps_at(self, iteration: int) -> int:
        """Adam steps of GPS iteration ``iteration`` (0-based; a schedule's last entry repeats)."""
        return schedule_at(self.steps, iteration)

    def polish_steps_at(self, iteration: int, scaled: bool) -> int:
        """The polish fit's Adam steps after GPS iteration ``iteration`` (0-based, the one it
        polishes), ``scaled``: ptr.scaling is not ``none``. ``auto``: :data:`AUTO_POLISH_FACTOR` ×
        that iteration's ``steps`` under a scaled PTR, none (0, the paper's Algorithm 1) unscaled."""
        if self.polish_steps == "auto":
            return AUTO_POLISH_FACTOR * self.steps_at(iteration) if scaled else 0
        assert not isinstance(self.polish_steps, str)
        return self.polish_steps


@schema
@dataclass(frozen=True)
class ImitationSettings:
    """The imitation-learning baseline (paper section 4): the same network fit to LQR samples
    around full PTR solutions, the checkpoint with the lowest validation objective kept."""

    samples: int = setting(
        100,
        integer(1),
        "LQR-perturbed samples around each training state's straight-line PTR solution (the paper's 100 = "
        "gps.samples 20 × 5 noise levels: block j of gps.samples draws has σ · sigma_decay^j); the fit's data is "
        "(samples + 1) × K pairs per training state",
        tier="expert",
    )
    steps: int = setting(
        20000,
        integer(1),
        "Adam steps of the supervised fit (gps.train's batch, lr → lr_final over all of them); the baseline's main "
        "cost in `run`: a tiny run sets a few hundred",
        tier="day-to-day",
    )
    check_every: int = setting(
        500,
        integer(1),
        "every this many steps the deployed baseline is rolled out (RK4) from the validation states and scored "
        "by J + 100 (max violation + final error); the best-scoring checkpoint is kept, so steps / check_every "
        "rollout rounds",
        tier="expert",
    )


# gps.optimal_steps: auto: the most PTR steps a trajectory takes, the rocket's deep mode's count
# (problems/rocket_precise_deep.yaml); most stop far earlier (decision record 0038)
AUTO_OPTIMAL_STEPS = 10


@schema
@dataclass(frozen=True)
class GPSSettings:
    """Guided policy search (the paper's Algorithm 1)."""

    w_trp: float = setting(
        10.0,
        positive,
        "policy trust-region weight: J_trp = w_trp Σ‖u_k − π_θ(x̄_k)‖² (ū at the first iteration; paper eq. 16), "
        "in PTR's scaled units under gps.scaling: auto",
        tier="day-to-day",
    )
    scaling: GPSScaling = switch(
        "auto",
        "auto: under a scaled PTR (ptr.scaling other than none) w_trp and optimal_w_tr weigh as PTR's w_tr does, "
        "σ_J w_trp (‖S_u⁻¹(u_k − π_θ(x̄_k))‖² + ((t_f − π_t(x_0)) / S_t)²); with ptr.scaling: none, and none: "
        "raw, w_trp (‖u_k − π_θ(x̄_k)‖² + (t_f − π_t(x_0))²) (decision record 0034)",
        tier="expert",
    )
    start: GPSStart = switch(
        "auto",
        "the first iteration's references: `straight-line` (the paper's Algorithm 1: the straight-line guess, its "
        "first penalized SCP step one step from it) or `solutions`, the straight-line PTR solutions of the training "
        "states that `run` solves first anyway (datasets.npz; the imitation baseline's trajectories), so that GPS's "
        "first samples are drawn around the optimum and a free t_f starts at the optimum's; auto: `solutions` under "
        "a scaled PTR (ptr.scaling other than none), `straight-line` with ptr.scaling: none (decision record 0036)",
        tier="day-to-day",
    )
    samples: int = setting(
        20, integer(0), "S, LQR-perturbed samples per trajectory and iteration (paper eq. 17)", tier="day-to-day"
    )
    sigma: tuple[tuple[str, float], ...] = setting(
        (),
        number_map,
        "std of the initial-state noise per state component, in its unit; `roll_deg`, `pitch_deg`, `yaw_deg` in "
        "degrees (applied to the Euler angles of the quaternion); none: no noise",
        tier="day-to-day",
    )
    sigma_decay: float = setting(
        0.7, fraction, "σ at iteration i (1-based) is σ · sigma_decay^(i−1)", tier="day-to-day"
    )
    reference_parameters: tuple[tuple[str, float], ...] = setting(
        (),
        number_map,
        "model parameters GPS's references are solved with, e.g. {delta_max: 19.0} in the parameter's declared "
        "unit: the updates' subproblems, their samples and labels; the data sets, the deployed policy's "
        "projection, the validation, the imitation baseline and the evaluation keep the problem's. An optimum "
        "that rides an input bound leaves a policy held to the bound no authority for its corrections; "
        "references inside it keep some (decision record 0052); none: the problem's",
        tier="expert",
    )
    lqr: LQRSettings = section(LQRSettings, "the LTV-LQR of the samples", tier="expert")
    network: NetworkSettings = section(NetworkSettings, "the policy network", tier="day-to-day")
    train: TrainSettings = section(TrainSettings, "the supervised fit (paper eq. 18)", tier="day-to-day")
    eps_J: float = setting(1e-4, positive, "stop when |ΔJ_val| < ε_J …", tier="day-to-day")
    max_iterations: int = setting(8, integer(1), "GPS iteration budget", tier="day-to-day")
    min_iterations: int = setting(1, integer(1), "… checked only from this iteration on", tier="day-to-day")
    mode: GPSMode = switch(
        "auto",
        "`paper`: the paper's references; `optimal`: after each policy-penalized step, `optimal_steps` PTR steps "
        "at `optimal_w_tr`, the samples drawn around that iterate (references approach the optimum); auto: "
        "`optimal` under a scaled PTR (ptr.scaling other than none), `paper` with ptr.scaling: none (decision "
        "record 0036)",
        tier="day-to-day",
    )
    optimal_steps: int | tuple[int, ...] | Literal["auto"] = setting(
        5,
        count_schedule_or_auto,
        "PTR steps per trajectory in optimal mode; a list gives one entry per GPS iteration, the last repeating "
        "(as `train.steps`); 5 (decision record 0036; every rocket file pins its own). `auto`: steps until the "
        "reference has stopped moving, at most 10: a trajectory stops after a step with Σ‖Δx_k‖² + ‖Δu_k‖² ≤ "
        "ptr.eps_tr (scaled as PTR's stop), |ΔJ| ≤ ptr.optimal.rel_cost_tol |J| and a nonlinear defect within "
        "ptr.optimal.defect_tol (decision record 0038)",
        tier="day-to-day",
    )
    optimal_w_tr: float = setting(1e-3, positive, "their trust-region weight", tier="expert")
    optimal_guard: GPSGuard = switch(
        "auto",
        "optimal mode: PTR's feasibility guard on those steps: an iterate whose scaled nonlinear defect exceeds "
        "ptr.optimal.defect_tol tightens the next step's trust region by 1/w_tr_factor² (at most ptr.w_tr), one "
        "within it relaxes it by w_tr_factor (down to optimal_w_tr), and the reference is the last iterate within "
        "defect_tol (decision record 0041); `merit`: PTR's ratio test instead (ptr.adaptive, its floor "
        "optimal_w_tr): a step whose merit φ falls less than ptr.adaptive.reject_below of the model's prediction "
        "is undone and the weight raised, and the reference is the last accepted iterate (decision record 0060); "
        "auto: `merit` when the steps carry the Lagrangian's curvature (optimal_curvature), else on under a "
        "scaled PTR and off with ptr.scaling: none",
        tier="expert",
    )
    optimal_curvature: OptimalCurvature = switch(
        "auto",
        "optimal mode: `lagrangian` writes ptr.curvature's second-order term into those steps only (PTR's own "
        "solves, the training set's and the evaluation's, keep ptr.curvature): SQP steps, whose defect falls as "
        "they near the optimum at optimal_w_tr where the first-order ones' is held by the guard (decision record "
        "0060); a fixed final time only; auto: ptr.curvature",
        tier="expert",
    )
    seed: int = setting(
        0, integer(0), "seed of torch and of every draw (seeded by seed, iteration, trajectory)", tier="day-to-day"
    )
    train_set: str = setting(
        "train",
        str_name,
        "the initial-state set (a name under initial_states) GPS and the imitation baseline train on (null: "
        "`train`); `run` first solves straight-line PTR from each of its states and keeps those that converge "
        "(datasets.npz), so its size sets the cost of every GPS iteration: one penalized SCP step and gps.samples "
        "samples per state; `run` also needs `validation` and `test`",
        tier="day-to-day",
    )
    baseline: Baseline = switch(
        "imitation",
        "`imitation`: `run` also trains the paper's imitation baseline (`gps.imitation`; imitation.pt), which "
        "`evaluate` compares in Tables 2 and 3; `none`: GPS alone, and the evaluation compares the policy with "
        "straight-line only",
        tier="day-to-day",
    )
    on_policy: int | str = setting(
        "auto",
        count_or_auto,
        "DAgger-style samples: from the second iteration on, n rollouts per trajectory of the deployed policy "
        "through the RK4 map (from x_init and the first n − 1 perturbed starts of its LQR samples), labelled "
        "u_k = û_k + K_k (x_k^π − x̂_k) by the reference's LQR; at most gps.samples + 1; 0: the paper's samples "
        "only; auto: 4 (at most gps.samples + 1) under a scaled PTR (ptr.scaling other than none), 0 with "
        "ptr.scaling: none (decision record 0036)",
        tier="expert",
    )
    on_policy_reach: OnPolicyReach = switch(
        "auto",
        "which on-policy nodes are fitted: `all`, or `inputs`: each rollout up to the first node whose LQR "
        "correction K_k (x_k^π − x̂_k) exceeds one input magnitude S_u (ptr.scaling) in some component, where the "
        "linear teacher asks for inputs the vehicle does not have (a swing-up's diverged rollouts gave labels of "
        "13–45 S_u, decision record 0039); auto: `inputs` under a scaled PTR, `all` with ptr.scaling: none",
        tier="expert",
    )
    keep: GPSKeep = switch(
        "auto",
        "the policy `run` writes: the `last` iteration's (the paper's) or the `best`: the iteration whose "
        "validation rollouts score the lowest J_sel = mean [J + 100 (max‖c‖∞ + ‖(x_f − x_f*)_fixed‖₂)], the "
        "imitation baseline's selection rule (its checkpoint from the iteration's checkpoint file; a polish then "
        "starts from it); auto: `best` under a scaled PTR, `last` with ptr.scaling: none (decision record 0039)",
        tier="day-to-day",
    )
    project_labels: bool = setting(
        False,
        boolean,
        "fit the samples' labels (LQR and on-policy) projected onto the input-only constraints, the inputs the "
        "deployed policy can apply; false: the paper's raw labels",
        tier="expert",
    )
    ensemble: int = setting(
        1,
        integer(1),
        "n > 1: n GPS runs that differ only in `seed` (seed, seed + 1, …), one after the other in "
        "`RUN/members/m<j>/`, sharing `RUN/datasets.npz`; `RUN/policy.pt` is the mean of their networks merged "
        "into one wider MLP (gps_casadi/learning/ensemble.py), which PTR, `evaluate`, `rollout` and `export-c` "
        "take like any policy. n times the training time; the imitation baseline stays one network",
        tier="day-to-day",
    )
    ensemble_schedule: EnsembleSchedule = switch(
        "sequential",
        "how the gps.ensemble members train: `sequential`, one member's run after the other; `lockstep`, every "
        "GPS iteration runs all members' trajectory updates in one map over the workers, then their fits side by "
        "side, one per worker process on one thread each (refused under a Dask scheduler, whose workers cannot "
        "read the run directory, and with a fit on more than one thread or on cuda). Each member is bitwise the "
        "same either way and resumes from its own checkpoints. On the shared 2 cores a lockstep run took 1-12 % "
        "longer than a sequential one: the two fits side by side ran no faster than one after the other, the "
        "other jobs left no core free (decision record 0042)",
        tier="expert",
    )
    imitation: ImitationSettings = section(ImitationSettings, "the imitation baseline", tier="expert")

    @property
    def sigma_map(self) -> dict[str, float]:
        return dict(self.sigma)

    def optimal_steps_at(self, iteration: int) -> int:
        """Optimal mode's PTR steps at GPS iteration ``iteration`` (0-based; a list's last entry
        repeats); under ``auto`` the most a trajectory takes (:data:`AUTO_OPTIMAL_STEPS`)."""
        if self.optimal_steps == "auto":
            return AUTO_OPTIMAL_STEPS
        assert not isinstance(self.optimal_steps, str)
        return schedule_at(self.optimal_steps, iteration)

    @property
    def optimal_until_settled(self) -> bool:
        """``optimal_steps: auto``: a trajectory's steps end once its reference has stopped moving."""
        return self.optimal_steps == "auto"


@schema
@dataclass(frozen=True)
class EvaluationSettings:
    w_nu: tuple[float, ...] = setting(
        (1e3, 1e4, 1e5),
        positive_list,
        "Table 3 sweep: w_ν values. The evaluation (`evaluate`, and the end of `run`) rolls every policy out from "
        "the validation and test states (Table 2), then runs PTR from every initializer (the policies and "
        "straight-line) on every test state at each of the len(w_nu) × len(w_tr) pairs (the paper's 18), and once "
        "more with the optimal stop at ptr's (w_ν, w_tr); one pair, ptr's own, makes Table 3 one PTR run per state "
        "and initializer",
        tier="day-to-day",
    )
    w_tr: tuple[float, ...] = setting(
        (1e-2, 1e-1, 1.0, 1e1, 1e2, 1e3), positive_list, "w_tr values of the sweep", tier="day-to-day"
    )
    sweep: Sweep = switch(
        "bounded",
        "`bounded`: the default pair runs first to the full limit, then each other pair runs a state only while "
        "it can still beat that state's best (limit best − 1); Table 3 is the full sweep's exactly (PTR's "
        "iterations do not depend on its limit), 5–8× faster; the per-pair matrices in `metrics.json` are then "
        "censored (`sweep_limit`). `full`: every run to the paper's stop or 50 iterations",
        tier="expert",
    )
    final_tol: float = setting(
        1e-2,
        positive,
        "a deployed rollout meets the final conditions when every fixed final component ends within final_tol · S_x "
        "of its value, S_x the state's magnitude of ptr.scaling: auto (the largest |x| over the initial-state sets, "
        "the final conditions and the state bounds, per group; 1 for a quaternion); only such rollouts get a gap to "
        "the optimum, the others are counted and reported as misses",
        tier="day-to-day",
    )
    gap_tol: float = setting(
        1e-3,
        positive,
        "[cost unit] a rollout that meets the final conditions is within the optimum when J_rollout − J_opt ≤ gap_tol "
        "(J_opt: the best optimal-stop PTR of any initializer from the same state); the report gives the share of "
        "all test states, misses counting against it",
        tier="day-to-day",
    )


@schema
@dataclass(frozen=True)
class ExecutionSettings:
    workers: int = setting(
        0, integer(0), "worker processes; 0 = all cores, 1 = in this process; `--workers` overrides", tier="day-to-day"
    )
    scheduler: str | None = setting(
        None,
        optional_string,
        "a Dask scheduler address (`tcp://host:port`); `--scheduler` overrides",
        tier="day-to-day",
    )
    device: Device = switch(
        "auto",
        "the torch device of the policy fits: `cpu`, or `cuda` (refused at the start of `run` where torch finds "
        "no CUDA device); auto: cuda where torch.cuda.is_available() under a scaled PTR (ptr.scaling other than "
        "none), else cpu, and always cpu with ptr.scaling: none (the paper's fit, bit for bit; decision record "
        "0037). The deployed policy runs on the CPU",
        tier="expert",
    )
    fit_threads: int | Literal["auto"] = setting(
        "auto",
        count_or_auto,
        "torch intra-op threads of the policy fits on the CPU. `auto`: GPS's own fits and polish take the cores "
        "the trajectory updates' workers leave idle while they wait (as 0; the polish one fewer while a task runs "
        "on a spare worker), one thread for the paper's float64 fit (`ptr.scaling: none`, its path bit for bit), "
        "the imitation baseline (fitted on a spare worker beside the polish) and an ensemble's lockstep members "
        "(their fits share the cores); decision record 0065. 0: the idle cores for every fit (the local worker "
        "count up to os.cpu_count(), all local cores with a Dask scheduler); N: N threads (record 0037: on 2 "
        "cores shared with other work a second thread made a step 2-84× slower)",
        tier="expert",
    )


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


def _close_hint(key: Any, allowed: list[str]) -> str:
    close = difflib.get_close_matches(str(key), allowed, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def parse_section(cls: type, data: Any, path: tuple, loc: Located, issues: list[SpecIssue]) -> Any:
    """An instance of the settings dataclass ``cls`` from ``data`` (a YAML mapping or None).

    Unknown keys (with the closest allowed one), missing required keys and bad values are
    appended to ``issues``; the result is None when any issue was found inside this section.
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
            hint = _close_hint(key, list(fields))
            issues.append(loc.issue(path + (key,), f"unknown key {key!r}{hint}; allowed keys: {', '.join(fields)}"))
    values: dict[str, Any] = {}
    for name, f in fields.items():
        sub = SECTION_TYPES.get((cls, name))
        if sub is not None:
            values[name] = parse_section(sub, data.get(name), path + (name,), loc, issues)
            continue
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                issues.append(loc.issue(path, f"missing required key {name!r}"))
            continue
        try:
            values[name] = CHECKS[(cls, name)](data[name])
        except Bad as exc:
            issues.append(loc.issue(path + (name,), str(exc)))
    if len(issues) > n_before:
        return None
    return cls(**values)


def checker_of(cls: type, name: str) -> Checker:
    """The checker of field ``name`` of settings class ``cls``: what the CLI runs a flag's value
    through, so a flag accepts exactly what the problem file accepts."""
    try:
        return CHECKS[(cls, name)]
    except KeyError:
        raise KeyError(f"{cls.__name__} has no checked field {name!r}") from None


def choices_of(cls: type, name: str) -> tuple[str, ...]:
    """The values of a mode switch (its ``Literal`` annotation), e.g. for a CLI flag's choices."""
    return tuple(get_args(get_type_hints(cls)[name]))


@dataclass(frozen=True)
class SettingDoc:
    """One row of the settings reference."""

    key: str  # dotted within its section, e.g. optimal.rel_cost_tol
    kind: str  # what the checker accepts, e.g. `paper` | `optimal`, number > 0
    default: Any  # dataclasses.MISSING for a required key
    tier: str
    doc: str


def setting_docs(cls: type, prefix: str = "") -> list[SettingDoc]:
    """Every field of ``cls``, nested sections expanded (their keys dotted), in declaration order."""
    out: list[SettingDoc] = []
    for f in dataclasses.fields(cls):
        sub = SECTION_TYPES.get((cls, f.name))
        key = prefix + f.name
        if sub is not None:
            out += setting_docs(sub, key + ".")
            continue
        out.append(SettingDoc(key, kind_of(CHECKS[(cls, f.name)]), f.default, f.metadata["tier"], f.metadata["doc"]))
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
