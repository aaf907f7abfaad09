"""Bad specs are refused with a typed SpecError whose message cites ``file:line``, the key and
what was expected versus what was found; several issues are reported in one pass; the CLI prints
them as ``error: ...`` with exit code 2 and no traceback; expressions are never executed."""

from __future__ import annotations

import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from gps_casadi.cli.main import main as cli_main
from gps_casadi.errors import SpecError
from gps_casadi.spec.model import load_model
from gps_casadi.spec.problem import load_problem

REPO = Path(__file__).resolve().parents[1]
MODEL_TEXT = (REPO / "models" / "rocket6dof.yaml").read_text()
PROBLEM_TEXT = (REPO / "problems" / "rocket.yaml").read_text()  # one file, no extends: edited in place
MODEL_LINE = "model: ../models/rocket6dof.yaml"


def _replace_once(text: str, old: str | re.Pattern, new: str) -> str:
    """Replace ``old`` (text or a compiled regex) by ``new``; it must occur exactly once."""
    if isinstance(old, re.Pattern):
        n = len(old.findall(text))
        assert n == 1, f"test setup: {old.pattern!r} matches {n} times in the source spec"
        return old.sub(new, text)
    n = text.count(old)
    assert n == 1, f"test setup: {old!r} occurs {n} times in the source spec"
    return text.replace(old, new)


def line_of(text: str, needle: str) -> int:
    """1-based number of the only line of ``text`` containing ``needle``."""
    hits = [i + 1 for i, line in enumerate(text.splitlines()) if needle in line]
    assert len(hits) == 1, f"test setup: {needle!r} is on lines {hits}"
    return hits[0]


@dataclass
class Specs:
    """A copied model + problem pair in a temporary folder."""

    folder: Path
    problem_text: str
    model_text: str
    problem: Path = field(init=False)
    model: Path = field(init=False)

    def __post_init__(self) -> None:
        self.problem = self.folder / "problem.yaml"
        self.model = self.folder / "rocket6dof.yaml"
        self.problem.write_text(self.problem_text)
        self.model.write_text(self.model_text)


def write_specs(folder: Path, problem_edits=(), model_edits=(), append: str = "") -> Specs:
    folder.mkdir(parents=True, exist_ok=True)
    ptext = _replace_once(PROBLEM_TEXT, MODEL_LINE, "model: rocket6dof.yaml")
    for old, new in problem_edits:
        ptext = _replace_once(ptext, old, new)
    mtext = MODEL_TEXT
    for old, new in model_edits:
        mtext = _replace_once(mtext, old, new)
    return Specs(folder, ptext + append, mtext)


def assert_issue(exc: SpecError, file: Path | str, line: int, *fragments: str) -> str:
    """One issue of ``exc`` is at ``file:line`` and contains every fragment; returns its text."""
    where = f"{file}:{line}:"
    msg = str(exc)
    candidates = [str(i) for i in exc.issues if str(i).startswith(where)]
    assert candidates, f"no issue at {where}\n--- message ---\n{msg}"
    for text in candidates:
        if all(f in text for f in fragments):
            # the exception message (what the CLI prints) carries the same text
            assert text in msg
            return text
    raise AssertionError(f"no issue at {where} contains all of {fragments}\n--- message ---\n{msg}")


# ---------------------------------------------------------------------------------------------
# The clean copies load (so every failure below is caused by its one edit)
# ---------------------------------------------------------------------------------------------


def test_bundled_problems_load(quick_problem, rocket_problem) -> None:
    for p in (quick_problem, rocket_problem):
        assert (p.K, p.t_f) == (31, 5.0) and p.substeps == rocket_problem.substeps
        assert p.model.name == "rocket6dof" and p.model.nx == 14 and p.model.nu == 3
        assert p.cost_terminal[0] == -1.0 and not p.cost_terminal[1:].any()
        np.testing.assert_array_equal(np.isnan(p.final_state_target()), [True] + [False] * 13)
    assert {k: v.states.shape[0] for k, v in rocket_problem.sets.items()} == {
        "train": 729 + 729,  # the grid and as many uniform draws (record 0043)
        "validation": 36,
        "test": 100,
    }
    assert {k: v.states.shape[0] for k, v in quick_problem.sets.items()} == {
        "train": 8,
        "gps_train": 729,
        "validation": 4,
        "test": 4,
    }


