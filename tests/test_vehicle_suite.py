"""The vehicle suite (problems/*_quick.yaml written from their physics, docs/decisions/0033):
PTR from straight-line with the schema's defaults, checked independently of its RK4 map by
solve_ivp at the nodes, every constraint at the nodes and the ``continuous`` ones between them.

The default run takes the first two test states of each vehicle; the full table (every test
state, tools/bench_suite.py's) is marked slow."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from gps_casadi.dynamics.metrics import max_violation
from gps_casadi.dynamics.verify import between_nodes, node_defects
from gps_casadi.scp import trust_region
from gps_casadi.scp.initial import Interpolation
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.workspace import compile_problem
from gps_casadi.spec.problem import Problem, load_problem
from gps_casadi.spec.settings import AdaptiveTrustRegion

REPO = Path(__file__).resolve().parents[1]
NEW = [
    "cartpole_quick",
    "pendulum_quick",
    "planar_quadrotor_quick",
    "dubins_quick",
    "bicycle_quick",
    "spacecraft_quick",
    "gates_quadrotor_quick",
    "double_integrator_quick",
    "vessel_quick",
    "truck_trailer_quick",
]
# Not converged on every test state with the defaults (none since record 0040: the pendulum's
# test state 5, an infeasible stall at Σν = 0.03, converges after a restart from its rollout)
UNFINISHED: set[str] = set()
# `continuous: true` rows with a free final time, which the discretizer does not add yet
FREE_TIME_CONTINUOUS = {"planar_quadrotor_quick"}
# gps keys a suite file sets for its own vehicle, each a lever measured in its record; the rest of
# the quick recipe is tools/gps_weights.py's overlay
OWN_GPS = {"double_integrator_quick": {"on_policy"}}  # record 0053
LIMIT = 100


def _settings(problem: Problem):
    """The problem's own PTR settings with the optimal stop and both limits at 100 (the paper
    rule's iterate is the one where it first held in the same run)."""
    ptr = problem.ptr
    return dataclasses.replace(
        ptr, stop="optimal", max_iterations=LIMIT, optimal=dataclasses.replace(ptr.optimal, max_iterations=LIMIT)
    )


def _between_violation(problem: Problem, X: np.ndarray, U: np.ndarray, t_f: float | None, points: int = 20) -> float:
    """max normalized violation of the ``continuous`` constraints along the solve_ivp solution of
    every interval (input held), at ``points`` interior times; 0 without such constraints."""
    names = {c.name for c in problem.model.constraints if c.continuous > 0}
    rows = [j for j, v in enumerate(problem.model.violations) if v.name in names]
    if not rows:
        return 0.0
    c = problem.model.violation_function().map(points)
    worst = 0.0
    for k, Xs in enumerate(between_nodes(problem, X, U, points, 1e-10, 1e-10, t_f, interior=True)):
        worst = max(worst, float(np.asarray(c(Xs, np.repeat(U[k][:, None], points, axis=1)))[rows].max()))
    return worst


def _check_vehicle(name: str, n_states: int | None, between: bool = True) -> None:
    p = load_problem(REPO / "problems" / f"{name}.yaml")
    settings = _settings(p)
    ctx = compile_problem(p, settings)
    X0 = p.sets["test"].states if n_states is None else p.sets["test"].states[:n_states]
    for i, x0 in enumerate(X0):
        r = solve_ptr(p, ctx.disc, ctx.sub, x0, *Interpolation(p).guess(x0), settings)
        assert r.converged and 0 < r.paper_iterations <= r.iterations <= LIMIT, (name, i, r.status, r.iterations)
        assert node_defects(p, r.X, r.U, t_f=r.t_f).max() <= 1e-5, (name, i)
        assert max_violation(p, r.X[None], r.U[None])[0] <= 1e-6, (name, i)
        if between:
            assert _between_violation(p, r.X, r.U, r.t_f) <= 1e-3, (name, i)


@pytest.mark.parametrize("name", NEW)
def test_suite_problem_sets_only_physics_cost_horizon_and_input_guess(name):
    """A suite problem is what a new user writes: no PTR weight, tolerance, limit or mode; of
    GPS only the keys its vehicle's record measured (OWN_GPS)."""
    data = yaml.safe_load((REPO / "problems" / f"{name}.yaml").read_text())
    assert set(data) <= {"model", "parameters", "horizon", "boundary", "cost", "ptr", "initial_states", "gps"}
    assert set(data.get("ptr") or {}) <= {"guess_input"}
    assert set(data.get("gps") or {}) <= OWN_GPS.get(name, set())
    assert 5 <= len(load_problem(REPO / "problems" / f"{name}.yaml").sets["test"].states) <= 20


@pytest.mark.parametrize("name", NEW)
def test_suite_vehicle_converges_with_the_defaults(name):
    """Two test states per vehicle, both stops within 100 iterations, the independent checks
    (between the nodes where the discretizer imposes ``continuous`` rows: fixed t_f)."""
    _check_vehicle(name, 2, between=name not in FREE_TIME_CONTINUOUS)


