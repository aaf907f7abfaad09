"""Initial guesses behind one interface: ``Initializer.guess(x0) -> (X, U)``.

- ``straight-line`` (the paper's): states interpolated linearly from x_0 to x_f, the quaternion
  renormalized at every node; free final components (the mass) are held at their initial value.
- ``slerp``: the same, with the quaternion interpolated along the great circle.
- a trained policy's rollouts (:class:`gps_casadi.learning.deploy.PolicyInitializer`) share
  the same interface.

The input guess is ``ptr.guess_input`` evaluated at every node of the state guess (for the
rocket a hover-like thrust m |g| along body z): at a zero thrust the linearization of the T_min
constraint (∇‖T‖) does not exist, and a tiny thrust makes its linearized row nearly ``0 >= T_min``,
infeasible whatever the virtual control does.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np

from ..errors import InputError
from ..spec.problem import Problem
from ..util.attitude import slerp


class Initializer(Protocol):
    name: str

    def guess(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(X, U) of shapes (K, nx), (K, nu) starting at x0."""
        ...


class Interpolation:
    """Straight-line (``slerp=False``, the paper's) or slerp interpolation to the final state."""

    def __init__(self, problem: Problem, use_slerp: bool = False):
        self.problem = problem
        self.name = "slerp" if use_slerp else "straight-line"
        self.use_slerp = use_slerp
        self.u_guess = problem.input_guess.map(problem.K)

    def guess(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = self.problem
        K = p.K
        xf = p.final_state_target()
        free = np.isnan(xf)
        xf[free] = x0[free]
        s = np.linspace(0.0, 1.0, K)[:, None]
        X = (1 - s) * x0[None, :] + s * xf[None, :]
        qs = p.model.quaternion_slice
        if qs is not None:
            if self.use_slerp:
                X[:, qs] = slerp(x0[qs], xf[qs], s[:, 0])
            else:
                X[:, qs] /= np.linalg.norm(X[:, qs], axis=1, keepdims=True)
        U = np.asarray(self.u_guess(X.T)).T
        return X, U


INTERPOLATIONS = ("straight-line", "slerp")


def interpolation(problem: Problem, name: str) -> Interpolation:
    """``straight-line`` (the paper's) or ``slerp``."""
    if name not in INTERPOLATIONS:
        raise InputError(f"--init {name}: expected one of {', '.join(INTERPOLATIONS)} or a run directory")
    return Interpolation(problem, name == "slerp")
