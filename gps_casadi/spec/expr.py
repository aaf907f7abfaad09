"""A whitelisted expression language for vehicle specs, mapped onto CasADi SX.

Expressions are parsed with :mod:`ast` (parsing only; nothing is ever ``eval``-ed) and every node
is checked against a whitelist: numbers, names from the spec's symbol table, ``+ - * / ** @``,
unary minus, calls to the functions in :data:`FUNCTIONS`, list literals (stacked into a column),
and integer indexing / slicing of vectors. Anything else (attributes, lambdas, comprehensions,
keyword arguments, strings, comparisons, ...) is refused with a message naming the construct.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Callable, Mapping
from typing import Any

import casadi as ca


class ExprError(ValueError):
    """An expression is not in the language; the message names the offending part."""


# ---------------------------------------------------------------------------------------------
# Helper functions a vehicle author needs. Quaternions are scalar first, q = [qw, qx, qy, qz],
# Hamilton product, q_{B/I} rotates body vectors into the inertial frame: v_I = dcm(q) v_B.
# ---------------------------------------------------------------------------------------------


def _vec(x: Any, n: int, name: str) -> Any:
    x = ca.SX(x) if not isinstance(x, (ca.SX, ca.MX)) else x
    if x.shape not in ((n, 1), (1, n)):
        raise ExprError(f"{name}() expects a vector of length {n}, got shape {x.shape}")
    return x if x.shape == (n, 1) else x.T


def skew(v: Any) -> Any:
    """[v×]: the 3×3 matrix with skew(v) @ w = v × w."""
    v = _vec(v, 3, "skew")
    return ca.vertcat(
        ca.horzcat(0, -v[2], v[1]),
        ca.horzcat(v[2], 0, -v[0]),
        ca.horzcat(-v[1], v[0], 0),
    )


def omega_matrix(w: Any) -> Any:
    """Ω(ω) with q̇ = ½ Ω(ω) q = ½ q ⊗ [0, ω] for body rates ω (scalar-first quaternion)."""
    w = _vec(w, 3, "omega")
    return ca.vertcat(
        ca.horzcat(0, -w[0], -w[1], -w[2]),
        ca.horzcat(w[0], 0, w[2], -w[1]),
        ca.horzcat(w[1], -w[2], 0, w[0]),
        ca.horzcat(w[2], w[1], -w[0], 0),
    )


def dcm(q: Any) -> Any:
    """C_{I/B}(q): direction cosine matrix taking body-frame vectors to the inertial frame."""
    q = _vec(q, 4, "dcm")
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y**2 + z**2), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), 1 - 2 * (x**2 + z**2), 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x**2 + y**2)),
    )


def cross(a: Any, b: Any) -> Any:
    """a × b for 3-vectors."""
    return ca.cross(_vec(a, 3, "cross"), _vec(b, 3, "cross"))


def _pos(x: Any) -> Any:
    """The unit ramp (x)^+ = max(0, x)."""
    return ca.fmax(x, 0)


def _diag(v: Any) -> Any:
    return ca.diag(v)


def _sum(v: Any) -> Any:
    return ca.sum1(v)


def _norm_2(v: Any) -> Any:
    return ca.norm_2(v)


def _sum_sq(v: Any) -> Any:
    """‖v‖² = Σ v_i² (a quadratic cost term: sum_sq(u))."""
    return ca.sumsqr(v)


FUNCTIONS: dict[str, tuple[Callable[..., Any], int | tuple[int, int]]] = {
    # name: (implementation, number of arguments or (min, max))
    "sqrt": (ca.sqrt, 1),
    "exp": (ca.exp, 1),
    "log": (ca.log, 1),
    "abs": (ca.fabs, 1),
    "sin": (ca.sin, 1),
    "cos": (ca.cos, 1),
    "tan": (ca.tan, 1),
    "asin": (ca.asin, 1),
    "acos": (ca.acos, 1),
    "atan": (ca.atan, 1),
    "atan2": (ca.atan2, 2),
    "tanh": (ca.tanh, 1),
    "fmin": (ca.fmin, 2),
    "fmax": (ca.fmax, 2),
    "pos": (_pos, 1),
    "norm_2": (_norm_2, 1),
    "dot": (ca.dot, 2),
    "cross": (cross, 2),
    "skew": (skew, 1),
    "omega": (omega_matrix, 1),
    "dcm": (dcm, 1),
    "diag": (_diag, 1),
    "inv": (ca.inv, 1),
    "transpose": (ca.transpose, 1),
    "sum": (_sum, 1),
    "sum_sq": (_sum_sq, 1),
    "vertcat": (ca.vertcat, (1, 64)),
    "deg2rad": (lambda x: x * (ca.pi / 180), 1),
    "rad2deg": (lambda x: x * (180 / ca.pi), 1),
}

_BINOPS: dict[type, Callable[[Any, Any], Any]] = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
    ast.MatMult: lambda a, b: ca.mtimes(a, b),
}

_CONSTANTS = {"pi": ca.pi}


def _describe(node: ast.AST) -> str:
    return {
        ast.Attribute: "attribute access",
        ast.Lambda: "lambda",
        ast.Compare: "comparison",
        ast.BoolOp: "boolean operator",
        ast.IfExp: "conditional expression",
        ast.ListComp: "comprehension",
        ast.GeneratorExp: "comprehension",
        ast.Dict: "dict",
        ast.Starred: "star-argument",
        ast.JoinedStr: "f-string",
        ast.NamedExpr: "walrus",
    }.get(type(node), type(node).__name__)


class _Builder:
    def __init__(self, symbols: Mapping[str, Any], source: str):
        self.symbols = symbols
        self.source = source

    def fail(self, node: ast.AST, message: str) -> ExprError:
        col = getattr(node, "col_offset", None)
        where = f" (at column {col + 1})" if col is not None else ""
        return ExprError(f"{message}{where} in expression {self.source!r}")

    def build(self, node: ast.AST) -> Any:
        """The CasADi value of ``node``, by the builder of its node type (else not allowed)."""
        for types, method in _BUILDERS:
            if isinstance(node, types):
                return method(self, node)
        raise self.fail(node, f"{_describe(node)} is not allowed")

    def expression(self, node: ast.Expression) -> Any:
        """A whole parsed expression: its body."""
        return self.build(node.body)

    def constant(self, node: ast.Constant) -> Any:
        """A literal: only numbers (not booleans), as floats."""
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            raise self.fail(node, f"only numbers are allowed as literals, got {node.value!r}")
        return float(node.value)

    def name(self, node: ast.Name) -> Any:
        """A symbol, else a constant; a function's bare name or an unknown name is an error."""
        if node.id in self.symbols:
            return self.symbols[node.id]
        if node.id in _CONSTANTS:
            return _CONSTANTS[node.id]
        if node.id in FUNCTIONS:
            raise self.fail(node, f"function {node.id!r} used without calling it")
        known = sorted(set(self.symbols) | set(_CONSTANTS))
        raise self.fail(node, f"unknown name {node.id!r}; known names: {', '.join(known)}")

    def binop(self, node: ast.BinOp) -> Any:
        """An allowed binary operator applied to its built operands."""
        op = _BINOPS.get(type(node.op))
        if op is None:
            raise self.fail(node, f"operator {type(node.op).__name__} is not allowed")
        left, right = self.build(node.left), self.build(node.right)
        try:
            return op(left, right)
        except (RuntimeError, NotImplementedError, TypeError):
            raise self.fail(node, _misfit(node.op, left, right)) from None

    def unaryop(self, node: ast.UnaryOp) -> Any:
        """Unary minus or plus."""
        if isinstance(node.op, ast.USub):
            return -self.build(node.operand)
        if isinstance(node.op, ast.UAdd):
            return self.build(node.operand)
        raise self.fail(node, f"unary operator {type(node.op).__name__} is not allowed")

    def sequence(self, node: ast.List | ast.Tuple) -> Any:
        """A non-empty list or tuple, as a column vector of its built elements; a list of list
        literals, ``[[a, b], [c, d]]``, as the matrix with those rows (the rows of a table
        parameter read the same way). Stacking the rows into one vector instead would turn a
        mass matrix written that way into a 4-vector that ``inv`` or ``@`` then refuses far
        from its cause; a ragged or mixed nesting is refused here."""
        if not node.elts:
            raise self.fail(node, "empty list")
        rows = [isinstance(e, (ast.List, ast.Tuple)) for e in node.elts]
        if not any(rows):
            return ca.vertcat(*[self.build(e) for e in node.elts])
        if not all(rows):
            raise self.fail(node, "a list mixes list literals (matrix rows) with other elements")
        built = [[self.build(e) for e in row.elts] for row in node.elts]  # type: ignore[attr-defined]
        width = len(built[0])
        for i, row in enumerate(built):
            if len(row) != width:
                raise self.fail(
                    node, f"matrix rows of unequal length: row 0 has {width} elements, row {i} has {len(row)}"
                )
            for j, entry in enumerate(row):
                if getattr(entry, "shape", (1, 1)) != (1, 1):  # a number literal has no shape
                    raise self.fail(node, f"matrix entry ({i}, {j}) is {_shape_text(entry)}, expected a scalar")
        return ca.vertcat(*[ca.horzcat(*row) for row in built])

    def call(self, node: ast.Call) -> Any:
        if not isinstance(node.func, ast.Name):
            raise self.fail(node, f"only calls of named functions are allowed, got {_describe(node.func)}")
        name = node.func.id
        if name not in FUNCTIONS:
            raise self.fail(node, f"unknown function {name!r}; allowed: {', '.join(sorted(FUNCTIONS))}")
        if node.keywords:
            raise self.fail(node, f"keyword arguments are not allowed in {name}()")
        fn, arity = FUNCTIONS[name]
        lo, hi = (arity, arity) if isinstance(arity, int) else arity
        if not lo <= len(node.args) <= hi:
            want = str(lo) if lo == hi else f"{lo} to {hi}"
            raise self.fail(node, f"{name}() takes {want} argument(s), got {len(node.args)}")
        args = [self.build(a) for a in node.args]
        try:
            return fn(*args)
        except ExprError as exc:
            raise self.fail(node, str(exc)) from None
        except (RuntimeError, NotImplementedError, TypeError) as exc:
            shapes = ", ".join(_shape_text(a) for a in args)
            raise self.fail(node, f"{name}() cannot take arguments of shape {shapes}: {_first_line(exc)}") from None

    def _index(self, node: ast.AST) -> int | None:
        if node is None:
            return None
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            inner = self._index(node.operand)
            return None if inner is None else -inner
        if isinstance(node, ast.Constant) and isinstance(node.value, int) and not isinstance(node.value, bool):
            return node.value
        raise self.fail(node, "indices must be integer literals")

    def subscript(self, node: ast.Subscript) -> Any:
        base = self.build(node.value)
        if not hasattr(base, "shape"):
            raise self.fail(node, "only vectors can be indexed")
        n = base.shape[0] if base.shape[1] == 1 else base.numel()
        sl = node.slice
        if isinstance(sl, ast.Slice):
            if sl.step is not None:
                raise self.fail(node, "slice steps are not allowed")
            lo = self._index(sl.lower) if sl.lower is not None else None
            hi = self._index(sl.upper) if sl.upper is not None else None
            rng = range(n)[slice(lo, hi)]
            if len(rng) == 0:
                raise self.fail(node, f"slice selects nothing from a vector of length {n}")
            return base[rng.start : rng.stop]
        i = self._index(sl)
        if not -n <= i < n:
            raise self.fail(node, f"index {i} out of range for a vector of length {n}")
        return base[i % n]


