"""GPS's default recipe (decision record 0036): under a scaled PTR the references start at the
training states' straight-line PTR solutions, the optimal mode's PTR steps follow every policy
step and the deployed policy's own rollouts join the samples; a problem with ``ptr.scaling:
none`` (the rocket's, its golden runs) keeps the paper's Algorithm 1."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gps_casadi.errors import SpecError
from gps_casadi.learning.gps import (
    AUTO_ON_POLICY,
    _gps_scaling,
    gps_mode,
    initial_references,
    on_policy_count,
    policy_penalty,
    start_mode,
)
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.linearization import linearize
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.workspace import compile_problem
from gps_casadi.spec.problem import load_problem

REPO = Path(__file__).resolve().parents[1]
ROVER = REPO / "problems" / "rover_mintime_quick.yaml"  # free t_f, ptr.scaling auto
TINY = REPO / "tests" / "data" / "rocket_tiny.yaml"  # ptr.scaling: none


@pytest.fixture(scope="module")
def rover():
    return load_problem(ROVER)


def test_auto_recipe_follows_the_ptr_scaling(rover):
    """auto: the new recipe under a scaled PTR, the paper's where the file pins ptr.scaling: none."""
    assert (start_mode(rover), gps_mode(rover), on_policy_count(rover)) == ("solutions", "optimal", AUTO_ON_POLICY)
    tiny = load_problem(TINY)
    assert (tiny.gps.start, tiny.gps.on_policy) == ("auto", "auto")  # its file pins gps.mode: paper
    assert (start_mode(tiny), on_policy_count(tiny)) == ("straight-line", 0)
    unpinned = tiny.with_settings(gps=replace(tiny.gps, mode="auto"))
    assert gps_mode(unpinned) == "paper"


def test_explicit_recipe_values_are_honoured(rover):
    g = replace(rover.gps, start="straight-line", mode="paper", on_policy=3)
    p = rover.with_settings(gps=g)
    assert (start_mode(p), gps_mode(p), on_policy_count(p)) == ("straight-line", "paper", 3)


def test_on_policy_refuses_other_words(tmp_path):
    text = ROVER.read_text().replace("  samples: 4\n", "  samples: 4\n  on_policy: some\n", 1)
    path = tmp_path / ROVER.name
    path.write_text(text.replace("model: ../models/", f"model: {REPO / 'models'}/"))
    with pytest.raises(SpecError, match="on_policy"):
        load_problem(path)


def test_initial_references_are_the_solutions_or_the_guess(rover):
    """``solutions`` hands over datasets.npz's PTR solutions and their t_f; ``straight-line`` the
    guess at t_f's guess."""
    x0 = rover.sets["train"].states[:2]
    X, U = interpolation(rover, "straight-line").guess(x0[0])
    data = {
        "train": x0,
        "train_ptr_X": np.stack([X + 1.0, X + 2.0]),
        "train_ptr_U": np.stack([U + 1.0, U + 2.0]),
        "train_ptr_T": np.array([6.1, 6.2]),
    }
    Xr, Ur, Tr = initial_references(rover, data)
    assert np.array_equal(Xr, data["train_ptr_X"]) and np.array_equal(Ur, data["train_ptr_U"])
    assert np.array_equal(Tr, [6.1, 6.2])
    paper = rover.with_settings(gps=replace(rover.gps, start="straight-line"))
    Xs, Us, Ts = initial_references(paper, data)
    assert np.array_equal(Xs[0], X) and np.array_equal(Us[0], U)
    assert np.array_equal(Ts, [rover.t_f, rover.t_f])


def test_first_policy_step_from_the_solution_keeps_its_final_time(rover):
    """The mechanism: from straight-line the first penalized step drops the rover's free t_f to its
    lower bound (record 0034); from the PTR solution, with ū and t̄_f its own, it stays at the
    solution's t_f, so the first samples and the time head start at the optimum."""
    ctx = compile_problem(rover, rover.ptr)
    x0 = rover.sets["train"].states[0]
    X, U = interpolation(rover, "straight-line").guess(x0)
    sc = _gps_scaling(rover, ctx.sub.scaling)

    def first_step(X: np.ndarray, U: np.ndarray, t_f: float) -> float:
        d, _ = linearize(ctx.disc, X, U, t_f)
        ctx.sub.write(x0, d, policy_penalty(rover.gps.w_trp, X, U, t_f, sc), w_nu=rover.ptr.w_nu, fresh=True)
        return float(ctx.sub.solve().t_f)

    lower = rover.free_t_f.min
    assert first_step(X, U, rover.t_f) == pytest.approx(lower, abs=1e-3)
    sol = solve_ptr(rover, ctx.disc, ctx.sub, x0, X, U, rover.ptr.with_overrides(stop="paper"), t_f=rover.t_f)
    assert sol.converged and sol.t_f > lower + 1.0
    assert first_step(sol.X, sol.U, sol.t_f) == pytest.approx(sol.t_f, abs=0.05)
