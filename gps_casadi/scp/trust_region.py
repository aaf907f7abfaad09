"""The adaptive trust region (``ptr.trust_region: adaptive``): a ratio test on the penalized cost.

PTR's subproblem minimizes the *linearized* penalized cost L plus the trust region w_tr ‖Δ‖².
Its nonlinear counterpart, at a trajectory (X, U), is

    φ(X, U) = J(X, U) + w_ν [ Σ_k ‖x_{k+1} − F(x_k, u_k)‖₁ + Σ_{k,i} pos(s_i(x_k, u_k)) ],

the defects of the nonlinear dynamics and the violations of the non-convex constraints at the
rows the subproblem has. At the reference the two agree (ν = the reference's defect, vb = its
violation), so a step from the reference (X̄, Ū) to the solution (X, U) predicts the decrease
φ(X̄, Ū) − L(X, U) with L = J + w_ν (Σ‖ν‖₁ + Σ vb), and achieves φ(X̄, Ū) − φ(X, U). Their ratio ρ
says how far the linearization can be trusted:

- ρ < reject_below (0): the step made things worse; it is rejected (the reference stays) and
  w_tr ← grow · w_tr;
- ρ < tighten_below (0.25): accepted, w_tr ← grow · w_tr;
- ρ > relax_above (0.75): accepted, w_tr ← w_tr / grow;
- otherwise accepted with the same w_tr; always within [w_tr_min, w_tr_max].

A predicted decrease within round-off of φ (≤ 1e-12 (1 + |φ|)) counts as ρ = 1: near a
stationary point both are noise. ``w_tr`` of the settings is the first iteration's weight only, so
the weight finds the vehicle's own scale rather than the rocket's.
"""
from __future__ import annotations

import numpy as np

from ..dynamics.discretize import Discretization
from ..spec.problem import Problem
from ..spec.settings import AdaptiveTrustRegion


def penalized_cost(problem: Problem, d: Discretization, X: np.ndarray, U: np.ndarray, w_nu: float,
                   rows: np.ndarray) -> float:
    """φ(X, U) from the discretization *at* (X, U): ``rows`` (K, ns) masks the non-convex rows
    the subproblem has."""
    defect = float(np.abs(X[1:] - d.x_next).sum())
    violation = float(np.maximum(d.s, 0.0)[rows].sum()) if d.s.size else 0.0
    return problem.cost(X, U) + w_nu * (defect + violation)


def ratio(phi_ref: float, phi_new: float, model_new: float) -> float:
    """ρ = (φ(ref) − φ(new)) / (φ(ref) − L(new)), 1 when the predicted decrease is round-off."""
    predicted = phi_ref - model_new
    if predicted <= 1e-12 * (1.0 + abs(phi_ref)):
        return 1.0
    return (phi_ref - phi_new) / predicted


def update(w_tr: float, rho: float, s: AdaptiveTrustRegion) -> tuple[float, bool]:
    """(the next w_tr, whether the step is accepted) for ratio ρ (module docstring)."""
    if rho < s.tighten_below:
        w = w_tr * s.grow
    elif rho > s.relax_above:
        w = w_tr / s.grow
    else:
        w = w_tr
    return float(min(s.w_tr_max, max(s.w_tr_min, w))), bool(rho >= s.reject_below)
