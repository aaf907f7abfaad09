"""The penalized trust-region (PTR) method (paper section 2.B; Szmuk et al.).

Each iteration: discretize at the reference → write the subproblem's values → solve → record →
stop test → the solution becomes the new reference. The paper's stop (eq. 14) is

    Σ_k ‖ν_k‖₁ ≤ ε_ν   and   Σ_k ‖x_k − x̄_k‖² + ‖u_k − ū_k‖² ≤ ε_tr,

and, when the non-convex rows carry virtual buffers (``ptr.buffers``), also

    Σ_k Σ_i max(0, C_k x_k + D_k u_k + r_k)_i ≤ ε_ν,

the buffers the new iterate actually uses, i.e. by how much it leaves the linearized non-convex
rows (evaluated from the iterate, like ν from the dynamics residual, rather than read from the
buffer variables, which may exceed what is needed by the solver's tolerance). Together with
Σ‖Δ‖² ≤ ε_tr this makes the converged iterate satisfy the non-convex constraints at the nodes
to first order; and since a row can be blind at the reference (a between-node row is flat where
the path is outside), the rows themselves must hold too, Σ_k Σ_i pos(s_i(x_k, u_k)) ≤ ε_ν, read
from the next iteration's linearization, made early. With ``ptr.scaling`` every sum is in scaled
units (gps_casadi.scp.scaling). Singular linearizations are moved first
(:func:`~gps_casadi.scp.linearization.linearize`).

With ``stop = "optimal"`` PTR goes on after the paper's rule holds, with a continuation on the
trust-region weight (w_tr ← max(w_tr_min, factor · w_tr) every iteration, tightened again by
1/factor² whenever the nonlinear defect of an iterate exceeds ``defect_tol``), until the cost
stops improving: |J_i − J_{i−1}| ≤ rel_cost_tol · |J_i| for ``patience`` consecutive iterations
with the virtual control below ε_ν. A subproblem that Clarabel cannot finish during the
continuation is retried from the same reference with the tighter w_tr (``retries``
times at most). At the paper's rule the cost still creeps; this reaches the optimum the paper's
rule stops short of.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from ..dynamics.discretize import Discretization, Discretizer
from ..errors import SubproblemError
from ..spec.problem import Problem
from ..spec.settings import PTRSettings
from . import trust_region
from .linearization import Singular, linearize
from .scaling import Scaling
from .solver import GOOD_STATUS
from .subproblem import Penalty, Subproblem


@dataclass
class IterationRecord:
    """One PTR iteration (the console table and log.jsonl are generated from these fields)."""

    iteration: int
    cost: float  # J of the new iterate (for the rocket −m(t_f))
    J_vc: float  # w_ν Σ‖ν‖₁
    J_tr: float  # w_tr Σ ‖Δx‖² + ‖Δu‖²
    vc: float  # Σ‖ν‖₁
    dtr: float  # Σ ‖Δx‖² + ‖Δu‖²
    max_defect: float  # max |x_{k+1} − F(x_k, u_k)| of the new iterate (nonlinear dynamics)
    w_tr: float
    status: str
    ipm_iterations: int
    t_discretize: float
    t_write: float
    t_solve: float  # wall time of Subproblem.solve
    t_clarabel: float  # Clarabel's own timer: includes its one-time setup when the solver was built
    t_in_clarabel: float  # wall time inside Clarabel's calls (build or update, solve); the rest is ours
    vb: float = 0.0  # Σ virtual buffers used, Σ pos(C_k x_k + D_k u_k + r_k) (0 without buffers)
    singular: tuple[str, ...] = ()  # singular non-convex rows re-linearized at a moved reference
    rho: float = float("nan")  # adaptive trust region: actual / predicted decrease of this step
    max_defect_scaled: float = float("nan")  # max |S_x⁻¹ (x_{k+1} − F(x_k, u_k))| (ptr.scaling)
    accepted: bool = True  # adaptive trust region: False when the ratio test rejected the step


@dataclass
class PTRResult:
    X: np.ndarray
    U: np.ndarray
    converged: bool
    iterations: int  # iterations to the stop of the chosen mode
    paper_iterations: int  # iterations at which the paper's rule first held (-1: never)
    status: str  # "converged", "max_iterations", or the failing Clarabel status
    records: list[IterationRecord] = field(default_factory=list)
    X_paper: np.ndarray | None = None  # the iterate where the paper's rule first held
    U_paper: np.ndarray | None = None
    failed_iteration: int = -1
    t_f: float | None = None  # the free final time of (X, U) (None: fixed)
    t_f_paper: float | None = None

    def log(self) -> list[dict]:
        return [asdict(r) for r in self.records]


@dataclass(frozen=True)
class _Step:
    """A step awaiting the ratio test: its reference, the reference's linearization, φ there and
    the linearized penalized cost L of the step's solution (gps_casadi.scp.trust_region)."""

    X: np.ndarray
    U: np.ndarray
    d: Discretization
    singular: list[Singular]
    phi_ref: float
    model_new: float
    t_f: float | None = None  # the reference's free final time


