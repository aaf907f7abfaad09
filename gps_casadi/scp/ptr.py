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
(:func:`~gps_casadi.scp.linearization.linearize`). Under the adaptive trust region a step
taken at a weight above the first iteration's counts in Σ‖Δ‖² as the step that first weight
would take (:func:`_step_measure`): a large w_tr makes any step small.

With ``stop = "optimal"`` PTR goes on after the paper's rule holds, with a continuation on the
trust-region weight (w_tr ← max(w_tr_min, factor · w_tr) every iteration, tightened again by
1/factor² whenever the nonlinear defect of an iterate exceeds ``defect_tol``), until the cost
stops improving: |J_i − J_{i−1}| ≤ rel_cost_tol · |J_i| for ``patience`` consecutive iterations
with the virtual control below ε_ν. A subproblem that Clarabel cannot finish during the
continuation is retried from the same reference with the tighter w_tr (``retries``
times at most). At the paper's rule the cost still creeps; this reaches the optimum the paper's
rule stops short of.

A subproblem that the solver updated in place fails is first solved again, in the same
iteration, by a new Clarabel solver (``Subproblem.solve``, once per iteration, recorded in the
iteration's ``refreshed``): ``update`` keeps the equilibration of the data the solver was built
with, which the adaptive trust region's w_tr leaves behind by up to 1e5 (record 0047). Only a
failure of the new solver too goes on to the retries above.

With ``ptr.restart`` (``auto``: under the adaptive trust region) a run that stalls before the
paper's rule where its linearization cannot meet the dynamics (Σ‖ν‖₁ constant above ε_ν at steps
within ε_tr, :func:`gps_casadi.scp.trust_region.infeasible_stall`) starts again from the rollout
of its iterate's inputs (:func:`_restarted`), at most ``max_restarts`` times; the iterations go
on counting, and the first record of a restart says why in its ``restart`` field (record 0040).
So does a run before the paper's rule whose subproblem fails with the retries spent
(:func:`_restarted_after_failure`, record 0049), from the rollout of the last accepted iterate's
inputs, instead of ending in the solver's status.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from ..dynamics.discretize import Discretization, Discretizer
from ..dynamics.hessian import LagrangianHessian
from ..errors import SubproblemError
from ..spec.model import resolve_where
from ..spec.problem import Problem
from ..spec.settings import AdaptiveTrustRegion, PTRSettings
from . import trust_region
from .initial import input_rollout
from .linearization import Singular, linearize
from .scaling import Scaling
from .subproblem import Penalty, Solution, Subproblem, usable
from .workspace import lagrangian_hessian


@dataclass(kw_only=True)
class IterationRecord:
    """One PTR iteration (the console table and log.jsonl are generated from these fields)."""

    iteration: int
    cost: float  # J of the new iterate (for the rocket −m(t_f)); the true cost at its own t_f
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
    restart: str = ""  # ptr.restart: this iteration starts a restart, and why (record 0040)
    # the status with which the updated Clarabel solver failed this subproblem before a new solver
    # (its own equilibration) solved it (record 0047); "" when the first solve was used
    refreshed: str = ""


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
    mu: float = 0.0  # the merit's price of a scaled unit of defect or violation (w_ν, or from λ)
    y: np.ndarray | None = None  # merit lagrangian: the dynamics rows' multipliers pricing the defects
    trust_term: float = 0.0  # σ_J w_tr Σ‖Δ‖² of the step in its subproblem (reject_weight binding)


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
    ctx = _Context.of(problem, disc, sub, settings)
    run = _Run.start(problem, X, U, settings, t_f)
    for it in range(1, settings.limit + 1):
        t0 = time.perf_counter()
        d, singular = run.linearization(disc)
        if ctx.adaptive and run.step is not None:
            d, singular, stalled = _ratio_test(ctx, run, it, d, singular)
            if stalled is not None:
                return stalled
        t1 = time.perf_counter()
        _write(ctx, run, x0, d, it)
        t2 = time.perf_counter()
        sol = sub.solve()
        t3 = time.perf_counter()
        if not usable(sol):
            if _retry(ctx, run):
                continue
            restarted = _restarted_after_failure(ctx, run, x0, it, sol.status)
            if restarted is not None:
                ctx, run = ctx.restarted(), restarted
                continue
            if on_failure is not None:
                on_failure(sub, it)
            return run.failed(it, sol.status)
        rec = _record(ctx, run, sol, it, singular, (t0, t1, t2, t3))
        rec.refreshed = sol.refreshed
        run.records.append(rec)
        run.restart_note = ""
        if on_iteration is not None:
            on_iteration(rec)
        if ctx.adaptive:
            run.step = _pending_step(ctx, run, d, singular, rec, sol)
        run.X, run.U, run.t_f = sol.X, sol.U, sol.t_f
        stop = _stop_test(ctx, run, it, rec)
        if stop is not None:
            return stop
        run.last_cost = rec.cost
        if _may_restart(ctx, run, it):
            restarted = _restarted(ctx, run, x0, it)
            if restarted is not None:
                ctx, run = ctx.restarted(), restarted
    return run.unfinished(settings.limit)


