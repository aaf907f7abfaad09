"""A second vehicle, declared through a Python module instead of YAML expressions, end to end."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.workspace import compile_problem
from gps_casadi.spec.model import load_model
from gps_casadi.spec.problem import load_problem

MODULE = '''
import casadi as ca

def dynamics(t, x, u, p):
    """A planar point mass with linear drag: p' = v, v' = a - c v."""
    return {"p": x["v"], "v": u["a"] - p["drag"] * x["v"]}

def constraints(symbols):
    a = symbols["a"]
    return {
        "accel_max": {"kind": "soc", "norm": a, "bound": symbols["a_max"]},
        "accel_min": {"kind": "nonconvex", "expr": symbols["a_min"] - ca.norm_2(a)},
    }
'''

MODEL = """
name: pointmass
parameters:
  drag: {value: 0.1, unit: 1/s}
  a_max: {value: 2.0, unit: m/s^2}
  a_min: {value: 0.2, unit: m/s^2}
states:
  p: {size: 2, names: [px, py], unit: m}
  v: {size: 2, names: [vx, vy], unit: m/s}
inputs:
  a: {size: 2, names: [ax, ay], unit: m/s^2}
python: pointmass.py
violations:
  accel_max: "pos(norm_2(a) - a_max) / a_max"
"""

PROBLEM = """
model: pointmass.yaml
horizon: {t_f: 4.0, K: 21, substeps: 3}
boundary:
  final: {px: 0.0, py: 0.0, vx: 0.0, vy: 0.0}
cost:
  running: "0.1 * (vx + vy)"   # any affine cost; bounded by the acceleration cone
ptr:
  guess_input: "[0.5, 0.5]"
initial_states:
  train:
    base: {px: 0.0, py: 0.0, vx: 0.0, vy: 0.0}
    grid: {px: [1.0, 2.0], py: [-1.0]}
"""


def _write(tmp_path: Path) -> Path:
    (tmp_path / "pointmass.py").write_text(textwrap.dedent(MODULE))
    (tmp_path / "pointmass.yaml").write_text(MODEL)
    (tmp_path / "problem.yaml").write_text(PROBLEM)
    return tmp_path / "problem.yaml"


def test_python_module_model_builds_typed_constraints(tmp_path):
    _write(tmp_path)
    m = load_model(tmp_path / "pointmass.yaml")
    assert m.state_names == ["px", "py", "vx", "vy"] and m.input_names == ["ax", "ay"]
    kinds = {c.name: c.kind for c in m.constraints}
    assert kinds == {"accel_max": "soc", "accel_min": "nonconvex"}
    xdot = np.asarray(m.f_function()(0.0, [1, 2, 3, 4], [0.5, -0.5])).ravel()
    np.testing.assert_allclose(xdot, [3, 4, 0.5 - 0.3, -0.5 - 0.4])


def test_python_module_model_solves_with_ptr(tmp_path):
    p = load_problem(_write(tmp_path))
    ws = compile_problem(p)
    disc, sub = ws.disc, ws.sub
    x0 = p.sets["train"].states[1]
    X, U = interpolation(p, "straight-line").guess(x0)
    r = solve_ptr(p, disc, sub, x0, X, U, p.ptr)
    assert r.converged
    np.testing.assert_allclose(r.X[0], x0)
    np.testing.assert_allclose(r.X[-1], 0.0, atol=1e-8)
    norms = np.linalg.norm(r.U, axis=1)
    assert np.all(norms <= 2.0 + 1e-6) and np.all(norms >= 0.2 - 1e-6)
    # the nonlinear dynamics hold: our RK4 map reproduces the solution's nodes
    np.testing.assert_allclose(disc.step_all(r.X, r.U), r.X[1:], atol=1e-7)


# ---------------------------------------------------------------------------------------------
# mistakes in a module: one message naming the module, the function and the group (exit 2);
# the line is the function's def, or the line that raised
# ---------------------------------------------------------------------------------------------

import pytest  # noqa: E402

from gps_casadi.cli.main import main  # noqa: E402
from gps_casadi.errors import SpecError  # noqa: E402

MISTAKES = {
    "wrong_return_type": (
        'return {"p": x["v"], "v": u["a"] - p["drag"] * x["v"]}',
        'return [x["v"], u["a"]]',
        ["pointmass.py:4", "dynamics(t, x, u, p)", "must return a dict keyed by state group (p, v), got list"],
    ),
    "missing_group": (
        'return {"p": x["v"], "v": u["a"] - p["drag"] * x["v"]}',
        'return {"p": x["v"]}',
        ["pointmass.py:4", "dynamics(t, x, u, p)", "no derivative of state group 'v' (it returned p)"],
    ),
    "wrong_shape": (
        'return {"p": x["v"], "v": u["a"] - p["drag"] * x["v"]}',
        'return {"p": x["v"], "v": ca.vertcat(u["a"], 0)}',
        ["pointmass.py:4", "dynamics(t, x, u, p)['v']", "must have shape 2x1 (state group 'v'), got 3x1"],
    ),
    "unknown_group": (
        'return {"p": x["v"], "v": u["a"] - p["drag"] * x["v"]}',
        'return {"p": x["v"], "v": u["a"], "w": 0}',
        ["dynamics(t, x, u, p)['w']", "is not a state group; state groups: p, v"],
    ),
    "exception_inside": (
        'return {"p": x["v"], "v": u["a"] - p["drag"] * x["v"]}',
        'return {"p": x["v"], "v": u["a"] - p["dragg"] * x["v"]}',
        ["pointmass.py:6", "dynamics(t, x, u, p)", "raised KeyError: 'dragg'"],
    ),
    "constraint_bad_kind": (
        '"kind": "nonconvex"',
        '"kind": "concave"',
        ["pointmass.py:8", "constraints(symbols)['accel_min'].kind", "must be one of linear, soc, nonconvex"],
    ),
    "constraints_not_dict": (
        '    return {\n        "accel_max"',
        '    return None\n    return {\n        "accel_max"',
        ["constraints(symbols)", "must return a dict of constraint name"],
    ),
    "syntax_error": (
        "import casadi as ca",
        "import casadi as ca)",
        ["pointmass.py:2", "loading the module failed: SyntaxError"],
    ),
}


@pytest.mark.parametrize("name", list(MISTAKES))
def test_module_mistakes_are_one_spec_error(tmp_path, capsys, name):
    old, new, words = MISTAKES[name]
    problem = _write(tmp_path)
    module = tmp_path / "pointmass.py"
    text = module.read_text()
    assert old in text
    module.write_text(text.replace(old, new, 1))
    with pytest.raises(SpecError) as exc:
        load_problem(problem)
    msg = str(exc.value)
    for w in words:
        assert w in msg, (w, msg)
    assert "Traceback" not in msg
    assert main(["build", str(problem)]) == 2
