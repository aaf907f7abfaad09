"""Closed-form structure of the input-only constraints, and the exact projection it allows.

The deployed projection (:mod:`.projection`) and its C export (``gps_casadi/export``,
``templates/projection.c``) share this module: it decides which rows are

- a *ball* ``‖u_S‖ ≤ R`` — an SOC row ``[b; a] = G u + g`` with ``b = R`` constant and ``a = N u``,
  ``NᵀN = P_S``;
- a *circular cone* with its vertex at 0 — ``‖N u‖ ≤ aᵀu`` with ``NᵀN = P_S + c êêᵀ``,
  ``ê = a/‖a‖``: with ``t = êᵀu`` and ``w = u_S − t ê``, ``‖N u‖² = ‖w‖² + (1 + c) t²``, so the
  row is ``‖w‖ ≤ τ t`` with ``τ = √(‖a‖² − 1 − c)``;
- a *shell* ``R_min − ‖u_S‖ ≤ 0`` — a non-convex row whose CasADi function has
  ``s(u) + ‖u_S‖`` constant and ``∂s/∂u = −u_S/‖u_S‖`` at 16 fixed pseudo-random points;
- a *box* — a linear row ``a u_j + g ≤ 0`` with a single nonzero coefficient a (any sign and
  scale): ``u_j ≤ −g/a`` for a > 0, ``u_j ≥ −g/a`` for a < 0. The box rows active at a node give
  ``lo_j ≤ u_j ≤ hi_j`` per component (the largest lower and the smallest upper bound, ±∞ where
  there is none); the bound is −g/a in one correctly rounded division, exact for a = ±1;

where S, the *support*, is the set of components a row mentions (the nonzero columns of G; the
components where ∂s/∂u is nonzero) and P_S the diagonal 0/1 projector onto them, u_S = P_S u.
The rocket's ``thrust_max``, ``gimbal`` and ``thrust_min`` are a ball, a cone and a shell on all
three components of its thrust; the rover's ``acc_bound`` and ``turn_bound`` are boxes.

The closed form applies when every row is one of these, at most one of them a cone, the balls,
cones and shells all on one support S, and at every node each shell inside each ball, lo ≤ hi,
and no component of S boxed while a row on S is active. The set at node k is then a product,

    𝒰_k = {u : lo ≤ u_J ≤ hi} ∩ {u : u_S ∈ C_k}      (J, the boxed components, disjoint from S)

with C_k = cone ∩ ball ∩ shell in the coordinates of S, and ``‖u − v‖² = ‖u_J − v_J‖² +
‖u_S − v_S‖² + ‖u_F − v_F‖²`` (F the free components) separates over it: a minimizer over a
product set is the product of the minimizers, for the non-convex shell as for the rest. So
``P_𝒰(v)`` is the clip ``min(max(v_j, lo_j), hi_j)`` on J (exact: the projection onto an
interval), the closed form of :func:`project_closed_form` on S, and v_F itself. Boxes alone are
the clip alone. A box on a component of S is not separable (the nearest point of a ball cut by
``u_j ≤ c`` is not the ball's projection clipped, nor the clip scaled onto the ball): the general
path takes it, as it takes everything else.

:func:`project_closed_form` computes the projection with the same floating-point operations, in
the same order, as the C (so the two agree bitwise on IEEE doubles without fused multiply-add).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

FEASIBLE_TOL = 1e-9  # residual below which an input is left as it is (also the shell step's threshold)

ROLE_NONE, ROLE_BALL, ROLE_CONE, ROLE_SHELL, ROLE_BOX = 0, 1, 2, 3, 4  # the C's cf_role values
Vector = Sequence[float] | np.ndarray
_TOL = 1e-12  # recognition tolerance on the affine data and the shell's samples


@dataclass(frozen=True)
class ClosedFormRole:
    """How one row takes part in the closed form: radius (ball, shell), unit axis and tan (cone),
    the per-component bounds lo, hi (box, ±∞ where a component is not bounded) and the support
    (the components the row acts on)."""

    role: int
    radius: float = 0.0
    axis: np.ndarray | None = None
    tan: float = 0.0
    support: tuple[int, ...] = ()
    lo: np.ndarray | None = None
    hi: np.ndarray | None = None


@dataclass(frozen=True)
class NodeForm:
    """The closed form at one node: the smallest active ball radius R (∞ without one), the largest
    shell radius R_min (−∞ without one) and the active cone (axis in the coordinates of the support,
    tan) if any; with box rows the per-component bounds lo, hi of the active ones (() without box
    rows), and the support S of the ball, cone and shell rows (() without them)."""

    R: float
    R_min: float
    axis: tuple[float, ...] | None
    tan: float
    lo: tuple[float, ...] = ()
    hi: tuple[float, ...] = ()
    support: tuple[int, ...] = ()


def _support(G: np.ndarray) -> tuple[int, ...]:
    """The components an affine row mentions: the nonzero columns of G."""
    return tuple(int(j) for j in np.flatnonzero(np.any(G != 0, axis=0)))


def _projector(nu: int, S: tuple[int, ...]) -> np.ndarray:
    """P_S, the diagonal 0/1 projector onto the components S (the identity when S is all of them)."""
    return np.diag(np.isin(np.arange(nu), S).astype(float))


def soc_role(G: np.ndarray, g: np.ndarray) -> ClosedFormRole:
    """Ball ``‖u_S‖ ≤ R``, circular cone ``‖N u‖ ≤ aᵀu`` about ê = a/‖a‖, or neither (module doc)."""
    a0, N = G[0], G[1:]
    S = _support(G)
    P = _projector(len(a0), S)
    if (
        not np.any(a0)
        and g[0] > 0
        and not np.any(g[1:])
        and N.shape[1] > 0
        and S
        and np.allclose(N.T @ N, P, rtol=0, atol=_TOL)
    ):
        return ClosedFormRole(ROLE_BALL, radius=float(g[0]), support=S)
    if np.any(g) or not np.any(a0):
        return ClosedFormRole(ROLE_NONE)
    e = a0 / np.linalg.norm(a0)
    M = N.T @ N - P
    c = float(e @ M @ e)
    if not np.allclose(M, c * np.outer(e, e), rtol=0, atol=_TOL):
        return ClosedFormRole(ROLE_NONE)
    tan2 = float(a0 @ a0) - 1.0 - c  # ‖N u‖² = ‖w‖² + (1 + c) t² ≤ ‖a‖² t²  ⇔  ‖w‖ ≤ √(‖a‖² − 1 − c) t
    if not tan2 > 0:
        return ClosedFormRole(ROLE_NONE)
    return ClosedFormRole(ROLE_CONE, axis=e, tan=float(np.sqrt(tan2)), support=S)


def shell_role(fn: ca.Function, nu: int) -> ClosedFormRole:
    """A shell ``R_min − ‖u_S‖ ≤ 0``, recognized from ``fn: u ↦ (s, ∂s/∂u)`` at fixed pseudo-random points.

    The points are spread over two decades of ‖u‖ so that a function equal to the shell only
    near one radius is not taken for it; S is where ∂s/∂u is nonzero at any of them."""
    if fn.size1_out(0) != 1:
        return ClosedFormRole(ROLE_NONE)
    rng = np.random.default_rng(12345)
    pts = rng.standard_normal((16, nu)) * np.logspace(-1, 1, 16)[:, None]
    evals = [tuple(np.asarray(a, float).ravel() for a in fn(u)) for u in pts]
    S = tuple(j for j in range(nu) if any(J[j] != 0 for _s, J in evals))
    mask = np.isin(np.arange(nu), S)
    consts = []
    for u, (s, J) in zip(pts, evals, strict=True):
        u_S = np.where(mask, u, 0.0)
        n = np.linalg.norm(u_S)
        if not n > 0 or not np.allclose(J, -u_S / n, rtol=0, atol=_TOL):
            return ClosedFormRole(ROLE_NONE)
        consts.append(s[0] + n)
    R = float(np.mean(consts))
    if R <= 0 or np.ptp(consts) > _TOL * (1 + abs(R)):
        return ClosedFormRole(ROLE_NONE)
    return ClosedFormRole(ROLE_SHELL, radius=R, support=S)


def box_role(G: np.ndarray, g: np.ndarray) -> ClosedFormRole:
    """Box rows ``a u_j + g ≤ 0``, one nonzero coefficient each, as bounds lo ≤ u ≤ hi (module doc).

    A row with another coefficient nonzero, however small, is not a box: treating it as one
    would not be exact. The rows of one constraint on one component combine (max, min)."""
    nu = G.shape[1]
    lo, hi = np.full(nu, -np.inf), np.full(nu, np.inf)
    if G.shape[0] == 0:
        return ClosedFormRole(ROLE_NONE)
    for row, gi in zip(G, g, strict=True):
        nz = np.flatnonzero(row)
        if len(nz) != 1 or not (np.isfinite(row[nz[0]]) and np.isfinite(gi)):
            return ClosedFormRole(ROLE_NONE)
        j, a = int(nz[0]), float(row[nz[0]])
        b = -float(gi) / a
        if a > 0:
            hi[j] = min(hi[j], b)
        else:
            lo[j] = max(lo[j], b)
    S = tuple(j for j in range(nu) if lo[j] > -np.inf or hi[j] < np.inf)
    return ClosedFormRole(ROLE_BOX, support=S, lo=lo, hi=hi)


def _node_applies(roles: Sequence[ClosedFormRole], active: np.ndarray, S: frozenset[int]) -> bool:
    """At one node: each shell inside each ball, lo ≤ hi, and no box on S while a row on S is active."""
    on = [r for r, a in zip(roles, active, strict=True) if a]
    balls = [r.radius for r in on if r.role == ROLE_BALL]
    shells = [r.radius for r in on if r.role == ROLE_SHELL]
    if balls and shells and max(shells) >= min(balls):
        return False
    boxes = [(r.lo, r.hi, r.support) for r in on if r.role == ROLE_BOX and r.lo is not None and r.hi is not None]
    if not boxes:
        return True
    lo = np.max([b[0] for b in boxes], axis=0)
    hi = np.min([b[1] for b in boxes], axis=0)
    if np.any(lo > hi):  # an empty box: no projection exists, the general path keeps the best it has
        return False
    boxed = {j for b in boxes for j in b[2]}
    return not (boxed & S and any(r.role != ROLE_BOX for r in on))


def closed_form_applies(roles: Sequence[ClosedFormRole], nodes: np.ndarray) -> bool:
    """Every row recognized, at most one cone, the non-box rows on one support S, and at every node
    each shell inside each ball, every box non-empty and no box on S while a row on S is active.

    ``nodes`` is (n_rows, K), nonzero where row i applies at node k. The shell must lie strictly
    inside the ball: otherwise the shell step would leave the ball and the set may be empty."""
    if not roles or any(r.role == ROLE_NONE for r in roles):
        return False
    if sum(r.role == ROLE_CONE for r in roles) > 1:
        return False
    supports = {r.support for r in roles if r.role != ROLE_BOX}
    if len(supports) > 1:
        return False
    S = frozenset(next(iter(supports), ()))
    return all(_node_applies(roles, nodes[:, k], S) for k in range(nodes.shape[1]))


def node_form(roles: Sequence[ClosedFormRole], active: Sequence[bool] | np.ndarray) -> NodeForm:
    """The closed form of the rows active at one node, reduced as the C reduces them
    (``project_norm_forms``: R the smallest ball, R_min the largest shell, the last cone; the
    bounds of the box rows, which the export tabulates per node, by max and min, both exact)."""
    R, R_min, axis, tan = math.inf, -math.inf, None, 0.0
    S = next((r.support for r in roles if r.role in (ROLE_BALL, ROLE_CONE, ROLE_SHELL)), ())
    nu = next((len(r.lo) for r in roles if r.role == ROLE_BOX and r.lo is not None), 0)
    lo_b, hi_b = np.full(nu, -np.inf), np.full(nu, np.inf)  # empty without box rows
    for r, on in zip(roles, active, strict=True):
        if not on:
            continue
        if r.role == ROLE_BALL and r.radius < R:
            R = r.radius
        if r.role == ROLE_CONE and r.axis is not None:
            axis, tan = tuple(float(r.axis[j]) for j in S), r.tan
        if r.role == ROLE_SHELL and r.radius > R_min:
            R_min = r.radius
        if r.role == ROLE_BOX and r.lo is not None and r.hi is not None:
            lo_b, hi_b = np.maximum(lo_b, r.lo), np.minimum(hi_b, r.hi)
    return NodeForm(R, R_min, axis, tan, tuple(float(x) for x in lo_b), tuple(float(x) for x in hi_b), S)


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


def _project_norm_forms(form: NodeForm, v: list[float]) -> list[float]:
    """The exact projection of v (in the coordinates of the support S) onto cone ∩ ball ∩ shell
    (any of them may be absent).

    Convex step p = P_B(P_K(v)): exact for a ball centred on the cone's vertex (the radial
    scaling of a point of a cone stays in it, and P_K's residual v − P_K v is orthogonal to the
    ray of P_K v). Shell step u = R_min p/‖p‖ when R_min − ‖p‖ > FEASIBLE_TOL: the exact
    projection onto cone ∩ ball ∩ {pᵀu ≥ R_min ‖p‖}, the shell linearized at p, since
    v − u = (v − P_K v) + (1 − R_min/‖p‖) p lies in that set's normal cone at u. That is the
    answer of the general sequence (convex QP, then the QP with s linearized at its point),
    which stops there with residual 0. With v in the polar cone see :func:`polar_cone_point`;
    without a cone and v = 0 the shell has no nearest point and v is returned (as the C does)."""
    u = v
    if form.axis is not None:
        u = cone_project(form.axis, form.tan, u)
    n = math.sqrt(_dot(u, u))
    if n == 0.0 and form.R_min > 0.0 and form.axis is not None:
        return polar_cone_point(form.axis, form.tan, form.R_min, v)
    if n > form.R:
        u = [x * (form.R / n) for x in u]
        n = math.sqrt(_dot(u, u))
    if form.R_min - n > FEASIBLE_TOL and n > 0.0:
        u = [x * (form.R_min / n) for x in u]
    return u


def project_closed_form(form: NodeForm, v: Vector) -> np.ndarray:
    """The exact projection of v onto the node's set (module doc): the boxed components clipped
    to [lo, hi], then the support S gathered, projected by :func:`_project_norm_forms` and put
    back; the other components as they are.

    The clip is ``lo`` if u_j < lo, else ``hi`` if u_j > hi, else u_j (a NaN stays NaN, as in the
    C), over every component (±∞ bounds leave it as it is). S is gathered after the clip: at a
    node where no row on S is active a box may bound a component of S, and the S step is then
    the identity on the clipped values."""
    u = [float(x) for x in v]
    for j, (lo, hi) in enumerate(zip(form.lo, form.hi, strict=True)):
        if u[j] < lo:
            u[j] = lo
        elif u[j] > hi:
            u[j] = hi
    if form.support:
        w = _project_norm_forms(form, [u[j] for j in form.support])
        for j, x in zip(form.support, w, strict=True):
            u[j] = x
    return np.array(u)
