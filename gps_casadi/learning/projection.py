"""Projection of a policy's output onto the model's input constraints.

A network trained by regression leaves the feasible input set between its training points (for
the rocket: the thrust leaves the gimbal cone by a fraction of a degree). The
deployed policy is therefore Proj_𝒰k ∘ π_θ: at node k its raw output v is replaced by

    u = argmin ½‖u − v‖²   s.t.   G_u u + g_0 ≤ 0              (linear, input-only)
                                  [b; a] = G_u u + g_0 ∈ SOC     (soc, input-only)
                                  s(ū) + ∇s(ū)ᵀ(u − ū) ≤ 0       (nonconvex s(u) ≤ 0, linearized)

over the constraints that involve the input only (a constraint that mentions the state shapes the
trajectory, not the input alone, and is left to the optimizer). For a concave s such as the
rocket's T_min − ‖T‖ the linearization is an inner approximation, so the result satisfies the
true constraint. Inputs already feasible are returned unchanged; only the others are solved: a
small SOCP in Clarabel over the convex constraints first, and, only if that point violates a
non-convex one, again with the non-convex ones linearized at that point.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import clarabel
import numpy as np
import scipy.sparse as sp

from ..scp.solver import GOOD_STATUS, clarabel_settings
from ..spec.model import Model, resolve_where

FEASIBLE_TOL = 1e-9  # residual below which an input is left as it is


@dataclass
class _Rows:
    """One input-only constraint: affine data (linear, soc) or s(u) and its Jacobian (nonconvex)."""

    name: str
    kind: str
    nodes: frozenset[int]
    G_u: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    g_0: np.ndarray = field(default_factory=lambda: np.zeros(0))
    fn: ca.Function | None = None  # nonconvex: u -> (s(u), ∂s/∂u)

    def s_and_jacobian(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s(u), ∂s/∂u) of a non-convex row at u (columns of U for several points)."""
        if self.fn is None:
            raise TypeError(f"constraint {self.name!r} is {self.kind}, not nonconvex")
        s, J = self.fn(U)
        return np.asarray(s, float), np.asarray(J, float)

    def s_rows(self, V: np.ndarray) -> np.ndarray:
        """s(v) for every row v of V, (n_s, n): one mapped call."""
        if self.fn is None:
            raise TypeError(f"constraint {self.name!r} is {self.kind}, not nonconvex")
        return np.asarray(self.fn.map(len(V))(V.T)[0]).reshape(-1, len(V))


class InputProjection:
    """Proj onto the input-only constraints of ``model`` at each of the K nodes."""

    def __init__(self, model: Model, K: int):
        self.nu, self.K = model.nu, K
        self.rows: list[_Rows] = []
        for c in model.constraints:
            nodes = frozenset(resolve_where(c.where, K))
            if c.kind == "nonconvex":
                if ca.depends_on(c.expr, model.x):
                    continue
                fn = ca.Function(f"s_{c.name}", [model.u], [c.expr, ca.jacobian(c.expr, model.u)])
                self.rows.append(_Rows(c.name, c.kind, nodes, fn=fn))
            elif not np.any(c.G_x):
                self.rows.append(_Rows(c.name, c.kind, nodes, np.asarray(c.G_u, float), np.asarray(c.g_0, float)))
        # tighter than the subproblem's: the answer is an input applied as it is
        self.settings = clarabel_settings(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
        self.n_projected = 0

    @property
    def names(self) -> list[str]:
        return [r.name for r in self.rows]

    def residual(self, k: int, V: np.ndarray) -> np.ndarray:
        """Per row of V (n, nu): the worst violation of the node's input-only constraints (≤ 0: feasible)."""
        V = np.atleast_2d(V)
        worst = np.full(len(V), -np.inf)
        for r in self.rows:
            if k not in r.nodes:
                continue
            if r.kind == "linear":
                worst = np.maximum(worst, np.max(V @ r.G_u.T + r.g_0, axis=1))
            elif r.kind == "soc":
                E = V @ r.G_u.T + r.g_0
                worst = np.maximum(worst, np.linalg.norm(E[:, 1:], axis=1) - E[:, 0])
            else:
                S = r.s_rows(V)
                worst = np.maximum(worst, np.max(S, axis=0))
        return worst

    def __call__(self, k: int, V: np.ndarray) -> np.ndarray:
        """Project every row of V (n, nu), the raw outputs at node k."""
        V = np.atleast_2d(np.asarray(V, float))
        out = V.copy()
        for i in np.flatnonzero(self.residual(k, V) > FEASIBLE_TOL):
            out[i] = self.project_one(k, V[i])
        return out

    def project_one(self, k: int, v: np.ndarray, max_linearizations: int = 3) -> np.ndarray:
        """min ½‖u − v‖² over the node's input-only constraints.

        First over the convex ones: if that point also satisfies the non-convex ones it is the
        exact projection (the feasible set lies inside the convex one). Otherwise the non-convex
        constraints are linearized at the current point and the projection repeated, a few times
        at most; for concave s each of these points satisfies s ≤ 0.
        """
        u = self._solve(k, v, None)
        for _ in range(max_linearizations):
            if not any(r.kind == "nonconvex" and k in r.nodes for r in self.rows):
                break
            if self._nonconvex_residual(k, u) <= FEASIBLE_TOL:
                break
            u = self._solve(k, v, u)
        self.n_projected += 1
        return u

    def _nonconvex_residual(self, k: int, u: np.ndarray) -> float:
        vals = [float(np.max(r.s_and_jacobian(u)[0])) for r in self.rows if r.kind == "nonconvex" and k in r.nodes]
        return max(vals, default=-np.inf)

    def _solve(self, k: int, v: np.ndarray, lin_at: np.ndarray | None) -> np.ndarray:
        """The projection of v onto the convex rows (and the non-convex ones linearized at lin_at)."""
        nu = self.nu
        A_lin, b_lin, socs = [], [], []
        for r in self.rows:
            if k not in r.nodes:
                continue
            if r.kind == "linear":          # s = −g_0 − G_u u ≥ 0
                A_lin.append(r.G_u)
                b_lin.append(-r.g_0)
            elif r.kind == "soc":           # s = g_0 + G_u u ∈ SOC
                socs.append((-r.G_u, r.g_0))
            elif lin_at is not None:        # s(ū) + J (u − ū) ≤ 0  ⇒  s = J ū − s(ū) − J u ≥ 0
                s_v, J = r.s_and_jacobian(lin_at)
                J = J.reshape(-1, nu)
                if np.all(np.isfinite(J)):  # undefined at ū (e.g. ‖T‖ at T = 0): convex rows only
                    A_lin.append(J)
                    b_lin.append(J @ lin_at - s_v.ravel())
        if not A_lin and not socs:
            return np.array(v, float)
        A = sp.csc_matrix(np.vstack(A_lin + [a for a, _ in socs]))
        b = np.concatenate(b_lin + [b for _, b in socs])
        n_lin = sum(a.shape[0] for a in A_lin)
        cones = ([clarabel.NonnegativeConeT(n_lin)] if n_lin else []) + \
            [clarabel.SecondOrderConeT(a.shape[0]) for a, _ in socs]
        sol = clarabel.DefaultSolver(sp.identity(nu, format="csc"), -v, A, b, cones, self.settings).solve()
        if str(sol.status) not in GOOD_STATUS:
            return np.array(v if lin_at is None else lin_at, float)  # empty set: keep the best we have
        return np.asarray(sol.x, float)
