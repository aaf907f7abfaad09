"""One compiled problem per process: the problem, its discretizer and its subproblem, built once.

Everything the discretizer F reads (the model, t_f, K, the substeps, whether t_f is free) is
declared by the problem's files (``Problem.with_settings`` cannot replace the horizon), so one
discretizer serves every problem with the same file contents; the subproblem depends in addition
on the PTR settings it reads, :class:`~gps_casadi.scp.subproblem.SubproblemSettings` and nothing
else. :func:`compile_problem` hands out the one (problem, discretizer, subproblem) of each
(contents' digest, subproblem settings) in this process; :func:`problem_discretizer` the
discretizer alone, for rollouts. This module is the package's one caller of
:func:`~gps_casadi.dynamics.discretize.load_discretizer` (tests/test_architecture.py).

A work item carries a :class:`ProblemRef` (the contents of the files, never a path):
:func:`workspace_of` rebuilds the problem from it once per process, so a Dask worker on another
machine, started in another directory, computes the same bits as the local pool.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from ..dynamics.codegen import BuildResult, cache_root
from ..dynamics.discretize import Discretizer, load_discretizer
from ..dynamics.hessian import LagrangianHessian, load_lagrangian_hessian
from ..spec.problem import Problem, load_problem
from ..spec.settings import PTRSettings
from ..spec.sources import Sources
from .subproblem import Subproblem, SubproblemSettings


@dataclass(frozen=True)
class ProblemRef:
    """What a worker needs to rebuild a problem: the contents of its files and their digest."""

    digest: str
    sources: Sources

    @classmethod
    def of(cls, problem: Problem) -> ProblemRef:
        ref = cls(problem.sources.digest(), problem.sources)
        _PROBLEMS.setdefault(ref.digest, problem)  # this process has it already: no second load
        return ref


@dataclass(frozen=True, kw_only=True)
class Workspace:
    """A compiled problem: the problem, its discretizer and a subproblem for ``key``'s settings.

    The discretizer and the subproblem are this process's one copy for (digest, settings); the
    subproblem keeps a Clarabel solver between writes, and its first write of a trajectory is
    ``fresh`` (gps_casadi.scp.ptr), so what one user solved does not reach the next."""

    problem: Problem
    disc: Discretizer
    sub: Subproblem
    key: tuple[str, SubproblemSettings]


# (digest, compiled, cache folder, VM allowed) -> the discretizer and how it was built
_DISCRETIZERS: dict[tuple[str, bool, str, bool], tuple[Discretizer, BuildResult]] = {}
_PROBLEMS: dict[str, Problem] = {}
_HESSIANS: dict[tuple[str, str], LagrangianHessian] = {}
_WORKSPACES: dict[tuple[str, SubproblemSettings], Workspace] = {}


def _discretizer(
    problem: Problem, digest: str, compiled: bool = True, cache: str | Path | None = None, allow_vm: bool = True
) -> tuple[Discretizer, BuildResult]:
    # the cache folder resolved now: another $GPS_CASADI_CACHE is another build
    key = (digest, compiled, str(cache if cache is not None else cache_root()), allow_vm)
    if key not in _DISCRETIZERS:
        _DISCRETIZERS[key] = load_discretizer(
            problem.model,
            problem.t_f,
            problem.K,
            problem.substeps,
            compiled=compiled,
            cache=cache,
            allow_vm=allow_vm,
            free_time=problem.free_t_f is not None,
        )
    return _DISCRETIZERS[key]


def problem_discretizer(
    problem: Problem, *, compiled: bool = True, cache: str | Path | None = None, allow_vm: bool = True
) -> tuple[Discretizer, BuildResult]:
    """The problem's discretizer x_{k+1} = F(x_k, u_k) (the time-dilated map with a free final
    time) and its :class:`BuildResult`, built once per process per file contents: compiled into
    the cache (``cache``: another folder than the default), or on CasADi's VM without
    ``compiled``; ``allow_vm=False`` refuses the VM fallback (``build``)."""
    return _discretizer(problem, problem.sources.digest(), compiled, cache, allow_vm)


def lagrangian_hessian(problem: Problem) -> LagrangianHessian:
    """The problem's compiled Lagrangian blocks (``ptr.curvature: lagrangian``), built once per
    process per file contents, into the same cache as its discretizer."""
    key = (problem.sources.digest(), str(cache_root()))
    if key not in _HESSIANS:
        _HESSIANS[key] = load_lagrangian_hessian(problem.model, problem.t_f, problem.K, problem.substeps)
    return _HESSIANS[key]


def _workspace(problem: Problem, digest: str, ptr: PTRSettings | SubproblemSettings | None) -> Workspace:
    key = (digest, SubproblemSettings.of(ptr if ptr is not None else problem.ptr))
    if key not in _WORKSPACES:
        disc, _ = _discretizer(problem, digest)
        _WORKSPACES[key] = Workspace(problem=problem, disc=disc, sub=Subproblem(problem, disc.sym, key[1]), key=key)
    return _WORKSPACES[key]


def compile_problem(problem: Problem, ptr: PTRSettings | SubproblemSettings | None = None) -> Workspace:
    """This process's (problem, discretizer, subproblem) for ``problem`` with the subproblem
    settings of ``ptr`` (default: the problem's own), built on first use. The workspace holds the
    caller's ``problem`` (its settings may be another's with the same files: nothing the
    discretizer or the subproblem reads differs)."""
    ws = _workspace(problem, problem.sources.digest(), ptr)
    return ws if ws.problem is problem else replace(ws, problem=problem)


def workspace_of(ref: ProblemRef, ptr: PTRSettings | SubproblemSettings | None = None) -> Workspace:
    """The worker side of :func:`compile_problem`: the problem rebuilt from ``ref``'s contents
    (once per process; the one this process registered with :meth:`ProblemRef.of` if any)."""
    problem = _PROBLEMS.get(ref.digest)
    if problem is None:
        problem = _PROBLEMS[ref.digest] = load_problem(ref.sources)
    return _workspace(problem, ref.digest, ptr)
