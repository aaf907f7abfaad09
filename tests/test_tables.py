"""Table parameters, constraints declared once ``for_each`` row, and default violation entries."""

from __future__ import annotations

import numpy as np
import pytest

from gps_casadi.errors import SpecError
from gps_casadi.spec.model import load_model

MODEL = """
name: puck
parameters:
  v_max: {value: 2.0}
  zones: {value: [[1.0, 0.0, 0.5], [3.0, 1.0, 0.25], [2.0, -1.0, 0.4]]}
states:
  p: {size: 2, names: [px, py]}
inputs:
  v: {size: 2, names: [vx, vy]}
dynamics:
  p: v
constraints:
  speed: {kind: soc, norm: v, bound: v_max}
  box: {kind: linear, expr: "[px - 10, -px - 10]"}
  keep_out: {kind: nonconvex, for_each: zones, expr: "row[2] - norm_2(p - row[0:2])", scale: "row[2]"}
"""


def _model(tmp_path, text=MODEL):
    f = tmp_path / "puck.yaml"
    f.write_text(text)
    return load_model(f)


def test_for_each_expands_one_constraint_per_row(tmp_path):
    m = _model(tmp_path)
    names = [c.name for c in m.constraints]
    assert names == ["speed", "box", "keep_out[0]", "keep_out[1]", "keep_out[2]"]
    assert m.params["zones"].shape == (3, 3)
    g = m.constraint_function("keep_out[1]")
    assert float(g([3.0, 1.1], [0, 0])) == pytest.approx(0.25 - 0.1)


def test_default_violations_from_constraints(tmp_path):
    m = _model(tmp_path)
    assert [v.name for v in m.violations] == ["speed", "box", "keep_out[0]", "keep_out[1]", "keep_out[2]"]
    c = m.violation_function()
    # speed 3 against v_max 2: (3 − 2) / 2; box |px| ≤ 10 at px = 12: (12 − 10) / 10; inside zone 0 by
    # 0.25 of its radius 0.5: 0.5 (the scale); zones 1, 2 far away: 0
    vals = np.asarray(c([12.0, 0.0], [3.0, 0.0])).ravel()
    np.testing.assert_allclose(vals, [0.5, 0.2, 0.0, 0.0, 0.0])
    vals = np.asarray(c([1.25, 0.0], [0.0, 0.0])).ravel()
    np.testing.assert_allclose(vals, [0.0, 0.0, 0.5, 0.0, 0.0])


def test_for_each_violation_entries(tmp_path):
    text = MODEL + 'violations:\n  zone: {for_each: zones, expr: "pos(row[2] - norm_2(p - row[0:2])) / row[2]"}\n'
    m = _model(tmp_path, text)
    assert [v.name for v in m.violations] == ["zone[0]", "zone[1]", "zone[2]"]


@pytest.mark.parametrize(
    "edit, words",
    [
        (
            ("for_each: zones", "for_each: v_max"),
            ["constraints.keep_out.for_each", "must name a table parameter", "tables: zones"],
        ),
        (("[2.0, -1.0, 0.4]]", "[2.0, -1.0]]"), ["parameters.zones.value", "a table (a list of equally long lists"]),
        (("row[2] - norm_2", "row[3] - norm_2"), ["constraints.keep_out.expr", "index 3 out of range"]),
    ],
)
def test_table_mistakes(tmp_path, edit, words):
    with pytest.raises(SpecError) as exc:
        _model(tmp_path, MODEL.replace(*edit))
    for w in words:
        assert w in str(exc.value), str(exc.value)