def test_clean_copy_loads(tmp_path: Path) -> None:
    s = write_specs(tmp_path)
    p = load_problem(s.problem)
    assert p.K == 31 and p.model.nx == 14 and p.model.nu == 3


# ---------------------------------------------------------------------------------------------
# One bad edit per case: (id, where the error is: "problem" | "model", problem edits,
# model edits, needle locating the expected line, fragments the message must contain)
# ---------------------------------------------------------------------------------------------

HORIZON_BLOCK = re.compile(r"^horizon:\n(?:[ ]+.*\n)+", re.MULTILINE)  # the key and its indented lines
MASS_MIN = "mass_min:    {kind: linear, expr: m_dry - m, where: all}"

CASES = [
    # The problem-level "missing key" is reported at the top-level mapping, which starts on the
    # first key (`model:`).
    (
        "missing_horizon",
        "problem",
        [(HORIZON_BLOCK, "")],
        [],
        "model: rocket6dof.yaml",
        ["missing required key 'horizon'"],
    ),
    ("K_not_integer", "problem", [("K: 31 ", "K: 1.5")], [], "K: 1.5", ["horizon.K: must be an integer >= 2, got 1.5"]),
    ("K_too_small", "problem", [("K: 31 ", "K: 1  ")], [], "K: 1 ", ["horizon.K: must be an integer >= 2, got 1"]),
    (
        "unknown_ptr_key",
        "problem",
        [("  guess_input:", "  w_trr: 1.0\n  guess_input:")],
        [],
        "w_trr:",
        ["ptr.w_trr", "unknown key 'w_trr'", "allowed keys: w_nu, w_tr, eps_nu, eps_tr, max_iterations"],
    ),
    (
        "unknown_top_key",
        "problem",
        [("\nhorizon:", "\nhorizn: {t_f: 5.0}\nhorizon:")],
        [],
        "horizn:",
        ["horizn: unknown key 'horizn'", "allowed keys: model, parameters, horizon, boundary, cost"],
    ),
    (
        "negative_w_nu",
        "problem",
        [("  guess_input:", "  w_nu: -1.0e4\n  guess_input:")],
        [],
        "w_nu: -1.0e4",
        ["ptr.w_nu", "must be a number > 0, got -10000.0"],
    ),
    # t_f indented deeper than K: the parser notices at K's line
    (
        "malformed_indentation",
        "problem",
        [("  t_f: 5.0", "    t_f: 5.0")],
        [],
        "K: 31",
        ["malformed YAML", "expected <block end>, but found"],
    ),
    (
        "malformed_unclosed_flow",
        "problem",
        [("parameters: {}", "parameters: {T_max: 6.0")],
        [],
        "horizon:",
        ["malformed YAML"],
    ),
    (
        "duplicate_key",
        "problem",
        [("  K: 31 ", "  K: 41\n  K: 31 ")],
        [],
        "K: 31",
        ["horizon.K", "duplicate key (first defined on line {line:K: 41})"],
    ),
    (
        "string_for_number",
        "problem",
        [("t_f: 5.0", "t_f: five")],
        [],
        "t_f: five",
        [
            "horizon.t_f",
            "must be a number > 0 (a fixed final time) or a mapping {min, max, guess} (a free one), got 'five'",
        ],
    ),
    (
        "bool_for_integer",
        "problem",
        [("  guess_input:", "  max_iterations: yes\n  guess_input:")],
        [],
        "max_iterations: yes",
        ["ptr.max_iterations", "must be an integer >= 1, got True"],
    ),
    (
        "stop_not_in_choices",
        "problem",
        [("  guess_input:", "  stop: sometimes\n  guess_input:")],
        [],
        "stop: sometimes",
        ["ptr.stop", "must be one of paper, optimal, got 'sometimes'"],
    ),
    (
        "dynamics_wrong_length",
        "model",
        [],
        [("  r: v\n", "  r: T[0]\n")],
        "r: T[0]",
        ["dynamics.r", "must have length 3", "got shape 1x1"],
    ),
    (
        "dynamics_missing_group",
        "model",
        [],
        [("  r: v\n", "")],
        "dynamics:",
        ["dynamics", "missing the derivative of state group 'r'"],
    ),
    (
        "unknown_function",
        "model",
        [],
        [("  r: v\n", "  r: foo(T)\n")],
        "r: foo(T)",
        ["dynamics.r", "unknown function 'foo'", "allowed: abs, acos", "'foo(T)'"],
    ),
    (
        "unknown_name",
        "model",
        [],
        [("  r: v\n", "  r: vel\n")],
        "r: vel",
        ["dynamics.r", "unknown name 'vel'", "known names: J_B, T"],
    ),
    (
        "attribute_access",
        "model",
        [],
        [("  r: v\n", "  r: T.__class__\n")],
        "r: T.__class__",
        ["dynamics.r", "attribute access is not allowed", "'T.__class__'"],
    ),
    (
        "lambda",
        "model",
        [],
        [("  r: v\n", '  r: "lambda z: v"\n')],
        'r: "lambda z: v"',
        ["dynamics.r", "lambda is not allowed"],
    ),
    (
        "called_lambda",
        "model",
        [],
        [("  r: v\n", '  r: "(lambda: v)()"\n')],
        'r: "(lambda: v)()"',
        ["dynamics.r", "only calls of named functions are allowed, got lambda"],
    ),
    (
        "string_literal",
        "model",
        [],
        [("  r: v\n", "  r: \"'abc'\"\n")],
        "r: \"'abc'\"",
        ["dynamics.r", "only numbers are allowed as literals, got 'abc'"],
    ),
    (
        "soc_norm_not_affine",
        "model",
        [],
        [("omega_max:   {kind: soc, norm: w,", 'omega_max:   {kind: soc, norm: "r * r",')],
        'norm: "r * r"',
        ["constraints.omega_max.norm", "declared soc but its norm is not affine", "depends nonlinearly on rx, ry, rz"],
    ),
    (
        "linear_not_affine",
        "model",
        [],
        [("expr: m_dry - m, where: all}", "expr: m*m - 1, where: all}")],
        "mass_min:",
        ["constraints.mass_min.expr", "declared linear but is not affine", "nonlinearly on m", "declare it nonconvex"],
    ),
    (
        "missing_kind",
        "model",
        [],
        [(MASS_MIN, "mass_min:    {expr: m_dry - m, where: all}")],
        "mass_min:",
        ["constraints.mass_min.kind", "must be one of linear, soc, nonconvex, got None"],
    ),
    (
        "kind_not_in_list",
        "model",
        [],
        [(MASS_MIN, "mass_min:    {kind: convex, expr: m_dry - m}")],
        "mass_min:",
        ["constraints.mass_min.kind", "must be one of linear, soc, nonconvex, got 'convex'"],
    ),
    (
        "bad_where",
        "model",
        [],
        [(MASS_MIN, "mass_min:    {kind: linear, expr: m_dry - m, where: everywhere}")],
        "mass_min:",
        [
            "constraints.mass_min.where",
            "must be one of all, all_but_last, all_but_first, first, last",
            "got 'everywhere'",
        ],
    ),
    (
        "unknown_constraint_key",
        "model",
        [],
        [(MASS_MIN, "mass_min:    {kind: linear, expr: m_dry - m, bound: 1}")],
        "mass_min:",
        ["constraints.mass_min.bound", "unknown key 'bound'; allowed keys: kind, expr, where"],
    ),
    (
        "quaternion_wrong_size",
        "model",
        [],
        [
            (
                "w: {size: 3, names: [wx, wy, wz], unit: rad/U_T}",
                "w: {size: 3, names: [wx, wy, wz], unit: rad/U_T, quaternion: true}",
            )
        ],
        "rad/U_T, quaternion: true}",
        ["states.w.quaternion", "a quaternion group must have size 4, got 3"],
    ),
    (
        "group_names_wrong_length",
        "model",
        [],
        [("r: {size: 3, names: [rx, ry, rz]", "r: {size: 3, names: [rx, ry]")],
        "names: [rx, ry]",
        ["states.r.names", "must have length size = 3, got 2"],
    ),
    (
        "parameter_not_numeric",
        "model",
        [],
        [("m_dry:      {value: 1.0,", "m_dry:      {value: one,")],
        "value: one",
        [
            "parameters.m_dry.value",
            "must be a number, a list of numbers or a table (a list of equally long lists of numbers), got 'one'",
        ],
    ),
    (
        "cost_not_affine",
        "problem",
        [("terminal: -m ", "terminal: -m*m")],
        [],
        "terminal: -m*m",
        ["cost.terminal", "quadratic but not convex", "along m"],
    ),
    (
        "cost_unknown_key",
        "problem",
        [("terminal: -m ", "terminl: -m ")],
        [],
        "terminl:",
        ["cost.terminl", "unknown key 'terminl'; allowed keys: terminal, running"],
    ),
    (
        "final_unknown_state",
        "problem",
        [("    rx: 0.0 ", "    rxx: 0.0")],
        [],
        "rxx:",
        ["boundary.final.rxx", "unknown state 'rxx'; states: m, rx, ry, rz"],
    ),
    (
        "final_group_wrong_length",
        "problem",
        [("    rx: 0.0 ", "    r: [0.0, 0.0]")],
        [],
        "r: [0.0, 0.0]",
        ["boundary.final.r", "must be a list of length 3, got [0.0, 0.0]"],
    ),
    (
        "final_not_number",
        "problem",
        [("    ry: 0.0", "    ry: zero")],
        [],
        "ry: zero",
        ["boundary.final.ry", "must be a number, got 'zero'"],
    ),
    (
        "override_unknown_parameter",
        "problem",
        [("parameters: {}", "parameters: {T_maxx: 6.0}")],
        [],
        "parameters: {",
        ["parameters.T_maxx", "unknown parameter 'T_maxx'; the model defines: alpha_mdot"],
    ),
    (
        "override_wrong_shape",
        "problem",
        [("parameters: {}", "parameters: {g_I: [0.0, -1.0]}")],
        [],
        "parameters: {",
        ["parameters.g_I", "override", "must have shape (3,), got shape (2,)"],
    ),
    (
        "override_not_numeric",
        "problem",
        [("parameters: {}", "parameters: {T_max: big}")],
        [],
        "parameters: {",
        ["parameters.T_max", "override", "must have shape (), got not numeric"],
    ),
    (
        "model_not_found",
        "problem",
        [("model: rocket6dof.yaml", "model: missing_model.yaml")],
        [],
        "model: missing_model.yaml",
        ["model: model file not found", "missing_model.yaml"],
    ),
    (
        "uniform_missing_count",
        "problem",
        [("    count: 100\n", "")],
        [],
        "  test:",
        ["initial_states.test.count", "missing required key 'count'"],
    ),
    (
        "uniform_low_above_high",
        "problem",
        [("      vx: [-0.1, 0.1]", "      vx: [0.1, -0.1]")],
        [],
        "vx: [0.1, -0.1]",
        ["initial_states.test.uniform.vx", "must be [low, high] with low <= high, got [0.1, -0.1]"],
    ),
    (
        "grid_unknown_column",
        "problem",
        [
            (
                "      rz: [2.0, 2.5, 3.0]\n      vx: [-0.1, 0.0, 0.1]",
                "      rzz: [2.0, 2.5, 3.0]\n      vx: [-0.1, 0.0, 0.1]",
            )
        ],
        [],
        "rzz:",
        ["initial_states.train.grid.rzz", "unknown state column 'rzz'; allowed: m, pitch_deg"],
    ),
    (
        "set_two_kinds",
        "problem",
        [("    count: 100\n", "    count: 4\n    csv: states.csv\n")],
        [],
        "  test:",
        [
            "initial_states.test",
            "needs one of grid, uniform, csv (or grid and uniform together); got ['uniform', 'csv']",
        ],
    ),
    (
        "sigma_unknown_column",
        "problem",
        [("sigma: {rx: 0.1,", "sigma: {rr: 0.1,")],
        [],
        "sigma: {rr",
        ["gps.sigma.rr", "unknown state column 'rr'"],
    ),
    (
        "skip_unknown_state",
        "problem",
        [("lqr: {Q_f_factor: 1000.0}", "lqr: {Q_f_factor: 1000.0, skip_states: [mass]}")],
        [],
        "skip_states: [mass]",
        ["gps.lqr.skip_states", "unknown state 'mass'"],
    ),
    (
        "lqr_weight_unknown_state",
        "problem",
        [("lqr: {Q_f_factor: 1000.0}", "lqr: {Q_f_factor: 1000.0, Q_states: {quat: 10}}")],
        [],
        "Q_states: {quat",
        ["gps.lqr.Q_states.quat", "unknown state or state group 'quat'"],
    ),
    (
        "lqr_terminal_weight_unknown_state",
        "problem",
        [("lqr: {Q_f_factor: 1000.0}", "lqr: {Q_f_factor: 1000.0, Q_f_states: {q: 30, omega: 10}}")],
        [],
        "Q_f_states: {q: 30, omega",
        ["gps.lqr.Q_f_states.omega", "unknown state or state group 'omega'"],
    ),
    (
        "lqr_terminal_weight_negative",
        "problem",
        [("lqr: {Q_f_factor: 1000.0}", "lqr: {Q_f_factor: 1000.0, Q_f_states: {q: -30}}")],
        [],
        "Q_f_states: {q: -30}",
        ["gps.lqr.Q_f_states.q", "-30"],
    ),
    (
        "optimal_steps_negative_in_schedule",
        "problem",
        [("  optimal_steps: [5, 5, 5, 5, 10]\n", "  optimal_steps: [10, -1]\n")],
        [],
        "optimal_steps: [10, -1]",
        ["gps.optimal_steps", "must be an integer >= 0, got -1"],
    ),
    (
        "project_inputs_not_bool",
        "problem",
        [("hidden: [128, 128, 128]}", "hidden: [128, 128, 128], project_inputs: yes please}")],
        [],
        "project_inputs: yes",
        ["gps.network.project_inputs", "must be true or false, got 'yes please'"],
    ),
]


