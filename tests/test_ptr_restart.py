"""PTR's restart after an infeasible stall (``ptr.restart``, docs/decisions/0040): the stall test,
the rollout it restarts from, the setting's resolution, the pendulum swing-up state it converges
and the states it leaves bitwise alone."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from gps_casadi.cli import why
from gps_casadi.dynamics.verify import node_defects
from gps_casadi.scp import trust_region
from gps_casadi.scp.initial import Interpolation, input_rollout
from gps_casadi.scp.ptr import PTRResult, solve_ptr
from gps_casadi.scp.workspace import compile_problem
from gps_casadi.spec.problem import Problem, load_problem
from gps_casadi.spec.settings import PTRSettings

REPO = Path(__file__).resolve().parents[1]
LIMIT = 100  # both stops' limit of the suite table (tools/bench_suite.py)
STALLED = 5  # the pendulum's test state that stalls at Σν = 0.0295 without a restart (record 0035)


def _pendulum() -> Problem:
    return load_problem(REPO / "problems" / "pendulum_quick.yaml")


def _suite_settings(problem: Problem, **ptr: object) -> PTRSettings:
    """The problem's own PTR settings (``ptr`` fields replaced) with the optimal stop and both
    limits at 100, as in the suite table: the paper rule's iterate is where it first held."""
    base = dataclasses.replace(problem.ptr, **ptr)
    return dataclasses.replace(
        base, stop="optimal", max_iterations=LIMIT, optimal=dataclasses.replace(base.optimal, max_iterations=LIMIT)
    )


def _solve(problem: Problem, settings: PTRSettings, state: int) -> PTRResult:
    ctx = compile_problem(problem, settings)
    x0 = problem.sets["test"].states[state]
    return solve_ptr(problem, ctx.disc, ctx.sub, x0, *Interpolation(problem).guess(x0), settings)


def test_infeasible_stall_needs_a_constant_nu_above_eps_at_steps_within_eps_tr():
    """ν > ε_ν constant to 1 % over the window at steps ≤ ε_tr: a stall; ν falling 10 % per
    iteration, one step above ε_tr, ν at ε_ν, a shorter history, or an own defect below ν: not."""
    nu, steps = [0.0295, 0.02951, 0.0295], [5e-5, 6e-8, 6e-11]
    assert trust_region.infeasible_stall(nu, steps, 1e-6, 1e-3)
    assert trust_region.infeasible_stall(nu, steps, 1e-6, 1e-3, own_defect=0.0295)
    assert not trust_region.infeasible_stall(nu, steps, 1e-6, 1e-3, own_defect=0.02)
    assert not trust_region.infeasible_stall([0.1, 0.09, 0.081], steps, 1e-6, 1e-3)
    assert not trust_region.infeasible_stall(nu, [5e-5, 2e-3, 6e-11], 1e-6, 1e-3)
    assert not trust_region.infeasible_stall([1e-6, 1e-6, 1e-6], steps, 1e-6, 1e-3)
    assert not trust_region.infeasible_stall(nu[:2], steps[:2], 1e-6, 1e-3)


@pytest.mark.parametrize(
    "trust, restart, expected",
    [("adaptive", "auto", 2), ("fixed", "auto", 0), ("fixed", "on", 2), ("adaptive", "off", 0)],
)
def test_restart_auto_is_on_with_the_adaptive_trust_region_only(trust, restart, expected):
    assert PTRSettings(trust_region=trust, restart=restart).restarts == expected


def test_rocket_files_resolve_restart_off():
    """The rocket's pinned paper settings (the fixed trust region: rocket_paper.yaml and the files
    that extend it) read no restart: their golden iterates are the paper algorithm's.
    problems/rocket.yaml runs the schema's PTR, the restart on (record 0043)."""
    paths = sorted((REPO / "problems").glob("rocket_*.yaml"))
    assert paths
    for path in paths:
        assert load_problem(path).ptr.restarts == 0, path.name
    assert load_problem(REPO / "problems" / "rocket.yaml").ptr.restarts == 2


def test_input_rollout_has_no_defect():
    """x_{k+1} = F(x_k, u_k) with PTR's own map: its defect is round-off, its x_0 the one given."""
    p = _pendulum()
    ctx = compile_problem(p, p.ptr)
    x0 = p.sets["test"].states[0]
    U = np.random.default_rng(0).uniform(-4.0, 4.0, (p.K, p.model.nu))
    X = input_rollout(ctx.disc, x0, U)
    assert np.array_equal(X[0], x0)
    assert np.abs(X[1:] - ctx.disc.step_all(X, U)).max() <= 1e-12


def test_pendulum_stalled_state_converges_with_the_defaults_after_one_restart():
    """The state that ends at Σν = 0.0295 with a zero step without a restart (record 0035)
    converges in both stops within 100 iterations with the defaults; its log says where and why
    it restarted; the optimal stop's iterate meets the dynamics (solve_ivp) to 1e-5."""
    p = _pendulum()
    off = _solve(p, _suite_settings(p, restart="off"), STALLED)
    assert not off.converged and off.records[-1].vc > 1e-2
    r = _solve(p, _suite_settings(p), STALLED)
    assert r.converged and 0 < r.paper_iterations <= r.iterations <= LIMIT, (r.status, r.iterations)
    notes = [(rec.iteration, rec.restart) for rec in r.records if rec.restart]
    assert len(notes) == 1 and notes[0][1].startswith("infeasible stall at iteration")
    assert "restart 1 of 2 from the rollout" in notes[0][1]
    assert [rec.iteration for rec in r.records] == list(range(1, r.iterations + 1))  # the limit counts them all
    assert node_defects(p, r.X, r.U).max() <= 1e-5
    log = r.log()
    assert why.restarts_of(log) == (f"iteration {notes[0][0]}: {notes[0][1]}",)


@pytest.mark.parametrize("name, state", [("pendulum_quick", 0), ("cartpole_quick", 0), ("double_integrator_quick", 0)])
def test_a_state_converging_without_restart_is_bitwise_unchanged(name, state):
    """The mechanism on (the default) or off: the same iterates, bit for bit, on states that
    converge without it (a swing-up that creeps, one restored from an infeasible guess, a free t_f)."""
    p = load_problem(REPO / "problems" / f"{name}.yaml")
    on, off = _solve(p, _suite_settings(p), state), _solve(p, _suite_settings(p, restart="off"), state)
    assert on.converged and off.converged
    assert not any(rec.restart for rec in on.records)
    assert on.iterations == off.iterations and on.paper_iterations == off.paper_iterations
    assert np.array_equal(on.X, off.X) and np.array_equal(on.U, off.U) and on.t_f == off.t_f
    assert [rec.cost for rec in on.records] == [rec.cost for rec in off.records]


def test_why_names_an_infeasible_stall_and_the_restart_setting():
    """solve's account of a run that ended stalled: the suggestion says it is the linearization's
    least residual and how to restart; with restarts spent, how many were made."""
    p = _pendulum()
    settings = _suite_settings(p, restart="off")
    r = _solve(p, settings, STALLED)
    text = why.suggestion(settings, r.status, r.log(), r.records[-1].vc, 0.0, (), "failures")
    assert text.startswith("an infeasible stall") and "ptr: {restart: on}" in text
    spent = _suite_settings(p, max_restarts=1)
    assert "1 of ptr.max_restarts 1 restarts made" in why.suggestion(
        spent,
        "max_iterations",
        [{**rec, "restart": "x"} if i == 8 else rec for i, rec in enumerate(r.log())],
        0.03,
        0.0,
        (),
        "failures",
    )
