"""A policy rollout without torch: the MLP in numpy (float64) and all states stepped together.

``gps_casadi.learning.deploy.rollout`` calls the torch module once per node (30 Python-level calls through
``nn.Module``), which costs milliseconds for one state; the same network as a few numpy matrix
products costs microseconds. :class:`NumpyPolicy` evaluates

    u = σ_u · (W_L a_{L−1} + b_L) + μ_u,   a_l = act(W_l a_{l−1} + b_l),   a_0 = (x − μ_x) / σ_x

with the torch module's own weights. The results are not bitwise those of torch (the matrix
products sum in another order); the difference is at rounding level, measured ≤ 1e-12 (tests).
The projection is the deployed one (:class:`gps_casadi.learning.projection.InputProjection`), which
returns feasible inputs untouched and calls Clarabel only for the others.

For one state even numpy pays ~30 µs of Python per node (network, feasibility check of the
projection, RK4 call). :class:`CompiledRollout` therefore builds the whole unprojected closed loop

    v_k = π(x_k),   x_{k+1} = F(t_k, x_k, v_k),   k = 0..K−1

as one CasADi function (the network's weights as constants, F the compiled ``step1`` of the
discretizer) and evaluates it in one call. The projection is the identity on feasible inputs, so
that trajectory *is* the deployed one up to the first node k* whose v_k is infeasible (checked
for all nodes at once, :class:`InputFeasibility`); from k* on the rollout continues node by node
with the projection. For a trained policy k* rarely exists.

:class:`FastPolicyInitializer` is a drop-in for :class:`gps_casadi.learning.deploy.PolicyInitializer`.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..dynamics.discretize import BufferedFunction
from ..scp.workspace import problem_discretizer
from .deploy import deployed_projection
from .network import Policy
from .projection import FEASIBLE_TOL, InputProjection


class NumpyPolicy:
    """The network of a :class:`Policy` as numpy arrays; call it on (n, nx) or (nx,)."""

    def __init__(self, policy: Policy):
        layers = policy.layers()
        self.W = [W.T.copy() for W, _ in layers]  # (in, out): a @ W
        self.b = [b for _, b in layers]
        norm = policy.normalization()
        self.x_mean = norm["x_mean"]
        self.x_inv_std = 1.0 / norm["x_std"]
        self.u_mean = norm["u_mean"]
        self.u_std = norm["u_std"]
        self.relu = policy.activation == "relu"
        self.nx, self.nu = policy.nx, policy.nu

    def __call__(self, X: np.ndarray) -> np.ndarray:
        a = (np.asarray(X, float) - self.x_mean) * self.x_inv_std
        for W, b in zip(self.W[:-1], self.b[:-1], strict=False):
            a = a @ W + b
            a = np.maximum(a, 0.0) if self.relu else np.tanh(a)
        return (a @ self.W[-1] + self.b[-1]) * self.u_std + self.u_mean


def fast_rollout(
    policy: NumpyPolicy,
    problem,
    disc,
    X0: np.ndarray,
    projection: InputProjection | None = None,
    T: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Closed-loop rollouts through the RK4 map, u_k = Proj(π(x_k)), x_{k+1} = F(x_k, u_k).

    The same trajectories as ``gps_casadi.policy.rollout`` up to rounding: one network call per
    node for all states at once, and one RK4 interval per state and node. ``T``: each rollout's
    final time with a free one (``disc`` then the free-final-time discretizer)."""
    X0 = np.atleast_2d(np.asarray(X0, float))
    n, K = len(X0), problem.K
    X = np.empty((n, K, problem.model.nx))
    U = np.empty((n, K, problem.model.nu))
    X[:, 0] = X0
    for k in range(K):
        u = policy(X[:, k])
        U[:, k] = u if projection is None else projection(k, u)
        if k < K - 1:
            for i in range(n):
                X[i, k + 1] = disc.step(k, X[i, k], U[i, k], None if T is None else T[i])
    return X, U