def _expand(fragment: str, text: str) -> str:
    """``{line:NEEDLE}`` in a fragment stands for the line number of NEEDLE in ``text``."""
    return re.sub(r"\{line:([^}]*)\}", lambda m: str(line_of(text, m.group(1))), fragment)


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_spec(tmp_path: Path, case) -> None:
    _, target, pedits, medits, needle, fragments = case
    s = write_specs(tmp_path, pedits, medits)
    with pytest.raises(SpecError) as info:
        load_problem(s.problem)
    if target == "problem":
        file, text = s.problem, s.problem_text
    else:
        file, text = s.model.resolve(), s.model_text  # the problem resolves the model path
    line = line_of(text, needle)
    assert_issue(info.value, file, line, *[_expand(f, text) for f in fragments])


def test_at_least_eighteen_distinct_cases() -> None:
    assert len({c[0] for c in CASES}) >= 18


# ---------------------------------------------------------------------------------------------
# Expressions are parsed, never executed
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "template",
    [
        "__import__('os').system('touch {p}')",
        "__import__('pathlib').Path('{p}').touch()",
        "open('{p}', 'w')",
        "exec(\\\"open('{p}', 'w')\\\")",
        "[c for c in ().__class__.__bases__[0].__subclasses__()]",
        "eval('1')",
    ],
)
def test_malicious_expression_is_refused_and_not_executed(tmp_path: Path, template: str) -> None:
    sentinel = tmp_path / "pwned"
    expr = template.format(p=sentinel)
    s = write_specs(tmp_path / "spec", model_edits=[("  r: v\n", f'  r: "{expr}"\n')])
    with pytest.raises(SpecError) as info:
        load_problem(s.problem)
    line = line_of(s.model_text, '  r: "')
    assert_issue(info.value, s.model.resolve(), line, "dynamics.r", "in expression")
    assert not sentinel.exists(), "an expression in a spec was executed"


