"""Initial guesses behind one interface: ``Initializer.guess(x0) -> (X, U)``.

- ``straight-line`` (the paper's): states interpolated linearly from x_0 to x_f, the quaternion
  renormalized at every node; free final components (the mass) are held at their initial value.
- ``slerp``: the same, with the quaternion interpolated along the great circle.
- ``policy``: roll a trained policy out through the nonlinear dynamics (see gps_casadi.policy).

The input guess is ``ptr.guess_input`` evaluated at every node of the state guess (for the
rocket a hover-like thrust m |g| along body z): at a zero thrust the linearization of the T_min
constraint (∇‖T‖) does not exist, and a tiny thrust makes its linearized row nearly ``0 >= T_min``,
infeasible whatever the virtual control does.
"""
from __future__ import annotations

from typing import Protocol

import casadi as ca
import numpy as np

from .attitude import slerp
from .errors import SpecError
from .expr import ExprError, parse_expression
from .spec import Problem


class Initializer(Protocol):
    name: str

    def guess(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(X, U) of shapes (K, nx), (K, nu) starting at x0."""
        ...


def input_guess_function(problem: Problem) -> ca.Function:
    """u_guess(x) from ``ptr.guess_input`` (an expression in the state)."""
    model = problem.model
    src = problem.ptr.get("guess_input")
    if src is None:
        return ca.Function("u_guess", [model.x], [ca.DM.zeros(model.nu)])
    try:
        e = parse_expression(src, model.symbols())
    except ExprError as exc:
        raise SpecError(_issue(problem, str(exc))) from None
    if e.shape != (model.nu, 1):
        raise SpecError(_issue(problem, f"must have length nu = {model.nu}, got {e.shape[0]}"))
    if ca.depends_on(e, model.u):
        raise SpecError(_issue(problem, "may depend on the state only (it is evaluated at the state guess)"))
    return ca.Function("u_guess", [model.x], [e])


def _issue(problem: Problem, msg: str):
    from .errors import SpecIssue
    from .yamlio import load_yaml

    _, loc = load_yaml(problem.file)
    return SpecIssue(problem.file, loc.line(("ptr", "guess_input")), "ptr.guess_input", msg)


class Interpolation:
    """Straight-line (``slerp=False``, the paper's) or slerp interpolation to the final state."""

    def __init__(self, problem: Problem, use_slerp: bool = False):
        self.problem = problem
        self.name = "slerp" if use_slerp else "straight-line"
        self.use_slerp = use_slerp
        self.u_guess = input_guess_function(problem).map(problem.K)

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


def make_initializer(problem: Problem, name: str) -> Initializer:
    """``straight-line``, ``slerp``, or a run directory holding a trained policy."""
    if name == "straight-line":
        return Interpolation(problem, False)
    if name == "slerp":
        return Interpolation(problem, True)
    from .policy import PolicyInitializer

    return PolicyInitializer.from_run(problem, name)
