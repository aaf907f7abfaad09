#!/usr/bin/env python
"""Benchmark one PTR iteration: our native Clarabel subproblem vs cvxpy (parametric and rebuilt).

The subproblems are *recorded*, then every formulation solves exactly the same ones:

1. PTR (``gps_casadi.scp.ptr.solve_ptr`` with the problem's ``PTRSettings``) runs from the
   straight-line guess for a few training states; a thin wrapper around the ``Subproblem``
   records every iteration's reference (X̄, Ū), x_0, weights and ``Discretization``.
2. On the recorded subproblems, timed side by side (interleaved per subproblem, several rounds):

   (a) ours: ``Discretizer.discretize`` + ``Subproblem.write`` (includes Clarabel's in-place
       ``update``) + ``Subproblem.solve``; Clarabel's own ``solve_time`` and IPM iterations;
   (b) cvxpy built once with ``cp.Parameter`` objects (DPP), ``solver=cp.CLARABEL``: per
       iteration = setting the parameter values + ``prob.solve()`` (one-time compile separate);
   (c) cvxpy rebuilt every iteration (new Variables, constraints, Problem, solve), the way the
       paper authors' code works, on the first ``--rebuilt-iterations`` subproblems.

   The three must agree on the objective of every subproblem (relative difference printed).

3. ``--tune`` (or ``--tune-only``): Clarabel settings and the ν scaling (``ptr.nu_scale``) on the
   same subproblems, all variants timed in alternation: median write+solve and solve time, IPM
   iterations, status, max |Δ| of the solution vs the default settings and vs a tight-tolerance
   reference, the objective error (ν taken from the dynamics, so that a residual of the dynamics
   rows is charged as virtual control), and full PTR runs per setting (iterations, final cost).
   A setting is "ok" when no more subproblems than with the default end short of Solved, PTR
   takes the default's iterations and its
   errors vs the reference are within max(1e-5, 2 × the default's). The brief's literal criterion
   (within 1e-5 of the default's solution) is shown too; with Clarabel's default tolerances the
   default solution itself is only ~1e-3 from the tight one in (X, U), so only settings that
   change almost nothing meet it.

Note on Clarabel's ``solve_time``: it is the solver's *total* timer, which includes the setup
(equilibration, KKT symbolic init) done once when the solver was constructed; ``update`` does not
reset it, so every later solve reports that one-time setup again. The "corrected" figures
subtract the setup time read from ``print_timers``.

    python tools/bench_ptr.py [--problem problems/rocket_paper.yaml] [--states 3] [--rounds 3]
                              [--rebuilt-iterations 5] [--tune | --tune-only] [--tune-filter RE]
                              [--tune-rounds 3] [--json OUT]
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import re
import statistics
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import clarabel
import cvxpy as cp
import numpy as np
from common import recording_console, variational_discretize, variational_function, write_record
from rich.table import Table

from gps_casadi.dynamics.discretize import Discretization, Discretizer
from gps_casadi.scp.initial import Interpolation
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.solver import clarabel_settings
from gps_casadi.scp.subproblem import Penalty, Subproblem
from gps_casadi.scp.workspace import problem_discretizer
from gps_casadi.spec.model import resolve_where
from gps_casadi.spec.problem import Problem, load_problem

REPO = Path(__file__).resolve().parents[1]

# Targets of the brief: key -> (comparison, bound, unit)
TARGETS = {
    "a_total_ms": ("<=", 8.0, "ms"),
    "b_over_a": (">=", 3.0, "x"),
    "d_over_a": (">=", 50.0, "x"),
    "clarabel_fraction": (">=", 0.90, ""),
}
# objective agreement expected between the cvxpy formulations and ours solved at tight tolerances (sanity:
# the same math); at our production settings the zero-cone residual, weighted by w_ν, shows up in J at
# up to ~5e-5 (reported beside it; see also --tune's "rel J vs tight")
AGREE_REL = 3e-5
TUNE_TOL = 1e-5  # max |Δ solution| vs default for a tuned setting to count
# (b)'s one-time DPP compile: ~30 s with cvxpy's C++ backend, ~100+ s with the default SciPy one
# (per-iteration times are the same); (c) uses cvxpy's default, as the authors' code does.
CANON_BACKEND = cp.CPP_CANON_BACKEND


def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--problem", type=Path, default=REPO / "problems" / "rocket_paper.yaml")
    ap.add_argument("--states", type=int, default=3, help="training states spread over the grid (3: 0, 364, 728)")
    ap.add_argument("--rounds", type=int, default=3, help="timed replays of all subproblems for (a) and (b)")
    ap.add_argument("--rebuilt-iterations", type=int, default=5, help="subproblems timed for (c), which is slow")
    ap.add_argument("--tune", action="store_true", help="also run the Clarabel settings / scaling experiment")
    ap.add_argument("--tune-only", action="store_true", help="skip (a)-(c) (and cvxpy's ~1 min compile)")
    ap.add_argument(
        "--tune-filter",
        default=None,
        metavar="REGEX",
        help="only the --tune settings whose name matches (the default settings always run)",
    )
    ap.add_argument("--tune-rounds", type=int, default=3, help="timed replays per setting in --tune")
    ap.add_argument("--json", type=Path, default=None, metavar="OUT", help="also write the results as JSON")
    return ap.parse_args()


# ---------------------------------------------------------------------------------------------
# 1. Recording the subproblems of real PTR runs
# ---------------------------------------------------------------------------------------------


@dataclass
class Record:
    """One PTR iteration's subproblem: everything needed to rebuild it."""

    state: int  # index in problem.sets['train']
    iteration: int
    x0: np.ndarray
    X_ref: np.ndarray
    U_ref: np.ndarray
    w_tr: float
    w_nu: float
    disc: Discretization


class _RecordingSubproblem:
    """Stands in for the Subproblem inside solve_ptr and records what it is asked to write."""

    def __init__(self, sub: Subproblem):
        self.sub = sub
        self.items: list[tuple] = []

    def __getattr__(self, name: str):
        # everything solve_ptr reads and this class does not record (the layout, the scaling,
        # whether buffers are on, ...) is the real subproblem's
        return getattr(self.sub, name)

    def write(self, x0, disc, penalty: Penalty, w_nu=None, **kwargs) -> None:
        self.items.append(
            (
                np.array(x0, dtype=float),
                disc,
                np.array(penalty.x_target, dtype=float),
                np.array(penalty.u_target, dtype=float),
                float(penalty.w_x),
                float(w_nu),
            )
        )
        self.sub.write(x0, disc, penalty, w_nu=w_nu, **kwargs)

    def solve(self):
        return self.sub.solve()

    def save(self, path):  # on_failure hooks may call it
        return self.sub.save(path)


def state_indices(problem: Problem, n: int) -> list[int]:
    total = problem.sets["train"].states.shape[0]
    return sorted(set(np.linspace(0, total - 1, n).round().astype(int).tolist()))


def collect(problem: Problem, disc: Discretizer, indices: list[int]) -> tuple[list[Record], list[dict]]:
    settings = problem.ptr
    init = Interpolation(problem)
    rec = _RecordingSubproblem(Subproblem(problem, disc.sym))
    records: list[Record] = []
    runs: list[dict] = []
    for i in indices:
        x0 = problem.sets["train"].states[i]
        X, U = init.guess(x0)
        rec.items.clear()
        r = solve_ptr(problem, disc, rec, x0, X, U, settings)  # type: ignore[arg-type]
        for it, (x0_, d, Xr, Ur, w_tr, w_nu) in enumerate(rec.items, start=1):
            records.append(Record(i, it, x0_, Xr, Ur, w_tr, w_nu, d))
        runs.append({"state": i, "status": r.status, "iterations": r.iterations, "cost": problem.cost(r.X, r.U)})
    return records, runs


