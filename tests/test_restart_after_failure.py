"""PTR's restart after a subproblem that fails with the retries spent (``ptr.restart``,
docs/decisions/0049): the planar quadrotor's state that the seed-1 GPS policy left at the creep
floor in NumericalError, and a constructed failure on the pendulum swing-up."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from gps_casadi.dynamics.metrics import max_violation
from gps_casadi.dynamics.verify import node_defects
from gps_casadi.scp.initial import Interpolation
from gps_casadi.scp.ptr import PTRResult, solve_ptr
from gps_casadi.scp.workspace import compile_problem
from gps_casadi.spec.problem import Problem, load_problem
from gps_casadi.spec.settings import PTRSettings

REPO = Path(__file__).resolve().parents[1]
LIMIT = 50  # the evaluation's ptr.max_iterations, at which the suite bar counts convergence
POLICY_STATE = 7  # the suite bar's seed-1 test state (docs/results/2026-12-24/gps-suite-bar-2.md)


def _settings(problem: Problem, stop: str, limit: int, **ptr: object) -> PTRSettings:
    """The problem's PTR settings (``ptr`` fields replaced) with ``stop`` and both limits at ``limit``."""
    base = dataclasses.replace(problem.ptr, **ptr)
    return dataclasses.replace(
        base, stop=stop, max_iterations=limit, optimal=dataclasses.replace(base.optimal, max_iterations=limit)
    )


def _policy_run(problem: Problem, **ptr: object) -> PTRResult:
    """PTR (paper stop, limit 50) from the seed-1 policy's rollout for test state 7, committed as
    tests/data/planar_quadrotor_policy_state7.npz (x0, X, U, t_f: what `solve --init RUN_DIR` starts from)."""
    guess = np.load(REPO / "tests" / "data" / "planar_quadrotor_policy_state7.npz")
    x0 = guess["x0"]
    assert np.array_equal(x0, problem.sets["test"].states[POLICY_STATE])
    settings = _settings(problem, "paper", LIMIT, **ptr)
    ctx = compile_problem(problem, settings)
    return solve_ptr(problem, ctx.disc, ctx.sub, x0, guess["X"], guess["U"], settings, t_f=float(guess["t_f"]))


def test_planar_quadrotor_policy_state_restarts_after_failures_at_the_creep_floor(planar_quadrotor_suite_bar):
    """The policy's run reaches the creep floor (w_tr 1e-5) feasible and near the optimum; there
    its subproblems fail on the updated and on a new solver until the retries are spent. It
    restarts from the rollout of its inputs at the first w_tr and meets the paper rule within 50
    iterations at the cost of straight-line's converged run (both a local optimum of the same
    descent: within 1e-5 relative), meeting the dynamics (solve_ivp) and the constraints. Before,
    the run ended there in NumericalError without the paper rule."""
    p = planar_quadrotor_suite_bar
    r = _policy_run(p)
    assert r.converged and r.status == "converged" and r.iterations <= LIMIT, (r.status, r.iterations)
    restarts = [rec for rec in r.records if rec.restart]
    assert len(restarts) == 1 and restarts[0].restart.startswith("subproblem NumericalError"), restarts
    first = restarts[0]
    assert first.w_tr == p.ptr.w_tr  # the new run starts at the first weight
    before = [rec for rec in r.records if rec.iteration < first.iteration]
    assert min(rec.w_tr for rec in before) <= p.ptr.adaptive.creep_floor  # the failures came at the floor
    assert all(rec.vc <= p.ptr.eps_nu for rec in before[-3:])  # ... from a feasible iterate

    settings = _settings(p, "paper", LIMIT)
    ctx = compile_problem(p, settings)
    x0 = p.sets["test"].states[POLICY_STATE]
    line = solve_ptr(p, ctx.disc, ctx.sub, x0, *Interpolation(p).guess(x0), settings)
    assert line.converged
    J, J_line = p.cost(r.X, r.U, r.t_f), p.cost(line.X, line.U, line.t_f)
    assert abs(J - J_line) <= 1e-5 * abs(J_line), (J, J_line)
    assert node_defects(p, r.X, r.U, t_f=r.t_f).max() <= 1e-5
    assert max_violation(p, r.X[None], r.U[None])[0] <= 1e-6


def test_planar_quadrotor_policy_state_still_fails_with_restarts_off(planar_quadrotor_suite_bar):
    """``ptr.restart: off`` keeps the run of before: NumericalError, no restart, no paper rule."""
    r = _policy_run(planar_quadrotor_suite_bar, restart="off")
    assert not r.converged and r.status == "NumericalError" and r.paper_iterations < 0
    assert not any(rec.restart for rec in r.records)


FAIL_FROM = 5  # the first Clarabel solve reported failed (the solver updated in place by then)
FAILED_SOLVES = 8  # one iteration's solve and its new solver's, for the iteration and each of its 3 retries


def _pendulum_run(**ptr: object) -> tuple[Problem, PTRResult]:
    """PTR from straight-line on the pendulum swing-up's test state 0 (optimal stop, limits 100)."""
    p = load_problem(REPO / "problems" / "pendulum_quick.yaml")
    settings = _settings(p, "optimal", 100, **ptr)
    ctx = compile_problem(p, settings)
    x0 = p.sets["test"].states[0]
    return p, solve_ptr(p, ctx.disc, ctx.sub, x0, *Interpolation(p).guess(x0), settings)


def test_failure_with_retries_spent_restarts_from_the_rollout(clarabel_failure):
    """Iteration 5's subproblem fails on the updated solver, on a new one and on its three retries
    (iterations 6-8, each with a new solver too): the run restarts after them, from the rollout of the accepted
    reference's inputs, at the first w_tr with a new solver, the records and iteration count kept,
    and converges; the iterations before are those of the undisturbed run."""
    _, plain = _pendulum_run()
    calls = clarabel_failure(FAIL_FROM, FAILED_SOLVES)
    p, r = _pendulum_run()
    assert r.converged and r.paper_iterations > 0
    # iteration 5 and its retries, iterations 6-8 (each retry takes an iteration), have no record
    rec = r.records[4]
    assert rec.iteration == 9 and [x.iteration for x in r.records if x.restart] == [9]
    assert rec.restart.startswith("subproblem InsufficientProgress at iteration 8") and rec.w_tr == p.ptr.w_tr
    solves = [i for i, c in enumerate(calls) if c == "solve"]
    assert calls[solves[FAIL_FROM + FAILED_SOLVES - 2] + 1] == "fresh"  # the restart's write: a new solver
    assert len(r.records) == r.iterations - 4
    assert [x.cost for x in r.records[:4]] == [x.cost for x in plain.records[:4]]


def test_failure_with_retries_spent_ends_the_run_with_restarts_off(clarabel_failure):
    """With ``ptr.restart: off`` the same failure ends the run in its status, as before."""
    clarabel_failure(FAIL_FROM, FAILED_SOLVES)
    _, r = _pendulum_run(restart="off")
    assert not r.converged and r.status == "InsufficientProgress" and r.failed_iteration == 8
