"""``ptr.curvature: lagrangian``: the subproblem with the Lagrangian's second-order term.

PTR's convex subproblem is first order in the dynamics and the non-convex rows: its only
curvature is the cost's and the trust region's. Near the optimum of a problem whose optimum is
set by the dynamics' curvature (a linear cost like the rocket's −m(t_f), a bang-bang input) the
steps are then limited by the trust region alone, and the iterates creep toward the optimum
(record 0059: the rocket's optimal stop from straight-line ends up to 1e-4 of |J| short of the
optimum).
Sequential quadratic programming adds the Lagrangian's curvature about the reference,

    ½ Σ_k Δ_kᵀ H_k⁺ Δ_k,   Δ_k = (x_k, u_k) − (x̄_k, ū_k),

with H_k the nodes' Lagrangian blocks (gps_casadi/dynamics/hessian.py) at the multipliers of the
last subproblem solved from this trajectory, and H_k⁺ their projection onto the positive
semidefinite cone in PTR's scaled coordinates (S H_k S = V Λ Vᵀ → S⁻¹ V max(Λ, 0) Vᵀ S⁻¹,
S = diag(S_x, S_u) over the node's free entries): the subproblem stays convex. The term vanishes
with its gradient at Δ = 0, so the subproblem's fixed points, the converged iterates, are the
same as without it; it changes the steps that lead there.

The multipliers are those of a subproblem that needed no virtual control (Σ‖S_x⁻¹ν‖₁ ≤ ε_ν):
where ν is active the dynamics rows' multipliers sit at the ν price w_ν, the price of
infeasibility, not of the dynamics' curvature, and a Hessian weighted by them freezes the steps
(prototyped on the rocket: the optimal stop then ended 1.4e-2 short).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scaling import Scaling


@dataclass(frozen=True)
class Curvature:
    """The projected blocks H_k⁺ over each node's free variables (in the layout's
    :class:`~gps_casadi.scp.layout.CurvaturePattern` order) and the reference they are centred at."""

    blocks: tuple[np.ndarray, ...]  # per node: (n_k, n_k), the free entries of (x_k, u_k)
    X: np.ndarray  # (K, nx) the reference x̄
    U: np.ndarray  # (K, nu) ū

    def value(self, X: np.ndarray, U: np.ndarray, local: tuple[np.ndarray, ...]) -> float:
        """½ Σ_k Δ_kᵀ H_k⁺ Δ_k at (X, U) (``local``: each node's block indices of its free entries)."""
        total = 0.0
        for k, (Hk, loc) in enumerate(zip(self.blocks, local, strict=True)):
            d = np.concatenate([X[k] - self.X[k], U[k] - self.U[k]])[loc]
            total += 0.5 * float(d @ Hk @ d)
        return total


def psd_part(H: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The projection of the symmetric H onto the PSD cone in the coordinates scaled by ``s``:
    S⁻¹ V max(Λ, 0) Vᵀ S⁻¹ with S H S = V Λ Vᵀ (so ½ΔᵀH⁺Δ = ½ (S⁻¹Δ)ᵀ (V Λ⁺ Vᵀ) (S⁻¹Δ))."""
    Ht = s[:, None] * H * s[None, :]
    lam, V = np.linalg.eigh(0.5 * (Ht + Ht.T))
    Hp = (V * np.maximum(lam, 0.0)) @ V.T
    return Hp / s[:, None] / s[None, :]


def projected_blocks(H: np.ndarray, sc: Scaling, local: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
    """:func:`psd_part` of each node's block over its free entries (``local``), in PTR's scales."""
    s = np.concatenate([sc.x, sc.u])
    return tuple(psd_part(Hk[np.ix_(loc, loc)], s[loc]) for Hk, loc in zip(H, local, strict=True))
