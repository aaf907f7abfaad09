"""Where the final conditions are decided: each node's share of the closed-loop sensitivity of
x(t_f) to an input error (``gps.train.polish_weights: sensitivity``, decision record 0056).

The labels the policy fits are the samples' LTV-LQR law u_k = û_k + K_k (x_k − x̂_k). Flown by
that law, an input error δu at node k reaches the final state through the closed loop

    δx_{K−1} = Φ_{K−1,k+1} B_k δu,   Φ_{K−1,j} = (A_{K−2} + B_{K−2} K_{K−2}) ⋯ (A_j + B_j K_j),

the later feedback correcting what it can. In the problem's magnitudes (δu = S_u ∘ e, the fixed
final components divided by S_x) row j of M_k = diag(1/S_x) Φ_{K−1,k+1} B_k diag(S_u) is how
much a unit fit error at node k moves final component j. Component j's share of node k is
‖M_k[j]‖² / Σ_l ‖M_l[j]‖²; σ_k is the mean of the shares over the fixed components (each
final condition counts alike, whatever its unit) and over the references. The last node's input
is never applied (the zero-order hold ends at t_f): σ_{K−1} = 0.

A fit weights node k's rows by w_k = ½ + ½ K σ_k (mean 1 over the nodes): half the plain fit,
every node alike, and half where the final state is decided. With the rocket's Q_f = 1000 Q the
last applied node holds 41 % of σ (w = 6.9; its velocity and rate components are almost all
its own), the errors of earlier nodes being corrected by the feedback after them.
"""

from __future__ import annotations

import numpy as np

from ..dynamics.discretize import Discretizer
from ..scp.scaling import Scaling
from ..spec.problem import Problem
from .lqr import lqr_gains


def closed_loop_shares(
    A: np.ndarray, B: np.ndarray, gains: np.ndarray, rows: np.ndarray, S_u: np.ndarray
) -> np.ndarray:
    """σ_k (K,) of one reference: A (K−1, nx, nx), B (K−1, nx, nu), the LQR gains (K−1, nu, nx),
    ``rows`` (c, nx) = diag(1/S_x) restricted to the fixed final components, S_u (nu,)."""
    n = A.shape[0]
    P = rows.copy()  # diag(1/S_x) Φ_{K−1,k+1} as k runs backwards
    c = np.zeros((rows.shape[0], n + 1))
    for k in range(n - 1, -1, -1):
        c[:, k] = np.sum((P @ B[k] * S_u) ** 2, axis=1)
        P = P @ (A[k] + B[k] @ gains[k])
    total = c.sum(axis=1)
    seen = total > 0  # a fixed component no input reaches has no share to give
    if not np.any(seen):
        return np.zeros(n + 1)
    return np.mean(c[seen] / total[seen, None], axis=0)


def node_weights(
    problem: Problem,
    disc: Discretizer,
    X: np.ndarray,
    U: np.ndarray,
    lqr: tuple[np.ndarray, np.ndarray, np.ndarray],
    scaling: Scaling,
    T: np.ndarray | None = None,
) -> np.ndarray:
    """w (K,), mean 1: w_k = ½ + ½ K σ_k over the references X (N, K, nx), U (N, K, nu) (T (N,):
    their final times with a free t_f; 3 s for the rocket's 1458), σ of
    :func:`closed_loop_shares` with the gains of the samples' LQR weights ``lqr`` = (Q, R, Q_f)."""
    Q, R, Q_f = lqr
    fixed = ~np.isnan(problem.final_state_target())
    rows = (np.eye(problem.model.nx) / scaling.x[:, None])[fixed]
    shares = []
    for i in range(len(X)):
        d = disc.discretize(X[i], U[i], None if T is None else float(T[i]))
        shares.append(closed_loop_shares(d.A, d.B, lqr_gains(d.A, d.B, Q, R, Q_f), rows, scaling.u))
    sigma = np.mean(shares, axis=0)
    if not sigma.sum() > 0:  # no fixed final component any input reaches: the plain fit
        return np.ones(problem.K)
    return 0.5 + 0.5 * problem.K * sigma / sigma.sum()