def dynamics_nu(r: Record, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """The virtual control a trajectory actually uses: ν_k = x_{k+1} − A_k x_k − B_k u_k − z_k."""
    d = r.disc
    return X[1:] - np.einsum("kij,kj->ki", d.A, X[:-1]) - np.einsum("kij,kj->ki", d.B, U[:-1]) - d.z


def true_objective(problem: Problem, r: Record, X: np.ndarray, U: np.ndarray) -> float:
    """c_f'x_{K-1} + Σ (c_x'x_k + c_u'u_k) + w_ν Σ|ν| + w_tr (‖X − X̄‖² + ‖U − Ū‖²), ν from the dynamics.

    Taking ν from the dynamics rather than from the solver's ν variables charges a solution for
    any residual of the dynamics rows at the price w_ν it would have paid as virtual control (a
    solver may otherwise look better than the optimum by up to w_ν × its feasibility residual).
    """
    return float(
        problem.cost(X, U)
        + r.w_nu * np.abs(dynamics_nu(r, X, U)).sum()
        + r.w_tr * (np.sum((X - r.X_ref) ** 2) + np.sum((U - r.U_ref) ** 2))
    )


# ---------------------------------------------------------------------------------------------
# (a) ours
# ---------------------------------------------------------------------------------------------


def clarabel_setup_seconds(solver: clarabel.DefaultSolver) -> float:
    """The one-time 'setup' timer of a Clarabel solver (included in every later solve_time).

    ``print_timers`` writes to the process's stdout directly (not to Clarabel's print buffer), so
    file descriptor 1 is redirected to a temporary file around the call.
    """
    sys.stdout.flush()
    saved = os.dup(1)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 1)
        try:
            solver.print_timers()
        finally:
            os.dup2(saved, 1)
            os.close(saved)
        tmp.seek(0)
        text = tmp.read().decode("utf-8", "replace")
    m = re.search(r"^setup\s*:\s*([0-9.eE+-]+)\s*(ns|µs|us|ms|s)\s*$", text, re.MULTILINE)
    if not m:
        return float("nan")
    scale = {"ns": 1e-9, "µs": 1e-6, "us": 1e-6, "ms": 1e-3, "s": 1.0}[m.group(2)]
    return float(m.group(1)) * scale


# Subproblem.write(..., fresh=True) builds a new Clarabel solver (solve_ptr does it at the first
# iteration of every trajectory, so that the equilibration comes from that trajectory's guess).


class Ours:
    """Replays recorded subproblems through one Subproblem, as a PTR worker reuses it.

    As in ``solve_ptr``, the first iteration of every trajectory writes ``fresh`` (a new Clarabel
    solver, its construction inside the write time); later iterations update in place.
    """

    def __init__(
        self,
        problem: Problem,
        disc: Discretizer,
        records: list[Record],
        settings: clarabel.DefaultSettings | None = None,
        nu_scale: float | None = None,
    ):
        self.problem, self.disc = problem, disc
        ptr = problem.ptr.with_overrides(nu_scale=nu_scale)  # a variant, never a change of the problem
        self.sub = Subproblem(problem, disc.sym, ptr, settings=settings)
        r = records[0]  # first construction (untimed)
        self.sub.write(r.x0, r.disc, Penalty.trust_region(r.w_tr, r.X_ref, r.U_ref), w_nu=r.w_nu)
        self.setup_s = clarabel_setup_seconds(self.sub.clarabel.solver)
        self.setups: list[float] = [self.setup_s]

    def run(self, r: Record, fresh: bool | None = None) -> dict:
        """One iteration, timed in its parts. ``fresh`` None: as solve_ptr (fresh at iteration 1)."""
        sub = self.sub
        fresh = (r.iteration == 1) if fresh is None else fresh
        kw = {"fresh": fresh}
        t0 = time.perf_counter()
        d = self.disc.discretize(r.X_ref, r.U_ref)
        t1 = time.perf_counter()
        sub.write(r.x0, d, Penalty.trust_region(r.w_tr, r.X_ref, r.U_ref), w_nu=r.w_nu, **kw)
        t2 = time.perf_counter()
        sol = sub.solve()
        t3 = time.perf_counter()
        if fresh:  # Clarabel's solve_time includes the setup of the solver it was built with
            self.setup_s = clarabel_setup_seconds(sub.clarabel.solver)
            self.setups.append(self.setup_s)
        # Clarabel's own timers: solve_time repeats the setup of the solver's construction at every
        # later solve; at a fresh iteration that setup did happen (inside write's constructor call).
        own = sol.solve_time - (0.0 if fresh else self.setup_s)
        return {
            "t_disc": t1 - t0,
            "t_write": t2 - t1,
            "t_solve": t3 - t2,
            "t_clarabel": sol.solve_time,
            "t_clarabel_corr": sol.solve_time - self.setup_s,
            "t_clarabel_own": own,
            "t_in_clarabel": sol.t_in_clarabel,
            "t_update": sub.clarabel.t_write,
            "t_solve_call": sub.clarabel.t_solve,
            "fresh": fresh,
            "ipm": sol.ipm_iterations,
            "status": sol.status,
            "sol": sol,
            "d": d,
        }


# ---------------------------------------------------------------------------------------------
# (b), (c) cvxpy
# ---------------------------------------------------------------------------------------------


def node_constraints(problem: Problem, ns: int, data: dict, X, U) -> list:
    """The model's constraints at their nodes on X[k], U[k] (rows of Variables or expressions per
    node): linear and SOC as declared, the non-convex rows linearized by data C, D, r."""
    K = problem.K
    cons: list = []
    r0 = 0
    for c in problem.model.constraints:
        nodes = resolve_where(c.where, K)
        if c.kind == "linear":
            cons += [c.G_x @ X[k] + c.G_u @ U[k] + c.g_0 <= 0 for k in nodes]
        elif c.kind == "soc":
            for k in nodes:
                e = c.G_x @ X[k] + c.G_u @ U[k] + c.g_0  # [b; a]: ||a|| <= b
                cons.append(cp.SOC(e[0], e[1:]))
        else:
            sl = slice(r0, r0 + c.rows)
            cons += [data["C"][k][sl] @ X[k] + data["D"][k][sl] @ U[k] + data["r"][k][sl] <= 0 for k in nodes]
            r0 += c.rows
    assert r0 == ns
    return cons


def formulate(problem: Problem, ns: int, data: dict, w_tr: float, w_nu: float) -> tuple[cp.Problem, dict]:
    """The subproblem in cvxpy, node by node; ``data`` holds cp.Parameters (b) or arrays (c).

    data: A, B, z, C, D, r (lists over nodes), x0, X_ref, U_ref.
    """
    model = problem.model
    K, nx, nu = problem.K, model.nx, model.nu
    X = cp.Variable((K, nx), name="X")
    U = cp.Variable((K, nu), name="U")
    V = cp.Variable((K - 1, nx), name="nu")
    cons = [X[0] == data["x0"]]
    if problem.final_fixed:
        idx = sorted(problem.final_fixed)
        cons.append(X[K - 1, idx] == np.array([problem.final_fixed[j] for j in idx]))
    for k in range(K - 1):
        cons.append(X[k + 1] == data["A"][k] @ X[k] + data["B"][k] @ U[k] + data["z"][k] + V[k])
    cons += node_constraints(problem, ns, data, X, U)
    cx, cu = problem.cost_running
    J = problem.cost_terminal @ X[K - 1]
    if np.any(cx):
        J = J + cp.sum(X @ cx)
    if np.any(cu):
        J = J + cp.sum(U @ cu)
    J = J + w_nu * cp.sum(cp.abs(V)) + w_tr * (cp.sum_squares(X - data["X_ref"]) + cp.sum_squares(U - data["U_ref"]))
    return cp.Problem(cp.Minimize(J), cons), {"X": X, "U": U, "nu": V}


