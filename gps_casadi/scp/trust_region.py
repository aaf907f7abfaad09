"""The adaptive trust region (``ptr.trust_region: adaptive``): a ratio test on the penalized cost.

PTR's subproblem minimizes the *linearized* penalized cost L plus the trust region w_tr ‖Δ‖².
Its nonlinear counterpart, at a trajectory (X, U), is

    φ(X, U) = J(X, U) + μ σ_J [ Σ_k ‖S_x⁻¹ (x_{k+1} − F(x_k, u_k))‖₁
                               + Σ_{k,i} pos(s_i(x_k, u_k)) / S_s,i ],

the defects of the nonlinear dynamics and the violations of the non-convex constraints at the
rows the subproblem has, in the units of ``ptr.scaling`` (gps_casadi.scp.scaling; S = 1, σ_J = 1
with ``none``). At the reference the two agree (ν = the reference's defect, vb = its
violation), so a step from the reference (X̄, Ū) to the solution (X, U) predicts the decrease
φ(X̄, Ū) − L(X, U) with L = J + μ σ_J (Σ‖ν‖₁ + Σ vb), and achieves φ(X̄, Ū) − φ(X, U). (With a
free final time J in φ is the true cost at the iterate's own t_f, and J in L the cost the
subproblem minimizes, the running part linearized about the reference: Problem.linearized_cost.)
Their ratio ρ says how far the linearization can be trusted:

- ρ < reject_below (0): the step made things worse; it is rejected (the reference stays) and
  w_tr ← grow · w_tr;
- ρ < tighten_below (0.25): accepted, w_tr ← grow · w_tr;
- ρ > relax_above (0.75): accepted, w_tr ← w_tr / grow;
- otherwise accepted with the same w_tr; always within [w_tr_min, w_tr_max];
- the n-th change in the same direction in a row is by grow^n rather than grow;
- ``probe_after`` accepted steps in a row at the same w_tr relax it by grow (:func:`probe`);
- a run without the paper rule after ``creep_after`` iterations has the floor ``creep_floor``
  (:func:`floor_rule`).

A predicted decrease within round-off of φ (≤ 1e-12 (1 + |φ|)) counts as ρ = 1: near a
stationary point both are noise. ``w_tr`` of the settings is the first iteration's weight only, so
the weight finds the vehicle's own scale rather than the rocket's.

The merit's price μ (``adaptive.merit``): ``multipliers`` takes it from the step's own
subproblem, twice its largest multiplier of a dynamics or non-convex row in scaled units, at
least 1 and at most w_ν (:func:`merit_price`); ``w_nu`` prices defects at w_ν itself, as the
subproblem does. ``lagrangian`` (the default, record 0033) prices the dynamics defects d of a
step whose subproblem needed no virtual control or buffer by that subproblem's own multipliers
y, signed (:func:`dynamics_multipliers`): φ = J + yᵀd + μ σ_J Σ pos(s) / S_s, L = J + yᵀν + μ σ_J
Σ vb; other steps as ``multipliers``. The ℓ1 merit's μ ‖d‖₁ charges a step's second-order defect
c(Δ) at μ whatever its sign, so ρ = 1 − a / w_tr with a fixed by μ, not by the step's length:
w_tr stays where that meets a threshold however close the iterate is, and the steps creep (the
pendulum and cart-pole swing-ups: J down 0.5 % per iteration at ρ ≈ 0.5). yᵀc(Δ) is the
Lagrangian's curvature along the step, which the convex model lacks: ρ near 1 where the
linearization is right, near 2 where the model's cost curvature overstates the Lagrangian's
(the steps are too short, and w_tr relaxes to its floor).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from ..dynamics.discretize import Discretization
from ..spec.problem import Problem
from ..spec.settings import AdaptiveTrustRegion
from .scaling import Scaling

if TYPE_CHECKING:
    from .subproblem import Subproblem


def penalized_cost(
    problem: Problem,
    d: Discretization,
    X: np.ndarray,
    U: np.ndarray,
    w_nu: float,
    rows: np.ndarray,
    scaling: Scaling | None = None,
    t_f: float | None = None,
    y: np.ndarray | None = None,
) -> float:
    """φ(X, U) from the discretization *at* (X, U) (and the free final time ``t_f`` it was made
    at, default the discretization's own, which J includes: the true cost there): ``rows`` (K, ns)
    masks the non-convex rows the subproblem has. With ``y`` (K−1, nx), the dynamics rows'
    multipliers (:func:`dynamics_multipliers`), the defects are priced by them, signed, rather
    than by ``w_nu`` in the ℓ1 norm (``merit: lagrangian``)."""
    t_f = d.t_f if t_f is None else t_f
    identity = scaling is None or scaling.identity
    if identity:
        violation = float(np.maximum(d.s, 0.0)[rows].sum()) if d.s.size else 0.0
    else:
        assert scaling is not None
        violation = scaling.buffers(np.where(rows, np.maximum(d.s, 0.0), 0.0)) if d.s.size else 0.0
    price = w_nu if identity or scaling is None else w_nu * scaling.cost
    D = X[1:] - d.x_next
    if y is not None:
        return problem.cost(X, U, t_f) + float((y * D).sum()) + price * violation
    defect = float(np.abs(D).sum()) if identity or scaling is None else scaling.virtual_control(D)
    return problem.cost(X, U, t_f) + price * (defect + violation)


@dataclasses.dataclass(frozen=True)
class StepModel:
    """What the ratio test of one step reads before the step's own linearization is known: φ at
    the reference, the model's L at the step's solution, the merit's price μ and, under
    ``merit: lagrangian`` for a feasible step, the multipliers y that price the defects."""

    phi_ref: float
    model_new: float
    mu: float
    y: np.ndarray | None


def model_cost(
    problem: Problem,
    sub: Subproblem,
    X_new: np.ndarray,
    U_new: np.ndarray,
    t_f_new: float | None,
    X: np.ndarray,
    U: np.ndarray,
    t_f: float | None,
    cost: float,
) -> float:
    """The cost the subproblem minimized at its solution (X_new, U_new, t_f_new), the ``J_model``
    of :func:`step_model`: ``cost`` (the true J at the solution), but with a free final time
    (``t_f`` set) and a running cost the running part linearized about the reference (X, U, t_f)
    as the subproblem has it; plus the curvature term's value ½ Σ Δᵀ H⁺ Δ when the subproblem has
    one (``ptr.curvature: lagrangian``), φ's prediction to second order."""
    J = cost
    if t_f is not None and sub.lay.running is not None:
        J = problem.linearized_cost(X_new, U_new, t_f_new, X, U, t_f)
    return J + sub.curvature_value(X_new, U_new)


def step_model(
    problem: Problem,
    sub: Subproblem,
    s: AdaptiveTrustRegion,
    w_nu: float,
    eps_nu: float,
    d: Discretization,
    X: np.ndarray,
    U: np.ndarray,
    t_f: float | None,
    J_model: float,
    nu: np.ndarray,
    vc: float,
    vb: float,
) -> StepModel:
    """The :class:`StepModel` of the step that ``sub`` just solved from the reference (X, U, t_f)
    linearized as ``d``: ``J_model`` the cost the subproblem minimized at its solution (with the
    curvature term's value when it has one), ``nu`` its virtual control ν (K−1, nx), ``vc`` and
    ``vb`` its scaled Σ‖ν‖ and buffers (module docstring: L = J + μ σ_J (Σ‖ν‖₁ + Σ vb), or J + yᵀν + μ σ_J Σ vb)."""
    sc = sub.scaling
    rows = sub.lay.nc_rows >= 0
    mu = merit_price(sub, sc, w_nu) if s.merit in ("multipliers", "lagrangian") else w_nu
    y = None
    if s.merit == "lagrangian" and vc <= eps_nu and vb <= eps_nu:
        # a feasible step: its defects priced by the step's own multipliers, signed (the merit's
        # second-order term is then the Lagrangian's curvature, not μ times the defect's size)
        y = dynamics_multipliers(sub)
    if y is not None:
        phi_ref = penalized_cost(problem, d, X, U, mu, rows, sc, t_f, y)
        model_new = J_model + float((y * nu).sum()) + mu * sc.cost * vb
    else:
        phi_ref = penalized_cost(problem, d, X, U, mu, rows, sc, t_f)
        model_new = J_model + mu * sc.cost * (vc + vb)
    return StepModel(phi_ref, model_new, mu, y)


MERIT_FACTOR = 2.0  # μ = factor · max |λ̂|: the usual margin above the multipliers
MERIT_FLOOR = 1.0  # ... but at least one typical cost per scaled unit of defect


def merit_price(sub: Subproblem, scaling: Scaling, w_nu: float) -> float:
    """μ of ``merit: multipliers``: min(w_ν, max(2 max |λ̂|, 1)), λ̂ the multipliers of the last
    solved subproblem's dynamics and non-convex rows in scaled units (λ S_x,j / σ_J and
    λ S_s,i / σ_J, where w_ν is their bound wherever ν or a buffer is active).

    The ℓ1 merit φ is exact for any price above the multipliers, and the step the subproblem
    found (with w_ν) is then a descent step of the merit with μ as well. With μ = w_ν (1e4) the
    merit prices the second-order defect of a step, which any nonlinear dynamics leave, some
    thousand times above what moving the cost is worth near a solution (max |λ̂| ≈ 3 on the
    rover): steps that improve J are rejected or taken at ρ ≈ 0.35 and w_tr stays large while
    J creeps (the Maratos effect of an exact penalty with a large weight)."""
    sol = sub.last_solution
    if sol is None:
        return w_nu
    z = np.abs(np.asarray(sol.z))
    lay = sub.lay
    lam = float((z[lay.dyn_rows] * (scaling.x / scaling.cost)).max()) if lay.dyn_rows.size else 0.0
    has = lay.nc_rows >= 0
    if has.any():
        lam = max(lam, float((z[np.where(has, lay.nc_rows, 0)] * (scaling.rows / scaling.cost))[has].max()))
    return float(min(w_nu, max(MERIT_FACTOR * lam, MERIT_FLOOR)))


def dynamics_multipliers(sub: Subproblem) -> np.ndarray | None:
    """y (K−1, nx): the last solved subproblem's multipliers of its dynamics rows, the price in
    cost units of a unit of defect x_{k+1} − F(x_k, u_k) (Clarabel's Lagrangian f + yᵀ(Az − b)
    with the row x_{k+1} − A_k x_k − B_k u_k − ν_k = z_k, so yᵀd is the Lagrangian's term with the
    nonlinear defect d for the linearized residual; on the pendulum swing-up ρ ≈ 1.93 at the
    w_tr floor, i.e. a Lagrangian curvature ≈ 0.07 of the model's along the step, as the SCP
    steps' linear contraction there says); None before a solve."""
    sol = sub.last_solution
    if sol is None:
        return None
    return np.asarray(sol.z)[sub.lay.dyn_rows]


def binding_weight(w_tr: float, predicted: float, trust_term: float, s: AdaptiveTrustRegion) -> float:
    """The weight after a rejected step under ``reject_weight: binding`` (record 0035): at least
    grow · w_tr · P / T, P = φ(ref) − L(new) the step's predicted decrease and T = σ_J w_tr Σ‖Δ‖²
    its trust-region term in the subproblem, within w_tr_max.

    The subproblem's objective at the rejected step is about L(new) + T ≤ φ(ref) (Δ = 0 is
    feasible with ν), so P ≳ T; at a weight w' with (w' / w_tr) T > P the same step costs more
    than staying, and the subproblem cannot return it. Where w_tr is far below the scale at
    which it limits the step (the cost's own curvature sets the step, as at the creep floor
    1e-5), grow^n from there took 5 rejected iterations of the same step before the weight
    mattered (the cart-pole, record 0033); this reaches it in one. Where the weight binds,
    P ≈ T and this is ≈ grow · w_tr, the rule of :func:`update`."""
    if trust_term <= 0.0 or not np.isfinite(predicted) or predicted <= 0.0:
        return w_tr
    return float(min(s.w_tr_max, max(w_tr, s.grow * w_tr * predicted / trust_term)))


def extrapolation(rho: float, w_tr: float, s: AdaptiveTrustRegion) -> float:
    """α of the extrapolated iterate x̄ + α Δ after an accepted step with ratio ρ taken at weight
    ``w_tr`` (record 0035): min(``extrapolate``, 1 / (2 − ρ)) where ρ > relax_above and w_tr is
    at the floor of the rule ``s``, else 1 (no move).

    At the floor the weight no longer limits the step: Δ minimizes the model along its own
    direction, m(α) = φ̄ − a (α − α²/2), and a merit quadratic along it with curvature b,
    φ(α) = φ̄ − a α + b α²/2, gives ρ = (φ̄ − φ(1)) / (φ̄ − m(1)) = 2 − b / a, so the merit's
    minimum along the step is at α = a / b = 1 / (2 − ρ). ρ ≈ 1.95 step after step (the pendulum
    swing-up at w_tr = 1e-5, Σ‖Δ‖² falling 10 % per iteration: the convex model has the cost's
    curvature and not the dynamics' part of the Lagrangian's) says the steps are 20 times too
    short. The cap keeps the move where the quadratic picture holds: the defect of x̄ + α Δ grows
    as α², 16 times the step's at α = 4; the iterate's merit is checked there (ptr._extrapolated)."""
    if s.extrapolate <= 1.0 or rho <= s.relax_above or w_tr > s.w_tr_min * (1.0 + 1e-9):
        return 1.0
    return float(min(s.extrapolate, 1.0 / max(2.0 - rho, 1.0 / s.extrapolate)))


def ratio(phi_ref: float, phi_new: float, model_new: float) -> float:
    """ρ = (φ(ref) − φ(new)) / (φ(ref) − L(new)), 1 when the predicted decrease is round-off."""
    predicted = phi_ref - model_new
    if predicted <= 1e-12 * (1.0 + abs(phi_ref)):
        return 1.0
    return (phi_ref - phi_new) / predicted


def update(w_tr: float, rho: float, s: AdaptiveTrustRegion, streak: int = 0) -> tuple[float, bool, int]:
    """(the next w_tr, whether the step is accepted, the new streak) for ratio ρ (module
    docstring). ``streak`` counts the changes of w_tr in a row in one direction (> 0 tighter,
    < 0 looser); the n-th in a row is by grow^n, so a weight that is far off, as after a
    restoration step from an infeasible guess that no moderate w_tr changes, is reached in
    O(√log) rather than O(log) iterations."""
    if rho < s.tighten_below:
        n = streak + 1 if streak > 0 else 1
        w = w_tr * s.grow**n
    elif rho > s.relax_above:
        n = streak - 1 if streak < 0 else -1
        w = w_tr / s.grow**-n
    else:
        n, w = 0, w_tr
    return float(min(s.w_tr_max, max(s.w_tr_min, w))), bool(rho >= s.reject_below), n


def step_measure(dtr: float, w_tr: float, w_tr0: float, rule: str) -> float:
    """Σ‖Δ‖² of the paper rule for a step taken at ``w_tr`` when the first iteration's weight was
    ``w_tr0`` (``adaptive.step_measure``). At w_tr ≤ w_tr,0 both rules are the paper's Σ‖Δ‖².
    Above it a step is small partly because the weight is large:

    - ``first_weight`` (record 0022): Σ‖Δ‖² (w_tr / w_tr,0)², the step w_tr,0 would take if the
      step scaled as 1 / w_tr. The multiplier-priced merit holds w_tr where ρ = 1 − a / w_tr
      meets a threshold (a: the second-order defect of a step relative to its predicted
      decrease, independent of the step's length), so w_tr stays at, e.g., 8 w_tr,0 however small
      the steps get, and the rule asks for Σ‖Δ‖² ≤ ε_tr / 64: the cart-pole crept to the limit
      with Σν ≈ 1e-11 (record 0033);
    - ``weighted`` (the default): Σ‖Δ‖² · w_tr / w_tr,0 up to w_tr = 16 w_tr,0, the trust-region
      term w_tr Σ‖Δ‖² (the model's decrease the weight buys, to first order) in units of the
      first weight, so a weight that the merit holds a few doublings up no longer makes the
      rule unreachable; above 16 w_tr,0, where a weight comes from a restoration (the first
      rejected steps of a far guess double it, then by grow^n), Σ‖Δ‖² (w_tr / w_tr,0)² / 16,
      continuous at 16: there a step is tiny because of the weight, and the linear count let
      the planar quadrotor's paper rule hold at w_tr = 512 right after its restoration, at
      three times the optimal cost (record 0033)."""
    if w_tr <= w_tr0:
        return dtr
    r = w_tr / w_tr0
    if rule == "first_weight":
        return dtr * r**2
    return dtr * (r if r <= WEIGHTED_UP_TO else r**2 / WEIGHTED_UP_TO)


WEIGHTED_UP_TO = 16.0  # step_measure weighted: linear in w_tr / w_tr,0 up to this ratio, squared above


STALL_WINDOW = 3  # infeasible_stall: iterations in a row
STALL_RTOL = 1e-2  # ... with ν within this fraction of its largest over them


def infeasible_stall(
    nu: Sequence[float],
    steps: Sequence[float],
    eps_nu: float,
    eps_tr: float,
    own_defect: float | None = None,
    window: int = STALL_WINDOW,
    rtol: float = STALL_RTOL,
) -> bool:
    """Whether a run has stalled where its linearization cannot meet the dynamics (record 0040):
    over its last ``window`` iterations j (``nu``: Σ‖ν_j‖₁ + Σ vb_j, ``steps``: the paper rule's
    step measure, :func:`step_measure`, both in the units of ptr.scaling)

        ν_j > ε_ν,   s_j ≤ ε_tr,   max_j ν_j − min_j ν_j ≤ rtol · max_j ν_j,

    and, given ``own_defect``, the last iterate's own residual (its scaled defect
    Σ‖S_x⁻¹(x_{k+1} − F(x_k, u_k))‖₁ plus the buffers it uses) is at least (1 − rtol) ν: the step is within the paper rule's ε_tr and removes nothing of a
    residual the linearization sees exactly, so the iterate is (to first order) a minimizer of the
    linearization's ℓ1 residual, a stationary point of the infeasibility. No trust-region weight
    moves it (the step is already the subproblem's answer at any smaller w_tr; at the creep floor
    the pendulum swing-up's state 5 took Σ‖Δ‖² ≈ 1e-22 for 90 iterations at Σν = 0.0295) and no
    w_ν either (w_ν = 1e6: the same point, record 0035). A restoration that is making progress,
    ν falling 10–15 % per iteration at a large w_tr (the cart-pole's from the straight line), has
    a falling ν and, at a weight above the first one, a step measure above ε_tr."""
    if len(nu) < window or len(steps) < window:
        return False
    v, s = np.asarray(nu[-window:], dtype=float), np.asarray(steps[-window:], dtype=float)
    if not (np.all(v > eps_nu) and np.all(s <= eps_tr)):
        return False
    if float(v.max() - v.min()) > rtol * float(v.max()):
        return False
    return own_defect is None or own_defect >= (1.0 - rtol) * float(v[-1])


def probe(w_tr: float, kept: int, s: AdaptiveTrustRegion) -> tuple[float, int]:
    """(w_tr, the new count of accepted steps in a row at an unchanged weight) after an
    accepted step that left w_tr unchanged, ``kept`` such steps before it: at
    ``probe_after`` of them w_tr is relaxed by ``grow`` (within w_tr_min) and the count starts
    over. ρ between the thresholds is a weight the ratio test keeps forever (the cart-pole sat
    at w_tr = 8, ρ 0.3–0.5, the planar quadrotor at 0.25, ρ 0.66–0.74, both creeping); a
    relaxed weight that is too loose is tightened again by the next ratio test. PTR probes only
    before the paper rule holds: in the optimal stop's last stretch it only delays the stall
    test (the lander's optimal stop 1.22× the iterations). Record 0033. ``probe_after`` 0: never."""
    kept += 1
    if s.probe_after <= 0 or kept < s.probe_after:
        return w_tr, kept
    return float(max(s.w_tr_min, w_tr / s.grow)), 0


def floor_rule(s: AdaptiveTrustRegion, iteration: int, paper_held: bool) -> AdaptiveTrustRegion:
    """The ratio test's rule at ``iteration`` (the one testing the last step): ``s``, with its
    floor w_tr_min lowered to ``creep_floor`` once ``iteration`` exceeds ``creep_after`` without
    the paper rule. Where the linearization is right (ρ ≈ 1 step after step) only the weight limits the
    step, and at w_tr_min = 1e-3 the planar quadrotor's minimum-time descent took ~1 % of Σ‖Δ‖²
    per iteration (0/6 states within 100); at 1e-5 from the start the point-mass quadrotor's
    paper rule came 2 iterations later on one state, hence only for a run that creeps
    (record 0033). After the paper rule the optimal stop keeps w_tr_min (its stall test)."""
    if paper_held or iteration <= s.creep_after or s.creep_floor >= s.w_tr_min:
        return s
    return dataclasses.replace(s, w_tr_min=s.creep_floor)


class Stall:
    """The optimal stop's stall test under the ratio test: the best accepted feasible iterate.

    Where a constraint's linearization says nothing until it is violated (a between-node row,
    ``continuous: true``, has a zero gradient wherever the path stays out), the ratio test cycles:
    a step the model likes cuts the zone between the nodes and is rejected, w_tr grows until the
    step is small enough to pass, is relaxed again, and the cost creeps along the zone's edge in
    accepted steps of Σ‖Δ‖² ~ 1e-6 whose J alternates up and down, never ``patience`` times
    within ``rel_cost_tol``. The closest-approach rows (gps_casadi.dynamics.continuous) cure most
    of it; what is left is a slow descent that this test cuts short. It stops once the best
    accepted iterate that is feasible (Σ‖ν‖, Σ vb ≤ ε_ν, the non-convex rows themselves within
    ε_ν, scaled defect ≤ ``defect_tol``) has improved by no more than ``stall_tol`` · |J| over
    the last ``stall_window`` iterations, and returns that iterate (on the point mass up to 4 %
    above what running on reaches: docs/results/2026-12-15/nonconvex.md). It does not stop
    while the accepted iterates themselves still descend (their lowest J improved by more than
    ``stall_tol`` · |J| over the window, feasible or not): large steps (a free final time moving)
    leave defects above ``defect_tol`` at every iterate until they shrink, and the best feasible
    iterate would otherwise be an early one, far from where the descent is going (the double
    integrator's min ∫a² dt + 4 t_f: returned at J = 16.1 while the iterates went on to 9.24).
    """

    def __init__(self, window: int, tol: float):
        self.window, self.tol = window, tol
        self.best: tuple[float, np.ndarray, np.ndarray, float | None] | None = None  # (J, X, U, t_f)
        self.history: list[tuple[int, float]] = []  # (iteration, best J after it)
        self.lowest: list[tuple[int, float]] = []  # (iteration, lowest accepted J after it, feasible or not)

    def offer(
        self, iteration: int, cost: float, X: np.ndarray, U: np.ndarray, feasible: bool, t_f: float | None = None
    ) -> None:
        """An iterate the ratio test accepted (``iteration`` is the one that produced it; ``t_f``
        its free final time, which belongs to it like X and U)."""
        if feasible and (self.best is None or cost < self.best[0]):
            self.best = (cost, X.copy(), U.copy(), t_f)
        if self.best is not None:
            self.history.append((iteration, self.best[0]))
        self.lowest.append((iteration, min(cost, self.lowest[-1][1]) if self.lowest else cost))

    def stalled(self, iteration: int) -> bool:
        """Whether the best feasible J, and the lowest accepted J, each improved by ≤ tol |J|
        since ``window`` iterations ago."""
        if self.best is None:
            return False
        before = [J for i, J in self.history if i <= iteration - self.window]
        if not before or before[-1] - self.best[0] > self.tol * abs(self.best[0]):
            return False
        low_before = [J for i, J in self.lowest if i <= iteration - self.window]
        low_now = self.lowest[-1][1]
        return bool(low_before) and low_before[-1] - low_now <= self.tol * abs(low_now)
