"""Trajectory metrics of the paper's Table 2: cost, normalized constraint violations c_k, and
final-state errors per state group (quaternions as Euler angles and rad-unit groups in degrees).
"""

from __future__ import annotations

import numpy as np

from ..spec.model import resolve_where
from ..util.attitude import quat_to_euler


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


def final_error_keys(problem) -> list[str]:
    """The keys of :func:`final_errors` for this problem, in order (its groups with fixed final
    values: ``<group>``, ``<group>_deg`` for rad units, ``<group>_euler_deg`` for a quaternion)."""
    xf = problem.final_state_target()
    keys = []
    for g in problem.model.states:
        if np.all(np.isnan(xf[g.slice])):
            continue
        keys.append(f"{g.name}_euler_deg" if g.quaternion else f"{g.name}_deg" if g.unit.startswith("rad") else g.name)
    return keys


def rollout_metrics(problem, X: np.ndarray, U: np.ndarray, T: np.ndarray | None = None) -> dict[str, float]:
    """Means over trajectories of the cost, max violation and final-state errors (paper Table 2);
    ``T`` the final times of a free-final-time problem (then also their mean, ``t_f``)."""
    costs = np.array(
        [problem.cost(x, u, None if T is None else T[i]) for i, (x, u) in enumerate(zip(X, U, strict=False))]
    )
    m = {"cost": float(costs.mean()), "max_violation": float(max_violation(problem, X, U).mean())}
    if T is not None:
        m["t_f"] = float(np.mean(T))
    m.update({f"final_{k}": float(v.mean()) for k, v in final_errors(problem, X).items()})
    return m
