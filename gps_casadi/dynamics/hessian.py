"""The second derivatives of the discretized problem's constraints: the Lagrangian's curvature.

PTR's subproblem keeps the first-order terms of the dynamics x_{k+1} = F(x_k, u_k) and of the
non-convex rows s(x_k, u_k) ≤ 0 (paper eqs. 9–11). With the multipliers y_k of the dynamics rows
and μ_k ≥ 0 of the non-convex rows (Clarabel's Lagrangian f + zᵀ(Az − b), rows written as
x_{k+1} − A_k x_k − B_k u_k − ν_k = z_k and C_k x_k + D_k u_k + r_k ≤ 0), the Lagrangian of the
nonlinear problem is

    ℒ = J + Σ_k y_kᵀ (x_{k+1} − F(x_k, u_k) − ν_k) + Σ_k μ_kᵀ s(x_k, u_k),

and its Hessian is block diagonal in the nodes' (x_k, u_k) (F is the zero-order-hold map of one
interval, s a function of one node):

    H_k = −∇²_{(x,u)} (y_kᵀ F_k)(x̄_k, ū_k) + ∇²_{(x,u)} (μ_kᵀ s)(x̄_k, ū_k),    (K blocks; the last has
                                                                               no interval, only s)

F_k being the same RK4 substeps as the discretizer's (gps_casadi/dynamics/discretize.py), with
t_k = k Δt. The functions are compiled into the cache like the discretizer (their own library,
so a problem that never asks for them builds nothing new).
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np

from ..spec.model import Model
from .codegen import compile_functions
from .continuous import between_node_constraints
from .rk4 import rk4_step


def _hessians(model: Model, t_f: float, K: int, substeps: int) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """The symbolic −∇²(yᵀF) and ∇²(μᵀs) of one interval and node, and the symbols y, μ."""
    dt = t_f / (K - 1)
    x, u, t = model.x, model.u, model.t
    z = ca.vertcat(x, u)
    y = ca.SX.sym("y", model.nx)
    F = rk4_step(model.f_function(), t, x, u, dt, substeps)
    H_dyn, _ = ca.hessian(ca.dot(y, F), z)
    nc = [c for c in model.constraints if c.kind == "nonconvex"] + between_node_constraints(model, dt, substeps)
    s = ca.vertcat(*[c.expr for c in nc]) if nc else ca.SX.zeros(1, 1)
    mu = ca.SX.sym("mu", s.shape[0])
    H_nc, _ = ca.hessian(ca.dot(mu, s), z)
    return -H_dyn, H_nc, y, mu


def hessian_support(model: Model, t_f: float, K: int, substeps: int) -> np.ndarray:
    """The entries of (x, u) (indices into the nx + nu of a node) in some structural nonzero of
    H_k: the rest enter the dynamics and the rows affinely (the rocket's r and v: 11 of its 17), so
    their rows and columns of every block are zero and P needs no room for them."""
    H_dyn, H_nc, _, _ = _hessians(model, t_f, K, substeps)
    rows = np.concatenate([np.asarray(H.sparsity().get_triplet()[0], dtype=np.int64) for H in (H_dyn, H_nc)])
    return np.unique(rows)


def _hessian_functions(model: Model, t_f: float, K: int, substeps: int, cse: bool = True) -> dict[str, ca.Function]:
    """``dyn_hess(T, X, U, Y)`` → −∇²(y_kᵀF_k) per interval and ``nc_hess(X, U, M)`` → ∇²(μ_kᵀs) per
    node, each as (nz, nz·n) with nz = nx + nu (the blocks side by side)."""
    x, u, t = model.x, model.u, model.t
    H_dyn, H_nc, y, mu = _hessians(model, t_f, K, substeps)
    dyn1 = ca.Function("dyn_hess1", [t, x, u, y], [H_dyn], {"cse": cse})
    nc1 = ca.Function("nc_hess1", [x, u, mu], [H_nc], {"cse": cse})
    return {
        "dyn_hess": dyn1.map("dyn_hess", "serial", K - 1, [], []),
        "nc_hess": nc1.map("nc_hess", "serial", K, [], []),
    }


class LagrangianHessian:
    """H_k of the module docstring, evaluated on numpy trajectories."""

    def __init__(self, functions: dict[str, ca.Function], K: int, nx: int, nu: int, dt: float, ns: int):
        self.functions = functions
        self.K, self.nx, self.nu, self.ns = K, nx, nu, ns
        self._t = (np.arange(K - 1) * dt)[None, :]

    def blocks(self, X: np.ndarray, U: np.ndarray, y: np.ndarray, mu: np.ndarray | None = None) -> np.ndarray:
        """(K, nz, nz): H_k at the reference (X (K, nx), U (K, nu)) for the dynamics multipliers y
        (K−1, nx) and the non-convex rows' μ (K, ns; None or absent rows: 0)."""
        K, nz = self.K, self.nx + self.nu
        H = np.zeros((K, nz, nz))
        dyn = np.asarray(self.functions["dyn_hess"](self._t, X[:-1].T, U[:-1].T, np.asarray(y).T))
        H[:-1] = dyn.reshape(nz, K - 1, nz).transpose(1, 0, 2)
        if mu is not None and self.ns and np.any(mu):
            nc = np.asarray(self.functions["nc_hess"](X.T, U.T, np.asarray(mu).T))
            H += nc.reshape(nz, K, nz).transpose(1, 0, 2)
        return H


def load_lagrangian_hessian(
    model: Model, t_f: float, K: int, substeps: int, cache: Path | None = None, allow_vm: bool = True
) -> LagrangianHessian:
    """The compiled (cached) :class:`LagrangianHessian` of a fixed-final-time problem."""
    nc = [c for c in model.constraints if c.kind == "nonconvex"]
    ns = sum(c.rows for c in nc) + sum(c.rows for c in between_node_constraints(model, t_f / (K - 1), substeps))
    res = compile_functions(
        _hessian_functions(model, t_f, K, substeps, cse=False),
        stem="gpshess",
        cache=cache,
        key_tag="cse=1",
        allow_vm=allow_vm,
        build=lambda: _hessian_functions(model, t_f, K, substeps),
    )
    return LagrangianHessian(res.functions, K, model.nx, model.nu, t_f / (K - 1), ns)
