"""The optimal mode's plain PTR steps per trajectory (gps_casadi.learning.gps._update_task):
``gps.optimal_steps: auto`` stops a trajectory after the first step that moved its reference by
less than PTR's own stop measures, an integer count is taken exactly (decision record 0038)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gps_casadi.errors import SpecError
from gps_casadi.learning.gps import (
    GPSItem,
    GPSRun,
    _update_task,
    lqr_weights,
    problem_scaling,
    sigma_vectors,
)
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.subproblem import Subproblem
from gps_casadi.scp.workspace import ProblemRef, problem_discretizer
from gps_casadi.spec.problem import Problem, load_problem
from gps_casadi.spec.settings import AUTO_OPTIMAL_STEPS
from gps_casadi.util.parallel import SerialExecutor

REPO = Path(__file__).resolve().parents[1]
# linear dynamics, a quadratic cost and keep-out rows: its plain steps settle within a few (record 0038)
QUAD = REPO / "problems" / "quadrotor_quick.yaml"


@pytest.fixture(scope="module")
def paper_solution():
    """A training state's straight-line PTR solution at the paper's rule: near the optimum, not at
    it (the references of ``gps.start: solutions``)."""
    p = load_problem(QUAD)
    disc, _ = problem_discretizer(p)
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    r = solve_ptr(p, disc, Subproblem(p, disc.sym), x0, X, U, p.ptr)
    assert r.converged
    return p, x0, r.X, r.U


def _item(p: Problem, x0: np.ndarray, X: np.ndarray, U: np.ndarray, steps: int, auto: bool) -> GPSItem:
    """One trajectory's update from (X, U) with the policy's target half an input scale off ū,
    so that the penalized step moves the reference away and the plain steps bring it back
    (closer targets: the first plain step already settles)."""
    sig, sig_e = sigma_vectors(p)
    return GPSItem(
        problem=ProblemRef.of(p),
        ptr=p.ptr,
        index=0,
        x0=x0,
        t_f=None,
        t_target=None,
        X=X,
        U=U,
        U_target=U + 0.5 * problem_scaling(p).u,
        w_trp=p.gps.w_trp,
        w_nu=p.ptr.w_nu,
        lqr=lqr_weights(p),
        sigma=sig,
        sigma_euler=sig_e,
        S=2,
        seed=0,
        iteration=0,
        optimal_steps=steps,
        optimal_w_tr=p.gps.optimal_w_tr,
        X_policy=None,
        project_labels=False,
        optimal_until_settled=auto,
    )


def _settled_after(p: Problem, X0: np.ndarray, U0: np.ndarray, X1: np.ndarray, U1: np.ndarray) -> bool:
    """The stated measure, written out: Σ_k ‖S_x⁻¹ Δx_k‖² + ‖S_u⁻¹ Δu_k‖² ≤ ε_tr,
    |J₁ − J₀| ≤ rel_cost_tol |J₁| and max |S_x⁻¹ (x_{k+1} − F(x_k, u_k))| ≤ defect_tol at (X1, U1)."""
    sc = problem_scaling(p)
    disc, _ = problem_discretizer(p)
    dtr = np.sum(((X1 - X0) / sc.x) ** 2) + np.sum(((U1 - U0) / sc.u) ** 2)
    J0, J1 = p.cost(X0, U0, None), p.cost(X1, U1, None)
    defect = np.abs((X1[1:] - disc.step_all(X1, U1)) / sc.x).max()
    opt = p.ptr.optimal
    return bool(dtr <= p.ptr.eps_tr and abs(J1 - J0) <= opt.rel_cost_tol * abs(J1) and defect <= opt.defect_tol)


def test_auto_stops_after_the_first_step_that_moved_nothing(paper_solution):
    """The iterates of fixed counts 0, 1, …, 10 are the steps of one loop (each update is seeded
    and starts a fresh solver); ``auto`` stops after the first step j whose move from iterate j−1
    meets the stated measure, and returns iterate j and its samples bitwise."""
    p, x0, X, U = paper_solution
    fixed = [_update_task(_item(p, x0, X, U, n, False)) for n in range(AUTO_OPTIMAL_STEPS + 1)]
    assert all(r["ok"] for r in fixed)
    expected = next(
        j
        for j in range(1, AUTO_OPTIMAL_STEPS + 1)
        if _settled_after(p, fixed[j - 1]["X"], fixed[j - 1]["U"], fixed[j]["X"], fixed[j]["U"])
    )
    assert 1 < expected < AUTO_OPTIMAL_STEPS  # the first step moves the reference, a later one does not
    auto = _update_task(_item(p, x0, X, U, AUTO_OPTIMAL_STEPS, True))
    assert auto["optimal_steps"] == expected
    np.testing.assert_array_equal(auto["X"], fixed[expected]["X"])
    np.testing.assert_array_equal(auto["Xs"], fixed[expected]["Xs"])
    np.testing.assert_array_equal(auto["Us"], fixed[expected]["Us"])


def test_an_integer_count_is_taken_exactly(paper_solution):
    """A fixed count takes every step, also those after the reference settled: 10 steps end
    elsewhere (bitwise) than the ``auto`` exit, and each count reports itself."""
    p, x0, X, U = paper_solution
    counts = [_update_task(_item(p, x0, X, U, n, False))["optimal_steps"] for n in (0, 3, 10)]
    assert counts == [0, 3, 10]
    ten = _update_task(_item(p, x0, X, U, 10, False))
    auto = _update_task(_item(p, x0, X, U, 10, True))
    assert auto["optimal_steps"] < 10 and not np.array_equal(ten["X"], auto["X"])


def test_auto_is_a_setting_and_the_log_records_the_mean_steps(tmp_path):
    """``optimal_steps: auto`` reads as at most AUTO_OPTIMAL_STEPS until settled (an integer is
    not), and a GPS iteration's log holds the mean steps its trajectories took."""
    p = load_problem(QUAD)
    auto = replace(p.gps, optimal_steps="auto", mode="optimal", max_iterations=1, min_iterations=1)
    assert auto.optimal_until_settled and auto.optimal_steps_at(3) == AUTO_OPTIMAL_STEPS
    assert not replace(auto, optimal_steps=10).optimal_until_settled
    q = p.with_settings(gps=replace(auto, train=replace(auto.train, steps=20), baseline="none"))
    st = GPSRun(q, tmp_path / "run", SerialExecutor(), say=lambda s: None).run()
    steps = st.logs[0]["optimal_steps"]
    assert 1 <= steps < AUTO_OPTIMAL_STEPS
    paper = p.with_settings(gps=replace(auto, mode="paper", train=replace(auto.train, steps=20)))
    assert (
        GPSRun(paper, tmp_path / "paper", SerialExecutor(), say=lambda s: None).run().logs[0]["optimal_steps"] is None
    )


def test_a_word_other_than_auto_is_refused_with_the_choices(tmp_path):
    """``gps.optimal_steps: sometimes`` is one line naming the file, line and key, with what it accepts."""
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"extends: {QUAD}\ngps:\n  optimal_steps: sometimes\n")
    with pytest.raises(SpecError) as err:
        load_problem(bad)
    text = str(err.value)
    assert "bad.yaml:3" in text and "gps.optimal_steps" in text
    assert "must be an integer >= 0, a list of them, or auto, got 'sometimes'" in text
