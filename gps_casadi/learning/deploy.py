"""The deployed policy and its rollouts: π = Proj_𝒰k ∘ π_θ, through the RK4 map or solve_ivp.

- :func:`rollout`: u_k = π(x_k), x_{k+1} = F(x_k, u_k) through the compiled RK4 map (what PTR
  starts from: :class:`PolicyInitializer`);
- :func:`policy_rollout_ivp`: the same closed loop with u_k held over [t_k, t_{k+1}) and the
  continuous dynamics integrated by DOP853 (the independent evaluation).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..dynamics.discretize import Discretizer
from ..dynamics.verify import IntegrationError, ivp_step
from ..errors import InputError
from ..formats.rundir import RunDir
from ..scp.workspace import problem_discretizer
from ..spec.problem import Problem
from .network import Policy, load_policy
from .projection import InputProjection


def deployed_projection(problem: Problem) -> InputProjection | None:
    """The projection the deployed policy applies (``gps.network.project_inputs``), or None."""
    return InputProjection(problem.model, problem.K) if problem.gps.network.project_inputs else None


def control(policy: Policy, projection: InputProjection | None, k: int, X: np.ndarray) -> np.ndarray:
    """u_k = Proj_𝒰k(π_θ(x_k)) for every row of X (the raw π_θ without a projection)."""
    U = policy(X)
    return U if projection is None else projection(k, U)


def final_times(policy: Policy, problem: Problem, X0: np.ndarray) -> np.ndarray | None:
    """t_f = clip(π_t(x_0), t_f_min, t_f_max) per initial state with a free final time (the
    policy's time head; the problem's guess before one is fitted); None with a fixed one."""
    free = problem.free_t_f
    if free is None:
        return None
    X0 = np.atleast_2d(X0)
    if policy.time_head is None:
        return np.full(len(X0), problem.t_f)
    return np.clip(policy.time_head(X0), free.min, free.max)


def rollout(
    policy: Policy, problem: Problem, disc: Discretizer, X0: np.ndarray, projection: InputProjection | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Closed-loop rollouts through the nonlinear RK4 map: u_k = π(x_k), x_{k+1} = F(x_k, u_k).

    π is the network followed by ``projection`` when one is given (see gps_casadi.learning.projection).
    The last node's input is π(x_{K-1}) too (it is part of the trajectory, not applied). With a
    free final time each rollout's intervals are t_f / (K − 1) long, t_f = :func:`final_times`.
    """
    n, K, nx, nu = len(X0), problem.K, problem.model.nx, problem.model.nu
    T = final_times(policy, problem, X0)
    X = np.zeros((n, K, nx))
    U = np.zeros((n, K, nu))
    X[:, 0] = X0
    for k in range(K):
        U[:, k] = control(policy, projection, k, X[:, k])
        if k < K - 1:
            for i in range(n):
                X[i, k + 1] = disc.step(k, X[i, k], U[i, k], None if T is None else T[i])
    return X, U


class PolicyInitializer:
    """Initial guesses from a trained policy: rollouts through the nonlinear dynamics."""

    def __init__(self, problem: Problem, policy: Policy, name: str):
        self.problem = problem
        self.policy = policy
        self.name = name
        self.disc, _ = problem_discretizer(problem)
        self.projection = deployed_projection(problem)

    @classmethod
    def from_run(cls, problem, run_dir: str | Path) -> PolicyInitializer:
        run = Path(run_dir)
        if not run.is_dir():
            raise InputError(f"--init {run_dir}: not straight-line, slerp, or a run directory")
        policy, _ = load_policy(RunDir(run).policy, problem.model.nx, problem.model.nu)
        return cls(problem, policy, f"policy({run.name})")

    def guess(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X, U = rollout(self.policy, self.problem, self.disc, np.asarray(x0)[None, :], self.projection)
        return X[0], U[0]

    def guess_t_f(self, x0: np.ndarray) -> float:
        """The final time PTR starts from (free final time): the policy's prediction."""
        T = final_times(self.policy, self.problem, np.asarray(x0)[None, :])
        if T is None:
            raise AssertionError("internal: guess_t_f asked of a problem with a fixed final time")
        return float(T[0])


def policy_rollout_ivp(
    problem: Problem,
    policy: Policy,
    X0: np.ndarray,
    projection: InputProjection | None = None,
    rtol: float = 1e-10,
    atol: float = 1e-10,
) -> tuple[np.ndarray, np.ndarray]:
    """Closed-loop rollout u_k = π(x(t_k)) held over [t_k, t_{k+1}), integrated with DOP853.

    π is the network, followed by ``projection`` (an InputProjection) when one is given; with a
    free final time on the nodes t_k = k t_f / (K − 1) of t_f = :func:`final_times`. Every
    interval is bounded in steps and time (:func:`~gps_casadi.dynamics.verify.ivp_step`): a
    policy that flies a state away, or returns a non-finite input, ends the rollout with an
    :class:`~gps_casadi.dynamics.verify.IntegrationError` naming the state and the node."""
    n, K = len(X0), problem.K
    T = final_times(policy, problem, X0)
    X = np.zeros((n, K, problem.model.nx))
    U = np.zeros((n, K, problem.model.nu))
    X[:, 0] = X0
    envelope = problem.model.state_envelope()
    for k in range(K):
        U[:, k] = control(policy, projection, k, X[:, k])
        if k == K - 1:
            break
        for i in range(n):
            try:
                X[i, k + 1] = ivp_step(problem, k, X[i, k], U[i, k], rtol, atol, None if T is None else T[i])
                _check_inside(problem, envelope, X[i, k + 1], f"node {k + 1}")
            except IntegrationError as exc:
                raise IntegrationError(f"the rollout from initial state {i}: {exc}") from None
    return X, U


def _check_inside(problem: Problem, envelope: np.ndarray, x: np.ndarray, where: str) -> None:
    """A rollout state inside the model's envelope (Model.state_envelope); a policy that flies
    the vehicle out of it ends the rollout there, before the next interval spends its budget."""
    out = np.flatnonzero(~((envelope[:, 0] <= x) & (x <= envelope[:, 1])))
    if out.size:
        j = int(out[0])
        lo, hi = envelope[j]
        raise IntegrationError(
            f"at {where} {problem.model.state_names[j]} = {x[j]:.3g} left the model's envelope [{lo:g}, {hi:g}]"
        )
