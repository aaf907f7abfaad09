"""``ptr.scaling`` (issue 11 item 4, decision record 0020 in docs/decisions/): the scales
derived from the point-mass problem, overrides, and the same PTR iterations on the same problem
in other units."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from gps_casadi.errors import SpecError
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.scaling import make_scaling
from gps_casadi.scp.subproblem import Penalty, Subproblem
from gps_casadi.scp.workspace import problem_discretizer
from gps_casadi.spec.problem import load_problem

DATA = Path(__file__).resolve().parent / "data"
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def point():
    p = load_problem(DATA / "point2d_problem.yaml")
    disc, _ = problem_discretizer(p)
    return p, disc


def test_auto_scales_of_the_point_mass(point):
    """Positions from the final condition (5 m, group-wise), velocities from the chain ṗ = v
    (5 m / 5 s), accelerations from ‖a‖ ≤ a_max, the slack s ≥ ‖a‖ inherits a's scale, the
    keep-out rows are lengths; σ_J = t_f · S_s = 5 s · 2 for the running cost ∫ s dt (Σ Δt s_k)."""
    p, disc = point
    assert p.ptr.scaling == "auto"
    sc = make_scaling(p, disc.sym, "auto")
    np.testing.assert_array_equal(sc.x, [5.0, 5.0, 1.0, 1.0])
    np.testing.assert_array_equal(sc.u, [2.0, 2.0, 2.0])
    np.testing.assert_array_equal(sc.rows, [5.0, 5.0])
    assert sc.cost == 10.0 and not sc.identity
    w_x, w_u = sc.trust_weights(1.0)
    np.testing.assert_allclose(w_x, 10.0 / np.array([25.0, 25.0, 1.0, 1.0]))
    none = make_scaling(p, disc.sym, "none")
    assert none.identity and none.trust_weights(0.3) == (0.3, 0.3)


def test_auto_scales_from_state_bounds_free_time_and_cost_terms():
    """The rover: v from its bound v ≤ v_max = 2 (the sets say at most 0.5), S_t = the guess of
    the free final time (10 s), σ_J = S_t from the terminal t_f (an affine cost term); its
    quadratic 0.05 ∫‖u‖² is not counted. The quadrotor's only cost is quadratic: σ_J = 1."""
    p = load_problem(REPO / "problems" / "rover_mintime_quick.yaml")
    disc, _ = problem_discretizer(p)
    sc = make_scaling(p, disc.sym, "auto")
    np.testing.assert_array_equal(sc.x, [8.0, 8.0, 0.5, 2.0])
    assert sc.t == 10.0 and sc.cost == 10.0
    assert sc.time_weight(1.0) == pytest.approx(10.0 / 100.0) and sc.time_step(2.0) == pytest.approx(0.04)
    none = make_scaling(p, disc.sym, "none")
    assert none.time_weight(0.3) == 0.3 and none.time_step(2.0) == 4.0
    q = load_problem(REPO / "problems" / "quadrotor_quick.yaml")
    dq, _ = problem_discretizer(q)
    assert make_scaling(q, dq.sym, "auto").cost == 1.0


def test_overrides_and_their_names(tmp_path, point):
    p, disc = point
    sc = make_scaling(p, disc.sym, (("cost", 3.0), ("u", (("s", 7.0),)), ("x", (("p", 10.0), ("vy", 4.0)))))
    np.testing.assert_array_equal(sc.x, [10.0, 10.0, 1.0, 4.0])
    np.testing.assert_array_equal(sc.u, [2.0, 2.0, 7.0])
    assert sc.cost == 3.0
    (tmp_path / "point2d.yaml").write_text((DATA / "point2d.yaml").read_text())
    text = (
        (DATA / "point2d_problem.yaml")
        .read_text()
        .replace("initial_states:", "ptr:\n  scaling: {x: {pz: 1.0}, cost: -1}\ninitial_states:")
    )
    (tmp_path / "problem.yaml").write_text(text)
    with pytest.raises(SpecError, match=r"ptr.scaling: cost must be a number > 0, got -1"):
        load_problem(tmp_path / "problem.yaml")
    (tmp_path / "problem.yaml").write_text(text.replace("cost: -1", "cost: 1"))
    with pytest.raises(SpecError, match=r"unknown state column or group 'pz'; allowed: p, v, px, py, vx, vy"):
        load_problem(tmp_path / "problem.yaml")


