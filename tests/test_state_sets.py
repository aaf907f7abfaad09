"""Initial-state sets: a grid with uniform draws added (a training set that covers the box between
the grid's points), and the states beyond the test box (gps_casadi.spec.outside)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gps_casadi.errors import InputError, SpecError
from gps_casadi.spec.outside import outside_states, uniform_box, write_outside_csv
from gps_casadi.spec.problem import load_problem
from gps_casadi.spec.states import grid_states, read_states_csv, uniform_states

REPO = Path(__file__).resolve().parents[1]
ROCKET = REPO / "problems" / "rocket.yaml"
GRID = """    grid:
      rx: [2.0, 2.5, 3.0]
      rz: [2.0, 2.5, 3.0]
      vx: [-0.1, 0.0, 0.1]
      vy: [-0.1, 0.0, 0.1]
      roll_deg: [-15.0, 0.0, 15.0]
      pitch_deg: [-15.0, 0.0, 15.0]
"""
BOX = {"rx": [2.0, 3.0], "rz": [2.0, 3.0], "roll_deg": [-15.0, 15.0]}
UNIFORM = "    uniform: {rx: [2.0, 3.0], rz: [2.0, 3.0], roll_deg: [-15.0, 15.0]}\n    count: 40\n    seed: 5\n"


# rocket.yaml's own uniform draws after its grid (record 0043), removed so the tests add theirs
ROCKET_UNIFORM = """    uniform: {rx: [2.0, 3.0], rz: [2.0, 3.0], vx: [-0.1, 0.1], vy: [-0.1, 0.1], roll_deg: [-15.0, 15.0], pitch_deg: [-15.0, 15.0]}
    count: 729
    seed: 1
"""


def _problem_with_train(tmp_path: Path, extra: str) -> Path:
    text = ROCKET.read_text()
    assert text.count(ROCKET_UNIFORM) == 1
    text = text.replace(ROCKET_UNIFORM, "")
    assert GRID in text
    out = tmp_path / "problems" / "p.yaml"
    out.parent.mkdir()
    (tmp_path / "models").symlink_to(REPO / "models")
    out.write_text(text.replace(GRID, GRID + extra, 1))
    return out


def test_grid_and_uniform_together_are_the_grid_then_the_draws(tmp_path):
    p = load_problem(_problem_with_train(tmp_path, UNIFORM))
    base = {"m": 2.0, "rx": 0.0, "ry": 0.0, "rz": 0.0, "vx": 0.0, "vy": 0.0, "vz": -1.0}
    base |= {"roll_deg": 0.0, "pitch_deg": 0.0, "yaw_deg": 0.0, "wx": 0.0, "wy": 0.0, "wz": 0.0}
    grid = grid_states(
        p.model,
        base,
        {
            "rx": [2.0, 2.5, 3.0],
            "rz": [2.0, 2.5, 3.0],
            "vx": [-0.1, 0.0, 0.1],
            "vy": [-0.1, 0.0, 0.1],
            "roll_deg": [-15.0, 0.0, 15.0],
            "pitch_deg": [-15.0, 0.0, 15.0],
        },
    )
    draws = uniform_states(p.model, base, BOX, 40, 5)
    states = p.sets["train"].states
    assert states.shape == (729 + 40, p.model.nx)
    np.testing.assert_array_equal(states[:729], grid)
    np.testing.assert_array_equal(states[729:], draws)
    # the draws lie between the grid's points, inside its box
    rx = states[729:, p.model.state_index("rx")]
    assert np.all((rx >= 2.0) & (rx <= 3.0)) and len(np.unique(rx)) == 40


def test_grid_and_uniform_need_a_count(tmp_path):
    with pytest.raises(SpecError) as info:
        load_problem(_problem_with_train(tmp_path, "    uniform: {rx: [2.0, 3.0]}\n"))
    assert "initial_states.train.count: missing required key 'count'" in str(info.value)


def test_outside_box_states_are_beyond_the_test_box_and_within_the_margin(tmp_path):
    """gps_casadi.spec.outside (tools/outside_box.py): every state lies outside the test box on
    some axis and at most 10 % of the width beyond it, and the CSV carries those states."""
    out = tmp_path / "outside.csv"
    assert write_outside_csv(ROCKET, out, widen=0.1, count=60, seed=3) == 60
    p = load_problem(ROCKET)
    X = read_states_csv(out, p.model)
    assert X.shape == (60, p.model.nx)
    _, box = uniform_box(ROCKET, "test")
    assert set(box) == {"rx", "rz", "vx", "vy", "roll_deg", "pitch_deg"}
    keys, raw = outside_states(box, 0.1, 60, 3)
    lo = np.array([box[k][0] for k in keys])
    hi = np.array([box[k][1] for k in keys])
    pad = 0.1 * (hi - lo)
    assert np.all(np.any((raw < lo) | (raw > hi), axis=1)), "every state is outside the box on some axis"
    assert np.all((raw >= lo - pad) & (raw <= hi + pad)), "and at most 10 % of the width beyond it"
    # the CSV carries the same states: positions directly, attitude through roll/pitch
    np.testing.assert_allclose(X[:, p.model.state_index("rx")], raw[:, keys.index("rx")], rtol=0, atol=0)
    np.testing.assert_allclose(X[:, p.model.state_index("m")], 2.0)


def test_outside_box_refuses_a_set_without_a_box_and_a_margin_of_zero(tmp_path):
    paper = REPO / "problems" / "rocket_paper.yaml"  # the paper's grid alone
    with pytest.raises(InputError, match=r"rocket_paper\.yaml: initial_states\.train has no uniform box"):
        write_outside_csv(paper, tmp_path / "x.csv", set_name="train")
    with pytest.raises(InputError, match=r"--widen must be > 0, got 0"):
        write_outside_csv(ROCKET, tmp_path / "x.csv", widen=0.0)