@dataclass(frozen=True)
class _Context:
    """What stays fixed during one PTR run: the problem, its discretizer and subproblem, the
    settings and the quantities derived from them."""

    problem: Problem
    disc: Discretizer
    sub: Subproblem
    settings: PTRSettings
    adaptive: bool
    free: bool
    rows: np.ndarray  # the layout's non-convex rows
    sc: Scaling
    w_price: float  # w_ν σ_J: the price of one scaled unit of ν or vb
    stall: trust_region.Stall | None
    hessian: LagrangianHessian | None = None  # ptr.curvature: lagrangian (scp/curvature.py)

    @staticmethod
    def of(problem: Problem, disc: Discretizer, sub: Subproblem, settings: PTRSettings) -> _Context:
        """The context of a run of ``settings`` on ``sub``."""
        adaptive = settings.trust_region == "adaptive"
        opt = settings.optimal
        hessian = None
        if settings.curvature == "lagrangian":
            if sub.lay.curvature is None:
                raise SubproblemError("ptr.curvature: lagrangian needs a subproblem built with it (compile_problem)")
            hessian = lagrangian_hessian(problem)
        return _Context(
            problem,
            disc,
            sub,
            settings,
            adaptive,
            problem.free_t_f is not None,
            sub.lay.nc_rows >= 0,
            sub.scaling,
            settings.w_nu * sub.scaling.cost,
            trust_region.Stall(opt.stall_window, opt.stall_tol) if adaptive else None,
            hessian,
        )

    def restarted(self) -> _Context:
        """The context of a restarted run: the optimal stop's stall test starts over."""
        opt = self.settings.optimal
        return dataclasses.replace(
            self, stall=trust_region.Stall(opt.stall_window, opt.stall_tol) if self.adaptive else None
        )


@dataclass(frozen=True)
class _Watch:
    """A watchdog trial: the rejected step taken anyway, its weight, and the last iteration
    whose ratio test may still show the merit below its reference's."""

    step: _Step
    w_tr: float
    deadline: int