def test_import_message_names_the_construct(tmp_path: Path) -> None:
    sentinel = tmp_path / "pwned"
    s = write_specs(
        tmp_path / "spec", model_edits=[("  r: v\n", f"  r: \"__import__('os').system('touch {sentinel}')\"\n")]
    )
    with pytest.raises(SpecError) as info:
        load_problem(s.problem)
    assert "only calls of named functions are allowed, got attribute access" in str(info.value)
    assert not sentinel.exists()


# ---------------------------------------------------------------------------------------------
# Several issues in one pass
# ---------------------------------------------------------------------------------------------


def test_many_problem_issues_reported_at_once(tmp_path: Path) -> None:
    s = write_specs(
        tmp_path,
        problem_edits=[("K: 31 ", "K: 1.5"), ("  guess_input:", "  w_nu: -1.0\n  w_trr: 1.0\n  guess_input:")],
        append="bogus: 1\n",
    )
    with pytest.raises(SpecError) as info:
        load_problem(s.problem)
    exc = info.value
    assert len(exc.issues) >= 4
    t = s.problem_text
    assert_issue(exc, s.problem, line_of(t, "K: 1.5"), "horizon.K", "got 1.5")
    assert_issue(exc, s.problem, line_of(t, "w_nu: -1.0"), "ptr.w_nu", "got -1.0")
    assert_issue(exc, s.problem, line_of(t, "w_trr:"), "ptr.w_trr", "unknown key")
    assert_issue(exc, s.problem, line_of(t, "bogus: 1"), "bogus", "unknown key")
    assert len(str(exc).splitlines()) == len(exc.issues)