# node type → builder, tried in order by isinstance (the order of the former if-chain)
_BUILDERS: tuple[tuple[type | tuple[type, ...], Callable[[_Builder, Any], Any]], ...] = (
    (ast.Expression, _Builder.expression),
    (ast.Constant, _Builder.constant),
    (ast.Name, _Builder.name),
    (ast.BinOp, _Builder.binop),
    (ast.UnaryOp, _Builder.unaryop),
    (ast.Call, _Builder.call),
    ((ast.List, ast.Tuple), _Builder.sequence),
    (ast.Subscript, _Builder.subscript),
)


_OP_TEXT = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**", ast.MatMult: "@"}
# CasADi prefixes its messages with the C++ source location (".../casadi/core/x.hpp:1416: ")
_CASADI_LOCATION = re.compile(r"^.*?\.[hc]pp:\d+:\s*")


def _shape_text(v: Any) -> str:
    """``2x1`` of a CasADi matrix, ``scalar`` of a number."""
    shape = getattr(v, "shape", None)
    return f"{shape[0]}x{shape[1]}" if shape is not None else "scalar"


def _misfit(op: ast.operator, left: Any, right: Any) -> str:
    """The operands' shapes and what the operator needs of them (no CasADi internals)."""
    sym = _OP_TEXT.get(type(op), type(op).__name__)
    need = (
        "the left's columns to equal the right's rows"
        if isinstance(op, ast.MatMult)
        else "equal shapes, or one of them a scalar"
    )
    return f"operands do not fit: {_shape_text(left)} {sym} {_shape_text(right)} (expected {need})"


