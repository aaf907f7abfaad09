"""Time-varying LQR on the linearized model and the perturbed samples of paper eq. 17.

Backward Riccati recursion (P_{K-1} = Q_f):

    K_k = −(R + B_kᵀ P_{k+1} B_k)⁻¹ B_kᵀ P_{k+1} A_k
    P_k = Q + A_kᵀ P_{k+1} (A_k + B_k K_k)

Samples around the updated trajectory (x̂, û, ν̂), propagated through the *linearized* model:

    x_0^s = x_init + ε^s,   u_k^s = û_k + K_k (x_k^s − x̂_k),
    x_{k+1}^s = A_k x_k^s + B_k u_k^s + z_k + ν̂_k.

For a quaternion state the noise goes on roll, pitch and yaw and back to a quaternion.
With ε = 0 the samples reproduce (x̂, û) exactly, since x̂ satisfies the same linear model.
"""

from __future__ import annotations

import numpy as np

from ..util.attitude import euler_to_quat, quat_to_euler


def lqr_gains(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, Q_f: np.ndarray) -> np.ndarray:
    """Gains K_k (K-1, nu, nx) for A (K-1, nx, nx), B (K-1, nx, nu)."""
    n = A.shape[0]
    P = Q_f.copy()
    gains = np.zeros((n, B.shape[2], A.shape[1]))
    for k in range(n - 1, -1, -1):
        Ak, Bk = A[k], B[k]
        BtP = Bk.T @ P
        Kk = -np.linalg.solve(R + BtP @ Bk, BtP @ Ak)
        gains[k] = Kk
        P = Q + Ak.T @ P @ (Ak + Bk @ Kk)
        P = 0.5 * (P + P.T)  # keep it symmetric against roundoff
    return gains


def perturb_initial(
    x0: np.ndarray,
    sigma: np.ndarray,
    sigma_euler: np.ndarray,
    q_slice: slice | None,
    count: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """``count`` initial states x0 + ε, with the attitude noise on roll/pitch/yaw (radians)."""
    X = np.repeat(x0[None, :], count, axis=0)
    X += rng.standard_normal(X.shape) * sigma[None, :]
    if q_slice is not None:
        eul = quat_to_euler(x0[q_slice])[None, :] + rng.standard_normal((count, 3)) * sigma_euler[None, :]
        X[:, q_slice] = euler_to_quat(eul[:, 0], eul[:, 1], eul[:, 2])
    return X


def linear_samples(
    X_hat: np.ndarray,
    U_hat: np.ndarray,
    nu_hat: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    z: np.ndarray,
    gains: np.ndarray,
    X0: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Propagate the samples from initial states X0 (S, nx): returns (S, K, nx), (S, K, nu)."""
    S, K = X0.shape[0], X_hat.shape[0]
    Xs = np.zeros((S, K, X_hat.shape[1]))
    Us = np.zeros((S, K, U_hat.shape[1]))
    Xs[:, 0] = X0
    for k in range(K - 1):
        Us[:, k] = U_hat[k] + (Xs[:, k] - X_hat[k]) @ gains[k].T
        Xs[:, k + 1] = Xs[:, k] @ A[k].T + Us[:, k] @ B[k].T + z[k] + nu_hat[k]
    # the last node has no interval after it; hold the last gain
    Us[:, K - 1] = U_hat[K - 1] + (Xs[:, K - 1] - X_hat[K - 1]) @ gains[K - 2].T
    return Xs, Us


def on_policy_labels(X_hat: np.ndarray, U_hat: np.ndarray, gains: np.ndarray, X_pi: np.ndarray) -> np.ndarray:
    """Labels for states the policy itself visits (DAgger-style): u_k = û_k + K_k (x_k^π − x̂_k),
    the reference's LQR feedback at each node of the rollouts X_pi (n, K, nx); the last node
    holds the last gain, as in :func:`linear_samples`. Returns (n, K, nu)."""
    n, K = X_pi.shape[0], X_hat.shape[0]
    U = np.zeros((n, K, U_hat.shape[1]))
    for k in range(K):
        U[:, k] = U_hat[k] + (X_pi[:, k] - X_hat[k]) @ gains[min(k, K - 2)].T
    return U


def held_last_input(U: np.ndarray) -> np.ndarray:
    """``gps.train.last_node: hold``: a copy of the (M, K, nu) labels with u_{K−1} := u_{K−2} in
    every row. Why: the zero-order hold never applies u_{K−1} and no cost weighs it, so a solution's
    value is whatever the solver leaves between the bounds (the quadrotor's thrust 2.8 or 9.8
    against hover's 9.81 without iterative refinement, record 0065), and a state-feedback policy
    fitted to it is pulled there at the states beside node K−2's, whose input is applied; the last
    applied input is the label the problem itself defines (decision record 0066)."""
    held = np.array(U, copy=True)
    held[:, -1] = held[:, -2]
    return held