def test_many_model_issues_reported_at_once(tmp_path: Path) -> None:
    s = write_specs(
        tmp_path,
        model_edits=[
            ("  r: v\n", "  r: T[0]\n"),
            ("expr: m_dry - m, where: all}", "expr: m*m - 1, where: all}"),
            ("omega_max:   {kind: soc, norm: w,", 'omega_max:   {kind: soc, norm: "r * r",'),
            ("  w: inv(", "  w: foo("),
        ],
    )
    with pytest.raises(SpecError) as info:
        load_problem(s.problem)
    exc = info.value
    assert len(exc.issues) >= 4
    f, t = s.model.resolve(), s.model_text
    assert_issue(exc, f, line_of(t, "r: T[0]"), "dynamics.r", "must have length 3")
    assert_issue(exc, f, line_of(t, "w: foo("), "dynamics.w", "unknown function 'foo'")
    assert_issue(exc, f, line_of(t, "mass_min:"), "constraints.mass_min.expr", "not affine")
    assert_issue(exc, f, line_of(t, 'norm: "r * r"'), "constraints.omega_max.norm", "rx, ry, rz")


def test_problem_and_model_issues_reported_together(tmp_path: Path) -> None:
    s = write_specs(
        tmp_path,
        problem_edits=[("K: 31 ", "K: 1.5"), ("parameters: {}", "parameters: {T_maxx: 1.0}")],
        model_edits=[("  r: v\n", "  r: T[0]\n")],
    )
    with pytest.raises(SpecError) as info:
        load_problem(s.problem)
    exc = info.value
    assert len(exc.issues) >= 3
    assert_issue(exc, s.problem, line_of(s.problem_text, "K: 1.5"), "horizon.K")
    assert_issue(exc, s.problem, line_of(s.problem_text, "parameters: {"), "parameters.T_maxx")
    assert_issue(exc, s.model.resolve(), line_of(s.model_text, "r: T[0]"), "dynamics.r")


