"""gps.train.polish_steps: auto (decision record 0048): 2 × the polished iteration's Adam steps
under a scaled PTR, no polish with ptr.scaling: none (the paper's Algorithm 1, the golden
policy's problem); an integer is taken as written; a projected polish is refused where auto
resolves to no polish."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from gps_casadi.errors import GpsCasadiError
from gps_casadi.learning.gps import polish_steps
from gps_casadi.spec.problem import load_problem
from gps_casadi.spec.settings import AUTO_POLISH_FACTOR

REPO = Path(__file__).resolve().parents[1]


def _with_train(problem, **train):
    return problem.with_settings(gps=replace(problem.gps, train=replace(problem.gps.train, **train)))


def test_auto_polishes_twice_the_iterations_steps_under_a_scaled_ptr():
    p = load_problem(REPO / "problems" / "quadrotor_quick.yaml")  # ptr.scaling auto, 1000 steps per iteration
    assert p.ptr.scaling != "none" and p.gps.train.polish_steps == "auto"
    assert AUTO_POLISH_FACTOR == 2
    assert [polish_steps(p, i) for i in range(p.gps.max_iterations)] == [2000] * p.gps.max_iterations
    # a schedule: the steps of the iteration the polish starts from (gps.keep: best may pick an early one)
    q = _with_train(p, steps=(1000, 2000))
    assert (polish_steps(q, 0), polish_steps(q, 1), polish_steps(q, 5)) == (2000, 4000, 4000)


def test_auto_is_no_polish_in_the_papers_mode():
    tiny = load_problem(REPO / "tests" / "data" / "rocket_tiny.yaml")  # the golden policy's problem
    assert (tiny.ptr.scaling, tiny.gps.train.polish_steps) == ("none", "auto")
    assert [polish_steps(tiny, i) for i in range(tiny.gps.max_iterations)] == [0] * tiny.gps.max_iterations
    paper = load_problem(REPO / "problems" / "rocket_paper.yaml")
    assert polish_steps(paper, paper.gps.max_iterations - 1) == 0
    # the same problem scaled polishes: the rule follows ptr.scaling, not the vehicle
    scaled = tiny.with_settings(ptr=replace(tiny.ptr, scaling="auto"))
    assert polish_steps(scaled, 1) == 2 * tiny.gps.train.steps_at(1)


def test_an_integer_polish_is_taken_as_written():
    rocket = load_problem(REPO / "problems" / "rocket.yaml")  # sets its own polish
    assert polish_steps(rocket, rocket.gps.max_iterations - 1) == rocket.gps.train.polish_steps == 100000
    p = _with_train(load_problem(REPO / "problems" / "quadrotor_quick.yaml"), polish_steps=0)
    assert polish_steps(p, 0) == 0


def test_a_projected_polish_is_refused_where_auto_is_no_polish(tmp_path):
    f = tmp_path / "problem.yaml"
    f.write_text(
        f"extends: {REPO / 'tests' / 'data' / 'rocket_tiny.yaml'}\ngps:\n  train: {{polish_loss: projected}}\n"
    )
    with pytest.raises(GpsCasadiError, match="polish_loss: expected raw, got projected: .*auto, none with ptr.scaling"):
        load_problem(f)
