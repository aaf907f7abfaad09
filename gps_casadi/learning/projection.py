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
true constraint. Inputs already feasible (worst violation ≤ FEASIBLE_TOL) are returned unchanged,
bit for bit. The others are projected by one of two paths, the same two as the C export:

- **closed form** (:mod:`.projection_forms`), when every row is a ball, a cone with its vertex at
  0 or a minimum-norm shell (the rocket), or a bound on one input component (a box: the
  rover), the boxes on other components than the rest: exact, in the C's floating-point
  operations;
- **general**: the sequence of ``project_one`` — a small SOCP in Clarabel over the convex rows,
  and, only if that point violates a non-convex row, again with the non-convex rows linearized
  there — each answer polished by Newton on the KKT system of its active rows (:func:`polish`).
  An interior-point method stops on the objective gap: for ½‖u − v‖² a gap ε leaves u about √ε
  from the optimum along a curved active row (1.2e-5 on the rocket's thrust ball at ε = 1e-10),
  and the polish brings it to round-off.

The degenerate case: v in the polar cone of a cone (the rocket's thrust pointing away from the
gimbal cone), where the convex projection is 0 and ∇‖u‖ is undefined. The closed form returns
R_min along the cone's boundary ray nearest to v (:func:`.projection_forms.polar_cone_point`),
the rule of the C. The general path linearizes where Clarabel's point happens to be (near 0),
so its answer there depends on the direction from which the iterates approach 0, in C as here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import clarabel
import numpy as np
import scipy.sparse as sp

from ..scp.solver import GOOD_STATUS, clarabel_settings
from ..spec.model import Model, resolve_where
from .projection_forms import (
    FEASIBLE_TOL,
    ClosedFormRole,
    NodeForm,
    box_role,
    closed_form_applies,
    node_form,
    project_closed_form,
    shell_role,
    soc_role,
)

__all__ = ["FEASIBLE_TOL", "ConeQP", "InputProjection", "clarabel_projection", "polish"]

# the polish (the same constants as templates/projection.c's polish)
_ACTIVE_TOL = 1e-7  # slack, relative to 1 + |h|, below which a row is taken as active
_APEX_TOL = 1e-6  # ‖s₁‖ below which an active cone is at its apex, where it is not smooth
_POLISH_STEPS = 8
_POLISH_MAX_MOVE = 1e-4  # a polish that moves u farther found another KKT point: rejected
_POLISH_FEAS = 1e-12


@dataclass
class _Rows:
    """One input-only constraint: affine data (linear, soc) or s(u) and its Jacobian (nonconvex)."""

    name: str
    kind: str
    nodes: frozenset[int]
    G_u: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    g_0: np.ndarray = field(default_factory=lambda: np.zeros(0))
    fn: ca.Function | None = None  # nonconvex: u -> (s(u), ∂s/∂u)
    _mapped: dict[int, ca.Function] = field(default_factory=dict, repr=False)

    def function(self) -> ca.Function:
        """u -> (s(u), ∂s/∂u) of a non-convex row."""
        if self.fn is None:
            raise TypeError(f"constraint {self.name!r} is {self.kind}, not nonconvex")
        return self.fn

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
        n = len(V)
        if n not in self._mapped:  # building the map costs more than evaluating it: once per size
            self._mapped[n] = self.fn.map(n)
        return np.asarray(self._mapped[n](V.T)[0]).reshape(-1, n)


@dataclass(frozen=True)
class ConeQP:
    """min ½‖u − v‖² s.t. A u + s = b, s ∈ R₊^n_lin × Q^d₁ × … × Q^dₘ (Clarabel's form; the C's
    ``G u + s = h``): the first n_lin rows linear, then one block of rows per second-order cone."""

    A: np.ndarray
    b: np.ndarray
    n_lin: int
    soc_dims: tuple[int, ...]

    def soc_blocks(self) -> list[tuple[int, int]]:
        """(first row, dimension) of every cone."""
        out, o = [], self.n_lin
        for d in self.soc_dims:
            out.append((o, d))
            o += d
        return out


def clarabel_projection(qp: ConeQP, v: np.ndarray, settings: clarabel.DefaultSettings) -> np.ndarray | None:
    """Clarabel's solution of ``qp`` for v, or None when it reports no solution (an empty set)."""
    cones = ([clarabel.NonnegativeConeT(qp.n_lin)] if qp.n_lin else []) + [
        clarabel.SecondOrderConeT(d) for d in qp.soc_dims
    ]
    nu = len(v)
    sol = clarabel.DefaultSolver(
        sp.identity(nu, format="csc"), -np.asarray(v, float), sp.csc_matrix(qp.A), qp.b, cones, settings
    ).solve()
    if str(sol.status) not in GOOD_STATUS:
        return None
    return np.asarray(sol.x, float)


def _active_set(qp: ConeQP, u: np.ndarray) -> list[int] | None:
    """Rows active at u: a linear row by its index i, cone j as −1 − j; None if a cone is at its apex."""
    s = qp.b - qp.A @ u
    act = [i for i in range(qp.n_lin) if s[i] <= _ACTIVE_TOL * (1.0 + abs(qp.b[i]))]
    for j, (o, d) in enumerate(qp.soc_blocks()):
        n1 = float(np.linalg.norm(s[o + 1 : o + d]))
        if s[o] - n1 > _ACTIVE_TOL * (1.0 + s[o]):
            continue
        if n1 <= _APEX_TOL * (1.0 + s[o]):
            return None
        act.append(-1 - j)
    return act


def _active_terms(qp: ConeQP, act: list[int], w: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]] | None:
    """c_l(w), ∇c_l(w) and ∇²c_l(w) of the active rows as equalities c_l = 0 (None off a cone's domain).

    Linear row i: c = A_i w − b_i. Cone with s = b − A w = (s₀, s₁): c = ‖s₁‖ − s₀, so with
    ŝ₁ = s₁/‖s₁‖ and A = (A₀; A₁): ∇c = A₀ − A₁ᵀŝ₁ and ∇²c = A₁ᵀ(I − ŝ₁ŝ₁ᵀ)A₁ / ‖s₁‖."""
    nu = len(w)
    blocks = qp.soc_blocks()
    c, grads, hess = [], [], []
    for a in act:
        if a >= 0:
            c.append(float(qp.A[a] @ w - qp.b[a]))
            grads.append(qp.A[a])
            hess.append(np.zeros((nu, nu)))
            continue
        o, d = blocks[-1 - a]
        A0, A1 = qp.A[o], qp.A[o + 1 : o + d]
        s1 = qp.b[o + 1 : o + d] - A1 @ w
        n1 = float(np.linalg.norm(s1))
        if not n1 > 0.0:
            return None
        e = s1 / n1
        c.append(n1 - float(qp.b[o] - A0 @ w))
        grads.append(A0 - A1.T @ e)
        P = A1.T @ A1 - np.outer(A1.T @ e, A1.T @ e)
        hess.append(P / n1)
    return np.array(c), np.array(grads), hess