@dataclass
class _Run:
    """What changes during a PTR run: the reference, the trust-region weight, the records, the
    iterate where the paper's rule first held and the optimal stop's bookkeeping."""

    X: np.ndarray
    U: np.ndarray
    t_f: float | None
    w_tr: float
    records: list[IterationRecord] = field(default_factory=list)
    paper_it: int = -1
    X_paper: np.ndarray | None = None
    U_paper: np.ndarray | None = None
    t_paper: float | None = None
    streak: int = 0
    last_cost: float | None = None
    retries: int = 0
    streak_tr: int = 0  # the adaptive trust region's changes in a row (> 0 tighter, < 0 looser)
    kept_tr: int = 0  # accepted steps in a row at an unchanged adaptive w_tr (trust_region.probe)
    step: _Step | None = None
    watch: _Watch | None = None  # the watchdog's trial in progress (record 0035)
    watched: bool = False  # whether the run's one watchdog trial was made
    ahead: tuple[Discretization, list[Singular]] | None = None  # the linearization at (X, U), made early
    first: int = 1  # the first iteration of this run: 1, or that of its last restart (ptr.restart)
    restarts: int = 0  # the restarts made (after infeasible stalls and failed subproblems)
    restart_note: str = ""  # why the next iteration starts a restart (its record says so)

    @staticmethod
    def start(problem: Problem, X: np.ndarray, U: np.ndarray, settings: PTRSettings, t_f: float | None) -> _Run:
        """The state before the first iteration, from the reference (X, U) and its t_f."""
        X, U = np.array(X, dtype=float), np.array(U, dtype=float)
        free = problem.free_t_f is not None
        t_f = (float(t_f) if t_f is not None else problem.t_f) if free else None
        return _Run(X, U, t_f, settings.w_tr)

    def linearization(self, disc: Discretizer) -> tuple[Discretization, list[Singular]]:
        """The linearization at the reference: the one made early, if any, else a new one."""
        d, singular = self.ahead if self.ahead is not None else linearize(disc, self.X, self.U, self.t_f)
        self.ahead = None
        return d, singular

    def held_ahead(self, ctx: _Context) -> bool:
        """Whether the iterate meets the non-convex rows themselves, from the next iteration's
        linearization (made now if not yet, and reused there)."""
        self.ahead = self.ahead or linearize(ctx.disc, self.X, self.U, self.t_f)
        return _rows_held(self.ahead[0], ctx.rows, ctx.sc, ctx.settings.eps_nu)

    def result(
        self,
        converged: bool,
        iterations: int,
        status: str,
        X: np.ndarray | None = None,
        U: np.ndarray | None = None,
        t_f: float | None = None,
    ) -> PTRResult:
        """The result at the current iterate (or at X, U and their free final time t_f), with
        the paper's iterate."""
        return PTRResult(
            self.X if X is None else X,
            self.U if U is None else U,
            converged,
            iterations,
            self.paper_it,
            status,
            self.records,
            self.X_paper,
            self.U_paper,
            t_f=self.t_f if t_f is None else t_f,
            t_f_paper=self.t_paper,
        )

    def failed(self, it: int, status: str) -> PTRResult:
        """The result when iteration ``it``'s subproblem failed with ``status`` (no more retries)."""
        res = self.result(False, it, status)
        res.failed_iteration = it
        return res

    def unfinished(self, limit: int) -> PTRResult:
        """The result when the iteration limit is reached."""
        return self.result(False, limit, "max_iterations")