def record_arrays(r: Record) -> dict:
    """Dense per-node matrices of one recorded subproblem (as a cvxpy user would have them)."""
    d = r.disc
    return {"A": d.A, "B": d.B, "z": d.z, "C": d.C, "D": d.D, "r": d.r, "x0": r.x0, "X_ref": r.X_ref, "U_ref": r.U_ref}


class CvxpyParametric:
    """(b): one DPP problem over Parameters, values set per iteration."""

    def __init__(self, problem: Problem, ns: int, w_tr: float, w_nu: float):
        model = problem.model
        K, nx, nu = problem.K, model.nx, model.nu
        P = cp.Parameter
        self.par = {
            "A": [P((nx, nx)) for _ in range(K - 1)],
            "B": [P((nx, nu)) for _ in range(K - 1)],
            "z": [P(nx) for _ in range(K - 1)],
            "C": [P((ns, nx)) for _ in range(K)],
            "D": [P((ns, nu)) for _ in range(K)],
            "r": [P(ns) for _ in range(K)],
            "x0": P(nx),
            "X_ref": P((K, nx)),
            "U_ref": P((K, nu)),
        }
        self.prob, self.vars = formulate(problem, ns, self.par, w_tr, w_nu)
        assert self.prob.is_dcp(dpp=True), "the parametric cvxpy problem is not DPP"
        self.compile_s = float("nan")
        self.size: dict = {}

    def set(self, r: Record) -> None:
        a = record_arrays(r)
        for key in ("A", "B", "z", "C", "D", "r"):
            for p, v in zip(self.par[key], a[key], strict=False):
                p.value = v
        for key in ("x0", "X_ref", "U_ref"):
            self.par[key].value = a[key]

    def first_solve(self, r: Record) -> None:
        """Warm-up: the one-time canonicalization (timed separately)."""
        self.set(r)
        t0 = time.perf_counter()
        self.prob.solve(solver=cp.CLARABEL, canon_backend=CANON_BACKEND)
        self.compile_s = time.perf_counter() - t0
        data, _, _ = self.prob.get_problem_data(cp.CLARABEL)
        dims = data["dims"]
        self.size = {
            "variables": int(data["c"].size),
            "rows": int(data["A"].shape[0]),
            "nnz_A": int(data["A"].nnz),
            "zero": int(dims.zero),
            "nonneg": int(dims.nonneg),
            "soc": len(dims.soc),
        }

    def run(self, r: Record) -> dict:
        t0 = time.perf_counter()
        self.set(r)
        t1 = time.perf_counter()
        self.prob.solve(solver=cp.CLARABEL, canon_backend=CANON_BACKEND)
        t2 = time.perf_counter()
        st = self.prob.solver_stats
        return {
            "t": t2 - t0,
            "t_set": t1 - t0,
            "t_solve": t2 - t1,
            "t_clarabel": st.solve_time or float("nan"),
            "ipm": st.num_iters,
            "status": self.prob.status,
            "value": self.prob.value,
            "X": self.vars["X"].value,
            "U": self.vars["U"].value,
        }


def run_rebuilt(problem: Problem, ns: int, r: Record) -> dict:
    """(c): everything rebuilt from the numbers of this iteration, then solved."""
    t0 = time.perf_counter()
    prob, v = formulate(problem, ns, record_arrays(r), r.w_tr, r.w_nu)
    t1 = time.perf_counter()
    prob.solve(solver=cp.CLARABEL)
    t2 = time.perf_counter()
    return {
        "t": t2 - t0,
        "t_build": t1 - t0,
        "t_solve": t2 - t1,
        "status": prob.status,
        "value": prob.value,
        "X": v["X"].value,
        "U": v["U"].value,
        "ipm": prob.solver_stats.num_iters,
    }


