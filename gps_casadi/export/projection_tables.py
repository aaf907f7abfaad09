"""The deployed input projection as constant C tables, and the choice of its C algorithm.

The rows are exactly those of :class:`gps_casadi.projection.InputProjection` (the constraints
that involve the input only), in its order. Three C algorithms exist (``PROJECTION`` in the
header):

- 0, identity: ``gps.network.project_inputs`` is off, or the model has no input-only constraint;
- 1, closed form: every row is a *ball* ``‖u‖ ≤ R``, a *circular cone* with its vertex at 0
  (``‖N u‖ ≤ aᵀu`` with ``NᵀN = I + c êêᵀ``, ê = a/‖a‖), at most one of them, or a *shell*
  ``R_min − ‖u‖ ≤ 0`` (non-convex), with R_min below every ball radius. The rocket's thrust
  bounds and gimbal cone are of this kind. The projection is then P_B(P_K(v)), rescaled to
  R_min when it lies inside the shell: the exact answer of Python's QP sequence (see the C);
- 2, general: a dense interior-point QP solver in C over the linear and SOC rows, with the
  non-convex rows linearized as in ``project_one``.

Shapes are recognized numerically from the affine data; a shell from the non-convex CasADi
function evaluated at fixed pseudo-random points (s(u) + ‖u‖ constant and ∂s/∂u = −u/‖u‖).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..learning.projection import InputProjection

ROLE_NONE, ROLE_BALL, ROLE_CONE, ROLE_SHELL = 0, 1, 2, 3
_TOL = 1e-12


@dataclass
class ClosedFormRole:
    """How one row takes part in the closed form (radius for balls and shells, axis and tan for cones)."""

    role: int
    radius: float = 0.0
    axis: np.ndarray | None = None
    tan: float = 0.0


@dataclass
class ProjectionTables:
    """Everything the C projection needs: the row tables and the algorithm."""

    mode: int                      # 0 identity, 1 closed form, 2 interior-point QP
    names: list[str]
    nodes: np.ndarray              # (n_con, K) 0/1: constraint i applies at node k
    lin_G: np.ndarray              # (n_lin, nu): rows G_u u + g_0 <= 0
    lin_g: np.ndarray
    lin_con: list[int]
    soc_dim: list[int]             # per SOC constraint: rows of E = G_u u + g_0 ∈ SOC
    soc_off: list[int]
    soc_G: np.ndarray              # (soc_rows, nu)
    soc_g: np.ndarray
    soc_con: list[int]
    nc_con: list[int]              # per non-convex constraint: its rows in the stacked s(u)
    nc_first: list[int]
    nc_count: list[int]
    nonconvex: ca.Function | None  # u -> (s, dense ∂s/∂u), stacked over the non-convex rows
    roles: list[ClosedFormRole] = field(default_factory=list)

    @property
    def description(self) -> str:
        if self.mode == 0:
            return "none (identity): " + ("no input-only constraint" if not self.names else "project_inputs is off")
        kinds = ", ".join(self.names)
        if self.mode == 1:
            return (f"closed form over [{kinds}]: u = P_ball(P_cone(v)), scaled to R_min when inside the "
                    "minimum-norm shell (the exact solution of Python's projection sequence; docs/export-c.md)")
        return (f"interior-point QP (Mehrotra, Nesterov-Todd scaling) over [{kinds}], non-convex rows "
                "linearized as in gps_casadi.projection.project_one (docs/export-c.md)")


def _orthonormal_columns(N: np.ndarray) -> bool:
    return N.shape[1] > 0 and np.allclose(N.T @ N, np.eye(N.shape[1]), rtol=0, atol=_TOL)


def _soc_role(G: np.ndarray, g: np.ndarray) -> ClosedFormRole:
    """Ball ‖u‖ ≤ R, or a circular cone ‖N u‖ ≤ aᵀu about ê = a/‖a‖, or neither (see module doc)."""
    a0, N = G[0], G[1:]
    if not np.any(a0) and g[0] > 0 and not np.any(g[1:]) and _orthonormal_columns(N):
        return ClosedFormRole(ROLE_BALL, radius=float(g[0]))
    if np.any(g) or not np.any(a0):
        return ClosedFormRole(ROLE_NONE)
    e = a0 / np.linalg.norm(a0)
    M = N.T @ N - np.eye(len(a0))
    c = float(e @ M @ e)
    if not np.allclose(M, c * np.outer(e, e), rtol=0, atol=_TOL):
        return ClosedFormRole(ROLE_NONE)
    tan2 = float(a0 @ a0) - 1.0 - c  # ‖N u‖² = ‖w‖² + (1 + c) t² ≤ ‖a‖² t²  ⇔  ‖w‖ ≤ √(‖a‖² − 1 − c) t
    return ClosedFormRole(ROLE_CONE, axis=e, tan=float(np.sqrt(tan2))) if tan2 > 0 else ClosedFormRole(ROLE_NONE)


def _shell_role(fn: ca.Function, nu: int) -> ClosedFormRole:
    """A shell R_min − ‖u‖ ≤ 0, recognized from the function at fixed pseudo-random points."""
    if fn.size1_out(0) != 1:
        return ClosedFormRole(ROLE_NONE)
    rng = np.random.default_rng(12345)
    pts = rng.standard_normal((16, nu)) * np.logspace(-1, 1, 16)[:, None]
    consts = []
    for u in pts:
        s, J = (np.asarray(a, float).ravel() for a in fn(u))
        n = np.linalg.norm(u)
        if not np.allclose(J, -u / n, rtol=0, atol=_TOL):
            return ClosedFormRole(ROLE_NONE)
        consts.append(s[0] + n)
    R = float(np.mean(consts))
    if R <= 0 or np.ptp(consts) > _TOL * (1 + abs(R)):
        return ClosedFormRole(ROLE_NONE)
    return ClosedFormRole(ROLE_SHELL, radius=R)


def _closed_form_applies(roles: list[ClosedFormRole], nodes: np.ndarray) -> bool:
    """Every row recognized, at most one cone, and at every node the shell inside every ball."""
    if not roles or any(r.role == ROLE_NONE for r in roles):
        return False
    if sum(r.role == ROLE_CONE for r in roles) > 1:
        return False
    for k in range(nodes.shape[1]):
        balls = [r.radius for r, on in zip(roles, nodes[:, k]) if on and r.role == ROLE_BALL]
        shells = [r.radius for r, on in zip(roles, nodes[:, k]) if on and r.role == ROLE_SHELL]
        if balls and shells and max(shells) >= min(balls):
            return False
    return True


def projection_tables(model, K: int, project_inputs: bool, force_general: bool = False) -> ProjectionTables:
    """The C tables of InputProjection(model, K) and the algorithm (``force_general``: never closed form)."""
    proj = InputProjection(model, K)
    nu = model.nu
    nodes = np.zeros((len(proj.rows), K), dtype=np.uint8)
    lin_G, lin_g, lin_con = [], [], []
    soc_dim, soc_off, soc_G, soc_g, soc_con = [], [], [], [], []
    nc_con, nc_first, nc_count, nc_s, nc_J = [], [], [], [], []
    roles: list[ClosedFormRole] = []
    u = ca.SX.sym("u", nu)
    n_soc_rows = n_nc_rows = 0
    for i, r in enumerate(proj.rows):
        nodes[i, sorted(r.nodes)] = 1
        if r.kind == "linear":
            for G_row, g in zip(np.atleast_2d(r.G_u), np.atleast_1d(r.g_0)):
                lin_G.append(G_row)
                lin_g.append(float(g))
                lin_con.append(i)
            roles.append(ClosedFormRole(ROLE_NONE))
        elif r.kind == "soc":
            G, g = np.atleast_2d(r.G_u), np.atleast_1d(r.g_0)
            soc_dim.append(len(g))
            soc_off.append(n_soc_rows)
            soc_G.extend(G)
            soc_g.extend(g.tolist())
            soc_con.append(i)
            n_soc_rows += len(g)
            roles.append(_soc_role(G, g))
        else:
            s, J = r.fn(u)
            nc_s.append(s)
            nc_J.append(ca.densify(J))
            nc_con.append(i)
            nc_first.append(n_nc_rows)
            nc_count.append(int(s.shape[0]))
            n_nc_rows += int(s.shape[0])
            roles.append(_shell_role(r.fn, nu))
    nonconvex = None
    if nc_s:
        nonconvex = ca.Function("nonconvex", [u], [ca.vertcat(*nc_s), ca.densify(ca.vertcat(*nc_J))],
                                ["u"], ["s", "J"], {"cse": True})
    if not project_inputs or not proj.rows:
        mode = 0
    elif not force_general and _closed_form_applies(roles, nodes):
        mode = 1
    else:
        mode = 2
    return ProjectionTables(mode, proj.names, nodes, np.reshape(lin_G, (-1, nu)), np.asarray(lin_g, float), lin_con,
                            soc_dim, soc_off, np.reshape(soc_G, (-1, nu)), np.asarray(soc_g, float), soc_con,
                            nc_con, nc_first, nc_count, nonconvex, roles)
