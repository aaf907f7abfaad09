"""A subproblem the in-place updated Clarabel solver fails is solved again by a new solver
(gps_casadi.scp.subproblem.Subproblem.solve, record 0047)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from gps_casadi.dynamics.metrics import max_violation
from gps_casadi.dynamics.verify import node_defects
from gps_casadi.scp.initial import Interpolation
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.workspace import compile_problem
from gps_casadi.spec.problem import Problem, load_problem

REPO = Path(__file__).resolve().parents[1]
LIMIT = 100


def _optimal(problem: Problem):
    """The problem's PTR settings with the optimal stop and both limits at LIMIT."""
    ptr = problem.ptr
    return dataclasses.replace(
        ptr, stop="optimal", max_iterations=LIMIT, optimal=dataclasses.replace(ptr.optimal, max_iterations=LIMIT)
    )


def test_planar_quadrotor_from_a_policy_guess_converges_past_numerical_errors(planar_quadrotor_suite_bar):
    """The seed-1 GPS policy's rollout from the planar quadrotor's test state 3 (record 0045): the
    updated solver fails with NumericalError at w_tr 1e-3 (its equilibration is from w_tr 1); a
    new solver solves the same subproblem, and PTR converges to a trajectory that meets the
    dynamics (solve_ivp) and the constraints. Before, the failures spent the 3 retries and the
    run ended in NumericalError after 20 iterations without the paper rule."""
    p = planar_quadrotor_suite_bar
    guess = json.loads((REPO / "tests" / "data" / "planar_quadrotor_policy_guess.json").read_text())
    x0, X, U = np.array(guess["x0"]), np.array(guess["X"]), np.array(guess["U"])
    assert np.array_equal(x0, p.sets["test"].states[3])
    settings = _optimal(p)
    ctx = compile_problem(p, settings)
    r = solve_ptr(p, ctx.disc, ctx.sub, x0, X, U, settings, t_f=guess["t_f"])
    assert r.converged and 0 < r.paper_iterations <= r.iterations <= LIMIT, (r.status, r.iterations)
    refreshed = [(rec.iteration, rec.refreshed) for rec in r.records if rec.refreshed]
    assert refreshed and all(status == "NumericalError" for _, status in refreshed), refreshed
    assert len(r.records) == r.iterations  # every failure was solved in its own iteration
    assert node_defects(p, r.X, r.U, t_f=r.t_f).max() <= 1e-5
    assert max_violation(p, r.X[None], r.U[None])[0] <= 1e-6


def test_failed_update_is_solved_again_by_a_new_solver(clarabel_failure):
    """A failure of the updated solver (here InsufficientProgress forced on the 5th solve, from
    straight-line on the pendulum) is solved at once by a new solver on the same subproblem
    (a fresh write, the same reference and w_tr), and the iteration is recorded with the failed
    status in ``refreshed``; the iterations before it are those of the undisturbed run."""
    p = load_problem(REPO / "problems" / "pendulum_quick.yaml")
    settings = _optimal(p)
    ctx = compile_problem(p, settings)
    x0 = p.sets["test"].states[1]
    X, U = Interpolation(p).guess(x0)
    plain = solve_ptr(p, ctx.disc, ctx.sub, x0, X, U, settings)

    calls = clarabel_failure(5)
    r = solve_ptr(p, ctx.disc, ctx.sub, x0, X, U, settings)
    fifth = [i for i, c in enumerate(calls) if c == "solve"][4]
    assert calls[fifth + 1 : fifth + 3] == ["fresh", "solve"]  # the same iteration, a new solver
    rec = r.records[4]
    assert rec.iteration == 5 and rec.refreshed == "InsufficientProgress" and rec.status != "InsufficientProgress"
    assert [x.refreshed for x in r.records].count("InsufficientProgress") == 1
    assert rec.w_tr == plain.records[4].w_tr  # the same trust region, not a tighter retry
    assert [x.cost for x in r.records[:4]] == [x.cost for x in plain.records[:4]]
    assert r.converged and len(r.records) == r.iterations
