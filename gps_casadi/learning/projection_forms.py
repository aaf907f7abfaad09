"""Closed-form structure of the input-only constraints, and the exact projection it allows.

The deployed projection (:mod:`.projection`) and its C export (``gps_casadi/export``,
``templates/projection.c``) share this module: it decides which rows are

- a *ball* ``‖u‖ ≤ R`` — an SOC row ``[b; a] = G u + g`` with ``b = R`` constant and ``a = N u``,
  ``NᵀN = I``;
- a *circular cone* with its vertex at 0 — ``‖N u‖ ≤ aᵀu`` with ``NᵀN = I + c êêᵀ``,
  ``ê = a/‖a‖``: with ``t = êᵀu`` and ``w = u − t ê``, ``‖N u‖² = ‖w‖² + (1 + c) t²``, so the
  row is ``‖w‖ ≤ τ t`` with ``τ = √(‖a‖² − 1 − c)``;
- a *shell* ``R_min − ‖u‖ ≤ 0`` — a non-convex row whose CasADi function has
  ``s(u) + ‖u‖`` constant and ``∂s/∂u = −u/‖u‖`` at 16 fixed pseudo-random points;

and when the closed form applies (every row one of these, at most one cone, and at every node
each shell inside each ball), :func:`project_closed_form` computes the projection with the same
floating-point operations, in the same order, as the C (so the two agree bitwise on IEEE
doubles without fused multiply-add). The rocket's ``thrust_max``, ``gimbal`` and ``thrust_min``
are of this kind.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

FEASIBLE_TOL = 1e-9  # residual below which an input is left as it is (also the shell step's threshold)

ROLE_NONE, ROLE_BALL, ROLE_CONE, ROLE_SHELL = 0, 1, 2, 3  # the C's cf_role values
Vector = Sequence[float] | np.ndarray
_TOL = 1e-12  # recognition tolerance on the affine data and the shell's samples


@dataclass(frozen=True)
class ClosedFormRole:
    """How one row takes part in the closed form: radius (ball, shell), unit axis and tan (cone)."""

    role: int
    radius: float = 0.0
    axis: np.ndarray | None = None
    tan: float = 0.0


@dataclass(frozen=True)
class NodeForm:
    """The closed form at one node: the smallest active ball radius R (∞ without one), the largest
    shell radius R_min (−∞ without one) and the active cone (axis, tan) if any."""

    R: float
    R_min: float
    axis: tuple[float, ...] | None
    tan: float


def _orthonormal_columns(N: np.ndarray) -> bool:
    return N.shape[1] > 0 and np.allclose(N.T @ N, np.eye(N.shape[1]), rtol=0, atol=_TOL)


def soc_role(G: np.ndarray, g: np.ndarray) -> ClosedFormRole:
    """Ball ``‖u‖ ≤ R``, circular cone ``‖N u‖ ≤ aᵀu`` about ê = a/‖a‖, or neither (module doc)."""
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


def shell_role(fn: ca.Function, nu: int) -> ClosedFormRole:
    """A shell ``R_min − ‖u‖ ≤ 0``, recognized from ``fn: u ↦ (s, ∂s/∂u)`` at fixed pseudo-random points.

    The points are spread over two decades of ‖u‖ so that a function equal to the shell only
    near one radius is not taken for it."""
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


def closed_form_applies(roles: Sequence[ClosedFormRole], nodes: np.ndarray) -> bool:
    """Every row recognized, at most one cone, and at every node each shell inside each ball.

    ``nodes`` is (n_rows, K), nonzero where row i applies at node k. The shell must lie strictly
    inside the ball: otherwise the shell step would leave the ball and the set may be empty."""
    if not roles or any(r.role == ROLE_NONE for r in roles):
        return False
    if sum(r.role == ROLE_CONE for r in roles) > 1:
        return False
    for k in range(nodes.shape[1]):
        balls = [r.radius for r, on in zip(roles, nodes[:, k], strict=True) if on and r.role == ROLE_BALL]
        shells = [r.radius for r, on in zip(roles, nodes[:, k], strict=True) if on and r.role == ROLE_SHELL]
        if balls and shells and max(shells) >= min(balls):
            return False
    return True


def node_form(roles: Sequence[ClosedFormRole], active: Sequence[bool] | np.ndarray) -> NodeForm:
    """The closed form of the rows active at one node, reduced as the C reduces them
    (``project_convex_and_shell``: R the smallest ball, R_min the largest shell, the last cone)."""
    R, R_min, axis, tan = math.inf, -math.inf, None, 0.0
    for r, on in zip(roles, active, strict=True):
        if not on:
            continue
        if r.role == ROLE_BALL and r.radius < R:
            R = r.radius
        if r.role == ROLE_CONE and r.axis is not None:
            axis, tan = tuple(float(a) for a in r.axis), r.tan
        if r.role == ROLE_SHELL and r.radius > R_min:
            R_min = r.radius
    return NodeForm(R, R_min, axis, tan)


# -- the exact projection, operation by operation as templates/projection.c -------------------
# Python floats are IEEE doubles and the C is compiled without fused multiply-add
# (-std=c99 turns contraction off), so every sum below is accumulated left to right from 0.0
# exactly as the C's ``dot``; numpy's BLAS would reorder it.


def _dot(a: Vector, b: Vector) -> float:
    s = 0.0
    for x, y in zip(a, b, strict=True):
        s += x * y
    return s


def cone_project(axis: Vector, tau: float, p: list[float]) -> list[float]:
    """Projection onto the circular cone ``{u : ‖u − (aᵀu) a‖ ≤ τ aᵀu}`` (unit axis a).

    With t = aᵀp and w = p − t a, r = ‖w‖: p itself if r ≤ τ t (inside); 0 if τ r ≤ −t (p in the
    polar cone); otherwise onto the boundary ray through w, c (a + τ w/r) with
    c = (t + τ r)/(1 + τ²), the foot of the perpendicular from p onto that ray."""
    t = _dot(axis, p)
    w = [pj - t * aj for pj, aj in zip(p, axis, strict=True)]
    r = math.sqrt(_dot(w, w))
    if r <= tau * t:
        return p
    if tau * r <= -t:
        return [0.0] * len(p)
    c = (t + tau * r) / (1.0 + tau * tau)
    return [c * (aj + tau * wj / r) for aj, wj in zip(axis, w, strict=True)]


def polar_cone_point(axis: Vector, tau: float, R_min: float, v: list[float]) -> list[float]:
    """The documented answer for v in the polar cone of the cone when a shell is active.

    There P_K(v) = 0, where ∇‖u‖ is undefined and the linearized shell of the general sequence
    does not exist. The exact (non-convex) projection onto cone ∩ shell is then R_min along the
    boundary ray nearest to v: the ray of v's azimuth, (a + τ w/‖w‖)/√(1 + τ²), or the axis
    itself when v has no azimuth (w = 0). The C returns the same point."""
    t = _dot(axis, v)
    w = [vj - t * aj for vj, aj in zip(v, axis, strict=True)]
    r = math.sqrt(_dot(w, w))
    if r > 0.0:
        return [R_min * ((aj + tau * wj / r) / math.sqrt(1.0 + tau * tau)) for aj, wj in zip(axis, w, strict=True)]
    return [R_min * aj for aj in axis]


def project_closed_form(form: NodeForm, v: Vector) -> np.ndarray:
    """The exact projection of v onto cone ∩ ball ∩ shell (any of them may be absent).

    Convex step p = P_B(P_K(v)): exact for a ball centred on the cone's vertex (the radial
    scaling of a point of a cone stays in it, and P_K's residual v − P_K v is orthogonal to the
    ray of P_K v). Shell step u = R_min p/‖p‖ when R_min − ‖p‖ > FEASIBLE_TOL: the exact
    projection onto cone ∩ ball ∩ {pᵀu ≥ R_min ‖p‖}, the shell linearized at p, since
    v − u = (v − P_K v) + (1 − R_min/‖p‖) p lies in that set's normal cone at u. That is the
    answer of the general sequence (convex QP, then the QP with s linearized at its point),
    which stops there with residual 0. With v in the polar cone see :func:`polar_cone_point`;
    without a cone and v = 0 the shell has no nearest point and v is returned (as the C does)."""
    u = [float(x) for x in v]
    if form.axis is not None:
        u = cone_project(form.axis, form.tan, u)
    n = math.sqrt(_dot(u, u))
    if n == 0.0 and form.R_min > 0.0 and form.axis is not None:
        return np.array(polar_cone_point(form.axis, form.tan, form.R_min, [float(x) for x in v]))
    if n > form.R:
        u = [x * (form.R / n) for x in u]
        n = math.sqrt(_dot(u, u))
    if form.R_min - n > FEASIBLE_TOL and n > 0.0:
        u = [x * (form.R_min / n) for x in u]
    return np.array(u)