def test_scaled_penalty_has_the_unscaled_pattern(point):
    """The diagonal trust region writes P's existing diagonal entries, per component."""
    p, disc = point
    sub = Subproblem(p, disc.sym)
    x0 = np.zeros(4)
    X, U = interpolation(p, "straight-line").guess(x0)
    from gps_casadi.scp.linearization import linearize

    d, _ = linearize(disc, X, U)
    pattern = sub.P.indices.copy()
    sub.write(x0, d, Penalty.trust_region(1.0, X, U, scaling=sub.scaling), fresh=True)
    np.testing.assert_array_equal(sub.P.indices, pattern)
    diag = sub.P.diagonal()
    var = sub.lay.var
    assert diag[var.x_index[1, 0]] == 2 * 10.0 / 25.0 and diag[var.x_index[1, 2]] == 2 * 10.0
    assert diag[var.u_index[3, 1]] == 2 * 10.0 / 4.0


def _scaled(v: object, L: float) -> object:
    """Every number in a nested YAML value times L (a set's ``count`` and ``seed`` kept)."""
    if isinstance(v, bool):
        return v
    if isinstance(v, (int, float)):
        return v * L
    if isinstance(v, list):
        return [_scaled(x, L) for x in v]
    if isinstance(v, dict):
        return {k: (_scaled(x, L) if k not in ("count", "seed") else x) for k, x in v.items()}
    return v


def _in_other_units(problem_file: Path, L: float, out: Path) -> Path:
    """The problem and its model written to ``out`` with every parameter, final condition and
    initial-state value times L: the same problem in other units for a model whose quantities
    are all lengths per power of time (the point mass: L = 100 is centimetres)."""
    prob = yaml.safe_load(problem_file.read_text())
    model = yaml.safe_load((problem_file.parent / prob["model"]).read_text())
    model["parameters"] = {k: {**v, "value": _scaled(v["value"], L)} for k, v in model["parameters"].items()}
    prob["boundary"]["final"] = _scaled(prob["boundary"]["final"], L)
    for s in prob.get("initial_states", {}).values():
        for key in ("base", "uniform", "grid"):
            if key in s:
                s[key] = _scaled(s[key], L)
    (out / "model.yaml").write_text(yaml.safe_dump(model, sort_keys=False))
    prob["model"] = "model.yaml"
    (out / "problem.yaml").write_text(yaml.safe_dump(prob, sort_keys=False))
    return out / "problem.yaml"


def test_same_iterations_in_centimetres(tmp_path, point):
    """Every length ×100: with the default scaling PTR takes the same iterations to the same
    costs ×100; unscaled it does not (decision record 0020)."""
    p, disc = point
    pc = load_problem(_in_other_units(DATA / "point2d_problem.yaml", 100.0, tmp_path))
    dc, _ = problem_discretizer(pc)
    its = {}
    for q, d, L in ((p, disc, 1.0), (pc, dc, 100.0)):
        for scaling in ("auto", "none"):
            ptr = q.ptr.with_overrides(scaling=scaling)
            sub = Subproblem(q, d.sym, ptr)
            for i, x0 in enumerate(p.sets["test"].states[:2]):
                r = solve_ptr(q, d, sub, x0 * L, *interpolation(q, "straight-line").guess(x0 * L), ptr)
                its[L, scaling, i] = (r.converged, r.iterations, q.cost(r.X, r.U) / L)
    for i in range(2):
        assert its[1.0, "auto", i][:2] == its[100.0, "auto", i][:2] and its[1.0, "auto", i][0]
        assert its[1.0, "auto", i][2] == pytest.approx(its[100.0, "auto", i][2], rel=1e-6)
    assert any(its[1.0, "none", i][:2] != its[100.0, "none", i][:2] for i in range(2))
