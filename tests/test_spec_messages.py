"""One-line messages for the mistakes of a new user's first model (issue 26, item 5): a waypoint
guess with a free final time, a cone that is not one, a ``for_each`` issue said once, a parameter
override written ``{value, unit}``, a dimension mismatch without CasADi's internals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gps_casadi.errors import InputError, SpecError
from gps_casadi.scp.initial import GuessFile
from gps_casadi.spec.problem import load_problem

REPO = Path(__file__).resolve().parents[1]
QUAD = (REPO / "models" / "quadrotor.yaml").read_text()
QUAD_PROBLEM = (
    (REPO / "problems" / "quadrotor_quick.yaml").read_text().replace("../models/quadrotor.yaml", "quadrotor.yaml")
)


def _quadrotor(tmp_path: Path, model: str = QUAD, problem: str = QUAD_PROBLEM):
    (tmp_path / "quadrotor.yaml").write_text(model)
    (tmp_path / "p.yaml").write_text(problem)
    return load_problem(tmp_path / "p.yaml")


def _issues(tmp_path: Path, model: str = QUAD, problem: str = QUAD_PROBLEM) -> list[str]:
    with pytest.raises(SpecError) as exc:
        _quadrotor(tmp_path, model, problem)
    return [str(i) for i in exc.value.issues]


# --- waypoints with a free final time --------------------------------------------------------


def test_waypoints_with_a_free_final_time_are_seconds_spanning_the_guess(tmp_path):
    """rover_mintime_quick: t_f ∈ [2, 30], guess 10. Waypoints to t = 14 s make a 14 s guess
    whose node k is at t_k = 14 k / (K − 1); waypoints within the guess keep its 10 s."""
    p = load_problem(REPO / "problems" / "rover_mintime_quick.yaml")
    x0 = p.sets["train"].states[0]
    long = tmp_path / "long.csv"
    long.write_text("t,px,py\n0,0,0\n7,4,3\n14,8,0\n")
    g = GuessFile(p, long)
    assert g.guess_t_f(x0) == 14.0
    X, _ = g.guess(x0)
    t = np.linspace(0, 14, p.K)
    np.testing.assert_allclose(X[1:, 1], np.interp(t, [0, 7, 14], [0, 3, 0])[1:])
    short = tmp_path / "short.csv"
    short.write_text("t,py\n0,0\n5,2\n")
    g = GuessFile(p, short)
    assert g.guess_t_f(x0) == p.t_f == 10.0
    X, _ = g.guess(x0)
    np.testing.assert_allclose(X[1:, 1], np.interp(np.linspace(0, 10, p.K), [0, 5], [0, 2])[1:])


def test_waypoint_beyond_the_final_time_bound_is_refused(tmp_path):
    p = load_problem(REPO / "problems" / "rover_mintime_quick.yaml")
    f = tmp_path / "w.csv"
    f.write_text("t,px\n0,0\n# a comment\n20,4\n31,8\n40,9\n")
    with pytest.raises(InputError) as exc:
        GuessFile(p, f)
    text = str(exc.value)
    assert "\n" not in text
    assert text.startswith(f"{f}:5: waypoint at t = 31 s lies beyond t_f.max = 30 s")
    assert "rover_mintime_quick.yaml" in text and "t is in seconds" in text


# --- soc that is not a cone -----------------------------------------------------------------


def test_soc_written_as_an_expression_suggests_nonconvex(tmp_path):
    model = QUAD.replace("thrust_min: {kind: nonconvex,", "thrust_min: {kind: soc,")
    (issue,) = _issues(tmp_path, model)
    assert ":34: constraints.thrust_min.kind: constraint 'thrust_min' is declared soc" in issue
    assert "takes norm and bound" in issue and "is kind nonconvex" in issue


def test_soc_with_a_nonaffine_norm_suggests_the_nonconvex_expression(tmp_path):
    model = QUAD.replace("thrust_max: {kind: soc, norm: a,", 'thrust_max: {kind: soc, norm: "a_min - norm_2(a)",')
    (issue,) = _issues(tmp_path, model)
    assert "constraints.thrust_max.norm: constraint 'thrust_max' is declared soc but its norm is not affine" in issue
    assert "declare it nonconvex, expr: 'norm_2(a_min - norm_2(a)) - (a_max)'" in issue


# --- for_each: one message per issue --------------------------------------------------------


def test_for_each_issue_is_reported_once_not_per_row(tmp_path):
    """The same mistake in a two-row table is one issue naming the rows, with the entry's name
    (not keep_out[0], keep_out[1])."""
    model = QUAD.replace("    kind: nonconvex\n    for_each: obstacles", "    kind: linear\n    for_each: obstacles")
    (issue,) = _issues(tmp_path, model)
    assert "constraints.keep_out.expr: constraint 'keep_out' is declared linear but is not affine" in issue
    assert issue.endswith("(every row of obstacles)")


def test_for_each_issue_of_one_row_keeps_its_row(tmp_path):
    """An issue raised by one row only is still that row's (its name ``bowl[1]``); one raised by
    every row is said once."""
    model = QUAD.replace(
        "  obstacles:\n",
        "  gains: {value: [[1.0], [0.0]], unit: '-'}\n  obstacles:\n",
        1,
    ).replace(
        "constraints:\n",
        'constraints:\n  bowl: {kind: nonconvex, for_each: gains, expr: "row[0] * rx**2 - 100"}\n'
        '  shape: {kind: nonconvex, for_each: gains, expr: "r[0:2] - [row[0], 1, 2]"}\n',
        1,
    )
    issues = _issues(tmp_path, model)
    assert len(issues) == 2, issues
    assert "constraints.bowl.expr: constraint 'bowl[1]' does not depend on any state or input" in issues[0]
    assert "rows of gains" not in issues[0]
    assert issues[1].endswith("(every row of gains)") and "constraints.shape" in issues[1]


# --- a parameter override written {value, unit} ---------------------------------------------


def test_override_with_value_and_the_models_unit_is_the_value(tmp_path):
    problem = QUAD_PROBLEM.replace(
        "model: quadrotor.yaml\n", "model: quadrotor.yaml\nparameters:\n  a_max: {value: 12.0, unit: m/s^2}\n"
    )
    assert _quadrotor(tmp_path, problem=problem).model.params["a_max"] == 12.0


def test_override_in_another_unit_is_explained(tmp_path):
    problem = QUAD_PROBLEM.replace(
        "model: quadrotor.yaml\n", "model: quadrotor.yaml\nparameters:\n  a_max: {value: 40.0, unit: ft/s^2}\n"
    )
    (issue,) = _issues(tmp_path, problem=problem)
    assert issue.endswith(
        ": parameters.a_max: the model gives 'a_max' in 'm/s^2', this override in 'ft/s^2': an override is "
        "not converted, write the value in m/s^2"
    )
    assert issue.startswith(str(tmp_path / "p.yaml") + ":")


def test_override_with_other_keys_is_explained(tmp_path):
    problem = QUAD_PROBLEM.replace(
        "model: quadrotor.yaml\n", "model: quadrotor.yaml\nparameters:\n  a_max: {val: 12.0}\n"
    )
    (issue,) = _issues(tmp_path, problem=problem)
    assert "parameters.a_max: an override is the bare value in the model's unit (m/s^2) or {value, unit}" in issue


# --- dimension mismatch ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "expr, words",
    [
        ("row[2] - norm_2(r[0:2] - row[0:3])", "operands do not fit: 2x1 - 3x1 (expected equal shapes"),
        ("row[2] - norm_2(r[0:2] @ row[0:3])", "operands do not fit: 2x1 @ 3x1 (expected the left's columns"),
        ("row[2] - dot(r[0:2], row[0:3])", "dot() cannot take arguments of shape 2x1, 3x1"),
    ],
)
def test_dimension_mismatch_names_the_key_and_shapes_without_casadi_internals(tmp_path, expr, words):
    model = QUAD.replace('expr: "row[2] - norm_2(r[0:2] - row[0:2])"', f'expr: "{expr}"')
    assert model != QUAD
    (issue,) = _issues(tmp_path, model)
    assert "constraints.keep_out.expr: " + words in issue
    assert "casadi" not in issue.lower() and ".hpp" not in issue and "\n" not in issue


def test_for_each_issue_of_some_rows_says_how_many(tmp_path):
    model = QUAD.replace(
        "  obstacles:\n", "  gains: {value: [[1.0], [0.0], [0.0]], unit: '-'}\n  obstacles:\n", 1
    ).replace(
        "constraints:\n", 'constraints:\n  bowl: {kind: nonconvex, for_each: gains, expr: "row[0] * rx**2 - 100"}\n', 1
    )
    (issue,) = _issues(tmp_path, model)
    assert issue.endswith(
        "constraints.bowl.expr: constraint 'bowl' does not depend on any state or input (2 of the 3 rows of gains)"
    )
