"""``gps.reference_parameters``: GPS's references solved with other model parameters (an
overlay of the problem file, rebuilt by workers from its contents), the rest of the run at the
problem's own (decision record 0052)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from gps_casadi.errors import SpecError
from gps_casadi.learning.projection import InputProjection
from gps_casadi.spec.problem import load_problem, reference_problem

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "tests" / "data" / "rocket_tiny.yaml"


def overlay(tmp_path: Path, refs: str) -> Path:
    f = tmp_path / "tiny_refs.yaml"
    f.write_text(f"extends: {TINY}\ngps:\n  reference_parameters: {refs}\n")
    return f


def gimbal_deg(U: np.ndarray) -> np.ndarray:
    """The thrust's angle from the body axis, per node (the rocket's gimbal constraint)."""
    return np.degrees(np.arccos(np.clip(U[..., 2] / np.linalg.norm(U, axis=-1), -1.0, 1.0)))


def test_the_reference_problem_is_the_problem_with_the_parameters_moved(tmp_path):
    p = load_problem(overlay(tmp_path, "{delta_max: 19.0}"))
    q = reference_problem(p)
    assert np.degrees(p.model.params["delta_max"]) == pytest.approx(20.0)
    assert np.degrees(q.model.params["delta_max"]) == pytest.approx(19.0)
    for name in p.model.params:  # only the named parameter moves
        if name != "delta_max":
            np.testing.assert_array_equal(p.model.params[name], q.model.params[name])
    assert q.gps.reference_parameters == () and q.settings.ptr == p.settings.ptr
    assert reference_problem(load_problem(overlay(tmp_path, "{delta_max: 19.0}"))) is q  # built once per contents
    other = reference_problem(load_problem(overlay(tmp_path, "{delta_max: 18.0}")))
    assert np.degrees(other.model.params["delta_max"]) == pytest.approx(18.0)
    assert q.sources.digest() != p.sources.digest()
    # what a worker rebuilds from the contents alone (no disk behind them)
    rebuilt = load_problem(q.sources.frozen())
    assert np.degrees(rebuilt.model.params["delta_max"]) == pytest.approx(19.0)
    plain = load_problem(TINY)
    assert reference_problem(plain) is plain


def test_an_unknown_reference_parameter_is_refused_naming_the_key(tmp_path):
    with pytest.raises(SpecError) as err:
        load_problem(overlay(tmp_path, "{delta_mx: 19.0}"))
    msg = str(err.value)
    assert "tiny_refs.yaml:3: gps.reference_parameters.delta_mx: unknown parameter 'delta_mx'" in msg
    assert "delta_max" in msg.split("defines:")[1]


def test_the_references_keep_the_margin_and_the_deployed_policy_the_bound(tmp_path):
    from gps_casadi.pipeline import run_experiment

    problem = overlay(tmp_path, "{delta_max: 19.0}")
    result = run_experiment(problem, tmp_path / "run", workers=2, evaluate=False)
    ckpt = torch.load(result.run_dir.root / "checkpoints" / "iter_002.pt", weights_only=False)
    refs = gimbal_deg(np.asarray(ckpt["U"]))
    assert refs.max() <= 19.0 + 1e-6 and refs.max() > 18.9  # the optimum rides the moved bound
    # the deployed projection stays at the problem's 20 degrees: 19.5 passes it, 21 is cut to 20
    p = load_problem(problem)
    project = InputProjection(p.model, p.K)
    thrust = 3.0 * np.array([[np.sin(np.radians(a)), 0.0, np.cos(np.radians(a))] for a in (19.5, 21.0)])
    assert gimbal_deg(project(5, thrust)) == pytest.approx([19.5, 20.0], abs=1e-9)


def test_a_value_its_parameter_cannot_take_is_refused_before_the_run_writes(tmp_path):
    from gps_casadi.pipeline import run_experiment

    problem = overlay(tmp_path, "{g_I: 1.0}")  # g_I is a 3-vector
    with pytest.raises(SpecError, match=r"g_I.*shape \(3,\)"):
        run_experiment(problem, tmp_path / "run", workers=1, evaluate=False)
    assert not (tmp_path / "run").exists()