def _ratio_test(
    ctx: _Context, run: _Run, it: int, d: Discretization, singular: list[Singular]
) -> tuple[Discretization, list[Singular], PTRResult | None]:
    """The adaptive trust region's ratio test of the last step, from the linearization ``d`` at
    its result: updates w_tr, restores the step's reference and linearization when rejected
    (after a failed watchdog trial, the trial's reference), moves an accepted iterate along its
    step where the model's curvature held it short (:func:`_extrapolated`), and offers an
    accepted iterate to the stall test (a result when the run has stalled)."""
    settings, step = ctx.settings, run.step
    assert step is not None
    s = settings.adaptive
    phi_new = trust_region.penalized_cost(ctx.problem, d, run.X, run.U, step.mu, ctx.rows, ctx.sc, run.t_f, step.y)
    rho = trust_region.ratio(step.phi_ref, phi_new, step.model_new)
    rule = trust_region.floor_rule(s, it - run.first + 1, run.paper_it > 0)  # a restart starts over
    w_step = run.w_tr
    run.w_tr, accepted, run.streak_tr = trust_region.update(run.w_tr, rho, rule, run.streak_tr)
    if not accepted and run.paper_it < 0 and s.reject_weight == "binding":
        # the rejected step must not be the subproblem's answer again (trust_region.binding_weight)
        run.w_tr = max(run.w_tr, _binding(step, w_step, rule))
    if run.watch is not None:
        restored = _watch_verdict(ctx, run, it, step, d, accepted, rule)
        if restored is not None:
            run.records[-1].rho, run.records[-1].accepted, run.kept_tr = rho, False, 0
            return restored[0], restored[1], None
    elif not accepted and run.paper_it < 0 and s.watchdog > 0 and not run.watched:
        # the run's first rejected step is taken on trial (record 0035): from the straight line
        # its reference's merit is the interpolation's defect rather than a trajectory's; not
        # one that put a free t_f on its bound (_t_f_at_bound)
        run.watched = True
        if not _t_f_at_bound(ctx.problem, run.t_f):
            run.watch = _Watch(step, w_step, it + s.watchdog)
            accepted, run.w_tr, run.streak_tr = True, w_step, 0
    if accepted and run.streak_tr == 0 and run.paper_it < 0:
        # kept before the paper rule holds: relaxed after probe_after such steps in a row (in the
        # optimal stop's last stretch a relaxed weight only disturbs the stall test: lander 1.22x)
        run.w_tr, run.kept_tr = trust_region.probe(run.w_tr, run.kept_tr, s)
    else:
        run.kept_tr = 0
    run.records[-1].rho, run.records[-1].accepted = rho, accepted
    if not accepted:
        run.X, run.U, run.t_f, d, singular = step.X, step.U, step.t_f, step.d, step.singular
        return d, singular, None
    if ctx.stall is not None and run.paper_it > 0:
        # a candidate must meet the non-convex rows themselves, not only their linearization
        # at its reference (a between-node row's is blind where the reference is outside); the
        # record describes the step's own result, offered before any extrapolation moves it
        held = _rows_held(d, ctx.rows, ctx.sc, settings.eps_nu)
        last = run.records[-1]
        ctx.stall.offer(it - 1, last.cost, run.X, run.U, _feasible(last, settings) and held, run.t_f)
        if ctx.stall.stalled(it - 1) and ctx.stall.best is not None:
            _, Xb, Ub, tb = ctx.stall.best
            return d, singular, run.result(True, it - 1, "converged", Xb, Ub, tb)
    alpha = trust_region.extrapolation(rho, w_step, rule)
    if alpha > 1.0 and run.watch is None:
        moved = _extrapolated(ctx, run, step, alpha, phi_new)
        if moved is not None:
            d, singular = moved
    return d, singular, None


def _t_f_at_bound(problem: Problem, t_f: float | None) -> bool:
    """Whether a free final time is on its bound (within 1e-6 of the range). The subproblem is
    linear in t_f, so a far guess's first step puts a minimum-time problem's t_f on a bound
    wherever the linearized dynamics allow (the rover: 10 → 2.0 s, its minimum); a rejection of
    that vertex of the model is information about t_f, the variable that picks the local optimum
    (taken on trial, 2 of the rover's 4 training states went on to the longer turn, t_f 9.37 s
    instead of 6.15 s: record 0035)."""
    free = problem.free_t_f
    if free is None or t_f is None:
        return False
    tol = 1e-6 * (free.max - free.min)
    return bool(t_f <= free.min + tol or t_f >= free.max - tol)


def _binding(step: _Step, w_step: float, rule: AdaptiveTrustRegion) -> float:
    """The weight that excludes the rejected ``step`` taken at ``w_step`` (trust_region.binding_weight)."""
    return trust_region.binding_weight(w_step, step.phi_ref - step.model_new, step.trust_term, rule)


def _watch_verdict(
    ctx: _Context,
    run: _Run,
    it: int,
    step: _Step,
    d: Discretization,
    accepted: bool,
    rule: AdaptiveTrustRegion,
) -> tuple[Discretization, list[Singular]] | None:
    """The watchdog's test after the ratio test of ``step`` (record 0035): the current iterate
    (the step's result if ``accepted``, else its reference) priced as the trial step was,
    φ_trial; below the trial's reference φ the trial succeeded (None); at the deadline without
    that the run returns to the trial's reference with the weight that a rejection would have
    set (the reference's linearization returned)."""
    watch = run.watch
    assert watch is not None
    X, U, t_f, dc = (run.X, run.U, run.t_f, d) if accepted else (step.X, step.U, step.t_f, step.d)
    trial = watch.step
    phi = trust_region.penalized_cost(ctx.problem, dc, X, U, trial.mu, ctx.rows, ctx.sc, t_f, trial.y)
    if phi < trial.phi_ref:
        run.watch = None
        return None
    if it < watch.deadline:
        return None
    run.watch = None
    run.X, run.U, run.t_f = trial.X, trial.U, trial.t_f
    s = ctx.settings.adaptive
    w = max(watch.w_tr * s.grow, _binding(trial, watch.w_tr, rule) if s.reject_weight == "binding" else 0.0)
    run.w_tr, run.streak_tr = float(min(s.w_tr_max, w)), 1
    return trial.d, trial.singular