def solve_ptr(
    problem: Problem,
    disc: Discretizer,
    sub: Subproblem,
    x0: np.ndarray,
    X: np.ndarray,
    U: np.ndarray,
    settings: PTRSettings,
    on_iteration: Callable[[IterationRecord], None] | None = None,
    on_failure: Callable[[Subproblem, int], None] | None = None,
    t_f: float | None = None,
) -> PTRResult:
    """PTR from the reference (X, U) for the initial state x0.

    With ``trust_region: adaptive`` every step is ratio-tested when the next iteration has
    linearized at its result (which costs nothing extra): a rejected step's reference and
    linearization are restored and solved again with the larger w_tr; the optimal stop's w_tr
    continuation is then replaced by the ratio test.

    With a free final time the reference also has a t_f (default: the problem's guess), which
    is linearized with (X, U), has its trust-region term w_tr (t_f − t̄_f)² and counts in Δtr."""
    X, U = np.array(X, dtype=float), np.array(U, dtype=float)
    free = problem.free_t_f is not None
    t_f = (float(t_f) if t_f is not None else problem.t_f) if free else None
    w_tr = settings.w_tr
    records: list[IterationRecord] = []
    paper_it, X_paper, U_paper, t_paper = -1, None, None, None
    streak, last_cost, retries = 0, None, 0
    opt = settings.optimal
    limit = settings.limit
    adaptive = settings.trust_region == "adaptive"
    step: _Step | None = None
    rows = sub.lay.nc_rows >= 0
    sc = sub.scaling
    w_price = settings.w_nu * sc.cost  # w_ν σ_J: the price of one scaled unit of ν or vb
    stall = trust_region.Stall(opt.stall_window, opt.stall_tol) if adaptive else None
    ahead: tuple[Discretization, list[Singular]] | None = None  # the linearization at (X, U), made early
    for it in range(1, limit + 1):
        t0 = time.perf_counter()
        d, singular = ahead if ahead is not None else linearize(disc, X, U, t_f)
        ahead = None
        if adaptive and step is not None:
            phi_new = trust_region.penalized_cost(problem, d, X, U, settings.w_nu, rows, sc)
            rho = trust_region.ratio(step.phi_ref, phi_new, step.model_new)
            w_tr, accepted = trust_region.update(w_tr, rho, settings.adaptive)
            records[-1].rho, records[-1].accepted = rho, accepted
            if not accepted:
                X, U, t_f, d, singular = step.X, step.U, step.t_f, step.d, step.singular
            elif stall is not None and paper_it > 0:
                # a candidate must meet the non-convex rows themselves, not only their linearization
                # at its reference (a between-node row's is blind where the reference is outside)
                held = _rows_held(d, rows, sc, settings.eps_nu)
                stall.offer(it - 1, records[-1].cost, X, U, _feasible(records[-1], settings) and held)
                if stall.stalled(it - 1) and stall.best is not None:
                    _, Xb, Ub = stall.best
                    return PTRResult(
                        Xb,
                        Ub,
                        True,
                        it - 1,
                        paper_it,
                        "converged",
                        records,
                        X_paper,
                        U_paper,
                        t_f=t_f,
                        t_f_paper=t_paper,
                    )
        t1 = time.perf_counter()
        sub.write(
            x0,
            d,
            Penalty.trust_region(w_tr, X, U, t_f, scaling=None if sc.identity else sc),
            w_nu=settings.w_nu,
            fresh=(it == 1),
        )
        t2 = time.perf_counter()
        sol = sub.solve()
        t3 = time.perf_counter()
        if sol.status not in GOOD_STATUS or not (np.all(np.isfinite(sol.X)) and np.all(np.isfinite(sol.U))):
            if adaptive and retries < opt.retries and w_tr < settings.adaptive.w_tr_max:
                # the same reference again, with a tighter trust region (no ratio test: no step)
                retries += 1
                w_tr = min(settings.adaptive.w_tr_max, w_tr * settings.adaptive.grow**2)
                step = None
                continue
            if paper_it > 0 and retries < opt.retries and w_tr < settings.w_tr:
                # In the continuation the reference is already a converged PTR iterate; a subproblem
                # that Clarabel cannot finish at a small w_tr (InsufficientProgress, seen on ~1 % of
                # the test states) is retried from the same reference with a tighter trust region.
                retries += 1
                w_tr = _tightened(w_tr, settings)
                streak = 0
                continue
            if on_failure is not None:
                on_failure(sub, it)
            return PTRResult(
                X,
                U,
                False,
                it,
                paper_it,
                sol.status,
                records,
                X_paper,
                U_paper,
                failed_iteration=it,
                t_f=t_f,
                t_f_paper=t_paper,
            )
        # the stop's measures in the units of ptr.scaling (exactly the unscaled sums with none)
        dtr = sc.step(sol.X - X, sol.U - U)
        if free:
            dtr += (sol.t_f - t_f) ** 2
        vc = sc.virtual_control(sol.vc)
        vb = sc.buffers(sol.vb)
        cost = problem.cost(sol.X, sol.U, sol.t_f)
        D = sol.X[1:] - disc.step_all(sol.X, sol.U, sol.t_f)
        defect = float(np.abs(D).max())
        defect_scaled = sc.defect(D)
        rec = IterationRecord(
            it,
            cost,
            w_price * vc,
            sc.cost * w_tr * dtr,
            vc,
            dtr,
            defect,
            w_tr,
            sol.status,
            sol.ipm_iterations,
            t1 - t0,
            t2 - t1,
            t3 - t2,
            sol.solve_time,
            sol.t_in_clarabel,
            vb,
            tuple(map(str, singular)),
            max_defect_scaled=defect_scaled,
        )
        records.append(rec)
        if on_iteration is not None:
            on_iteration(rec)
        if adaptive:
            step = _Step(
                X,
                U,
                d,
                singular,
                trust_region.penalized_cost(problem, d, X, U, settings.w_nu, rows, sc),
                cost + w_price * (vc + vb),
                t_f,
            )
        X, U, t_f = sol.X, sol.U, sol.t_f
        feasible = vc <= settings.eps_nu and vb <= settings.eps_nu
        paper_ok = feasible and dtr <= settings.eps_tr
        if paper_ok and sub.buffered and paper_it < 0:
            # Σ vb is measured on the linearization at the reference, blind to a between-node cut
            # the step made; the iterate must meet the non-convex rows themselves. Their values
            # come with the next iteration's linearization, made now and reused there.
            ahead = linearize(disc, X, U, t_f)
            paper_ok = _rows_held(ahead[0], rows, sc, settings.eps_nu)
        if paper_ok and paper_it < 0:
            paper_it, X_paper, U_paper, t_paper = it, X.copy(), U.copy(), t_f
            if settings.stop == "paper":
                return PTRResult(X, U, True, it, it, "converged", records, X_paper, U_paper, t_f=t_f, t_f_paper=t_paper)
        if settings.stop == "optimal":
            if paper_it < 0 and it >= settings.max_iterations:
                # the paper's rule did not hold within its own limit: a failure in either mode
                return PTRResult(X, U, False, it, -1, "max_iterations", records, t_f=t_f)
            if paper_it > 0:
                improving = last_cost is None or abs(cost - last_cost) > opt.rel_cost_tol * abs(cost)
                # the iterate returned must also meet the dynamics to defect_tol (scaled)
                streak = 0 if improving or not _feasible(rec, settings) else streak + 1
                if streak >= opt.patience and sub.buffered:
                    ahead = ahead or linearize(disc, X, U, t_f)  # as for the paper rule above
                    streak = streak if _rows_held(ahead[0], rows, sc, settings.eps_nu) else 0
                if streak >= opt.patience:
                    return PTRResult(
                        X, U, True, it, paper_it, "converged", records, X_paper, U_paper, t_f=t_f, t_f_paper=t_paper
                    )
                if adaptive:
                    pass  # the ratio test sets w_tr
                elif defect_scaled > opt.defect_tol:
                    # the step outran the linearization: tighten the trust region again
                    w_tr = _tightened(w_tr, settings)
                    streak = 0
                else:
                    w_tr = max(opt.w_tr_min, w_tr * opt.w_tr_factor)
        last_cost = cost
    return PTRResult(
        X, U, False, limit, paper_it, "max_iterations", records, X_paper, U_paper, t_f=t_f, t_f_paper=t_paper
    )


