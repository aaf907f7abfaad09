"""Independent verification of trajectories by ``solve_ivp``.

Policy rollouts and solver outputs are judged on the *nonlinear continuous* dynamics integrated by
an adaptive integrator at tight tolerance (DOP853), not on the RK4 map used inside the solver.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp


def ivp_rhs(problem, u: np.ndarray):
    """The continuous dynamics f(t, x, u) with the input u held, as solve_ivp wants it."""
    f = problem.model.f_function()

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        return np.asarray(f(t, x, u)).ravel()

    return rhs


def ivp_step(
    problem, k: int, x: np.ndarray, u: np.ndarray, rtol: float = 1e-10, atol: float = 1e-10, t_f: float | None = None
) -> np.ndarray:
    """x(t_{k+1}) from x(t_k) = x under the input u held over [t_k, t_{k+1}), by DOP853, on the
    nodes t_k = k t_f / (K − 1) (``t_f``: a free final time's value; default the problem's)."""
    t = problem.node_times(t_f)
    sol = solve_ivp(ivp_rhs(problem, u), (t[k], t[k + 1]), x, method="DOP853", rtol=rtol, atol=atol)
    return sol.y[:, -1]


def propagate_zoh(
    problem, x0: np.ndarray, U: np.ndarray, rtol: float = 1e-10, atol: float = 1e-10, t_f: float | None = None
) -> np.ndarray:
    """x(t_k) under ZOH inputs U[k] on [t_k, t_{k+1}), integrated with DOP853 from x0: (K, nx)."""
    X = np.zeros((problem.K, problem.model.nx))
    X[0] = x0
    for k in range(problem.K - 1):
        X[k + 1] = ivp_step(problem, k, X[k], U[k], rtol, atol, t_f)
    return X


def node_defects(
    problem, X: np.ndarray, U: np.ndarray, rtol: float = 1e-12, atol: float = 1e-12, t_f: float | None = None
) -> np.ndarray:
    """max |x_{k+1} − φ(t_{k+1}; t_k, x_k, u_k)| per interval, φ by DOP853 (multiple shooting check),
    in physical time t_k = k t_f / (K − 1) (``t_f``: a free final time's value)."""
    return np.array(
        [np.abs(ivp_step(problem, k, X[k], U[k], rtol, atol, t_f) - X[k + 1]).max() for k in range(problem.K - 1)]
    )


def between_nodes(
    problem, X: np.ndarray, U: np.ndarray, points: int = 400, rtol: float = 1e-12, atol: float = 1e-12
) -> list[np.ndarray]:
    """The continuous trajectory inside every interval: for each k, x(t) at ``points`` times from
    t_k to t_{k+1} (nx, points), integrated by DOP853 from the node x_k with u_k held, read off
    the dense output (an independent check of what happens between the nodes)."""
    f = problem.model.f_function()
    dt = problem.t_f / (problem.K - 1)
    out = []
    for k in range(problem.K - 1):
        sol = solve_ivp(
            lambda t, x, u=U[k]: np.array(f(t, x, u)).ravel(),
            (0.0, dt),
            X[k],
            method="DOP853",
            rtol=rtol,
            atol=atol,
            dense_output=True,
        )
        out.append(sol.sol(np.linspace(0.0, dt, points)))
    return out