def _extrapolated(
    ctx: _Context, run: _Run, step: _Step, alpha: float, phi_new: float
) -> tuple[Discretization, list[Singular]] | None:
    """The accepted iterate moved to x̄ + α Δ along its step from the reference x̄ (t_f within its
    bounds), with the linearization there, if the merit there is below ``phi_new`` (the step's
    own) and no model constraint is violated more than at the step's result; α halved towards
    1 twice when not (:func:`gps_casadi.scp.trust_region.extrapolation`). The affine rows (the
    boundary conditions, the linearized dynamics where the reference meets them) hold on the
    whole line; a convex bound can be left beyond α = 1, hence the check. None: not moved."""
    problem = ctx.problem
    base = max(_model_violation(problem, run.X, run.U), 0.0)
    for _ in range(EXTRAPOLATION_TRIES):
        X = step.X + alpha * (run.X - step.X)
        U = step.U + alpha * (run.U - step.U)
        t_f = run.t_f
        free = problem.free_t_f
        if free is not None and run.t_f is not None and step.t_f is not None:
            t_f = float(np.clip(step.t_f + alpha * (run.t_f - step.t_f), free.min, free.max))
        if _model_violation(problem, X, U) <= base + 1e-9:
            d, singular = linearize(ctx.disc, X, U, t_f)
            phi = trust_region.penalized_cost(problem, d, X, U, step.mu, ctx.rows, ctx.sc, t_f, step.y)
            if phi < phi_new:
                run.X, run.U, run.t_f = X, U, t_f
                return d, singular
        alpha = 0.5 * (1.0 + alpha)
    return None


EXTRAPOLATION_TRIES = 3  # α, then halfway to 1 twice: α = 4 → 2.5 → 1.75


def _model_violation(problem: Problem, X: np.ndarray, U: np.ndarray) -> float:
    """max over the model's normalized violations at the nodes where each applies (0: none)."""
    model = problem.model
    if not model.violations:
        return 0.0
    C = np.asarray(model.violation_function().map(problem.K)(X.T, U.T)).T
    return max(float(C[resolve_where(v.where, problem.K), j].max()) for j, v in enumerate(model.violations))


def _write(ctx: _Context, run: _Run, x0: np.ndarray, d: Discretization, it: int) -> None:
    """Write the subproblem's values: the linearization and the trust region about the reference
    and, with ``ptr.curvature: lagrangian``, the Lagrangian's term at the multipliers of this
    run's last solve (none at its first iteration: the solver's last answer is another's)."""
    sc = ctx.sc
    penalty = Penalty.trust_region(run.w_tr, run.X, run.U, run.t_f, scaling=None if sc.identity else sc)
    if run.t_f is not None:
        penalty.w_t = sc.time_weight(run.w_tr)  # σ_J w_tr / S_t² (w_tr itself without scaling)
    fresh = it == run.first
    curvature = None
    if ctx.hessian is not None and not fresh:
        curvature = ctx.sub.lagrangian_curvature(ctx.hessian, run.X, run.U, ctx.settings.eps_nu)
    ctx.sub.write(x0, d, penalty, w_nu=ctx.settings.w_nu, fresh=fresh, curvature=curvature)


def _retry(ctx: _Context, run: _Run) -> bool:
    """After a failed subproblem: tighten the trust region for a retry from the same reference
    (True), or give up (False)."""
    settings, opt = ctx.settings, ctx.settings.optimal
    if ctx.adaptive and run.retries < opt.retries and run.w_tr < settings.adaptive.w_tr_max:
        # the same reference again, with a tighter trust region (no ratio test: no step)
        run.retries += 1
        run.w_tr = min(settings.adaptive.w_tr_max, run.w_tr * settings.adaptive.grow**2)
        run.step = None
        return True
    if run.paper_it > 0 and run.retries < opt.retries and run.w_tr < settings.w_tr:
        # In the continuation the reference is already a converged PTR iterate; a subproblem
        # that Clarabel cannot finish at a small w_tr (InsufficientProgress, seen on ~1 % of
        # the test states) is retried from the same reference with a tighter trust region.
        run.retries += 1
        run.w_tr = _tightened(run.w_tr, settings)
        run.streak = 0
        return True
    return False


