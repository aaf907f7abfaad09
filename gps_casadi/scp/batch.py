"""Many initial states through the parallel map: PTR batches.

A work item carries the *contents* of the problem's files (:class:`ProblemRef`), its settings
objects and its arrays — never a path. Each process takes its compiled problem (the problem, the
discretizer from the cache, the subproblem) from :func:`gps_casadi.scp.workspace.workspace_of`,
built once per (problem contents, subproblem settings), so a Dask worker on another machine,
started in another directory, computes the same bits as the local pool.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import GpsCasadiError
from ..spec.problem import Problem
from ..spec.settings import PTRSettings
from .ptr import check_reference, solve_ptr
from .subproblem import Subproblem
from .workspace import ProblemRef, workspace_of


@dataclass(frozen=True, kw_only=True)
class PTRItem:
    """One state of a batch, as it travels to a worker (module level, so that it pickles)."""

    problem: ProblemRef  # the problem's file contents
    index: int  # the state's row in the batch
    x0: np.ndarray  # (nx,) the initial state
    X: np.ndarray  # (K, nx) the initial guess
    U: np.ndarray  # (K, nu)
    settings: PTRSettings  # with this state's iteration limit
    failure_dir: str | None = None  # where a failing subproblem is saved (None: nowhere)
    t_f: float | None = None  # the guess of a free final time (None: fixed, or the problem's guess)


@dataclass(kw_only=True)
class BatchResult:
    X: np.ndarray  # (n, K, nx)
    U: np.ndarray  # (n, K, nu)
    converged: np.ndarray  # (n,) bool
    iterations: np.ndarray  # (n,) int
    paper_iterations: np.ndarray
    status: np.ndarray  # (n,) str
    cost: np.ndarray  # (n,)
    X_paper: np.ndarray  # iterate at the paper's rule (NaN where it never held)
    U_paper: np.ndarray
    records: list[list[dict]]
    seconds: float
    t_f: np.ndarray | None = None  # (n,) the free final times (None: fixed)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {
            "converged": self.converged,
            "iterations": self.iterations,
            "status": self.status,
            "paper_iterations": self.paper_iterations,
            "cost": self.cost,
            "X_paper": self.X_paper,
            "U_paper": self.U_paper,
        }
        if self.t_f is not None:
            out["t_f"] = self.t_f
        return out


def _ptr_task(item: PTRItem) -> dict:
    """Worker side of :func:`solve_batch` (module level so that it pickles)."""
    ctx = workspace_of(item.problem, item.settings)
    failure_dir = item.failure_dir

    def on_failure(sub: Subproblem, it: int) -> None:
        if failure_dir:
            Path(failure_dir).mkdir(parents=True, exist_ok=True)
            sub.save(Path(failure_dir) / f"subproblem_{item.index:05d}_it{it:03d}.json")

    try:
        check_reference(item.X, item.U, ctx.problem.K, ctx.problem.model.nx, ctx.problem.model.nu)
        r = solve_ptr(
            ctx.problem,
            ctx.disc,
            ctx.sub,
            item.x0,
            item.X,
            item.U,
            item.settings,
            on_failure=on_failure,
            t_f=item.t_f,
        )
    except GpsCasadiError as exc:
        return {
            "index": item.index,
            "X": item.X,
            "U": item.U,
            "converged": False,
            "iterations": 0,
            "paper_iterations": -1,
            "status": f"error: {exc}",
            "records": [],
            "X_paper": None,
            "U_paper": None,
            "t_f": item.t_f,
        }
    return {
        "index": item.index,
        "X": r.X,
        "U": r.U,
        "converged": r.converged,
        "iterations": r.iterations,
        "paper_iterations": r.paper_iterations,
        "status": r.status,
        "records": r.log(),
        "X_paper": r.X_paper,
        "U_paper": r.U_paper,
        "t_f": r.t_f,
    }


def solve_batch(
    problem: Problem,
    states: np.ndarray,
    guesses: list[tuple[np.ndarray, np.ndarray]],
    settings: PTRSettings,
    executor: Any,
    failure_dir: str | None = None,
    progress: Callable[[int], None] | None = None,
    t_f: np.ndarray | None = None,
    limits: np.ndarray | None = None,
) -> BatchResult:
    """PTR from every initial state (rows of ``states``) with the given initial guesses (and,
    with a free final time, their final times ``t_f``; default the problem's guess).

    ``limits`` (one integer ≥ 1 per state) replaces ``settings.max_iterations`` state by state;
    a run is otherwise identical, so a limit only cuts it short."""
    t0 = time.perf_counter()
    ref = ProblemRef.of(problem)
    if limits is not None and (len(limits) != len(states) or np.min(limits, initial=1) < 1):
        raise AssertionError(f"internal: limits must be one integer >= 1 per state, got {limits}")
    items = [
        PTRItem(
            problem=ref,
            index=i,
            x0=np.asarray(x0, float),
            X=g[0],
            U=g[1],
            settings=settings if limits is None else replace(settings, max_iterations=int(limits[i])),
            failure_dir=failure_dir,
            t_f=None if t_f is None else float(t_f[i]),
        )
        for i, (x0, g) in enumerate(zip(states, guesses, strict=False))
    ]
    res = executor.map(_ptr_task, items, progress)
    n, K, nx, nu = len(res), problem.K, problem.model.nx, problem.model.nu
    nan = np.full((K, nx), np.nan), np.full((K, nu), np.nan)
    X = np.stack([r["X"] for r in res]) if n else np.zeros((0, K, nx))
    U = np.stack([r["U"] for r in res]) if n else np.zeros((0, K, nu))
    Xp = np.stack([r["X_paper"] if r["X_paper"] is not None else nan[0] for r in res]) if n else X.copy()
    Up = np.stack([r["U_paper"] if r["U_paper"] is not None else nan[1] for r in res]) if n else U.copy()
    T = np.array([r["t_f"] if r["t_f"] is not None else np.nan for r in res]) if problem.free_t_f is not None else None
    cost = np.array(
        [problem.cost(x, u, None if T is None else T[i]) for i, (x, u) in enumerate(zip(X, U, strict=False))]
    )
    return BatchResult(
        X=X,
        U=U,
        converged=np.array([r["converged"] for r in res], dtype=bool),
        iterations=np.array([r["iterations"] for r in res], dtype=int),
        paper_iterations=np.array([r["paper_iterations"] for r in res], dtype=int),
        status=np.array([r["status"] for r in res]),
        cost=cost,
        X_paper=Xp,
        U_paper=Up,
        records=[r["records"] for r in res],
        seconds=time.perf_counter() - t0,
        t_f=T,
    )