def _rows_held(d: Discretization, rows: np.ndarray, sc: Scaling, eps: float) -> bool:
    """Σ pos(s(x_k, u_k)) / S_s over the layout's non-convex rows ≤ ε_ν, from the linearization
    ``d`` made *at* the iterate (its ``s`` is the rows' own value there)."""
    if not d.s.size:
        return True
    return sc.buffers(np.where(rows, np.maximum(d.s, 0.0), 0.0)) <= eps


def _feasible(rec: IterationRecord, settings: PTRSettings) -> bool:
    """ν and the buffers below ε_ν and the scaled nonlinear defect below ``optimal.defect_tol``."""
    return (
        rec.vc <= settings.eps_nu and rec.vb <= settings.eps_nu and rec.max_defect_scaled <= settings.optimal.defect_tol
    )


def _tightened(w_tr: float, settings: PTRSettings) -> float:
    """The continuation's trust region tightened again: w_tr / factor², at most the start's w_tr."""
    return min(settings.w_tr, w_tr / settings.optimal.w_tr_factor**2)


def check_reference(X: np.ndarray, U: np.ndarray, K: int, nx: int, nu: int) -> None:
    """Shapes and finiteness of an initial guess, before the solver sees it."""
    if X.shape != (K, nx) or U.shape != (K, nu):
        raise SubproblemError(
            f"initial guess must have X of shape ({K}, {nx}) and U of shape ({K}, {nu}), got {X.shape} and {U.shape}"
        )
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
        raise SubproblemError("initial guess contains non-finite values")