def _record(
    ctx: _Context,
    run: _Run,
    sol: Solution,
    it: int,
    singular: list[Singular],
    times: tuple[float, float, float, float],
) -> IterationRecord:
    """The measures of the new iterate ``sol`` against the reference, in the units of
    ptr.scaling (exactly the unscaled sums with none), and the iteration's timings."""
    sc = ctx.sc
    t0, t1, t2, t3 = times
    dtr = sc.step(sol.X - run.X, sol.U - run.U)
    if ctx.free and sol.t_f is not None and run.t_f is not None:  # both set exactly when t_f is free
        dtr += sc.time_step(sol.t_f - run.t_f)
    vc = sc.virtual_control(sol.vc)
    vb = sc.buffers(sol.vb)
    cost = ctx.problem.cost(sol.X, sol.U, sol.t_f)
    D = sol.X[1:] - ctx.disc.step_all(sol.X, sol.U, sol.t_f)
    defect = float(np.abs(D).max())
    defect_scaled = sc.defect(D)
    return IterationRecord(
        iteration=it,
        cost=cost,
        J_vc=ctx.w_price * vc,
        J_tr=sc.cost * run.w_tr * dtr,
        vc=vc,
        dtr=dtr,
        max_defect=defect,
        w_tr=run.w_tr,
        status=sol.status,
        ipm_iterations=sol.ipm_iterations,
        t_discretize=t1 - t0,
        t_write=t2 - t1,
        t_solve=t3 - t2,
        t_clarabel=sol.solve_time,
        t_in_clarabel=sol.t_in_clarabel,
        vb=vb,
        singular=tuple(map(str, singular)),
        max_defect_scaled=defect_scaled,
        restart=run.restart_note,
    )


def _pending_step(
    ctx: _Context, run: _Run, d: Discretization, singular: list[Singular], rec: IterationRecord, sol: Solution
) -> _Step:
    """The step just taken from the reference, for the next iteration's ratio test, with the
    merit's price μ of this step (gps_casadi.scp.trust_region.merit_price). The model's cost is
    the subproblem's: with a free final time and a running cost, the running part linearized
    about the reference (the record's cost is the true one at the new t_f)."""
    settings = ctx.settings
    J_model = trust_region.model_cost(ctx.problem, ctx.sub, sol.X, sol.U, sol.t_f, run.X, run.U, run.t_f, rec.cost)
    m = trust_region.step_model(
        ctx.problem,
        ctx.sub,
        settings.adaptive,
        settings.w_nu,
        settings.eps_nu,
        d,
        run.X,
        run.U,
        run.t_f,
        J_model,
        sol.vc,
        rec.vc,
        rec.vb,
    )
    return _Step(run.X, run.U, d, singular, m.phi_ref, m.model_new, run.t_f, m.mu, m.y, rec.J_tr)


def _restarted(ctx: _Context, run: _Run, x0: np.ndarray, it: int) -> _Run | None:
    """After iteration ``it``: where the run has stalled infeasibly (:func:`_infeasible_stall`),
    a new run from the rollout of the iterate's inputs (:func:`gps_casadi.scp.initial.input_rollout`)
    with its t_f, as from a new guess (the first w_tr, no ratio test of the last step, the
    watchdog's trial and the creep floor's count anew; the stall test and Clarabel's solver fresh),
    keeping the records, the restarts made and the iteration count (the limit counts them).

    Why the rollout (record 0040): the stalled iterate meets its linearization's least ℓ1
    residual with the inputs at their bounds, the residual one jump in the states (the pendulum's
    state 5: θ by −0.093 rad at node 7 → 8). Its rollout has no defect at all: the same inputs
    carry their consequence to the end, where the final condition, not a defect, is missed, and
    the linearization about those states leads elsewhere. Any guess on the straight line
    (its inputs flipped, reversed, seeded at random within the bounds) went back to the same
    stall; every rollout tried converged. None: no stall, or a rollout that is not finite (then
    no more restarts are tried)."""
    note = _infeasible_stall(ctx, run, it)
    if note is None:
        return None
    return _from_rollout(ctx, run, x0, it, note)


