"""The selection objective shared by the imitation baseline's checkpoints and GPS's ``keep: best``.

    J_sel = mean_i [ J(X_i, U_i) + P · ( max_k ‖c_k(X_i, U_i)‖_∞ + ‖(x_{i,K−1} − x_f)_fixed‖₂ ) ]

over the deployed policy's rollouts from the validation states, P = :data:`PENALTY` = 100 (cost
differences between policies are ~1e-2, so any violation or landing miss dominates); the final
error is over the fixed final components in state units.
"""

from __future__ import annotations

import numpy as np

from ..dynamics.metrics import max_violation
from ..spec.problem import Problem

PENALTY = 100.0


def selection_objective(
    problem: Problem, X: np.ndarray, U: np.ndarray, T: np.ndarray | None = None
) -> dict[str, float]:
    """J_sel and its parts for rollouts X (n, K, nx), U (n, K, nu) (final times T with a free one)."""
    xf = problem.final_state_target()
    fixed = ~np.isnan(xf)
    cost = np.array(
        [problem.cost(x, u, None if T is None else T[i]) for i, (x, u) in enumerate(zip(X, U, strict=False))]
    )
    viol = max_violation(problem, X, U)
    err = np.linalg.norm(X[:, -1, fixed] - xf[fixed], axis=1)
    return {
        "objective": float(np.mean(cost + PENALTY * (viol + err))),
        "cost": float(cost.mean()),
        "max_violation": float(viol.mean()),
        "final_error": float(err.mean()),
    }