def trajectory_scaling(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Diagonal scaling x = S ŝ + s of a reference: per component its range over the nodes (1 where
    constant) and its minimum, as the authors' ``TrajectoryScaling`` scales from the trajectory."""
    lo, hi = X.min(axis=0), X.max(axis=0)
    rng = np.where(hi - lo > 1e-8, hi - lo, 1.0)
    return np.diag(rng), lo


def formulate_authors(problem: Problem, ns: int, data: dict, w_tr: float, w_nu: float) -> tuple[cp.Problem, dict]:
    """(d): the same subproblem built the way the paper authors' PTR code (``PTR.cvxopt``) builds it.

    Scaled variables x_k = S_x x̂_k + s_x, u_k = S_u û_k + s_u from the reference; per node a
    constraint list, a dynamics equality with ν_k, and the objective as per-node terms (the cost,
    w_ν‖ν_k‖₁, and w_tr (quad_form(x_k − x̄_k, I) + quad_form(u_k − ū_k, I))) summed at the end.
    The trust region is on the unscaled deviations (the authors' is on the scaled ones) so that the
    mathematics is identical to (a)-(c) and the answers can be compared.
    """
    model = problem.model
    K, nx, nu = problem.K, model.nx, model.nu
    Sx, sx = trajectory_scaling(data["X_ref"])
    Su, su = trajectory_scaling(data["U_ref"])
    xs = cp.Variable((K, nx))
    us = cp.Variable((K, nu))
    vc = cp.Variable((K - 1, nx))
    x = [Sx @ xs[k] + sx for k in range(K)]
    u = [Su @ us[k] + su for k in range(K)]
    cons = [x[0] == data["x0"]]
    if problem.final_fixed:
        idx = sorted(problem.final_fixed)
        cons.append(x[K - 1][idx] == np.array([problem.final_fixed[j] for j in idx]))
    cons += node_constraints(problem, ns, data, x, u)
    for k in range(K - 1):
        cons.append(x[k + 1] == data["A"][k] @ x[k] + data["B"][k] @ u[k] + data["z"][k] + vc[k])
    cx, cu = problem.cost_running
    objective, objective_vc, objective_tr = [], [], []
    for k in range(K):
        term = cx @ x[k] + cu @ u[k]
        if k == K - 1:
            term = term + problem.cost_terminal @ x[k]
        objective.append(term)
        if k < K - 1:
            objective_vc.append(w_nu * cp.norm(vc[k], 1))
        objective_tr.append(
            w_tr
            * (cp.quad_form(x[k] - data["X_ref"][k], np.eye(nx)) + cp.quad_form(u[k] - data["U_ref"][k], np.eye(nu)))
        )
    J = cp.sum(objective) + cp.sum(objective_vc) + cp.sum(objective_tr)
    X = cp.vstack([cp.reshape(xk, (1, nx), order="C") for xk in x])
    U = cp.vstack([cp.reshape(uk, (1, nu), order="C") for uk in u])
    return cp.Problem(cp.Minimize(J), cons), {"X": X, "U": U}


def _variational_discretizer(problem: Problem):
    """The solve_ivp discretizer of tools/bench_discretize.py (variational equations, RK45)."""
    fvar = variational_function(problem.model)
    dt = problem.t_f / (problem.K - 1)
    nx, nu = problem.model.nx, problem.model.nu
    return lambda X, U: variational_discretize(fvar, nx, nu, dt, X, U)[:3]


def run_authors(problem: Problem, ns: int, r: Record, discretize_scipy) -> dict:
    """(d): the authors' iteration: solve_ivp discretization, then (d)'s formulation rebuilt and solved.

    A_k, B_k, x_{k+1} come from the variational equations integrated by solve_ivp (their approach);
    the non-convex linearization is taken from the record (cheap numpy in any implementation).
    """
    t0 = time.perf_counter()
    x_next, A, B = discretize_scipy(r.X_ref, r.U_ref)
    z = x_next - np.einsum("kij,kj->ki", A, r.X_ref[:-1]) - np.einsum("kij,kj->ki", B, r.U_ref[:-1])
    t1 = time.perf_counter()
    data = {**record_arrays(r), "A": A, "B": B, "z": z}
    prob, v = formulate_authors(problem, ns, data, r.w_tr, r.w_nu)
    t2 = time.perf_counter()
    prob.solve(solver=cp.CLARABEL)
    t3 = time.perf_counter()
    return {
        "t": t3 - t0,
        "t_disc": t1 - t0,
        "t_build": t2 - t1,
        "t_solve": t3 - t2,
        "status": prob.status,
        "X": v["X"].value,
        "U": v["U"].value,
        "ipm": prob.solver_stats.num_iters,
        "disc_diff": float(max(np.abs(A - r.disc.A).max(), np.abs(B - r.disc.B).max(), np.abs(z - r.disc.z).max())),
    }


# ---------------------------------------------------------------------------------------------
# 2. The main benchmark
# ---------------------------------------------------------------------------------------------


def med(xs) -> float:
    xs = [x for x in xs if x is not None and np.isfinite(x)]
    return statistics.median(xs) if xs else float("nan")


def rel(a: float, b: float) -> float:
    return abs(a - b) / max(abs(a), abs(b), 1e-12)


def bench(problem: Problem, disc: Discretizer, records: list[Record], rounds: int, n_rebuilt: int) -> dict:
    ns = disc.sym.nonconvex_rows
    ours = Ours(problem, disc, records)
    weights = sorted({(r.w_tr, r.w_nu) for r in records})
    par: dict[tuple, CvxpyParametric] = {}
    for w in weights:
        t0 = time.perf_counter()
        cvx = CvxpyParametric(problem, ns, *w)
        build_s = time.perf_counter() - t0
        cvx.first_solve(next(r for r in records if (r.w_tr, r.w_nu) == w))
        cvx.build_s = build_s
        par[w] = cvx

    a_rows: list[list[dict]] = [[] for _ in records]
    b_rows: list[list[dict]] = [[] for _ in records]
    for _ in range(rounds):
        gc.collect()
        gc.disable()
        try:
            for i, r in enumerate(records):  # interleaved: drifts of the machine hit both alike
                a = ours.run(r)
                b = par[(r.w_tr, r.w_nu)].run(r)
                a_rows[i].append(a)
                b_rows[i].append(b)
        finally:
            gc.enable()

    c_rows: dict[int, dict] = {}
    d_rows: dict[int, dict] = {}
    discretize_scipy = _variational_discretizer(problem)
    for i, r in enumerate(records[:n_rebuilt]):
        gc.collect()
        c_rows[i] = run_rebuilt(problem, ns, r)
        gc.collect()
        d_rows[i] = run_authors(problem, ns, r, discretize_scipy)

    # agreement (first round's solutions; all rounds solve identical data)
    per_sub = []
    for i, r in enumerate(records):
        a, b = a_rows[i][0], b_rows[i][0]
        sol = a["sol"]
        d_same = max(float(np.max(np.abs(getattr(a["d"], k) - getattr(r.disc, k)))) for k in ("A_nz", "B_nz", "z", "r"))
        Ja = true_objective(problem, r, sol.X, sol.U)
        tight_sub = Subproblem(problem, disc.sym, settings=clarabel_settings(**tight(1e-10)))
        tight_sub.write(r.x0, r.disc, Penalty.trust_region(r.w_tr, r.X_ref, r.U_ref), w_nu=r.w_nu)
        st_ = tight_sub.solve()
        Jt = true_objective(problem, r, st_.X, st_.U)
        row = {
            "state": r.state,
            "iteration": r.iteration,
            "status_a": a["status"],
            "ipm_a": a["ipm"],
            "J_a": Ja,
            "J_a_clarabel": sol.objective,
            "rel_clarabel_vs_true": rel(sol.objective, Ja),
            "status_b": b["status"],
            "ipm_b": b["ipm"],
            "rel_b": rel(true_objective(problem, r, b["X"], b["U"]), Ja),
            "rel_b_value": rel(b["value"], Ja),
            "dsol_b": float(max(np.max(np.abs(b["X"] - sol.X)), np.max(np.abs(b["U"] - sol.U)))),
            "redisc_diff": d_same,
            "J_a_tight": Jt,
            "rel_a_tight": rel(Ja, Jt),
            "rel_b_tight": rel(true_objective(problem, r, b["X"], b["U"]), Jt),
        }
        if i in c_rows:
            c = c_rows[i]
            row.update(
                {
                    "status_c": c["status"],
                    "rel_c": rel(true_objective(problem, r, c["X"], c["U"]), Ja),
                    "rel_c_tight": rel(true_objective(problem, r, c["X"], c["U"]), Jt),
                    "dsol_c": float(max(np.max(np.abs(c["X"] - sol.X)), np.max(np.abs(c["U"] - sol.U)))),
                }
            )
            d_ = d_rows[i]
            row.update(
                {
                    "status_d": d_["status"],
                    "disc_diff_d": d_["disc_diff"],
                    "dsol_d": float(max(np.max(np.abs(d_["X"] - sol.X)), np.max(np.abs(d_["U"] - sol.U)))),
                }
            )
        per_sub.append(row)

    flat_a = [x for rows in a_rows for x in rows]
    flat_b = [x for rows in b_rows for x in rows]
    tot = [x["t_disc"] + x["t_write"] + x["t_solve"] for x in flat_a]
    res = {
        "n_subproblems": len(records),
        "rounds": rounds,
        "a": {
            "disc_ms": 1e3 * med(x["t_disc"] for x in flat_a),
            "write_ms": 1e3 * med(x["t_write"] for x in flat_a),
            "write_inplace_ms": 1e3 * med(x["t_write"] for x in flat_a if not x["fresh"]),
            "write_fresh_ms": 1e3 * med(x["t_write"] for x in flat_a if x["fresh"]),
            "update_inline_ms": 1e3 * med(x["t_update"] for x in flat_a if not x["fresh"]),
            "solve_call_ms": 1e3 * med(x["t_solve_call"] for x in flat_a),
            "in_clarabel_ms": 1e3 * med(x["t_in_clarabel"] for x in flat_a),
            "ours_ms": 1e3 * med(t - x["t_in_clarabel"] for x, t in zip(flat_a, tot, strict=False)),
            "solve_ms": 1e3 * med(x["t_solve"] for x in flat_a),
            "clarabel_ms": 1e3 * med(x["t_clarabel"] for x in flat_a),
            "clarabel_corr_ms": 1e3 * med(x["t_clarabel_corr"] for x in flat_a),
            "setup_ms": 1e3 * med(ours.setups),
            "total_ms": 1e3 * med(tot),
            "total_mean_ms": 1e3 * float(np.mean(tot)),
            "frac_clarabel": med(x["t_clarabel"] / t for x, t in zip(flat_a, tot, strict=False)),
            "frac_clarabel_corr": med(x["t_clarabel_corr"] / t for x, t in zip(flat_a, tot, strict=False)),
            # the two fractions reported against the target, each a median of per-iteration ratios
            "frac_in_clarabel": med(x["t_in_clarabel"] / t for x, t in zip(flat_a, tot, strict=False)),
            "frac_clarabel_own": med(x["t_clarabel_own"] / t for x, t in zip(flat_a, tot, strict=False)),
            "ipm_median": med(x["ipm"] for x in flat_a),
            "ipm_max": max(x["ipm"] for x in flat_a),
        },
        "b": {
            "ms": 1e3 * med(x["t"] for x in flat_b),
            "set_ms": 1e3 * med(x["t_set"] for x in flat_b),
            "solve_ms": 1e3 * med(x["t_solve"] for x in flat_b),
            "clarabel_ms": 1e3 * med(x["t_clarabel"] for x in flat_b),
            "ipm_median": med(x["ipm"] for x in flat_b),
            "build_s": sum(c.build_s for c in par.values()),
            "compile_s": sum(c.compile_s for c in par.values()),
            "size": next(iter(par.values())).size,
        },
        "c": {
            "n": len(c_rows),
            "ms": 1e3 * med(x["t"] for x in c_rows.values()),
            "build_ms": 1e3 * med(x["t_build"] for x in c_rows.values()),
            "solve_ms": 1e3 * med(x["t_solve"] for x in c_rows.values()),
        },
        "d": {
            "n": len(d_rows),
            "ms": 1e3 * med(x["t"] for x in d_rows.values()),
            "disc_ms": 1e3 * med(x["t_disc"] for x in d_rows.values()),
            "build_ms": 1e3 * med(x["t_build"] for x in d_rows.values()),
            "solve_ms": 1e3 * med(x["t_solve"] for x in d_rows.values()),
        },
        "size": size_of(ours.sub),
        "per_subproblem": per_sub,
    }
    a_ws = res["a"]["write_ms"] + res["a"]["solve_ms"]
    res["b_over_a"] = res["b"]["ms"] / res["a"]["total_ms"]
    res["b_over_a_write_solve"] = res["b"]["ms"] / a_ws
    res["c_over_a"] = res["c"]["ms"] / res["a"]["total_ms"]
    res["d_over_a"] = res["d"]["ms"] / res["a"]["total_ms"]
    res["max_dsol_d"] = max((x["dsol_d"] for x in per_sub if "dsol_d" in x), default=float("nan"))
    res["max_disc_diff_d"] = max((x["disc_diff_d"] for x in per_sub if "disc_diff_d" in x), default=float("nan"))
    res["max_rel_b"] = max(x["rel_b"] for x in per_sub)
    res["max_rel_c"] = max((x["rel_c"] for x in per_sub if "rel_c" in x), default=float("nan"))
    res["max_rel_a_tight"] = max(x["rel_a_tight"] for x in per_sub)
    res["max_rel_bc_tight"] = max(
        [x["rel_b_tight"] for x in per_sub] + [x["rel_c_tight"] for x in per_sub if "rel_c_tight" in x]
    )
    return res


def size_of(sub: Subproblem) -> dict:
    lay = sub.lay
    return {
        "variables": lay.var.n_var,
        "rows": lay.n_rows,
        "nnz_A": int(lay.A.nnz),
        "nnz_P": int(lay.penalty.P.nnz),
        **lay.cone_summary,
    }


# ---------------------------------------------------------------------------------------------
# 4. --tune
# ---------------------------------------------------------------------------------------------


def tune_variants() -> list[dict]:
    """name, nu_scale (None: the problem's), Clarabel overrides, fresh solver for every subproblem."""
    IR0 = {"iterative_refinement_enable": False}
    R9 = {**IR0, "static_regularization_constant": 1e-9}

    def tol(t: float) -> dict:
        return {"tol_gap_abs": t, "tol_gap_rel": t, "tol_feas": t}

    v: list[dict] = [{"name": "default", "nu_scale": None, "ov": {}}]
    for s in (1e-3, 1e-2, 3e-2, 0.1, 10.0, 100.0, 1000.0):
        v.append({"name": f"ν×{s:g}", "nu_scale": s, "ov": {}})
    v.append({"name": "IR off (reg 1e-8 = default)", "nu_scale": None, "ov": dict(IR0)})
    for reg in (1e-7, 1e-9):
        v.append(
            {"name": f"IR off, reg {reg:g}", "nu_scale": None, "ov": {**IR0, "static_regularization_constant": reg}}
        )
    for n in (1, 2):
        v.append(
            {"name": f"IR max_iter {n} (default 10)", "nu_scale": None, "ov": {"iterative_refinement_max_iter": n}}
        )
    v.append(
        {
            "name": "IR reltol/abstol 1e-10 (default 1e-13/1e-12)",
            "nu_scale": None,
            "ov": {"iterative_refinement_reltol": 1e-10, "iterative_refinement_abstol": 1e-10},
        }
    )
    for n in (3, 20):
        v.append(
            {"name": f"equilibrate_max_iter {n} (default 10)", "nu_scale": None, "ov": {"equilibrate_max_iter": n}}
        )
    v.append({"name": "equilibrate off", "nu_scale": None, "ov": {"equilibrate_enable": False}})
    for t in (1e-9, 1e-7, 1e-6):
        v.append({"name": f"tol {t:g} (default 1e-8)", "nu_scale": None, "ov": tol(t)})
    v.append({"name": "direct_solve_method faer", "nu_scale": None, "ov": {"direct_solve_method": "faer"}})
    v.append({"name": "fresh solver every subproblem", "nu_scale": None, "ov": {}, "fresh": True})
    for s in (1e-2, 3e-2, 0.1):
        for reg in (1e-8, 1e-9):
            v.append(
                {
                    "name": f"ν×{s:g} + IR off, reg {reg:g}",
                    "nu_scale": s,
                    "ov": {**IR0, "static_regularization_constant": reg},
                }
            )
    v.append({"name": "ν×100 + IR off, reg 1e-9", "nu_scale": 100.0, "ov": dict(R9)})
    for s in (1e-2, 3e-2, 0.1):
        v.append({"name": f"ν×{s:g} + tol 1e-9", "nu_scale": s, "ov": tol(1e-9)})
    for s in (1e-2, 3e-2, 0.1):
        v.append(
            {"name": f"ν×{s:g} + IR off, reg 1e-9 + tol_feas 1e-10", "nu_scale": s, "ov": {**R9, "tol_feas": 1e-10}}
        )
    for s in (3e-2, 0.1):
        v.append({"name": f"ν×{s:g} + IR off, reg 1e-9 + tol 1e-9", "nu_scale": s, "ov": {**R9, **tol(1e-9)}})
    for s in (3e-2, 0.1):
        v.append({"name": f"ν×{s:g} + IR max_iter 1", "nu_scale": s, "ov": {"iterative_refinement_max_iter": 1}})
        v.append(
            {
                "name": f"ν×{s:g} + IR max_iter 1 + tol 1e-9",
                "nu_scale": s,
                "ov": {"iterative_refinement_max_iter": 1, **tol(1e-9)},
            }
        )
    return v


TIGHT_TOLS = (1e-11, 1e-10, 1e-9)


def tight(t: float) -> dict:
    return {"tol_gap_abs": t, "tol_gap_rel": t, "tol_feas": t, "max_iter": 500}


def _ptr_end_to_end(problem, disc, indices, settings, nu_scale) -> list[dict]:
    """Full PTR from straight-line with these settings: iterations, status, final trajectory."""
    ps = problem.ptr
    sub = Subproblem(problem, disc.sym, ps.with_overrides(nu_scale=nu_scale), settings=settings)
    init = Interpolation(problem)
    out = []
    for i in indices:
        x0 = problem.sets["train"].states[i]
        X, U = init.guess(x0)
        r = solve_ptr(problem, disc, sub, x0, X, U, ps)
        out.append({"iterations": r.iterations, "status": r.status, "X": r.X, "U": r.U, "cost": problem.cost(r.X, r.U)})
    return out


def _maxdiff(s, t) -> float:
    return float(max(np.max(np.abs(x - y)) for x, y in zip(s, t, strict=False)))


def tune(
    problem: Problem,
    disc: Discretizer,
    records: list[Record],
    indices: list[int],
    rounds: int,
    name_filter: str | None = None,
) -> dict:
    """Every variant on the same subproblems, timed in alternation (one call of each variant per
    subproblem and round), compared with the default and with a tight-tolerance reference."""
    variants = [
        dict(v)
        for v in tune_variants()
        if v["name"] == "default" or not name_filter or re.search(name_filter, v["name"])
    ]
    live = _build_variants(problem, disc, records, variants)
    ref_runs = _tight_reference_runs(problem, disc, records)
    ref_sols = [(a["sol"].X, a["sol"].U, a["sol"].vc) for a in ref_runs]
    ref_objs = [true_objective(problem, r, a["sol"].X, a["sol"].U) for r, a in zip(records, ref_runs, strict=False)]
    _time_variants(problem, records, live, rounds)

    ref_ptr = _ptr_end_to_end(problem, disc, indices, clarabel_settings(**tight(1e-10)), None)
    base = live[0]
    out = []
    for v in variants:
        if "error" in v:
            out.append({"name": v["name"], "error": v["error"]})
            continue
        e2e = _ptr_end_to_end(problem, disc, indices, clarabel_settings(**v["ov"]), v["nu_scale"])
        if v is base:
            base_ptr = e2e
        out.append(_variant_summary(v, base, e2e, base_ptr, ref_sols, ref_objs, ref_ptr))
    _mark_valid(out)
    return {
        "reference": {
            "tols": [a["tol"] for a in ref_runs],
            "statuses": [a["status"] for a in ref_runs],
            "ipm_median": med(a["ipm"] for a in ref_runs),
            "ptr_iterations": [x["iterations"] for x in ref_ptr],
            "ptr_cost": [x["cost"] for x in ref_ptr],
        },
        "variants": out,
    }


def _build_variants(problem: Problem, disc: Discretizer, records: list[Record], variants: list[dict]) -> list[dict]:
    """Build each variant's solver with empty measurement lists; the variants that could be
    built (a failure is recorded in the variant's ``error``)."""
    live = []
    for v in variants:
        try:
            v["ours"] = Ours(problem, disc, records, settings=clarabel_settings(**v["ov"]), nu_scale=v["nu_scale"])
            v.update(ws=[], sv=[], clar=[], ipm=[], status=[], sols=[], objs=[], dyn=[])
            live.append(v)
        except Exception as exc:  # noqa: BLE001 - e.g. an unavailable linear solver: report, go on
            v["error"] = f"{type(exc).__name__}: {exc}"
    return live


def _tight_reference_runs(problem: Problem, disc: Discretizer, records: list[Record]) -> list[dict]:
    """The reference: per subproblem the tightest tolerance at which Clarabel reports Solved
    (the last of TIGHT_TOLS whatever its status)."""
    ref_runs: list[dict | None] = [None] * len(records)
    for t in TIGHT_TOLS:
        if all(x is not None for x in ref_runs):
            break
        o = Ours(problem, disc, records, settings=clarabel_settings(**tight(t)))
        for i, r in enumerate(records):
            a = o.run(r)
            if ref_runs[i] is None and (a["status"] == "Solved" or t == TIGHT_TOLS[-1]):
                ref_runs[i] = {**a, "tol": t}
    return ref_runs  # type: ignore[return-value]


def _time_variants(problem: Problem, records: list[Record], live: list[dict], rounds: int) -> None:
    """Time the live variants in alternation, with the garbage collector off; the first round
    also records statuses, solutions, objectives and dynamics residuals."""
    for rd in range(rounds):
        gc.collect()
        gc.disable()
        try:
            for r in records:
                for v in live:
                    a = v["ours"].run(r, fresh=True if v.get("fresh") else None)
                    v["ws"].append(a["t_write"] + a["t_solve"])
                    v["sv"].append(a["t_solve"])
                    v["clar"].append(a["t_clarabel_corr"])
                    if rd == 0:
                        s = a["sol"]
                        v["ipm"].append(a["ipm"])
                        v["status"].append(a["status"])
                        v["sols"].append((s.X, s.U, s.vc))
                        v["objs"].append(true_objective(problem, r, s.X, s.U))
                        v["dyn"].append(float(np.max(np.abs(dynamics_nu(r, s.X, s.U) - s.vc))))
        finally:
            gc.enable()


def _variant_summary(
    v: dict,
    base: dict,
    e2e: list[dict],
    base_ptr: list[dict],
    ref_sols: list[tuple],
    ref_objs: list[float],
    ref_ptr: list[dict],
) -> dict:
    """One variant's timings and accuracy against the default (``base``) and the reference, on
    the subproblems and end to end (``e2e``)."""
    relJ = [(a - b) / max(abs(b), 1e-12) for a, b in zip(v["objs"], ref_objs, strict=False)]
    all_solved = all(s == "Solved" for s in v["status"])
    o = {
        "name": v["name"],
        "nu_scale": v["nu_scale"],
        "overrides": v["ov"],
        "fresh": v.get("fresh", False),
        "write_solve_ms": 1e3 * med(v["ws"]),
        "solve_ms": 1e3 * med(v["sv"]),
        "clarabel_ms": 1e3 * med(v["clar"]),
        "ipm_median": med(v["ipm"]),
        "ipm_max": max(v["ipm"]),
        "ipm_total": int(sum(v["ipm"])),
        "statuses": sorted(set(v["status"])),
        "all_solved": all_solved,
        "status_counts": dict(Counter(v["status"])),
        "not_solved": sum(x != "Solved" for x in v["status"]),
        "median_relJ_ref": float(np.median(np.abs(relJ))),
        "p99_relJ_ref": float(np.percentile(np.abs(relJ), 99)),
        "max_diff_default": max(_maxdiff(s, t) for s, t in zip(v["sols"], base["sols"], strict=False)),
        "max_err_ref": max(_maxdiff(s, t) for s, t in zip(v["sols"], ref_sols, strict=False)),
        "max_relJ_ref": max(abs(x) for x in relJ),
        "min_relJ_ref": min(relJ),
        "max_dyn_residual": max(v["dyn"]),
        "ptr_iterations": [x["iterations"] for x in e2e],
        "ptr_converged": all(x["status"] == "converged" for x in e2e),
        "ptr_same_iterations": all(x["iterations"] == y["iterations"] for x, y in zip(e2e, base_ptr, strict=False)),
        "ptr_differ": sum(x["iterations"] != y["iterations"] for x, y in zip(e2e, base_ptr, strict=False)),
        "ptr_dcost_default": max(abs(x["cost"] - y["cost"]) for x, y in zip(e2e, base_ptr, strict=False)),
        "ptr_dcost_ref": max(abs(x["cost"] - y["cost"]) for x, y in zip(e2e, ref_ptr, strict=False)),
        "ptr_dXU_ref": max(_maxdiff((x["X"], x["U"]), (y["X"], y["U"])) for x, y in zip(e2e, ref_ptr, strict=False)),
    }
    o["valid_literal"] = all_solved and o["max_diff_default"] <= TUNE_TOL
    return o


def _mark_valid(out: list[dict]) -> None:
    """Each built variant's speedup over the first (the default) and whether it is as accurate."""
    d0 = out[0]
    for o in out:
        if "write_solve_ms" in o:
            o["speedup"] = d0["write_solve_ms"] / o["write_solve_ms"]
            # as accurate as the default, within a factor 2 (floor 1e-5), on the subproblems and end to end
            o["valid"] = (
                o["not_solved"] <= d0["not_solved"]
                and o["ptr_converged"]
                and o["ptr_same_iterations"]
                and o["max_relJ_ref"] <= max(TUNE_TOL, 2 * d0["max_relJ_ref"])
                and o["ptr_dcost_ref"] <= max(TUNE_TOL, 2 * d0["ptr_dcost_ref"])
            )


# ---------------------------------------------------------------------------------------------
# 3. Report
# ---------------------------------------------------------------------------------------------


def verdict(key: str, value: float) -> tuple[str, str]:
    op, bound, unit = TARGETS[key]
    ok = value <= bound if op == "<=" else value >= bound
    shown = f"{op} {bound:g} {unit}" if unit != "" else f"{op} {bound:.0%}"
    return shown, "[green]PASS[/]" if ok else "[red]MISS[/]"


def render_main(problem: Problem, res: dict, runs: list[dict]) -> Table:
    a, b, c, sz = res["a"], res["b"], res["c"], res["size"]
    t = Table(
        title=f"PTR iteration benchmark: {Path(problem.file).name}, K={problem.K}, "
        f"{res['n_subproblems']} recorded subproblems from states "
        + ", ".join(f"{r['state']} ({r['iterations']} it, {r['status']})" for r in runs)
    )
    t.add_column("measurement")
    t.add_column("median", justify="right")
    t.add_column("target")
    t.add_column("")

    def ms(x):
        return f"{x:.2f} ms"

    t.add_row("(a) ours: discretize", ms(a["disc_ms"]), "", "")
    t.add_row("(a) ours: write (incl. Clarabel update)", ms(a["write_ms"]), "", "")
    t.add_row(
        "      in place (iterations >= 2) / fresh solver (iteration 1)",
        f"{a['write_inplace_ms']:.2f} / {a['write_fresh_ms']:.2f} ms",
        "",
        "",
    )
    t.add_row(
        "      Clarabel update call (q, A, b; P when it changes) in place, timed inline",
        ms(a["update_inline_ms"]),
        "",
        "",
    )
    t.add_row("(a) ours: solve (Subproblem.solve wall)", ms(a["solve_ms"]), "", "")
    t.add_row("      Clarabel solve() call, timed inline", ms(a["solve_call_ms"]), "", "")
    t.add_row("      Clarabel solve_time as reported", ms(a["clarabel_ms"]), "", "")
    t.add_row(
        f"      Clarabel solve_time − one-time setup (median {a['setup_ms']:.2f} ms)", ms(a["clarabel_corr_ms"]), "", ""
    )
    t.add_row("(a) ours: total per iteration", ms(a["total_ms"]), *verdict("a_total_ms", a["total_ms"]))
    t.add_row("      (mean)", ms(a["total_mean_ms"]), "", "")
    t.add_row(
        "      inside Clarabel's calls (constructor or update, solve) / the rest (ours)",
        f"{a['in_clarabel_ms']:.2f} / {a['ours_ms']:.2f} ms",
        "",
        "",
    )
    t.add_row(
        "fraction of (a) inside Clarabel's calls: (build or update + solve()) / total",
        f"{a['frac_in_clarabel']:.1%}",
        *verdict("clarabel_fraction", a["frac_in_clarabel"]),
    )
    t.add_row(
        "      by Clarabel's own timers: solve_time (− setup when it was not built this iteration) / total",
        f"{a['frac_clarabel_own']:.1%}",
        *verdict("clarabel_fraction", a["frac_clarabel_own"]),
    )
    t.add_row(
        "      for reference: raw solve_time / total (repeats the setup), (solve_time − setup) / total",
        f"{a['frac_clarabel']:.1%}, {a['frac_clarabel_corr']:.1%}",
        "",
        "",
    )
    t.add_row("Clarabel IPM iterations (a): median / max", f"{a['ipm_median']:g} / {a['ipm_max']}", "", "")
    t.add_section()
    t.add_row("(b) cvxpy Parameters (DPP), CLARABEL: set values + solve", ms(b["ms"]), "", "")
    t.add_row("      setting parameter values", ms(b["set_ms"]), "", "")
    t.add_row("      prob.solve()", ms(b["solve_ms"]), "", "")
    t.add_row("      of which Clarabel solve_time (cvxpy's solver_stats)", ms(b["clarabel_ms"]), "", "")
    t.add_row("      Clarabel IPM iterations (b): median", f"{b['ipm_median']:g}", "", "")
    t.add_row(
        f"      one-time: build Problem / first solve (DPP compile, {CANON_BACKEND} backend)",
        f"{b['build_s']:.2f} s / {b['compile_s']:.2f} s",
        "",
        "",
    )
    t.add_row(f"(c) cvxpy rebuilt every iteration ({c['n']} subproblems)", ms(c["ms"]), "", "")
    t.add_row("      build Variables/constraints/Problem", ms(c["build_ms"]), "", "")
    t.add_row("      prob.solve() (canonicalization + Clarabel)", ms(c["solve_ms"]), "", "")
    d = res["d"]
    t.add_row(
        f"(d) the authors' iteration ({d['n']} subproblems): solve_ivp discretization + their "
        "formulation rebuilt + solve",
        ms(d["ms"]),
        "",
        "",
    )
    t.add_row("      discretize: variational equations by solve_ivp (RK45)", ms(d["disc_ms"]), "", "")
    t.add_row("      build: scaled variables, per-node constraints and objective terms", ms(d["build_ms"]), "", "")
    t.add_row("      prob.solve() (canonicalization + Clarabel)", ms(d["solve_ms"]), "", "")
    t.add_section()
    t.add_row("(b)/(a)", f"{res['b_over_a']:.2f}x", *verdict("b_over_a", res["b_over_a"]))
    t.add_row("      (b)/(a write + solve), the same work", f"{res['b_over_a_write_solve']:.2f}x", "", "")
    t.add_row(
        "(c)/(a): lean rebuild (vectorized objective, no scaling, no discretization)",
        f"{res['c_over_a']:.0f}x",
        "(no target)",
        "",
    )
    t.add_row(
        "(d)/(a): the authors' iteration, each side with its own discretizer",
        f"{res['d_over_a']:.0f}x",
        *verdict("d_over_a", res["d_over_a"]),
    )
    t.add_row(
        "      (d) vs (a): max |Δ(X, U)| / max |Δ discretization| (RK45 vs our RK4)",
        f"{res['max_dsol_d']:.1e} / {res['max_disc_diff_d']:.1e}",
        "",
        "",
    )
    t.add_row(
        "max relative objective difference (b) vs (a) / (c) vs (a), (a) at its production settings",
        f"{res['max_rel_b']:.1e} / {res['max_rel_c']:.1e}",
        "",
        "",
    )
    t.add_row(
        "      (b), (c) vs our formulation solved at tight tolerances (1e-10): same math?",
        f"{res['max_rel_bc_tight']:.1e}",
        f"<= {AGREE_REL:g} (sanity)",
        "[green]ok[/]" if res["max_rel_bc_tight"] <= AGREE_REL else "[red]DIFF[/]",
    )
    t.add_row(
        "      (a) at production settings vs tight: the production tolerances' cost in J",
        f"{res['max_rel_a_tight']:.1e}",
        "",
        "",
    )
    t.add_section()
    t.add_row(
        "size (a): variables / rows / nnz A / nnz P",
        f"{sz['variables']} / {sz['rows']} / {sz['nnz_A']} / {sz['nnz_P']}",
        "",
        "",
    )
    t.add_row(
        "      cones (a): zero / nonneg rows, SOCs (rows)",
        f"{sz['zero']} / {sz['nonneg']}, {sz['soc']} ({sz['soc_rows']})",
        "",
        "",
    )
    bs = b["size"]
    t.add_row(
        "size (b) after cvxpy canonicalization: variables / rows / nnz A",
        f"{bs['variables']} / {bs['rows']} / {bs['nnz_A']}",
        "",
        "",
    )
    t.add_row("      cones (b): zero / nonneg rows, SOCs", f"{bs['zero']} / {bs['nonneg']}, {bs['soc']}", "", "")
    t.caption = (
        f"medians over {res['n_subproblems']} subproblems × {res['rounds']} rounds, (a) and (b) timed "
        "alternately per subproblem, time.perf_counter, GC off inside rounds; (a) = discretize + write + "
        "solve, with a fresh Clarabel solver at iteration 1 of each trajectory as solve_ptr does; "
        "(b) excludes discretize (same discretizer in both)"
    )
    return t


def render_agreement(res: dict) -> Table:
    t = Table(
        title="Agreement per recorded subproblem: J = c_f'x + w_ν‖ν‖₁ + w_tr(‖Δx‖² + ‖Δu‖²), ν from the dynamics, evaluated on each formulation's (X, U)"
    )
    for col in (
        "state",
        "it",
        "(a) status",
        "IPM a/b",
        "J (a)",
        "rel (a) Clarabel obj",
        "rel (a) vs tight",
        "rel (b)",
        "max|Δ(X,U)| (b)",
        "rel (c)",
        "max|Δ(X,U)| (c)",
        "(b)/(c) status",
    ):
        t.add_column(col, justify="right")
    for x in res["per_subproblem"]:
        t.add_row(
            str(x["state"]),
            str(x["iteration"]),
            x["status_a"],
            f"{x['ipm_a']}/{x['ipm_b']}",
            f"{x['J_a']:.6f}",
            f"{x['rel_clarabel_vs_true']:.1e}",
            f"{x['rel_a_tight']:.1e}",
            f"{x['rel_b']:.1e}",
            f"{x['dsol_b']:.1e}",
            f"{x['rel_c']:.1e}" if "rel_c" in x else "",
            f"{x['dsol_c']:.1e}" if "dsol_c" in x else "",
            x["status_b"] + ("/" + x["status_c"] if "status_c" in x else ""),
        )
    return t


def render_tune(tn: dict, n: int, rounds: int) -> tuple[Table, dict | None]:
    variants = tn["variants"]
    ref = tn["reference"]
    t = Table(
        title=f"--tune: Clarabel settings and ν scaling on the same {n} subproblems ({rounds} rounds, variants "
        f"timed in alternation) + full PTR runs from straight-line"
    )
    cols = (
        "setting",
        "write+solve ms",
        "solve ms",
        "speedup",
        "IPM med/max/Σ",
        "status",
        "|Δ| vs default",
        "|Δ| vs tight",
        "rel J vs tight med / max",
        "dyn resid",
        "PTR its Σ (≠ default)",
        "PTR |Δcost| vs tight",
        "≤1e-5 of default",
        "ok",
    )
    for col in cols:
        t.add_column(col, justify="left" if col in ("setting", "status") else "right", overflow="fold")
    valid = [o for o in variants if o.get("valid")]
    best = min(valid, key=lambda o: o["write_solve_ms"]) if valid else None
    for o in variants:
        if "error" in o:
            t.add_row(o["name"], "", "", "", "", f"error: {o['error'][:50]}", *[""] * (len(cols) - 6))
            continue
        name = ("[bold]" + o["name"] + "[/]") if o is best else o["name"]
        t.add_row(
            name,
            f"{o['write_solve_ms']:.2f}",
            f"{o['solve_ms']:.2f}",
            f"{o['speedup']:.2f}x",
            f"{o['ipm_median']:g}/{o['ipm_max']}/{o['ipm_total']}",
            "Solved"
            if not o["not_solved"]
            else f"{o['not_solved']} not Solved ("
            + ", ".join(f"{k} {c}" for k, c in sorted(o["status_counts"].items()) if k != "Solved")
            + ")",
            f"{o['max_diff_default']:.1e}",
            f"{o['max_err_ref']:.1e}",
            f"{o['median_relJ_ref']:.0e} / {o['max_relJ_ref']:.1e}",
            f"{o['max_dyn_residual']:.0e}",
            f"{sum(o['ptr_iterations'])} ({o['ptr_differ']})" + ("" if o["ptr_converged"] else " not all converged"),
            f"{o['ptr_dcost_ref']:.1e}",
            "yes" if o["valid_literal"] else "no",
            "[green]yes[/]" if o["valid"] else "[red]no[/]",
        )
    tols = sorted(set(ref["tols"]))
    t.caption = (
        f"medians; ranked by write+solve (includes building 'fresh' solvers). |Δ| = max abs difference of "
        f"(X, U, ν) on any subproblem; rel J = |J − J_tight| / |J_tight| (median / max over the subproblems) with "
        f"ν taken from the dynamics; dyn resid = max |ν_dynamics − ν_solver| (the dynamics rows' residual). "
        f"tight = per subproblem the tightest of tol {', '.join(f'{x:g}' for x in TIGHT_TOLS)} that is Solved "
        f"(used: {', '.join(f'{x:g}' for x in tols)}); its PTR runs (tol 1e-10) took Σ {sum(ref['ptr_iterations'])} "
        f"iterations. PTR its = Σ over the states, in () the number of states whose count differs from the "
        f"default's. ok = no more subproblems short of Solved than the default, PTR converges in the default's "
        f"iterations, max rel J and PTR |Δcost| vs tight within max(1e-5, 2 × the default's). "
        f"'≤1e-5 of default' = the brief's literal criterion."
    )
    return t, best


def main() -> None:
    args = parse_args()
    problem = load_problem(args.problem)
    console = recording_console(200)
    disc, _ = problem_discretizer(problem)
    indices = state_indices(problem, args.states)
    t0 = time.perf_counter()
    records, runs = collect(problem, disc, indices)
    console.print(
        f"recorded {len(records)} subproblems from {len(indices)} states in {time.perf_counter() - t0:.1f} s "
        f"(discretizer: {disc.kind})"
    )
    out = {
        "problem": str(args.problem),
        "states": indices,
        "runs": runs,
        "targets": {k: list(v) for k, v in TARGETS.items()},
    }
    res = None
    if not args.tune_only:
        res = bench(problem, disc, records, args.rounds, args.rebuilt_iterations)
        console.print(render_main(problem, res, runs))
        console.print(render_agreement(res))
        out.update(res)
    if args.tune or args.tune_only:
        tn = tune(problem, disc, records, indices, args.tune_rounds, args.tune_filter)
        table, best = render_tune(tn, len(records), args.tune_rounds)
        console.print(table)
        lit = [o for o in tn["variants"] if o.get("valid_literal") and o["name"] != "default"]
        console.print(
            "literal criterion (Solved everywhere, within 1e-5 of the default solution): "
            + (", ".join(o["name"] for o in lit) if lit else "no setting other than the default qualifies")
        )
        if best is not None:
            d0 = tn["variants"][0]
            msg = (
                f"fastest 'ok' setting: [bold]{best['name']}[/] (write+solve {best['write_solve_ms']:.2f} ms vs "
                f"{d0['write_solve_ms']:.2f} ms default, {best['speedup']:.2f}x; nu_scale={best['nu_scale']}, "
                f"overrides={best['overrides']})"
            )
            if res is not None:
                proj = res["a"]["disc_ms"] + best["write_solve_ms"]
                msg += (
                    f"; projected (a) per iteration ≈ {proj:.2f} ms (target <= 8 ms: "
                    f"{'PASS' if proj <= 8 else 'MISS'}), (b)/(a) ≈ {res['b']['ms'] / proj:.2f}x, "
                    f"(c)/(a) ≈ {res['c']['ms'] / proj:.0f}x"
                )
            console.print(msg)
        out["tune"] = tn
        out["tune_best"] = best["name"] if best else None
    write_record(console, "ptr-iteration-benchmark")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2, default=_json_default))


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


if __name__ == "__main__":
    main()