def _may_restart(ctx: _Context, run: _Run, it: int) -> bool:
    """Whether the run may restart after iteration ``it``: a restart left (``ptr.restart``,
    ``max_restarts``), the paper rule not yet held, and an iteration left within its limit."""
    return run.restarts < ctx.settings.restarts and run.paper_it < 0 and it < ctx.settings.max_iterations


def _restarted_after_failure(ctx: _Context, run: _Run, x0: np.ndarray, it: int, status: str) -> _Run | None:
    """After iteration ``it``'s subproblem failed with ``status`` on the updated and on a new
    solver and the retries are spent: where the run may restart (:func:`_may_restart`), a new
    run from the rollout of the reference's inputs, as after an infeasible stall (record 0049).

    Why: the failures come where w_tr has fallen far below the first weight and the iterate is
    feasible (the planar quadrotor from a GPS policy: at the creep floor w_tr 1e-5, Σν 1e-13,
    NumericalError on four iterations, the replayed subproblem failing on a new solver too; Clarabel
    solves it without equilibration). The reference the retries started from is the last accepted
    iterate; its rollout from x_0 has no defect, and a new run from it at the first w_tr writes
    a subproblem whose trust block is back at the scale the solver handles, with a new solver
    (the first write of a run is fresh). None: no restart (the run fails as before)."""
    if not _may_restart(ctx, run, it):
        return None
    retries = ctx.settings.optimal.retries
    note = f"subproblem {status} at iteration {it} (w_tr {run.w_tr:.3g}), no retry left of {retries}"
    return _from_rollout(ctx, run, x0, it, note)


def _from_rollout(ctx: _Context, run: _Run, x0: np.ndarray, it: int, note: str) -> _Run | None:
    """A new run after iteration ``it`` from the rollout of ``run``'s reference inputs
    (:func:`gps_casadi.scp.initial.input_rollout`) with its t_f, starting with a record whose
    ``restart`` is ``note`` and the restart's count; None where the rollout is not finite (then
    no more restarts are tried)."""
    X = input_rollout(ctx.disc, x0, run.U, run.t_f)
    if not np.all(np.isfinite(X)):
        run.restarts = ctx.settings.restarts
        return None
    new = _Run.start(ctx.problem, X, run.U, ctx.settings, run.t_f)
    new.records, new.first, new.restarts = run.records, it + 1, run.restarts + 1
    new.restart_note = f"{note}; restart {new.restarts} of {ctx.settings.restarts} from the rollout of its inputs"
    return new


def _infeasible_stall(ctx: _Context, run: _Run, it: int) -> str | None:
    """Why the run has stalled where its linearization cannot meet the dynamics
    (:func:`gps_casadi.scp.trust_region.infeasible_stall` over this run's last iterations, all
    accepted, with the paper rule's step measure and the iterate's own scaled defect), or None."""
    settings, w = ctx.settings, trust_region.STALL_WINDOW
    # by iteration number, not list position: a retried subproblem's iteration has no record
    recs = [r for r in run.records if r.iteration >= run.first]
    if len(recs) < w or not all(r.accepted for r in recs[-w:]):
        return None
    nu = [r.vc + r.vb for r in recs[-w:]]
    steps = [_step_measure(ctx, r) for r in recs[-w:]]
    if not trust_region.infeasible_stall(nu, steps, settings.eps_nu, settings.eps_tr):
        return None
    own = ctx.sc.virtual_control(run.X[1:] - ctx.disc.step_all(run.X, run.U, run.t_f)) + recs[-1].vb
    if not trust_region.infeasible_stall(nu, steps, settings.eps_nu, settings.eps_tr, own):
        return None
    return (
        f"infeasible stall at iteration {it}: Σν {nu[-1]:.2e} > ε_ν {settings.eps_nu:g} for {w} iterations "
        f"within {trust_region.STALL_RTOL:.0%}, steps ≤ ε_tr {settings.eps_tr:g} (last {steps[-1]:.1e}), the iterate's own defect {own:.2e}"
    )


