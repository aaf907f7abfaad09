"""Independent evaluation of trajectories: ``solve_ivp`` propagation and the paper's Table 2 metrics.

Policy rollouts and solver outputs are judged on the *nonlinear continuous* dynamics integrated by
an adaptive integrator at tight tolerance (DOP853), not on the RK4 map used inside the solver.
"""
from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from .attitude import quat_to_euler
from .model import resolve_where


def _rhs(problem, u: np.ndarray):
    f = problem.model.f_function()

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        return np.asarray(f(t, x, u)).ravel()

    return rhs


def propagate_zoh(problem, x0: np.ndarray, U: np.ndarray, rtol: float = 1e-10, atol: float = 1e-10) -> np.ndarray:
    """x(t_k) under ZOH inputs U[k] on [t_k, t_{k+1}), integrated with DOP853 from x0: (K, nx)."""
    t = problem.times
    X = np.zeros((problem.K, problem.model.nx))
    X[0] = x0
    for k in range(problem.K - 1):
        sol = solve_ivp(_rhs(problem, U[k]), (t[k], t[k + 1]), X[k], method="DOP853", rtol=rtol, atol=atol)
        X[k + 1] = sol.y[:, -1]
    return X


def node_defects(problem, X: np.ndarray, U: np.ndarray, rtol: float = 1e-12, atol: float = 1e-12) -> np.ndarray:
    """max |x_{k+1} − φ(t_{k+1}; t_k, x_k, u_k)| per interval, φ by DOP853 (multiple shooting check)."""
    t = problem.times
    out = np.zeros(problem.K - 1)
    for k in range(problem.K - 1):
        sol = solve_ivp(_rhs(problem, U[k]), (t[k], t[k + 1]), X[k], method="DOP853", rtol=rtol, atol=atol)
        out[k] = np.abs(sol.y[:, -1] - X[k + 1]).max()
    return out


def policy_rollout_ivp(problem, policy, X0: np.ndarray, projection=None, rtol: float = 1e-10, atol: float = 1e-10
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Closed-loop rollout u_k = π(x(t_k)) held over [t_k, t_{k+1}), integrated with DOP853.

    π is the network, followed by ``projection`` (an InputProjection) when one is given."""
    from .policy import control

    n, K = len(X0), problem.K
    X = np.zeros((n, K, problem.model.nx))
    U = np.zeros((n, K, problem.model.nu))
    X[:, 0] = X0
    t = problem.times
    for k in range(K):
        U[:, k] = control(policy, projection, k, X[:, k])
        if k == K - 1:
            break
        for i in range(n):
            sol = solve_ivp(_rhs(problem, U[i, k]), (t[k], t[k + 1]), X[i, k], method="DOP853", rtol=rtol, atol=atol)
            X[i, k + 1] = sol.y[:, -1]
    return X, U


def max_violation(problem, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """max_k ‖c_k‖_∞ of the model's normalized violations (paper Table 2), per trajectory."""
    model = problem.model
    c = model.violation_function()
    K = problem.K
    out = np.zeros(len(X))
    for i in range(len(X)):
        C = np.asarray(c.map(K)(X[i].T, U[i].T)).T  # (K, n_violations)
        for j, v in enumerate(model.violations):
            nodes = resolve_where(v.where, K)
            out[i] = max(out[i], float(np.max(C[nodes, j])) if nodes else 0.0)
    return out


def final_errors(problem, X: np.ndarray) -> dict[str, np.ndarray]:
    """‖x_g(t_f) − x_g,f‖ per state group with fixed final values (quaternions as Euler angles, deg;
    groups in rad units converted to deg), per trajectory."""
    model = problem.model
    xf = problem.final_state_target()
    out: dict[str, np.ndarray] = {}
    for g in model.states:
        sl = g.slice
        if np.all(np.isnan(xf[sl])):
            continue
        if g.quaternion:
            e = np.rad2deg(quat_to_euler(X[:, -1, sl]) - quat_to_euler(xf[sl])[None, :])
            out[f"{g.name}_euler_deg"] = np.linalg.norm(e, axis=1)
            continue
        mask = ~np.isnan(xf[sl])
        err = np.linalg.norm((X[:, -1, sl] - xf[sl][None, :])[:, mask], axis=1)
        if g.unit.startswith("rad"):
            out[f"{g.name}_deg"] = np.rad2deg(err)
        else:
            out[g.name] = err
    return out


def rollout_metrics(problem, X: np.ndarray, U: np.ndarray) -> dict[str, float]:
    """Means over trajectories of the cost, max violation and final-state errors (paper Table 2)."""
    costs = np.array([problem.cost(x, u) for x, u in zip(X, U)])
    m = {"cost": float(costs.mean()), "max_violation": float(max_violation(problem, X, U).mean())}
    m.update({f"final_{k}": float(v.mean()) for k, v in final_errors(problem, X).items()})
    return m