def test_boundary_cost_and_sets_issues_reported_at_once(tmp_path: Path) -> None:
    s = write_specs(
        tmp_path,
        problem_edits=[("    rx: 0.0 ", "    rxx: 0.0"), ("terminal: -m ", "terminal: -m*m"), ("    count: 100\n", "")],
    )
    with pytest.raises(SpecError) as info:
        load_problem(s.problem)
    exc = info.value
    assert len(exc.issues) >= 3
    t = s.problem_text
    assert_issue(exc, s.problem, line_of(t, "rxx:"), "boundary.final.rxx")
    assert_issue(exc, s.problem, line_of(t, "terminal:"), "cost.terminal")
    assert_issue(exc, s.problem, line_of(t, "  test:"), "initial_states.test.count")


def test_settings_and_boundary_issues_reported_at_once(tmp_path: Path) -> None:
    s = write_specs(
        tmp_path,
        problem_edits=[("K: 31 ", "K: 1.5"), ("    rx: 0.0 ", "    rxx: 0.0"), ("terminal: -m ", "terminal: -m*m")],
    )
    with pytest.raises(SpecError) as info:
        load_problem(s.problem)
    exc = info.value
    t = s.problem_text
    assert_issue(exc, s.problem, line_of(t, "K: 1.5"), "horizon.K")
    assert_issue(exc, s.problem, line_of(t, "rxx:"), "boundary.final.rxx")
    assert_issue(exc, s.problem, line_of(t, "terminal:"), "cost.terminal")


def test_where_index_out_of_range_cites_line(tmp_path: Path) -> None:
    """Node indices are checked against the problem's K; the issue cites the model's line."""
    s = write_specs(
        tmp_path,
        model_edits=[
            (MASS_MIN, "mass_min:    {kind: linear, expr: m_dry - m, where: [0, 100]}"),
            (
                'mass:        {expr: "pos(m_dry - m) / m_dry", where: all}',
                'mass:        {expr: "pos(m_dry - m) / m_dry", where: [-40]}',
            ),
        ],
    )
    with pytest.raises(SpecError) as info:
        load_problem(s.problem)
    f, t = s.model.resolve(), s.model_text
    assert_issue(
        info.value,
        f,
        line_of(t, "mass_min:"),
        "constraints.mass_min.where",
        "node indices must lie in [0, K-1] = [0, 30]",
        "got [0, 100]",
    )
    assert_issue(info.value, f, line_of(t, "where: [-40]"), "violations.mass.where", "[0, 30]", "got [-40]")