def _stop_test(ctx: _Context, run: _Run, it: int, rec: IterationRecord) -> PTRResult | None:
    """The stop test at the new iterate: the paper's rule (recording its first iterate), then
    the optimal stop's continuation. A result when the run stops here."""
    settings = ctx.settings
    if _paper_rule(ctx, run, rec) and run.paper_it < 0:
        run.paper_it, run.X_paper, run.U_paper, run.t_paper = it, run.X.copy(), run.U.copy(), run.t_f
        if settings.stop == "paper":
            return run.result(True, it, "converged")
    if settings.stop == "optimal":
        if run.paper_it < 0 and it >= settings.max_iterations:
            # the paper's rule did not hold within its own limit: a failure in either mode
            return PTRResult(run.X, run.U, False, it, -1, "max_iterations", run.records, t_f=run.t_f)
        if run.paper_it > 0:
            return _continuation(ctx, run, it, rec)
    return None


def _paper_rule(ctx: _Context, run: _Run, rec: IterationRecord) -> bool:
    """The paper's stop (eq. 14) at the new iterate; with buffers, before the paper's iterate is
    found, also the non-convex rows themselves."""
    settings = ctx.settings
    feasible = rec.vc <= settings.eps_nu and rec.vb <= settings.eps_nu
    paper_ok = feasible and _step_measure(ctx, rec) <= settings.eps_tr
    if paper_ok and ctx.sub.buffered and run.paper_it < 0:
        # Σ vb is measured on the linearization at the reference, blind to a between-node cut
        # the step made; the iterate must meet the non-convex rows themselves. Their values
        # come with the next iteration's linearization, made now and reused there.
        run.ahead = linearize(ctx.disc, run.X, run.U, run.t_f)
        paper_ok = _rows_held(run.ahead[0], ctx.rows, ctx.sc, settings.eps_nu)
    return paper_ok


def _step_measure(ctx: _Context, rec: IterationRecord) -> float:
    """Σ‖Δ‖² of the paper's rule. Under the adaptive trust region a step taken at a weight above
    the first iteration's w_tr is small partly because the weight is large, not because the
    iterate is stationary: it counts as Σ‖Δ‖² · w_tr / w_tr,0 (``adaptive.step_measure:
    weighted``) or Σ‖Δ‖² (w_tr / w_tr,0)² (``first_weight``, record 0022), see
    :func:`gps_casadi.scp.trust_region.step_measure`. Below w_tr,0 (and with the fixed trust
    region) it is the paper's Σ‖Δ‖²."""
    if not ctx.adaptive:
        return rec.dtr
    return trust_region.step_measure(rec.dtr, rec.w_tr, ctx.settings.w_tr, ctx.settings.adaptive.step_measure)


def _continuation(ctx: _Context, run: _Run, it: int, rec: IterationRecord) -> PTRResult | None:
    """The optimal stop after the paper's rule held: count the iterations without improvement
    (a result after ``patience`` of them), else continue the trust-region weight."""
    settings, opt = ctx.settings, ctx.settings.optimal
    cost = rec.cost
    improving = run.last_cost is None or abs(cost - run.last_cost) > opt.rel_cost_tol * abs(cost)
    # the iterate returned must also meet the dynamics to defect_tol (scaled)
    run.streak = 0 if improving or not _feasible(rec, settings) else run.streak + 1
    if run.streak >= opt.patience and ctx.sub.buffered:
        run.streak = run.streak if run.held_ahead(ctx) else 0  # as for the paper rule
    if run.streak >= opt.patience:
        return run.result(True, it, "converged")
    if ctx.adaptive:
        pass  # the ratio test sets w_tr
    elif rec.max_defect_scaled > opt.defect_tol:
        # the step outran the linearization: tighten the trust region again
        run.w_tr = _tightened(run.w_tr, settings)
        run.streak = 0
    else:
        run.w_tr = max(opt.w_tr_min, run.w_tr * opt.w_tr_factor)
    return None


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