def _feasible(qp: ConeQP, w: np.ndarray) -> bool:
    """w satisfies every row of qp to _POLISH_FEAS (relative)."""
    s = qp.b - qp.A @ w
    if np.any(-s[: qp.n_lin] > _POLISH_FEAS * (1.0 + np.abs(qp.b[: qp.n_lin]))):
        return False
    return all(np.linalg.norm(s[o + 1 : o + d]) - s[o] <= _POLISH_FEAS * (1.0 + abs(s[o])) for o, d in qp.soc_blocks())


def polish(qp: ConeQP, v: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Refine an approximate solution u of ``qp`` for v by Newton on the KKT system of its active rows.

    With the rows active at u taken as equalities c(w) = 0, the KKT conditions of
    min ½‖w − v‖² are w − v + ∇cᵀy = 0, c(w) = 0; each Newton step solves

        [I + Σ y_l ∇²c_l   ∇cᵀ] [Δw]   [v − w − ∇cᵀy]
        [∇c                 0 ] [Δy] = [−c          ].

    The result is kept only if it is feasible to 1e-12, its multipliers are ≥ 0 (else the active
    set was wrong) and it moved less than 1e-4 from u; otherwise u is returned unchanged. The
    same rule as the C's polish, so that both general paths end at the same point."""
    act = _active_set(qp, u)
    nu = len(u)
    if not act or len(act) > nu:
        return u
    w, y = np.array(u, float), np.zeros(len(act))
    for _ in range(_POLISH_STEPS):
        terms = _active_terms(qp, act, w)
        if terms is None:
            return u
        c, Jc, hess = terms
        K = np.zeros((nu + len(act), nu + len(act)))
        K[:nu, :nu] = np.eye(nu) + sum(yl * H for yl, H in zip(y, hess, strict=True))
        K[:nu, nu:] = Jc.T
        K[nu:, :nu] = Jc
        r = np.concatenate([v - w - Jc.T @ y, -c])
        try:
            step = np.linalg.solve(K, r)
        except np.linalg.LinAlgError:
            return u
        w, y = w + step[:nu], y + step[nu:]
        if np.max(np.abs(step)) <= 1e-15 * (1.0 + np.max(np.abs(w))) and np.max(np.abs(c)) <= 1e-14:
            break
    if not (np.all(y >= -1e-9) and np.all(np.abs(w - u) <= _POLISH_MAX_MOVE) and _feasible(qp, w)):
        return u
    return w


class InputProjection:
    """Proj onto the input-only constraints of ``model`` at each of the K nodes.

    ``closed_form=False`` forces the general path (Clarabel and polish) even where the closed
    form applies, as ``export-c --general-projection`` does for the C."""

    def __init__(self, model: Model, K: int, closed_form: bool = True):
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
        self.nodes = np.zeros((len(self.rows), K), dtype=np.uint8)  # row i applies at node k
        for i, r in enumerate(self.rows):
            self.nodes[i, sorted(r.nodes)] = 1
        self.roles: list[ClosedFormRole] = [self._role(r) for r in self.rows]
        self.closed_form = closed_form and closed_form_applies(self.roles, self.nodes)
        self.forms: list[NodeForm] = (
            [node_form(self.roles, self.nodes[:, k]) for k in range(K)] if self.closed_form else []
        )  # the closed form of every node (empty where it does not apply)
        # tighter than the subproblem's: the answer is an input applied as it is
        self.settings = clarabel_settings(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
        self.n_projected = 0

    def _role(self, r: _Rows) -> ClosedFormRole:
        if r.kind == "soc":
            return soc_role(np.atleast_2d(r.G_u), np.atleast_1d(r.g_0))
        if r.kind == "nonconvex" and r.fn is not None:
            return shell_role(r.fn, self.nu)
        return box_role(np.atleast_2d(r.G_u), np.atleast_1d(r.g_0))  # a linear row: a box or nothing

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
        """Project every row of V (n, nu), the raw outputs at node k; feasible rows are copied as they are."""
        V = np.atleast_2d(np.asarray(V, float))
        out = V.copy()
        for i in np.flatnonzero(self.residual(k, V) > FEASIBLE_TOL):
            out[i] = self.project_one(k, V[i])
        return out

    def project_one(self, k: int, v: np.ndarray, max_linearizations: int = 3) -> np.ndarray:
        """min ½‖u − v‖² over the node's input-only constraints (v infeasible).

        Closed form where it applies. Otherwise first over the convex rows: if that point also
        satisfies the non-convex ones it is the exact projection (the feasible set lies inside
        the convex one). Otherwise the non-convex rows are linearized at the current point and
        the projection repeated, a few times at most; for concave s each of these points
        satisfies s ≤ 0.
        """
        self.n_projected += 1
        if self.closed_form:
            return project_closed_form(self.forms[k], v)
        u = self._solve(k, v, None)
        for _ in range(max_linearizations):
            if not any(r.kind == "nonconvex" and k in r.nodes for r in self.rows):
                break
            if self._nonconvex_residual(k, u) <= FEASIBLE_TOL:
                break
            u = self._solve(k, v, u)
        return u

    def _nonconvex_residual(self, k: int, u: np.ndarray) -> float:
        vals = [float(np.max(r.s_and_jacobian(u)[0])) for r in self.rows if r.kind == "nonconvex" and k in r.nodes]
        return max(vals, default=-np.inf)

    def qp(self, k: int, lin_at: np.ndarray | None) -> ConeQP | None:
        """The QP of node k: its convex rows, and its non-convex rows linearized at ``lin_at`` when
        given and where their Jacobian is finite there (None without any row)."""
        nu = self.nu
        A_lin, b_lin, socs = [], [], []
        for r in self.rows:
            if k not in r.nodes:
                continue
            if r.kind == "linear":  # s = −g_0 − G_u u ≥ 0
                A_lin.append(np.atleast_2d(r.G_u))
                b_lin.append(np.atleast_1d(-r.g_0))
            elif r.kind == "soc":  # s = g_0 + G_u u ∈ SOC
                socs.append((-np.atleast_2d(r.G_u), np.atleast_1d(r.g_0)))
            elif lin_at is not None:  # s(ū) + J (u − ū) ≤ 0  ⇒  s = J ū − s(ū) − J u ≥ 0
                s_v, J = r.s_and_jacobian(lin_at)
                J = J.reshape(-1, nu)
                if np.all(np.isfinite(J)):  # undefined at ū (e.g. ‖T‖ at T = 0): convex rows only
                    A_lin.append(J)
                    b_lin.append(J @ lin_at - s_v.ravel())
        if not A_lin and not socs:
            return None
        A = np.vstack(A_lin + [a for a, _ in socs])
        b = np.concatenate(b_lin + [b for _, b in socs])
        return ConeQP(A, b, sum(a.shape[0] for a in A_lin), tuple(a.shape[0] for a, _ in socs))

    def _solve(self, k: int, v: np.ndarray, lin_at: np.ndarray | None) -> np.ndarray:
        """The projection of v onto the convex rows (and the non-convex ones linearized at lin_at), polished."""
        qp = self.qp(k, lin_at)
        if qp is None:
            return np.array(v, float)
        u = clarabel_projection(qp, v, self.settings)
        if u is None:
            return np.array(v if lin_at is None else lin_at, float)  # empty set: keep the best we have
        return polish(qp, np.asarray(v, float), u)