class InputFeasibility:
    """The worst residual of the projection's input-only constraints at every node at once.

    The same quantity as ``InputProjection.residual(k, ·)`` (≤ 0: feasible), for a whole input
    trajectory V (K, nu): linear rows max(G_u v + g_0), SOC rows ‖a‖ − b, non-convex rows s(v)
    through one mapped CasADi call."""

    def __init__(self, projection: InputProjection):
        K, nu = projection.K, projection.nu
        self.K = K
        self.rows: list[tuple[str, np.ndarray, np.ndarray, np.ndarray, BufferedFunction | None]] = []
        for r in projection.rows:
            mask = np.zeros(K, dtype=bool)
            mask[list(r.nodes)] = True
            fn = None
            if r.kind == "nonconvex":
                u = ca.MX.sym("u", nu)
                s = ca.densify(r.function()(u)[0])
                fn = BufferedFunction(ca.Function(f"s_{r.name}", [u], [s]).map(K))
            self.rows.append((r.kind, mask, r.G_u, r.g_0, fn))

    def __call__(self, V: np.ndarray) -> np.ndarray:
        worst = np.full(self.K, -np.inf)
        for kind, mask, G, g0, fn in self.rows:
            if fn is not None:  # nonconvex (the only kind with a function)
                val = fn(V)[0].reshape(self.K, -1).max(axis=1)
            elif kind == "linear":
                val = np.max(V @ G.T + g0, axis=1)
            else:  # soc
                E = V @ G.T + g0
                val = np.linalg.norm(E[:, 1:], axis=1) - E[:, 0]
            worst = np.where(mask, np.maximum(worst, val), worst)
        return worst


class CompiledRollout:
    """The deployed policy's RK4 rollout from one state: one CasADi call, then the projection's fix-up."""

    def __init__(self, policy: Policy, problem, disc, projection: InputProjection | None):
        self.network = NumpyPolicy(policy)
        self.problem, self.disc, self.projection = problem, disc, projection
        self.feasibility = InputFeasibility(projection) if projection is not None else None
        K, nx = problem.K, problem.model.nx
        step = disc.functions["step1"]
        x0 = ca.MX.sym("x0", nx)
        x, xs, vs = x0, [], []
        for k in range(K):
            v = self._network_mx(x)
            xs.append(x)
            vs.append(v)
            if k < K - 1:
                x = step(k * disc.dt, x, v)
        fn = ca.Function("policy_rollout", [x0], [ca.horzcat(*xs), ca.horzcat(*vs)])
        self.fn = BufferedFunction(fn)  # (nx × K) column-major = numpy (K, nx)

    def _network_mx(self, x: ca.MX) -> ca.MX:
        """π(x) as an MX expression with the network's weights as constants."""
        n = self.network
        a = (x - ca.DM(n.x_mean)) * ca.DM(n.x_inv_std)
        for W, b in zip(n.W[:-1], n.b[:-1], strict=False):
            # exact zeros dropped (an ensemble's block-diagonal layers): the same sums, fewer terms
            a = ca.mtimes(ca.sparsify(ca.DM(W.T)), a) + ca.DM(b)
            a = ca.fmax(a, 0.0) if n.relu else ca.tanh(a)
        return (ca.mtimes(ca.sparsify(ca.DM(n.W[-1].T)), a) + ca.DM(n.b[-1])) * ca.DM(n.u_std) + ca.DM(n.u_mean)

    def __call__(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X, U = self.fn(np.asarray(x0, float))
        projection, feasibility = self.projection, self.feasibility  # both set or both None
        if projection is None or feasibility is None:
            return X, U
        bad = np.flatnonzero(feasibility(U) > FEASIBLE_TOL)
        if bad.size == 0:
            return X, U
        # nodes before the first infeasible one are the deployed rollout already; continue from there
        K = self.problem.K
        for k in range(int(bad[0]), K):
            if k > bad[0]:
                U[k] = self.network(X[k])
            U[k] = projection(k, U[k][None, :])[0]
            if k < K - 1:
                X[k + 1] = self.disc.step(k, X[k], U[k])
        return X, U


class FastPolicyInitializer:
    """Initial guesses from a trained policy (numpy network, deployed projection)."""

    def __init__(self, problem, policy: Policy, name: str, disc=None):
        self.problem = problem
        self.name = name
        self.network = NumpyPolicy(policy)
        self.disc = disc if disc is not None else problem_discretizer(problem)[0]
        self.projection = deployed_projection(problem)
        self.rollout = CompiledRollout(policy, problem, self.disc, self.projection)

    def guess(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.rollout(x0)

    def guesses(self, X0: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        return [self.rollout(x0) for x0 in X0]
