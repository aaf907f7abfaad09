"""spec.problem.tail_problem: the remaining horizon from node k as a problem of its own."""

from __future__ import annotations

import numpy as np
import pytest

from gps_casadi.errors import InputError
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.workspace import compile_problem
from gps_casadi.spec.problem import load_problem, tail_problem


def test_tail_keeps_every_interval(quick_problem):
    p = quick_problem
    k = 4
    t = tail_problem(p, k)
    assert t.K == p.K - k
    # the same Δt per interval and the same RK4 substeps: the same discrete map
    assert t.t_f / (t.K - 1) == pytest.approx(p.t_f / (p.K - 1), rel=1e-15)
    assert t.settings.horizon.substeps == p.settings.horizon.substeps
    assert t.final_fixed == p.final_fixed
    np.testing.assert_array_equal(t.cost_terminal, p.cost_terminal)
    assert tail_problem(p, 0) is p


def test_tail_of_an_optimum_is_the_tails_optimum(quick_problem):
    """Bellman: PTR on the tail from the optimum's own state at node k, started from the
    optimum's tail, stops at once on the same inputs, and its RK4 map is the full problem's."""
    p = quick_problem
    full = compile_problem(p, p.ptr)
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    opt = solve_ptr(p, full.disc, full.sub, x0, X, U, p.ptr.with_overrides(stop="optimal"))
    assert opt.converged
    k = p.K // 2
    t = tail_problem(p, k)
    ws = compile_problem(t, t.ptr)
    for j in range(t.K - 1):  # interval j of the tail is interval k + j of the problem
        np.testing.assert_allclose(
            ws.disc.step(j, opt.X[k + j], opt.U[k + j], None),
            full.disc.step(k + j, opt.X[k + j], opt.U[k + j], None),
            rtol=0,
            atol=1e-12,
        )
    r = solve_ptr(t, ws.disc, ws.sub, opt.X[k], opt.X[k:].copy(), opt.U[k:].copy(), t.ptr)
    assert r.converged and r.iterations == 1
    np.testing.assert_allclose(r.U, opt.U[k:], atol=1e-4 * np.abs(opt.U).max())
    assert t.cost(r.X, r.U) == pytest.approx(p.cost(opt.X, opt.U), abs=1e-6)  # the terminal cost -m_f


def test_tail_refuses_constraints_placed_from_the_start(quick_problem):
    import dataclasses

    c = quick_problem.model.constraints[0]
    moved = dataclasses.replace(c, where="first")
    model = dataclasses.replace(quick_problem.model, constraints=[moved, *quick_problem.model.constraints[1:]])
    with pytest.raises(InputError, match=rf"constraint {c.name!r} applies at where: 'first'"):
        tail_problem(dataclasses.replace(quick_problem, model=model), 2)


def test_tail_refuses_a_free_final_time_and_a_node_outside(repo, quick_problem):
    with pytest.raises(InputError, match="free final time"):
        tail_problem(load_problem(repo / "tests" / "data" / "dint_problem.yaml"), 3)
    with pytest.raises(InputError, match=rf"expected a node in 0\.\.{quick_problem.K - 2}"):
        tail_problem(quick_problem, quick_problem.K - 1)
