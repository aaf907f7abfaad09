"""Vehicle models: a YAML spec (optionally with a Python module) turned into CasADi SX.

A :class:`Model` holds the continuous dynamics ``xdot = f(t, x, u)``, the constraints typed by
cone (``linear``, ``soc``, ``nonconvex``) with their affine data extracted once, and the
normalized violation vector c_k used by evaluation. Parameter values are baked in as constants.

The declared kind of every constraint is *verified*: an expression is affine in (x, u) exactly
when its Jacobian does not depend on x or u. A wrong declaration is refused with an error that
names the constraint and the variable it depends on nonlinearly.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ..errors import SpecError, SpecIssue
from ..util.yamlio import Located, dotted, load_yaml_text
from .expr import ExprError, parse_expression
from .sources import SourceFile, Sources
from .units import UnitError, radians_factor

KINDS = ("linear", "soc", "nonconvex")
WHERE_WORDS = ("all", "all_but_last", "all_but_first", "first", "last")
MODEL_KEYS = (
    "name",
    "description",
    "parameters",
    "states",
    "inputs",
    "dynamics",
    "constraints",
    "violations",
    "python",
    "envelope",
)
GROUP_KEYS = ("size", "names", "unit", "quaternion")
PARAM_KEYS = ("value", "unit")
CONSTRAINT_KEYS = {
    "linear": ("kind", "expr", "where", "for_each", "scale", "continuous"),
    "soc": ("kind", "norm", "bound", "where", "for_each", "scale"),
    "nonconvex": ("kind", "expr", "where", "for_each", "scale", "continuous"),
}
# ``continuous: true``: the RMS of the positive part of g over every interval is bounded by this
# (in the units of g; a number instead of true sets the bound), see gps_casadi.dynamics.continuous
CONTINUOUS_BOUND = 1e-6
VIOLATION_KEYS = ("expr", "where", "for_each")
ROW = "row"  # the symbol of the current table row in a for_each entry


@dataclass(frozen=True)
class Group:
    """A named block of the state or input vector (``r`` = ``[rx, ry, rz]``)."""

    name: str
    start: int
    names: tuple[str, ...]
    unit: str = "-"
    quaternion: bool = False

    @property
    def size(self) -> int:
        return len(self.names)

    @property
    def slice(self) -> slice:
        return slice(self.start, self.start + self.size)


Where = str | tuple[int, ...]


@dataclass
class Constraint:
    """One constraint with its affine data (``linear``/``soc``) or its SX function (``nonconvex``).

    - linear:    G_x x + G_u u + g_0 <= 0                     (rows = len(g_0))
    - soc:       || A_x x + A_u u + a_0 ||_2 <= b_x x + b_u u + b_0
    - nonconvex: s(x, u) <= 0, linearized at the reference (paper eq. 10)
    """

    name: str
    kind: str
    where: Where
    expr: Any  # SX: g (linear, nonconvex) or the stacked [b; a] (soc)
    G_x: np.ndarray | None = None
    G_u: np.ndarray | None = None
    g_0: np.ndarray | None = None
    scale: Any = None  # SX: the normalization of its default violation entry (None: from the data)
    continuous: float = 0.0  # > 0: also hold between the nodes, to this RMS bound (0: at the nodes only)

    @property
    def rows(self) -> int:
        return int(self.expr.shape[0])


@dataclass
class Violation:
    name: str
    where: Where
    expr: Any


@dataclass
class Model:
    """A vehicle model, symbolic (CasADi SX) with numeric parameters baked in."""

    name: str
    file: str
    params: dict[str, np.ndarray]
    param_units: dict[str, str]
    states: tuple[Group, ...]
    inputs: tuple[Group, ...]
    t: Any
    x: Any
    u: Any
    f: Any
    constraints: list[Constraint]
    violations: list[Violation]
    source_text: str = ""
    extra_hash: str = ""
    envelope: np.ndarray | None = None  # (nx, 2) [lo, hi] per state (``envelope:``), None: the default
    _cache: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def nx(self) -> int:
        return int(self.x.shape[0])

    @property
    def nu(self) -> int:
        return int(self.u.shape[0])

    @property
    def state_names(self) -> list[str]:
        return [n for g in self.states for n in g.names]

    @property
    def input_names(self) -> list[str]:
        return [n for g in self.inputs for n in g.names]

    def group(self, name: str) -> Group:
        for g in self.states + self.inputs:
            if g.name == name:
                return g
        raise KeyError(name)

    def state_index(self, name: str) -> int:
        return self.state_names.index(name)

    @property
    def quaternion_slice(self) -> slice | None:
        for g in self.states:
            if g.quaternion:
                return g.slice
        return None

    def state_envelope(self) -> np.ndarray:
        """(nx, 2): the physical range [lo, hi] of every state component, outside which no input
        state is accepted (the ``envelope:`` key; :data:`DEFAULT_ENVELOPE` for the others)."""
        if self.envelope is not None:
            return self.envelope
        return np.tile([-DEFAULT_ENVELOPE, DEFAULT_ENVELOPE], (self.nx, 1))

    def symbols(self) -> dict[str, Any]:
        """The expression symbol table of this model (for problem-level expressions)."""
        return symbol_table(self.params, self.states, self.inputs, self.x, self.u)

    def f_function(self) -> ca.Function:
        """xdot = f(t, x, u) as a CasADi Function."""
        if "f" not in self._cache:
            self._cache["f"] = ca.Function("f", [self.t, self.x, self.u], [self.f], ["t", "x", "u"], ["xdot"])
        return self._cache["f"]

    def violation_function(self) -> ca.Function:
        """c(x, u): the stacked normalized violations (one entry per violation name)."""
        if "c" not in self._cache:
            expr = ca.vertcat(*[v.expr for v in self.violations]) if self.violations else ca.SX(0, 1)
            self._cache["c"] = ca.Function("c", [self.x, self.u], [expr], ["x", "u"], ["c"])
        return self._cache["c"]

    def constraint_function(self, name: str) -> ca.Function:
        c = next(c for c in self.constraints if c.name == name)
        ident = "".join(ch if ch.isalnum() else "_" for ch in name)  # keep_out[1] -> keep_out_1_
        return ca.Function(ident, [self.x, self.u], [c.expr], ["x", "u"], [ident])


# ---------------------------------------------------------------------------------------------
# Building a model from a spec
# ---------------------------------------------------------------------------------------------


def resolve_where(where: Where, K: int) -> list[int]:
    """Node indices (0..K-1) where a constraint applies."""
    if isinstance(where, tuple):
        return sorted({int(k) % K for k in where})
    return {
        "all": list(range(K)),
        "all_but_last": list(range(K - 1)),
        "all_but_first": list(range(1, K)),
        "first": [0],
        "last": [K - 1],
    }[where]


def _declarations(spec: Mapping[str, Any]) -> list[tuple[str, tuple]]:
    """Every name the model declares, with the key path of its declaration: parameters, state
    and input groups, and the components of groups (a size-1 group's own name once)."""
    out: list[tuple[str, tuple]] = []
    for section in ("parameters", "states", "inputs"):
        entries = spec.get(section)
        if not isinstance(entries, dict):
            continue
        for name, body in entries.items():
            out.append((str(name), (section, name)))
            names = body.get("names") if isinstance(body, dict) and section != "parameters" else None
            if isinstance(names, list):
                out += [(n, (section, name, "names")) for n in names if isinstance(n, str) and n != name]
    return out


def _check_namespace(ck: _Checker, spec: Mapping[str, Any]) -> None:
    """One namespace over parameters, states, inputs and their components: an expression names
    exactly one thing, so a shared name (a thrust component called like a position) is refused
    with both declarations rather than letting one silently shadow the other."""
    first: dict[str, tuple] = {}
    for name, path in _declarations(spec):
        if name in ("t", ROW):
            ck.add(
                path,
                f"the name {name!r} is reserved ({'time in the dynamics' if name == 't' else 'the current table row of a for_each entry'})",
            )
        if name in first:
            a = first[name]
            ck.add(
                path,
                f"name {name!r} is declared twice: {dotted(a)} ({ck.loc.file}:{ck.loc.line(a)}) "
                f"and {dotted(path)} ({ck.loc.file}:{ck.loc.line(path)})",
            )
        else:
            first[name] = path


class _Checker:
    """Collects spec issues so that one pass reports all of them."""

    def __init__(self, loc: Located):
        self.loc = loc
        self.issues: list[SpecIssue] = []

    def add(self, path: tuple, message: str) -> None:
        self.issues.append(self.loc.issue(path, message))

    def mapping(
        self, data: Any, path: tuple, allowed: tuple[str, ...] | None = None, required: tuple[str, ...] = ()
    ) -> dict:
        if not isinstance(data, dict):
            self.add(path, f"expected a mapping, got {_typename(data)}")
            return {}
        for k in required:
            if k not in data:
                self.add(path, f"missing required key {k!r}")
        if allowed is not None:
            for k in data:
                if k not in allowed:
                    self.add(path + (k,), f"unknown key {k!r}; allowed keys: {', '.join(allowed)}")
        return data

    def expression(self, src: Any, symbols: Mapping[str, Any], path: tuple) -> Any | None:
        try:
            return parse_expression(src, symbols)
        except ExprError as exc:
            self.add(path, str(exc))
            return None


def _typename(x: Any) -> str:
    return {dict: "a mapping", list: "a list", str: "a string", type(None): "nothing"}.get(type(x), type(x).__name__)


def _parse_groups(ck: _Checker, data: Any, key: str, start_syms: list) -> list[Group]:
    groups: list[Group] = []
    section = ck.mapping(data, (key,))
    if not section:
        if isinstance(data, dict):
            ck.add((key,), "must declare at least one entry")
        return groups
    start = 0
    for gname, gspec in section.items():
        path = (key, gname)
        if gspec is None:
            gspec = {}
        g = ck.mapping(gspec, path, GROUP_KEYS)
        size = g.get("size", 1)
        if not isinstance(size, int) or isinstance(size, bool) or size < 1:
            ck.add(path + ("size",), f"must be an integer >= 1, got {size!r}")
            continue
        names = g.get("names", [gname] if size == 1 else [f"{gname}{i}" for i in range(size)])
        if not isinstance(names, list) or not all(isinstance(n, str) and n.isidentifier() for n in names):
            ck.add(path + ("names",), f"must be a list of identifiers, got {names!r}")
            continue
        if len(names) != size:
            ck.add(path + ("names",), f"must have length size = {size}, got {len(names)}")
            continue
        quat = g.get("quaternion", False)
        if not isinstance(quat, bool):
            ck.add(path + ("quaternion",), f"must be true or false, got {quat!r}")
            quat = False
        if quat and size != 4:
            ck.add(path + ("quaternion",), f"a quaternion group must have size 4, got {size}")
        groups.append(Group(gname, start, tuple(names), str(g.get("unit", "-")), quat))
        start_syms.extend(ca.SX.sym(n) for n in names)
        start += size
    return groups


def _parse_params(
    ck: _Checker, data: Any, overrides: Mapping[str, Any], override_loc: Located | None
) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    params: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    factors: dict[str, float] = {}  # unit -> model units (radians), applied to overrides too
    section = ck.mapping(data if data is not None else {}, ("parameters",))
    for name, spec in section.items():
        path = ("parameters", name)
        if not name.isidentifier():
            ck.add(path, f"parameter names must be identifiers, got {name!r}")
            continue
        if not isinstance(spec, dict):
            spec = {"value": spec}
        ck.mapping(spec, path, PARAM_KEYS, ("value",))
        if "value" not in spec:
            continue
        value = _numeric(spec["value"])
        if value is None:
            ck.add(
                path + ("value",),
                f"must be a number, a list of numbers or a table (a list of equally "
                f"long lists of numbers), got {spec['value']!r}",
            )
            continue
        unit = str(spec.get("unit", "-"))
        try:
            factors[name] = radians_factor(unit)
        except UnitError as exc:
            ck.add(path + ("unit",), str(exc))
            factors[name] = 1.0  # still declared: no cascade of "unknown name" issues; the spec fails anyway
        params[name] = value * factors[name]
        units[name] = unit
    for name, value in overrides.items():
        if name not in params:
            msg = f"unknown parameter {name!r}; the model defines: {', '.join(params)}"
            if override_loc is not None:
                ck.issues.append(override_loc.issue(("parameters", name), msg))
            else:
                ck.add(("parameters",), msg)
            continue
        value, unit_issue = _override_value(name, value, units[name])
        if unit_issue is not None:
            if override_loc is not None:
                ck.issues.append(override_loc.issue(("parameters", name), unit_issue))
            else:
                ck.add(("parameters", name), unit_issue)
            continue
        v = _numeric(value)
        if v is None or v.shape != params[name].shape:
            got = "not numeric" if v is None else f"shape {v.shape}"
            msg = f"override of {name!r} must have shape {params[name].shape}, got {got} ({value!r})"
            if override_loc is not None:
                ck.issues.append(override_loc.issue(("parameters", name), msg))
            else:
                ck.add(("parameters", name), msg)
            continue
        params[name] = v * factors[name]
    return params, units


def _override_value(name: str, value: Any, model_unit: str) -> tuple[Any, str | None]:
    """A problem's override of parameter ``name``: the bare value, in the model's unit (which the
    model's conversion, degrees to radians, then applies to), or ``{value, unit}`` with that same
    unit, read as the bare value. Another unit is refused (an override converts nothing): the
    issue says so, instead of "not numeric" for the mapping."""
    if not isinstance(value, dict):
        return value, None
    extra = sorted(set(value) - {"value", "unit"})
    if "value" not in value or extra:
        return value, (
            f"an override is the bare value in the model's unit ({model_unit}) or {{value, unit}}; "
            f"got the keys {', '.join(map(str, value)) or 'none'}"
        )
    unit = str(value.get("unit", model_unit)).strip()
    if unit != model_unit.strip():
        return value, (
            f"the model gives {name!r} in {model_unit!r}, this override in {unit!r}: an override is "
            f"not converted, write the value in {model_unit}"
        )
    return value["value"], None


def _numeric(value: Any) -> np.ndarray | None:
    if isinstance(value, bool):
        return None
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None
    # a number, a vector, or a table (rows of equal length: obstacles as [[cx, cy, R], ...])
    if arr.ndim > 2 or (arr.ndim == 2 and 0 in arr.shape) or not np.all(np.isfinite(arr)):
        return None
    return arr


def _dependence(expr: Any, syms: list) -> list[str]:
    """Names of the scalar symbols in ``syms`` that ``expr`` depends on."""
    return [s.name() for s in syms if ca.depends_on(expr, s)]


def _nonaffine_in(expr: Any, syms: list) -> list[str]:
    """Variables in which ``expr`` is not affine (its Jacobian depends on them)."""
    z = ca.vertcat(*syms)
    jac = ca.jacobian(expr, z)
    return _dependence(jac, syms)


def _affine_data(expr: Any, x: Any, u: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For affine ``expr`` = G_x x + G_u u + g_0, the constant (G_x, G_u, g_0)."""
    f = ca.Function("aff", [x, u], [ca.jacobian(expr, x), ca.jacobian(expr, u), expr])
    Gx, Gu, g0 = f(np.zeros(x.shape[0]), np.zeros(u.shape[0]))
    return np.array(Gx), np.array(Gu), np.array(g0).ravel()


def symbol_table(
    params: Mapping[str, np.ndarray],
    states: tuple[Group, ...] | list[Group],
    inputs: tuple[Group, ...] | list[Group],
    x: Any,
    u: Any,
) -> dict[str, Any]:
    """Names an expression may use: parameters (as constants), groups (vectors), components."""
    symbols: dict[str, Any] = {k: ca.DM(v) if v.ndim else float(v) for k, v in params.items()}
    for groups, vec in ((states, x), (inputs, u)):
        for g in groups:
            symbols[g.name] = vec[g.slice]
            symbols.update({n: vec[g.start + i] for i, n in enumerate(g.names)})
    return symbols


def _parse_where(ck: _Checker, value: Any, path: tuple) -> Where:
    if value is None:
        return "all"
    if isinstance(value, str) and value in WHERE_WORDS:
        return value
    if isinstance(value, list) and value and all(isinstance(k, int) and not isinstance(k, bool) for k in value):
        return tuple(value)
    ck.add(path, f"must be one of {', '.join(WHERE_WORDS)} or a list of node indices, got {value!r}")
    return "all"


class CodeRefused(SpecError):
    """A model declares Python code and the caller did not allow running it."""


def _python_part(
    ck: _Checker, sources: Sources, model_key: str, rel: Any, allow_python: bool
) -> tuple[Any, SourceFile | None]:
    """The vehicle's Python module (``python: file.py`` in the model YAML), run from its text.

    The module is executed from the source held in ``sources`` (not imported by path), so a
    worker or a run directory runs exactly the code the problem was loaded with. Running it is
    the caller's decision (``allow_python``): a problem the user points at is their own code, a
    received run directory is data and runs nothing unless trusted explicitly.
    """
    if not allow_python:
        raise CodeRefused(
            ck.loc.issue(
                ("python",),
                f"the model runs Python code ({rel!r}) and loading it "
                "was not allowed: loading a run directory runs no code from it; "
                "pass --trust-code if you trust its author",
            )
        )
    if not isinstance(rel, str):
        ck.add(("python",), f"must be a path to a .py file, got {rel!r}")
        return None, None
    key = Sources.join(model_key, rel)
    if not sources.exists(key):
        ck.add(("python",), f"module file not found: {sources.display_name(key)}")
        return None, None
    src = sources.read(key)
    module = types.ModuleType(f"gps_casadi_model_{Path(key).stem}")
    module.__file__ = src.name
    try:
        exec(compile(src.text, src.name, "exec"), module.__dict__)  # noqa: S102 - the user's own model code
    except Exception as exc:  # noqa: BLE001 - any error of the user's module becomes one SpecIssue
        line = exc.lineno if isinstance(exc, SyntaxError) else _module_line(exc, src.name)
        ck.issues.append(SpecIssue(src.name, line, "", f"loading the module failed: {type(exc).__name__}: {exc}"))
        return None, src
    for fn in ("dynamics", "constraints"):
        if hasattr(module, fn) and not callable(getattr(module, fn)):
            ck.issues.append(
                SpecIssue(src.name, None, fn, f"must be a function, got {type(getattr(module, fn)).__name__}")
            )
            delattr(module, fn)
    return module, src


# The calling convention of a model's Python module (docs/model-language.md):
#   dynamics(t, x, u, p) -> {state group: derivative}   x, u: {group: SX column}, p: {param: value}
#   constraints(symbols) -> {name: {kind, expr | norm, bound, where}}   (YAML-shaped, SX values)
DYNAMICS_SIGNATURE = "dynamics(t, x, u, p)"
CONSTRAINTS_SIGNATURE = "constraints(symbols)"


def _module_line(exc: BaseException, file: str) -> int | None:
    """The line of the deepest traceback frame inside the module ``file`` (None: not in it)."""
    line, tb = None, exc.__traceback__
    while tb is not None:
        if tb.tb_frame.f_code.co_filename == file:
            line = tb.tb_lineno
        tb = tb.tb_next
    return line


def _module_issue(module: Any, fn: str, key: str, message: str, line: int | None = None) -> SpecIssue:
    """An issue at the module's ``fn`` (its def line unless ``line``): ``pointmass.py:5: dynamics(...)['v']: ...``."""
    f = getattr(module, fn, None)
    code = getattr(f, "__code__", None)
    sig = DYNAMICS_SIGNATURE if fn == "dynamics" else CONSTRAINTS_SIGNATURE
    return SpecIssue(
        module.__file__, line if line is not None else (code.co_firstlineno if code else None), f"{sig}{key}", message
    )


def _module_dynamics(
    ck: _Checker,
    module: Any,
    src: SourceFile,
    t: Any,
    states: list[Group],
    inputs: list[Group],
    x: Any,
    u: Any,
    params: dict[str, Any],
) -> dict[str, Any]:
    """``dynamics(t, x, u, p)`` of the module, checked: a dict with one (g.size × 1) derivative per
    state group (SX, numbers, lists or expression strings). Returns the valid entries as SX."""
    try:
        out = module.dynamics(t, {g.name: x[g.slice] for g in states}, {g.name: u[g.slice] for g in inputs}, params)
    except Exception as exc:  # noqa: BLE001 - reported with the module's file:line, exit 2
        ck.issues.append(
            _module_issue(module, "dynamics", "", f"raised {type(exc).__name__}: {exc}", _module_line(exc, src.name))
        )
        return {}
    names = [g.name for g in states]
    if not isinstance(out, Mapping):
        ck.issues.append(
            _module_issue(
                module,
                "dynamics",
                "",
                f"must return a dict keyed by state group ({', '.join(names)}), got {type(out).__name__}",
            )
        )
        return {}
    for k in out:
        if k not in names:
            ck.issues.append(
                _module_issue(module, "dynamics", f"[{k!r}]", f"is not a state group; state groups: {', '.join(names)}")
            )
    result: dict[str, Any] = {}
    for g in states:
        key = f"[{g.name!r}]"
        if g.name not in out:
            ck.issues.append(
                _module_issue(
                    module,
                    "dynamics",
                    "",
                    f"returned no derivative of state group {g.name!r} "
                    f"(it returned {', '.join(map(str, out)) or 'nothing'})",
                )
            )
            continue
        e = out[g.name]
        try:
            e = (
                parse_expression(e, {**symbol_table({}, states, inputs, x, u), **params, "t": t})
                if isinstance(e, str)
                else ca.SX(e)
            )
        except (ExprError, NotImplementedError, RuntimeError, TypeError, ValueError) as exc:
            ck.issues.append(
                _module_issue(
                    module,
                    "dynamics",
                    key,
                    f"must be a CasADi expression, a number or a list "
                    f"of them, got {type(e).__name__} ({_first_message(exc)})",
                )
            )
            continue
        if e.shape != (g.size, 1):
            ck.issues.append(
                _module_issue(
                    module,
                    "dynamics",
                    key,
                    f"must have shape {g.size}x1 (state group {g.name!r}), got {e.shape[0]}x{e.shape[1]}",
                )
            )
            continue
        result[g.name] = e
    return result


def _module_constraints(ck: _Checker, module: Any, symbols: dict) -> dict[str, Any]:
    """``constraints(symbols)`` of the module: a dict of YAML-shaped constraint mappings."""
    try:
        out = module.constraints(symbols)
    except Exception as exc:  # noqa: BLE001
        ck.issues.append(
            _module_issue(
                module, "constraints", "", f"raised {type(exc).__name__}: {exc}", _module_line(exc, module.__file__)
            )
        )
        return {}
    if not isinstance(out, Mapping) or not all(isinstance(k, str) for k in out):
        ck.issues.append(
            _module_issue(
                module,
                "constraints",
                "",
                "must return a dict of constraint name -> "
                f"{{kind, expr | norm + bound, where}}, got {type(out).__name__}",
            )
        )
        return {}
    return dict(out)


def _first_message(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[-1] if text else type(exc).__name__


def load_model(
    path: str | Path,
    overrides: Mapping[str, Any] | None = None,
    override_loc: Located | None = None,
    allow_python: bool = True,
) -> Model:
    """Read, validate and build a model spec. All issues are reported at once as a SpecError."""
    path = Path(path)
    return build_model(Sources.from_disk(path), path.name, overrides or {}, override_loc, allow_python)


def build_model(
    sources: Sources,
    key: str,
    overrides: Mapping[str, Any],
    override_loc: Located | None = None,
    allow_python: bool = True,
) -> Model:
    """The model in file ``key`` of ``sources`` (parameter ``overrides`` from the problem);
    its ``python:`` module runs only with ``allow_python``."""
    source = sources.read(key)
    data, loc = load_yaml_text(source.text, source.name)
    ck = _Checker(loc)
    spec = ck.mapping(data, (), MODEL_KEYS, ("name", "states", "inputs"))
    if not isinstance(data, dict):
        raise SpecError(ck.issues)
    _check_namespace(ck, spec)
    module, module_src = (
        _python_part(ck, sources, key, spec["python"], allow_python) if "python" in spec else (None, None)
    )
    module_failed = "python" in spec and module is None and module_src is not None  # reported already
    if "dynamics" not in spec and not hasattr(module, "dynamics") and not module_failed:
        ck.add((), "missing required key 'dynamics' (or a python module defining dynamics())")
    params, units = _parse_params(ck, spec.get("parameters"), overrides, override_loc)
    xs: list = []
    us: list = []
    states = _parse_groups(ck, spec.get("states"), "states", xs)
    inputs = _parse_groups(ck, spec.get("inputs"), "inputs", us)
    if ck.issues and (not xs or not us):
        raise SpecError(ck.issues)
    x, u, t = ca.vertcat(*xs), ca.vertcat(*us), ca.SX.sym("t")
    symbols = symbol_table(params, states, inputs, x, u)
    dyn_symbols = {**symbols, "t": t}

    # Dynamics: one expression per state group, in state order.
    parts: list = []
    from_module = module_failed or (module is not None and hasattr(module, "dynamics"))
    if from_module:  # checked by _module_dynamics with the module's file:line (nothing if it failed to load)
        dyn_src: dict[str, Any] = (
            {}
            if module_failed or module_src is None  # (module_src is set whenever a module loaded)
            else _module_dynamics(ck, module, module_src, t, states, inputs, x, u, {k: symbols[k] for k in params})
        )
        dyn_loc_key: tuple = ("python",)
    else:
        dyn_src = ck.mapping(spec.get("dynamics"), ("dynamics",), tuple(g.name for g in states))
        dyn_loc_key = ("dynamics",)
    for g in states:
        p = dyn_loc_key + (g.name,)
        if from_module:
            if g.name in dyn_src:
                parts.append(dyn_src[g.name])
            continue
        if g.name not in dyn_src:
            ck.add(dyn_loc_key, f"missing the derivative of state group {g.name!r}")
            continue
        e = dyn_src[g.name]
        e = e if isinstance(e, (ca.SX, ca.MX)) else ck.expression(e, dyn_symbols, p)
        if e is None:
            continue
        e = ca.SX(e)  # type: ignore[arg-type]  # casadi's stub lacks SX(SX); expressions here are SX
        if e.shape != (g.size, 1):
            ck.add(
                p,
                f"must have length {g.size} (the size of state group {g.name!r}), got shape {e.shape[0]}x{e.shape[1]}",
            )
            continue
        parts.append(e)
    f = ca.vertcat(*parts) if len(parts) == len(states) else None

    constraints = _parse_constraints(ck, spec.get("constraints"), symbols, x, u, xs + us, module, params)
    _check_continuous(ck, constraints, f, t)
    violations = _parse_violations(ck, spec.get("violations"), symbols, params)
    envelope = _parse_envelope(ck, spec.get("envelope"), states)
    if "violations" not in spec and not ck.issues:  # none declared: one per constraint
        violations = default_violations(constraints, x, u)
    if ck.issues:
        raise SpecError(ck.issues)
    name = spec["name"]
    return Model(
        str(name),
        source.name,
        params,
        units,
        tuple(states),
        tuple(inputs),
        t,
        x,
        u,
        f,
        constraints,
        violations,
        source_text=source.text,
        extra_hash=module_src.text if module_src is not None else "",
        envelope=envelope,
    )


def _expand_for_each(
    ck: _Checker, section: dict, symbols: dict, params: Mapping[str, np.ndarray], key: str
) -> list[tuple[str, Any, dict, tuple]]:
    """(name, spec, symbols, path) of every entry; an entry with ``for_each: <table>`` becomes one
    entry per table row, ``name[i]``, whose expressions see that row as ``row`` (a column)."""
    out: list[tuple[str, Any, dict, tuple]] = []
    for name, c in section.items():
        path = (key, name)
        table_name = c.get("for_each") if isinstance(c, dict) else None
        if table_name is None:
            out.append((name, c, symbols, path))
            continue
        table = params.get(table_name) if isinstance(table_name, str) else None
        if table is None or table.ndim != 2:
            tables = [k for k, v in params.items() if v.ndim == 2]
            ck.add(
                path + ("for_each",),
                f"must name a table parameter (a list of rows); tables: "
                f"{', '.join(tables) or 'none'}; got {table_name!r}",
            )
            continue
        if ROW in symbols:
            ck.add(path + ("for_each",), f"the name {ROW!r} (the current row) is taken by a parameter or state")
            continue
        body = {k: v for k, v in c.items() if k != "for_each"}
        out += [(f"{name}[{i}]", body, {**symbols, ROW: ca.DM(table[i])}, path) for i in range(table.shape[0])]
    return out


def _parse_constraints(
    ck: _Checker,
    data: Any,
    symbols: dict,
    x: Any,
    u: Any,
    syms: list,
    module: Any,
    params: Mapping[str, np.ndarray] | None = None,
) -> list[Constraint]:
    """The model's constraints: its ``constraints:`` section with the module's, each entry
    expanded over its ``for_each`` and checked; a module's issues are attributed to it."""
    out: list[Constraint] = []
    section, from_module = _constraint_section(ck, data, module, symbols)
    marks: list[tuple[int, str]] = []  # (first issue, entry name): to re-attribute a module's entries
    spans = _RowSpans(section)
    for name, c, entry_symbols, path in _expand_for_each(ck, section, symbols, params or {}, "constraints"):
        marks.append((len(ck.issues), name))
        spans.enter(path, len(ck.issues))
        con = _parse_constraint(ck, name, c, entry_symbols, path, x, u, syms)
        if con is not None:
            out.append(con)
    spans.close(len(ck.issues))
    _attribute_to_module(ck, module, marks, from_module)
    spans.collapse(ck)
    return out


class _RowSpans:
    """The issues of each ``for_each`` entry's rows, to report each distinct one once.

    The rows of an entry share its key; an issue that every row (or several) raises alike, up to
    the row's own name ``name[i]``, is one issue, said once with the rows it concerns, instead of
    one line per table row. An issue of one row alone keeps its row's name."""

    def __init__(self, section: Mapping[str, Any]):
        self.section = section
        self.spans: list[tuple[tuple, int, int, int]] = []  # (entry path, first issue, end, rows)
        self._open: tuple[tuple, int] | None = None
        self._rows = 0

    def enter(self, path: tuple, n_issues: int) -> None:
        """An expanded entry at ``path`` starts (issues from ``n_issues`` on are its)."""
        if self._open is not None and self._open[0] == path:
            self._rows += 1
            return
        self.close(n_issues)
        self._open, self._rows = (path, n_issues), 1

    def close(self, n_issues: int) -> None:
        if self._open is not None:
            self.spans.append((self._open[0], self._open[1], n_issues, self._rows))
            self._open = None

    def collapse(self, ck: _Checker) -> None:
        """Replace each for_each entry's issues by one per distinct message (last span first, so
        the earlier spans' indices stay valid)."""
        for path, start, end, rows in reversed(self.spans):
            entry = self.section.get(path[1])
            table = entry.get("for_each") if isinstance(entry, dict) else None
            if table is None or end - start < 2:
                continue
            ck.issues[start:end] = _one_per_message(ck.issues[start:end], str(path[1]), str(table), rows)


def _one_per_message(issues: list[SpecIssue], base: str, table: str, rows: int) -> list[SpecIssue]:
    """``issues`` of the ``rows`` rows ``base[i]`` of a for_each entry over ``table``, one per
    distinct (file, line, key, message with ``base[i]`` read as ``base``), saying which rows."""
    pattern = re.compile(re.escape(base) + r"\[\d+\]")
    groups: dict[tuple, list[SpecIssue]] = {}
    for issue in issues:
        groups.setdefault((issue.file, issue.line, issue.key, pattern.sub(base, issue.message)), []).append(issue)
    out: list[SpecIssue] = []
    for (_, _, _, message), same in groups.items():
        if len(same) == 1:
            out.append(same[0])
            continue
        which = f"every row of {table}" if len(same) == rows else f"{len(same)} of the {rows} rows of {table}"
        out.append(dataclasses.replace(same[0], message=f"{message} ({which})"))
    return out


def _constraint_section(ck: _Checker, data: Any, module: Any, symbols: dict) -> tuple[dict, set[str]]:
    """The ``constraints:`` mapping updated with the module's ``constraints`` (if any), and the
    names that came from the module."""
    section = dict(ck.mapping(data if data is not None else {}, ("constraints",)))
    from_module: set[str] = set()
    if module is not None and hasattr(module, "constraints"):
        extra = _module_constraints(ck, module, symbols)
        from_module = set(extra)
        section.update(extra)
    return section, from_module


def _constraint_expr(ck: _Checker, c: dict, path: tuple, symbols: dict, key: str) -> Any:
    """The expression under ``key`` of a constraint entry (None when absent); a CasADi value
    from a module is taken as it is."""
    if key not in c:
        return None
    v = c[key]
    # casadi's stub lacks SX(SX | MX); a module's MX is refused by SX() with casadi's own message
    return ca.SX(v) if isinstance(v, (ca.SX, ca.MX)) else ck.expression(v, symbols, path + (key,))  # type: ignore[arg-type]


def _parse_constraint(
    ck: _Checker, name: str, c: Any, symbols: dict, path: tuple, x: Any, u: Any, syms: list
) -> Constraint | None:
    """One expanded constraint entry: its kind, keys, ``where`` and ``continuous``, then the
    expressions of its kind (None after an issue)."""
    if not isinstance(c, dict):
        ck.add(path, f"expected a mapping with 'kind', got {_typename(c)}")
        return None
    kind = c.get("kind")
    if kind not in KINDS:
        ck.add(path + ("kind",), f"must be one of {', '.join(KINDS)}, got {kind!r}")
        return None
    if kind == "soc" and "expr" in c and not ("norm" in c and "bound" in c):
        ck.add(
            path + ("kind",),
            f"constraint {name!r} is declared soc, which takes norm and bound (||norm|| <= bound, both "
            "affine in (x, u)), but has an expr: an expression g(x, u) <= 0 is kind nonconvex "
            "(or linear if affine)",
        )
        return None
    ck.mapping(
        c,
        path,
        CONSTRAINT_KEYS[kind],
        tuple(k for k in CONSTRAINT_KEYS[kind] if k not in ("where", "for_each", "scale", "continuous")),
    )
    where = _parse_where(ck, c.get("where"), path + ("where",))
    continuous = _parse_continuous(ck, c.get("continuous", False), path + ("continuous",))
    if kind in ("linear", "nonconvex"):
        return _row_constraint(ck, name, kind, c, symbols, path, x, u, syms, where, continuous)
    return _soc_constraint(ck, name, kind, c, symbols, path, x, u, syms, where)


def _row_constraint(
    ck: _Checker,
    name: str,
    kind: str,
    c: dict,
    symbols: dict,
    path: tuple,
    x: Any,
    u: Any,
    syms: list,
    where: Any,
    continuous: Any,
) -> Constraint | None:
    """A linear (affine in (x, u)) or nonconvex (depending on x or u) constraint expr ≤ 0."""
    e = _constraint_expr(ck, c, path, symbols, "expr")
    if e is None:
        return None
    if e.shape[1] != 1:
        ck.add(path + ("expr",), f"must be a scalar or a column vector, got shape {e.shape}")
        return None
    if kind == "linear":
        bad = _nonaffine_in(e, syms)
        if bad:
            ck.add(
                path + ("expr",),
                f"constraint {name!r} is declared linear but is not affine "
                f"in (x, u): it depends nonlinearly on {', '.join(bad)}; declare it nonconvex",
            )
            return None
        Gx, Gu, g0 = _affine_data(e, x, u)
        scale = _constraint_expr(ck, c, path, symbols, "scale")
        return Constraint(name, kind, where, e, Gx, Gu, g0, scale=scale, continuous=continuous)
    if not _dependence(e, syms):
        ck.add(path + ("expr",), f"constraint {name!r} does not depend on any state or input")
        return None
    return Constraint(
        name, kind, where, e, scale=_constraint_expr(ck, c, path, symbols, "scale"), continuous=continuous
    )


def _soc_constraint(
    ck: _Checker,
    name: str,
    kind: str,
    c: dict,
    symbols: dict,
    path: tuple,
    x: Any,
    u: Any,
    syms: list,
    where: Any,
) -> Constraint | None:
    """A second-order cone ‖norm‖ ≤ bound, both affine in (x, u)."""
    a, b = _constraint_expr(ck, c, path, symbols, "norm"), _constraint_expr(ck, c, path, symbols, "bound")
    if a is None or b is None:
        return None
    if b.shape != (1, 1):
        ck.add(path + ("bound",), f"must be a scalar, got shape {b.shape[0]}x{b.shape[1]}")
        return None
    if a.shape[1] != 1:
        ck.add(path + ("norm",), f"must be a column vector, got shape {a.shape[0]}x{a.shape[1]}")
        return None
    ok = True
    for key, e in (("norm", a), ("bound", b)):
        bad = _nonaffine_in(e, syms)
        if bad:
            ck.add(
                path + (key,),
                f"constraint {name!r} is declared soc but its {key} is not affine "
                f"in (x, u): it depends nonlinearly on {', '.join(bad)}; not a convex cone: declare it "
                f"nonconvex, expr: {_soc_as_nonconvex(c)!r}",
            )
            ok = False
    if not ok:
        return None
    e = ca.vertcat(b, a)  # Clarabel's SOC order: [t; v] with t >= ||v||
    Gx, Gu, g0 = _affine_data(e, x, u)
    return Constraint(name, kind, where, e, Gx, Gu, g0, scale=_constraint_expr(ck, c, path, symbols, "scale"))


def _soc_as_nonconvex(c: dict) -> str:
    """The expression ``norm_2(<norm>) - (<bound>)`` of a soc entry written as g ≤ 0."""

    def text(v: Any) -> str:
        return v if isinstance(v, str) else repr(v)

    return f"norm_2({text(c.get('norm'))}) - ({text(c.get('bound'))})"


def _attribute_to_module(ck: _Checker, module: Any, marks: list[tuple[int, str]], from_module: set[str]) -> None:
    """Issues of the constraints a module's constraints() returned, re-stated at the module
    (``pointmass.py:8: constraints(symbols)['accel_min'].kind: ...``) instead of the YAML."""
    if not from_module:
        return
    ends = [m[0] for m in marks[1:]] + [len(ck.issues)]
    for (start, name), end in zip(marks, ends, strict=False):
        if name in from_module:
            ck.issues[start:end] = [
                _module_issue(module, "constraints", f"['{name}']" + i.key[len(f"constraints.{name}") :], i.message)
                for i in ck.issues[start:end]
            ]


def default_violations(constraints: list[Constraint], x: Any, u: Any) -> list[Violation]:
    """The violation entries a model gets when it declares none, one per constraint:

        linear / nonconvex g(x, u) ≤ 0:   c = max_r (g_r)⁺ / s_r
        soc ‖a(x, u)‖ ≤ b(x, u):           c = (‖a‖ − b)⁺ / s

    normalized as the hand-written ones are (``pos(T_min − norm_2(T)) / T_min``): s is the
    constraint's ``scale`` when given, else |the constant part| (g_r or b at x = u = 0), else 1."""
    out: list[Violation] = []

    def zero(e):
        return float(np.abs(np.array(ca.Function("k", [x, u], [e])(np.zeros(x.shape[0]), np.zeros(u.shape[0])))).max())

    for c in constraints:
        if c.scale is not None:
            scales = [ca.fabs(c.scale)] * (1 if c.kind == "soc" else c.rows)
        else:
            parts = [c.expr[0]] if c.kind == "soc" else [c.expr[r] for r in range(c.rows)]
            scales = [(zero(p) if zero(p) > 1e-12 else 1.0) for p in parts]
        if c.kind == "soc":
            e = ca.fmax(ca.norm_2(c.expr[1:]) - c.expr[0], 0) / scales[0]
        else:
            terms = [ca.fmax(c.expr[r], 0) / scales[r] for r in range(c.rows)]
            e = terms[0]
            for t in terms[1:]:
                e = ca.fmax(e, t)
        out.append(Violation(c.name, c.where, e))
    return out


CONTINUOUS_WHERE = ("all", "all_but_last")  # the between-node rows cover every interval


def _check_continuous(ck: _Checker, constraints: list[Constraint], f: Any, t: Any) -> None:
    """``continuous`` is refused where its rows could not mean what it says (once per entry):

    - with ``where`` other than all / all_but_last: the between-node rows hold the constraint on
      every interval (gps_casadi.dynamics.continuous), which a constraint at some nodes only
      (a terminal condition, node lists) does not ask for;
    - with dynamics that depend on t: the interval's integral is built as a function of
      (x_k, u_k) (and t_f) alone."""
    seen: set[str] = set()
    for c in constraints:
        base = c.name.split("[", 1)[0]
        if c.continuous <= 0 or base in seen:
            continue
        seen.add(base)
        path = ("constraints", base, "continuous")
        if c.where not in CONTINUOUS_WHERE:
            where = list(c.where) if isinstance(c.where, tuple) else c.where
            ck.add(
                path,
                f"holds the constraint between every pair of nodes, which needs where: all (or "
                f"all_but_last), got where: {where}",
            )
        elif f is not None and ca.depends_on(f, t):
            ck.add(
                path,
                "needs time-invariant dynamics (the between-node rows are functions of x_k, u_k); the dynamics depend on t",
            )


def _parse_continuous(ck: _Checker, value: Any, path: tuple) -> float:
    """``continuous``: false (0), true (:data:`CONTINUOUS_BOUND`) or the bound itself (> 0)."""
    if isinstance(value, bool):
        return CONTINUOUS_BOUND if value else 0.0
    if isinstance(value, (int, float)) and math.isfinite(value) and value > 0:
        return float(value)
    ck.add(path, f"must be true, false or a bound > 0 on the between-node RMS violation, got {value!r}")
    return 0.0


def _parse_violations(
    ck: _Checker, data: Any, symbols: dict, params: Mapping[str, np.ndarray] | None = None
) -> list[Violation]:
    out: list[Violation] = []
    section = ck.mapping(data if data is not None else {}, ("violations",))
    spans = _RowSpans(section)
    for name, v, row_symbols, path in _expand_for_each(ck, section, symbols, params or {}, "violations"):
        spans.enter(path, len(ck.issues))
        if isinstance(v, str):
            v = {"expr": v}
        v = ck.mapping(v, path, VIOLATION_KEYS, ("expr",))
        if "expr" not in v:
            continue
        e = ck.expression(v["expr"], row_symbols, path + ("expr",))
        if e is None:
            continue
        if e.shape != (1, 1):
            ck.add(path + ("expr",), f"a violation must be a scalar, got shape {e.shape[0]}x{e.shape[1]}")
            continue
        out.append(Violation(name, _parse_where(ck, v.get("where"), path + ("where",)), e))
    spans.close(len(ck.issues))
    spans.collapse(ck)
    return out


# The range of a state component without an ``envelope:`` entry, in the model's units: no
# vehicle of the bundled models comes within 10^4 of it, and beyond it an adaptive integrator's
# steps shrink without end (vx = 1e200 made `rollout` run forever).
DEFAULT_ENVELOPE = 1e6


def _parse_envelope(ck: _Checker, data: Any, states: list[Group]) -> np.ndarray | None:
    """``envelope: {<state or state group>: [lo, hi]}``, in the states' units: the physical range
    of an input state (a state CSV, a guess file) beyond which it is refused naming the row and
    column. A group's range applies to each of its components; unnamed ones keep
    ±:data:`DEFAULT_ENVELOPE`."""
    if data is None:
        return None
    nx = sum(g.size for g in states)
    env = np.tile([-DEFAULT_ENVELOPE, DEFAULT_ENVELOPE], (nx, 1))
    where: dict[str, list[int]] = {g.name: list(range(g.start, g.start + g.size)) for g in states}
    where.update({n: [g.start + i] for g in states for i, n in enumerate(g.names)})
    for key, rng in ck.mapping(data, ("envelope",), tuple(where)).items():
        ok = (
            isinstance(rng, list)
            and len(rng) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in rng)
            and rng[0] < rng[1]
        )
        if not ok:
            ck.add(("envelope", key), f"must be [lo, hi], two finite numbers with lo < hi, got {rng!r}")
        elif key in where:
            env[where[key]] = [float(rng[0]), float(rng[1])]
    return env