def _first_line(exc: BaseException) -> str:
    """CasADi's message without its C++ source location."""
    text = str(exc).strip().splitlines()
    return _CASADI_LOCATION.sub("", text[-1]) if text else type(exc).__name__


def parse_expression(source: Any, symbols: Mapping[str, Any]) -> Any:
    """Parse ``source`` (a string or a number) into a CasADi expression over ``symbols``.

    Raises :class:`ExprError` naming the offending construct; never evaluates Python code.
    """
    if isinstance(source, bool):
        raise ExprError(f"expected an expression, got the boolean {source}")
    if isinstance(source, (int, float)):
        try:
            return ca.SX(float(source))
        except OverflowError:  # an integer beyond the float range (YAML reads 10**400 exactly)
            raise ExprError(f"number out of range: an integer of {len(str(source))} digits") from None
    if isinstance(source, list):
        return ca.vertcat(*[parse_expression(s, symbols) for s in source])
    if not isinstance(source, str):
        raise ExprError(f"expected an expression string, got {type(source).__name__}")
    if len(source) > 2000:
        raise ExprError(f"expression is too long ({len(source)} characters, at most 2000)")
    try:
        tree = ast.parse(source.strip(), mode="eval")
    except SyntaxError as exc:
        raise ExprError(f"syntax error at column {exc.offset}: {exc.msg} in expression {source!r}") from None
    try:
        out = _Builder(symbols, source).build(tree)
    except (ArithmeticError, RecursionError) as exc:
        # constants are folded in Python floats: 1/0, 10**400, exp(1000) fail there, not in CasADi
        raise ExprError(
            f"cannot evaluate {source!r}: {_first_line(exc) or type(exc).__name__} ({type(exc).__name__})"
        ) from None
    return ca.SX(out) if isinstance(out, float) else out