@pytest.mark.parametrize("name", sorted(FREE_TIME_CONTINUOUS))
def test_continuous_rows_hold_between_the_nodes_with_a_free_final_time(name):
    """The planar quadrotor's keep-out circles, tilt and floor are declared ``continuous``; with
    its free t_f the between-node rows are on the dilated interval, so the converged trajectory
    holds them between the nodes too (before they were dropped: 8.6e-2 normalized,
    docs/results/2026-12-23/suite.md)."""
    _check_vehicle(name, 2)


@pytest.mark.slow
@pytest.mark.parametrize(
    "name",
    [
        pytest.param(n, marks=pytest.mark.xfail(strict=True, reason="one locally infeasible state (record 0035)"))
        if n in UNFINISHED
        else n
        for n in NEW
    ],
)
def test_suite_vehicle_converges_on_every_test_state(name):
    _check_vehicle(name, None, between=name not in FREE_TIME_CONTINUOUS)


def test_probe_relaxes_a_kept_weight_after_probe_after_steps():
    """ρ between the thresholds keeps w_tr; the probe_after-th such accepted step in a row
    relaxes it by grow (within w_tr_min), and the count starts over; 0 never probes."""
    s = AdaptiveTrustRegion(probe_after=3)
    assert trust_region.probe(4.0, 0, s) == (4.0, 1)
    assert trust_region.probe(4.0, 1, s) == (4.0, 2)
    assert trust_region.probe(4.0, 2, s) == (2.0, 0)
    assert trust_region.probe(s.w_tr_min, 2, s) == (s.w_tr_min, 0)
    off = AdaptiveTrustRegion(probe_after=0)
    assert trust_region.probe(4.0, 99, off) == (4.0, 100)


def test_floor_is_lowered_only_for_a_run_that_creeps():
    """w_tr_min holds for creep_after iterations and after the paper rule; then creep_floor."""
    s = AdaptiveTrustRegion(creep_after=20, creep_floor=1e-5)
    assert trust_region.floor_rule(s, 20, False).w_tr_min == s.w_tr_min
    assert trust_region.floor_rule(s, 21, False).w_tr_min == 1e-5
    assert trust_region.floor_rule(s, 21, True).w_tr_min == s.w_tr_min
    assert trust_region.update(1e-3, 0.9, trust_region.floor_rule(s, 21, False))[0] == 5e-4
    assert trust_region.update(1e-3, 0.9, s)[0] == s.w_tr_min


def test_a_rejected_step_raises_the_weight_until_it_binds():
    """After a rejected step with predicted decrease P and trust-region term T the weight is at
    least grow · w_tr · P / T (the same step would cost more than staying), and grow^n's value
    where that is larger; nothing without a positive P or T."""
    s = AdaptiveTrustRegion(grow=2.0)
    assert trust_region.binding_weight(1e-5, 1.0, 1e-4, s) == pytest.approx(2e-5 * 1e4)
    assert trust_region.binding_weight(1.0, 1.0, 1.0, s) == 2.0
    assert trust_region.binding_weight(1.0, 1e9, 1e-9, s) == s.w_tr_max
    assert trust_region.binding_weight(1.0, -1.0, 1.0, s) == 1.0
    assert trust_region.binding_weight(1.0, 1.0, 0.0, s) == 1.0


def test_extrapolation_follows_the_ratio_only_at_the_weight_floor():
    """α = min(extrapolate, 1 / (2 − ρ)) for ρ > relax_above at w_tr_min, else 1."""
    s = AdaptiveTrustRegion(extrapolate=4.0)
    assert trust_region.extrapolation(1.5, s.w_tr_min, s) == pytest.approx(2.0)
    assert trust_region.extrapolation(1.95, s.w_tr_min, s) == 4.0
    assert trust_region.extrapolation(2.5, s.w_tr_min, s) == 4.0
    assert trust_region.extrapolation(0.7, s.w_tr_min, s) == 1.0
    assert trust_region.extrapolation(1.5, 2 * s.w_tr_min, s) == 1.0
    assert trust_region.extrapolation(1.5, s.w_tr_min, AdaptiveTrustRegion(extrapolate=1.0)) == 1.0


def test_the_first_rejected_step_is_kept_on_trial():
    """From the straight line the cart-pole's first step raises the merit (ρ < 0): the watchdog
    keeps it (the record says accepted) because the next iterate's merit, at that step's price,
    is below the guess's; without the watchdog it is rejected."""
    p = load_problem(REPO / "problems" / "cartpole_quick.yaml")
    x0 = p.sets["test"].states[0]
    for watchdog, accepted in ((1, True), (0, False)):
        ptr = dataclasses.replace(
            p.ptr, max_iterations=3, adaptive=dataclasses.replace(p.ptr.adaptive, watchdog=watchdog)
        )
        ctx = compile_problem(p, ptr)
        r = solve_ptr(p, ctx.disc, ctx.sub, x0, *Interpolation(p).guess(x0), ptr)
        assert r.records[0].rho < 0 and r.records[0].accepted is accepted
