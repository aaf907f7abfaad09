"""The per-process compiled problem (gps_casadi.scp.workspace): one per file contents and
subproblem settings, keyed by what the subproblem reads."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gps_casadi.scp.batch import solve_batch
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.subproblem import Subproblem, SubproblemSettings
from gps_casadi.scp.workspace import ProblemRef, compile_problem, problem_discretizer, workspace_of
from gps_casadi.spec.settings import PTRSettings
from gps_casadi.util.parallel import SerialExecutor


@pytest.mark.parametrize("field, value", [("scaling", "auto"), ("buffers", "on")])
def test_batch_after_a_batch_with_other_subproblem_settings(quick_problem, compiled_disc, field, value):
    """Two batches in one process that differ only in a setting the subproblem reads: the second
    solves what a subproblem built from its own settings solves, not the first one's layout."""
    p, disc = quick_problem, compiled_disc[0]
    x0 = p.sets["test"].states[:1]
    guesses = [interpolation(p, "straight-line").guess(x) for x in x0]
    first = p.ptr.with_overrides(max_iterations=3)
    second = dataclasses.replace(first, **{field: value})
    assert getattr(second, field) != getattr(first, field)
    solve_batch(p, x0, guesses, first, SerialExecutor())
    res = solve_batch(p, x0, guesses, second, SerialExecutor())
    alone = solve_ptr(p, disc, Subproblem(p, disc.sym, second), x0[0], *guesses[0], second)
    assert res.iterations[0] == alone.iterations
    assert np.array_equal(res.X[0], alone.X), f"max |ΔX| {np.max(np.abs(res.X[0] - alone.X)):.3g}"
    assert np.array_equal(res.U[0], alone.U), f"max |ΔU| {np.max(np.abs(res.U[0] - alone.U)):.3g}"


def _fingerprint(sub: Subproblem) -> list:
    """Everything a subproblem's settings can change, before any write: the layout (columns,
    rows, cones, gathers), the matrices and vectors it starts from, the vc prices, the scaling,
    the default w_ν and Clarabel's settings."""
    lay, sc = sub.lay, sub.scaling
    arrays = [sub.A.indptr, sub.A.indices, sub.A.data, sub.P.indptr, sub.P.indices, sub.P.data, sub.q, sub.b]
    arrays += [lay.gather, lay.var.x_index, lay.var.u_index, sub._vc_q, sc.vc_price(), sc.vb_price()]
    settings = {k: getattr(sub.settings, k) for k in dir(sub.settings) if not k.startswith("_")}
    return [
        [np.asarray(a).tobytes() for a in arrays],
        [(type(c).__name__, c.dim) for c in lay.cones],
        sub.w_nu,
        {k: v for k, v in settings.items() if not callable(v)},
    ]


# one other valid value of every declared field (the quick problem's are the first)
OTHER_VALUES = {
    "nu_scale": 0.5,
    "buffers": "on",
    "quaternion_final": "vector",
    "scaling": "auto",
    "clarabel": (("max_iter", 7),),
    "w_nu": 123.0,
    "curvature": "lagrangian",
}


def test_subproblem_reads_only_its_declared_settings(quick_problem, compiled_disc):
    """Every PTR setting that SubproblemSettings does not declare replaced by an object nothing
    can compute with: the same key and the same subproblem (so nothing reads them); each declared
    one changed: another key and another subproblem."""
    p, sym = quick_problem, compiled_disc[0].sym
    declared = {f.name for f in dataclasses.fields(SubproblemSettings)}
    assert declared == set(OTHER_VALUES), "give every declared field another value here"
    assert declared <= {f.name for f in dataclasses.fields(PTRSettings)}
    base = p.ptr
    others = {f.name: object() for f in dataclasses.fields(PTRSettings) if f.name not in declared}
    assert others, "PTRSettings holds settings the subproblem does not read"
    blind = dataclasses.replace(base, **others)
    assert SubproblemSettings.of(blind) == SubproblemSettings.of(base)
    reference = _fingerprint(Subproblem(p, sym, base))
    assert _fingerprint(Subproblem(p, sym, blind)) == reference
    assert _fingerprint(Subproblem(p.with_settings(ptr=blind), sym)) == reference  # nor problem.ptr's
    for name, value in OTHER_VALUES.items():
        assert getattr(base, name) != value, name
        changed = dataclasses.replace(base, **{name: value})
        assert SubproblemSettings.of(changed) != SubproblemSettings.of(base), name
        assert _fingerprint(Subproblem(p, sym, changed)) != reference, name


def test_compile_problem_is_built_once_per_contents_and_subproblem_settings(quick_problem):
    """One (problem, discretizer, subproblem) per (file contents, SubproblemSettings) in a
    process: a setting the subproblem does not read shares it, one it reads does not, and a
    worker rebuilding the problem from its contents gets the same objects."""
    p = quick_problem
    ws = compile_problem(p)
    assert ws.problem is p and ws.key == (p.sources.digest(), SubproblemSettings.of(p.ptr))
    assert problem_discretizer(p)[0] is ws.disc and ws.sub.sym is ws.disc.sym
    moved = p.with_settings(ptr=p.ptr.with_overrides(w_tr=2.0, stop="optimal"))
    shared = compile_problem(moved)
    assert shared.problem is moved and shared.sub is ws.sub and shared.disc is ws.disc
    own = compile_problem(p, p.ptr.with_overrides(scaling="auto"))
    assert own.sub is not ws.sub and own.disc is ws.disc and not own.sub.scaling.identity
    assert workspace_of(ProblemRef.of(p), p.ptr).sub is ws.sub