# ---------------------------------------------------------------------------------------------
# load_model directly
# ---------------------------------------------------------------------------------------------


def test_load_model_missing_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.yaml"
    with pytest.raises(SpecError) as info:
        load_model(missing)
    assert str(missing) in str(info.value) and "cannot read file" in str(info.value)


def test_load_model_unknown_override(tmp_path: Path) -> None:
    s = write_specs(tmp_path)
    with pytest.raises(SpecError) as info:
        load_model(s.model, {"T_maxx": 5.0})
    assert_issue(info.value, s.model, line_of(s.model_text, "parameters:"), "parameters", "unknown parameter 'T_maxx'")


@pytest.mark.parametrize("value, got", [([1.0, 2.0], "got shape (2,)"), ("big", "got not numeric")])
def test_load_model_bad_override_raises(tmp_path: Path, value, got: str) -> None:
    """Without a problem file (no override locations) a bad override is still refused, at the
    model's line of that parameter."""
    s = write_specs(tmp_path)
    with pytest.raises(SpecError) as info:
        load_model(s.model, {"T_max": value})
    assert_issue(info.value, s.model, line_of(s.model_text, "T_max:"), "parameters.T_max", "must have shape ()", got)


# ---------------------------------------------------------------------------------------------
# The CLI: one line per issue, exit code 2, no traceback
# ---------------------------------------------------------------------------------------------


def test_cli_build_bad_spec(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    s = write_specs(tmp_path, problem_edits=[("K: 31 ", "K: 1.5")])
    code = cli_main(["build", str(s.problem)])
    cap = capsys.readouterr()
    assert code == 2
    assert "error:" in cap.err
    assert f"{s.problem}:{line_of(s.problem_text, 'K: 1.5')}: horizon.K: must be an integer >= 2, got 1.5" in cap.err
    assert "Traceback" not in cap.err and "Traceback" not in cap.out


def test_cli_build_bad_model_expression(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    s = write_specs(tmp_path, model_edits=[("  r: v\n", "  r: T.__class__\n")])
    code = cli_main(["build", str(s.problem)])
    cap = capsys.readouterr()
    assert code == 2
    assert "error:" in cap.err
    assert f"{s.model.resolve()}:{line_of(s.model_text, 'r: T.__class__')}: dynamics.r" in cap.err
    assert "Traceback" not in cap.err


def test_cli_subprocess_bad_spec(tmp_path: Path) -> None:
    s = write_specs(tmp_path, problem_edits=[("K: 31 ", "K: 1.5")])
    bad = s.folder / "bad.yaml"
    s.problem.rename(bad)
    proc = subprocess.run(
        [sys.executable, "-m", "gps_casadi.cli", "build", "bad.yaml"],
        cwd=s.folder,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "error:" in proc.stderr
    assert f"bad.yaml:{line_of(s.problem_text, 'K: 1.5')}: horizon.K: must be an integer >= 2, got 1.5" in proc.stderr


def test_guess_input_is_validated_at_load(tmp_path):
    """ptr.guess_input is checked with the rest of the file: length nu and state-only."""
    from gps_casadi.errors import SpecError
    from gps_casadi.spec.problem import load_problem

    model = Path(__file__).resolve().parents[1] / "models" / "rocket6dof.yaml"
    for expr, fragment in (
        ("[0, 0]", "must have length nu = 3, got 2"),
        ("[0, 0, Tz]", "may depend on the state only"),
        ("[0, 0, foo(m)]", "unknown function 'foo'"),
    ):
        f = tmp_path / "p.yaml"
        f.write_text(
            f'model: {model}\nhorizon: {{t_f: 5, K: 31}}\ncost: {{terminal: -m}}\nptr: {{guess_input: "{expr}"}}\n'
        )
        try:
            load_problem(f)
        except SpecError as exc:
            msg = str(exc)
        else:
            raise AssertionError("no SpecError")
        assert f"{f}:4: ptr.guess_input:" in msg and fragment in msg, msg
