"""Matrix literals in the model language: ``[[a, b], [c, d]]`` is the matrix with those rows."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from gps_casadi.spec.expr import ExprError, parse_expression

SYMS = {"a": ca.SX.sym("a"), "b": ca.SX.sym("b")}


def _value(expr: object, a: float, b: float) -> np.ndarray:
    """``expr`` evaluated at the symbols' values."""
    return np.asarray(ca.Function("f", [SYMS["a"], SYMS["b"]], [expr])(a, b))


def test_nested_list_is_a_matrix_of_rows() -> None:
    M = parse_expression("[[a, 2], [3 * b, a + b]]", SYMS)
    assert M.shape == (2, 2)
    np.testing.assert_array_equal(_value(M, a=1.0, b=5.0), [[1.0, 2.0], [15.0, 6.0]])


def test_matrix_literal_inverts_and_multiplies() -> None:
    """The acrobot's form: inv(M(q)) @ rhs, equal to numpy's solve of the same numbers."""
    expr = parse_expression("inv([[2 + cos(a), 1], [1, 3]]) @ [b, 1]", SYMS)
    M = np.array([[2 + np.cos(0.4), 1.0], [1.0, 3.0]])
    np.testing.assert_allclose(_value(expr, a=0.4, b=-2.0).ravel(), np.linalg.solve(M, [-2.0, 1.0]), rtol=1e-14)


def test_flat_list_stays_a_column() -> None:
    assert parse_expression("[a, b, 1]", SYMS).shape == (3, 1)
    assert parse_expression("[[a, b, 1]]", SYMS).shape == (1, 3)


@pytest.mark.parametrize(
    "source, message",
    [
        ("[[a, b], [1]]", "matrix rows of unequal length: row 0 has 2 elements, row 1 has 1"),
        ("[[a, b], b]", "mixes list literals (matrix rows) with other elements"),
        ("[[[a, b]], [1]]", "matrix entry (0, 0) is 2x1, expected a scalar"),
    ],
)
def test_malformed_matrix_is_refused(source: str, message: str) -> None:
    with pytest.raises(ExprError, match=r"\(at column 1\) in expression") as exc:
        parse_expression(source, SYMS)
    assert message in str(exc.value)
