"""The smallest first PTR step a guess allows: why a policy's rollout is or is not confirmed by
the first subproblem.

The paper's rule holds at iteration 1 only if the first subproblem's solution has Σ‖Δ‖² ≤ ε_tr
with Σ‖ν‖₁ ≤ ε_ν. With ν = 0 that step meets the dynamics linearized at the guess and the fixed
final components, so Σ‖Δ‖² is at least

    floor = min_Δu,Δt  Σ_k ‖S_x⁻¹ Δx_k‖² + ‖S_u⁻¹ Δu_k‖² (+ (Δt_f / S_t)²)
            s.t.  Δx_0 = 0,  Δx_{k+1} = A_k Δx_k + B_k Δu_k (+ S_k Δt_f) − δ_k,
                  Δx_{K−1,i} = x_f,i − x̄_{K−1,i}  for every fixed final component i,

with δ_k = x̄_{k+1} − F(x̄_k, ū_k) the guess's own defect (0 for a rollout) and S the subproblem's
scaling (gps_casadi.scp.scaling). The cost, the trust-region weight and the convex constraints
only add to the step, so ``floor > ε_tr`` means at least two iterations whatever the weights;
measured on the rocket's policies the first step is 0.8–1.0 times this floor (decision record
0027 in docs/decisions/).

With Δx = G w − h (w the scaled inputs and final time, G the stacked sensitivities, h the
propagated defects) the floor is an equality-constrained least squares,

    min ‖F w − g‖² + ‖w‖²  s.t.  C w = c,

solved through its KKT conditions: w = M⁻¹ (Fᵀ g + Cᵀ λ), M = FᵀF + I, (C M⁻¹ Cᵀ) λ = c − C M⁻¹ Fᵀ g.
The final components are those of ``ptr.quaternion_final: vector``
(:func:`~gps_casadi.scp.layout.imposed_final`): of a unit quaternion fixed whole, three components
fix the fourth through the norm. With ``all`` the subproblem fixes the fourth too; its row is then
nearly a combination of the others and its error second order, so the first step meets the attitude
as here and pays ν = 1 − q̄ · q_f ≈ ‖q̄_v‖²/2 for the rest (:func:`quaternion_row_nu`). A final component the linearization cannot move (a row of C of zero, such as the rocket's roll
rate about its thrust axis, which no gimbal torque reaches) drops out through the pseudo-inverse
when its error is zero too; a nonzero error there is unreachable in one step and the floor is
infinite.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..dynamics.discretize import Discretization
from ..spec.problem import Problem
from .layout import fixed_quaternions, imposed_final
from .scaling import Scaling

# relative tolerance of the pseudo-inverse, and of "the final condition is met to first order"
_RCOND = 1e-10
_REACH_TOL = 1e-8


@dataclass(frozen=True)
class StepFloor:
    """The floor on the first step's Σ‖Δ‖² and, per state group, the floor of that group's final
    error alone (the others held at zero; the parts need not add up to the total)."""

    total: float
    by_group: dict[str, float]


def _sensitivities(d: Discretization, free_time: bool) -> np.ndarray:
    """G with Δx_{1..K−1} = G (Δu_0, …, Δu_{K−1}, Δt_f): G's block row k is A_{k−1} times block
    row k − 1 plus B_{k−1} in the columns of Δu_{k−1} (plus S_{k−1} in the column of Δt_f)."""
    A, B = d.A, d.B
    K1, nx, nu = A.shape[0], A.shape[1], B.shape[2]
    cols = (K1 + 1) * nu + (1 if free_time else 0)
    G = np.zeros((K1, nx, cols))
    S = d.S if free_time else None
    for k in range(K1):
        if k:
            G[k] = A[k] @ G[k - 1]
        G[k, :, k * nu : (k + 1) * nu] += B[k]
        if S is not None:
            G[k, :, -1] += S[k]
    return G


def _propagated_defects(d: Discretization, X: np.ndarray) -> np.ndarray:
    """h with Δx = G w − h: h_{k+1} = A_k h_k + δ_k, h_0 = 0."""
    A = d.A
    delta = X[1:] - d.x_next
    h = np.zeros_like(delta)
    for k in range(len(delta)):
        h[k] = (A[k] @ h[k - 1] if k else 0.0) + delta[k]
    return h


def _constrained_least_squares(F: np.ndarray, g: np.ndarray, C: np.ndarray, c: np.ndarray) -> float:
    """min ‖F w − g‖² + ‖w‖² subject to C w = c (inf when C w = c has no solution)."""
    M = F.T @ F + np.eye(F.shape[1])
    Mi_Ct = np.linalg.solve(M, C.T)
    Mi_Ftg = np.linalg.solve(M, F.T @ g)
    lam = np.linalg.pinv(C @ Mi_Ct, rcond=_RCOND, hermitian=True) @ (c - C @ Mi_Ftg)
    w = Mi_Ftg + Mi_Ct @ lam
    if np.linalg.norm(C @ w - c) > _REACH_TOL * (1.0 + np.linalg.norm(c)):
        return float("inf")
    return float(np.sum((F @ w - g) ** 2) + np.sum(w**2))


def step_floor(
    problem: Problem,
    d: Discretization,
    X: np.ndarray,
    scaling: Scaling,
    t_f: float | None = None,
    final: dict[int, float] | None = None,
) -> StepFloor:
    """The floor of the first PTR step from the guess X (K, nx), linearized as ``d`` (with a free
    final time ``t_f`` is the guess's; the step may change it). ``final``: the fixed final
    components to meet (default those of ``ptr.quaternion_final: vector``)."""
    free = problem.free_t_f is not None
    if free and t_f is None:
        raise AssertionError("internal: a free final time's floor needs the guess's t_f")
    K = X.shape[0]
    G = _sensitivities(d, free)
    h = _propagated_defects(d, X)
    # scaled variables: Δu = S_u w_u, Δt_f = S_t w_t; scaled states S_x⁻¹ Δx
    col_scale = np.concatenate([np.tile(scaling.u, K), [scaling.t] if free else []])
    Gs = G * col_scale[None, None, :] / scaling.x[None, :, None]
    hs = h / scaling.x
    F, g = Gs.reshape(-1, Gs.shape[2]), hs.ravel()
    final = final if final is not None else imposed_final(problem, "vector")
    fixed = sorted(final)
    target = np.array([final[i] for i in fixed])
    C = G[-1][fixed] * col_scale[None, :]
    error = target - X[-1, fixed]  # what Δx_{K−1} must be at the fixed components, before defects
    total = _constrained_least_squares(F, g, C, error + h[-1][fixed])
    by_group = {}
    zero = np.zeros_like(g)
    for grp in problem.model.states:
        own = np.isin(fixed, np.arange(grp.slice.start, grp.slice.stop))
        if own.any():
            by_group[grp.name] = _constrained_least_squares(F, zero, C, np.where(own, error, 0.0))
    return StepFloor(total, by_group)


def quaternion_row_nu(problem: Problem, X: np.ndarray) -> float:
    """The virtual control the first step pays under ``ptr.quaternion_final: all`` for the unit
    quaternions fixed whole at t_f: the linearized dynamics keep q̄ · Δq = 0 while the four fixed
    components ask q̄ · Δq = q̄ · q_f − 1, so ν = Σ (1 − q̄ · q_f) over them (‖q̄_v‖²/2 to first
    order for the identity target); 0 under ``vector``."""
    if problem.ptr.quaternion_final != "all":
        return 0.0
    nu = 0.0
    for idx in fixed_quaternions(problem):
        q = X[-1, idx] / np.linalg.norm(X[-1, idx])
        nu += abs(1.0 - float(q @ np.array([problem.final_fixed[i] for i in idx])))
    return nu
