"""Cost terms of a problem, each verified convex like a constraint, with its data extracted once.

The cost of a trajectory is

    J = Σ_terminal φ_i(x_{K-1}, t_f) + Σ_k=0..K-2 Δt · Σ_running ℓ_j(x_k, u_k)

Running terms are integrated by the rectangle rule on the nodes where the zero-order-hold input
acts: u_k holds on [t_k, t_{k+1}), k = 0..K-2, so u_{K-1} (which drives nothing) carries no cost.
Δt = t_f / (K − 1).

**Free final time.** Δt is then a variable, and the running part Δt · R(z), with
R(z) = Σ_k Σ_j ℓ_j(x_k, u_k) over z = (X, U), is a product of a variable and a convex function:
not convex. Each PTR subproblem linearizes the product about its reference (z̄, t̄_f),
Δt̄ = t̄_f / (K − 1):

    Δt · R(z)  ≈  Δt̄ · R(z) + R(z̄) · (Δt − Δt̄)

- convex in (z, t_f): R convex scaled by Δt̄ > 0 (t_f ≥ t_f.min > 0), plus a term affine in t_f;
- exact at the reference, with the same gradient there (∂/∂z: Δt̄ ∇R(z̄); ∂/∂t_f: R(z̄) / (K − 1)),
  so a fixed point of PTR (z = z̄, t_f = t̄_f, ν = 0, the trust region inactive) satisfies the
  KKT conditions of the true discretized problem min J_T + Δt R(z);
- re-weighted every iteration (gps_casadi.scp.subproblem, layout.RunningCost): the quadratic
  terms' entries of Clarabel's P scale by Δt̄ (so P is sent again when t̄_f changes, and only
  then), the norms' epigraph prices and the affine terms' q by Δt̄, and q on t_f gets
  R(z̄) / (K − 1). A running constant c counts as Σ_k Δt c = c t_f (``running: 1`` is minimum
  time). With a fixed final time none of this exists: Δt is a constant, the data are as before.

The true cost at an iterate, J = J_T(x_{K-1}, t_f) + (t_f / (K − 1)) R(z), is what
``Problem.cost(X, U, t_f)`` returns and PTR logs; ``Problem.linearized_cost`` is what the
subproblem minimizes (they agree at the reference). The alternative of freezing Δt at the guess
(the earlier design) solved a different problem: its optimum trades effort against time at the
wrong rate (decision record 0021 in docs/decisions/).

Each term has a ``kind`` and a scalar ``weight`` w ≥ 0 (any sign for affine):

- ``affine``:    w · (gᵀ v + c)                            gradient constant in v
- ``quadratic``: w · (½ vᵀ H v + gᵀ v + c), H ⪰ 0          a scalar with a constant PSD Hessian,
                 or w · ‖L v + l‖² for a vector L v + l affine in v
- ``norm2``, ``norm1``, ``norm_inf``: w · ‖L v + l‖_p     for a vector affine in v

where v = [x; u; t_f] (t_f is a variable only with a free final time; fixed, it is a constant).
A string term is classified by its derivatives: affine when its Jacobian is constant,
quadratic when its Hessian is constant and positive semidefinite. Anything else is refused with
the variable its Hessian (or the norm's Jacobian) depends on.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..errors import SpecIssue
from ..util.yamlio import Located
from .expr import ExprError, parse_expression

COST_KINDS = ("affine", "quadratic", "norm2", "norm1", "norm_inf")
TERM_KEYS = ("kind", "expr", "weight")
NORM_ORDER = {"norm2": 2, "norm1": 1, "norm_inf": np.inf}
PSD_TOL = 1e-10


@dataclass(frozen=True)
class CostTerm:
    """One verified cost term over v = [x; u; t_f] (length nx + nu + 1).

    affine / quadratic: value = w (½ vᵀ H v + gᵀ v + c) (H = 0 for affine);
    norms:              value = w ‖L v + l‖_p.
    """

    label: str  # "cost.running[1]" (for messages)
    stage: str  # "terminal" | "running"
    kind: str  # one of COST_KINDS
    weight: float
    H: np.ndarray | None = None  # (n, n) symmetric PSD (quadratic)
    g: np.ndarray | None = None  # (n,)
    c: float = 0.0
    L: np.ndarray | None = None  # (m, n) (norms)
    l: np.ndarray | None = None  # (m,)  # noqa: E741 - the l of ‖L v + l‖, as in the docs

    def norm_data(self) -> tuple[np.ndarray, np.ndarray]:
        """``(L, l)`` of a norm term ``‖L v + l‖_p``."""
        if self.L is None or self.l is None:
            raise AssertionError(f"internal: {self.label} ({self.kind}) has no norm data L, l")
        return self.L, self.l

    def gradient(self) -> np.ndarray:
        """``g`` of an affine or quadratic term ``½ vᵀ H v + gᵀ v + c``."""
        if self.g is None:
            raise AssertionError(f"internal: {self.label} ({self.kind}) has no gradient g")
        return self.g

    def hessian(self) -> np.ndarray:
        """``H`` of a quadratic term ``½ vᵀ H v + gᵀ v + c``."""
        if self.H is None:
            raise AssertionError(f"internal: {self.label} ({self.kind}) has no Hessian H")
        return self.H

    def value(self, v: np.ndarray) -> np.ndarray:
        """The term at the rows of ``v`` ((..., n) → (...)), weight included."""
        if self.kind in NORM_ORDER:
            L, l = self.norm_data()  # noqa: E741 - the l of ‖L v + l‖
            r = v @ L.T + l
            return self.weight * np.linalg.norm(r, ord=NORM_ORDER[self.kind], axis=-1)
        quad = 0.5 * np.einsum("...i,ij,...j->...", v, self.H, v) if self.H is not None else 0.0
        return self.weight * (quad + v @ self.gradient() + self.c)


def _depends(expr: Any, syms: list) -> list[str]:
    return [s.name() for s in syms if ca.depends_on(expr, s)]


def _const(expr: Any, v: Any, n: int) -> np.ndarray:
    """A v-independent expression evaluated (at v = 0)."""
    return np.array(ca.Function("k", [v], [expr])(np.zeros(n)))


def classify(
    expr: Any, kind: str | None, weight: float, v: Any, label: str, stage: str
) -> tuple[CostTerm | None, str | None]:
    """A :class:`CostTerm` for ``expr`` over ``v``, or the reason it is refused (not convex)."""
    n = int(v.shape[0])
    syms = [v[i] for i in range(n)]
    if kind in NORM_ORDER or (kind == "quadratic" and expr.shape[0] > 1):
        if expr.shape[1] != 1:
            return None, f"must be a column vector, got shape {expr.shape[0]}x{expr.shape[1]}"
        jac = ca.jacobian(expr, v)
        bad = _depends(jac, syms)
        if bad:
            return None, (f"a {kind} term needs an affine argument, but it depends nonlinearly on {', '.join(bad)}")
        L = _const(jac, v, n)
        lv = _const(expr, v, n).ravel()
        if kind == "quadratic":
            # ‖L v + l‖² = ½ vᵀ (2 LᵀL) v + 2 lᵀL v + lᵀl
            return CostTerm(label, stage, kind, weight, H=2.0 * L.T @ L, g=2.0 * L.T @ lv, c=float(lv @ lv)), None
        return CostTerm(label, stage, kind, weight, L=L, l=lv), None
    if expr.shape != (1, 1):
        return None, (
            f"must be a scalar, got shape {expr.shape[0]}x{expr.shape[1]} (for a vector write "
            f"{{kind: quadratic | norm2 | norm1 | norm_inf, expr: ...}})"
        )
    grad = ca.gradient(expr, v)
    if not _depends(grad, syms):
        # affine (also when declared quadratic: an affine term is a quadratic with H = 0)
        return CostTerm(label, stage, "affine", weight, g=_const(grad, v, n).ravel(), c=_const(expr, v, n).item()), None
    if kind == "affine":
        return None, f"declared affine but depends nonlinearly on {', '.join(_depends(grad, syms))}"
    hess = ca.jacobian(grad, v)
    bad = _depends(hess, syms)
    if bad:
        return None, (
            f"is not convex quadratic: its Hessian depends on {', '.join(bad)} (norms go in "
            f"{{kind: norm2 | norm1 | norm_inf, expr: <affine vector>}})"
        )
    H = _const(hess, v, n)
    H = 0.5 * (H + H.T)
    lam, vec = np.linalg.eigh(H)
    neg = lam < -PSD_TOL * max(1.0, float(np.abs(lam).max()))
    if neg.any():
        # the variables spanned by the directions of negative curvature
        direction = [syms[i].name() for i in np.flatnonzero(np.abs(vec[:, neg]).max(axis=1) > 1e-8)]
        return None, (
            f"is quadratic but not convex: its Hessian has the eigenvalue {lam[0]:.6g} along {', '.join(direction)}"
        )
    g = _const(grad, v, n).ravel()
    c = _const(expr, v, n).item()
    return CostTerm(label, stage, "quadratic", weight, H=H, g=g, c=c), None


def parse_cost(
    data: Any, symbols: dict[str, Any], x: Any, u: Any, t_f: Any, loc: Located, issues: list[SpecIssue]
) -> list[CostTerm]:
    """Every term of the ``cost`` section, verified; issues (with ``file:line``) appended.

    ``terminal`` and ``running`` each take one term or a list of terms; a term is an expression
    string (or number) or a mapping ``{kind, expr, weight}``. ``t_f`` is the final time: an SX
    symbol with a free final time (then the last entry of v), else its value (a constant)."""
    terms: list[CostTerm] = []
    if not isinstance(data, dict):
        issues.append(loc.issue(("cost",), f"expected a mapping with 'terminal' and/or 'running', got {data!r}"))
        return terms
    for key in data:
        if key not in ("terminal", "running"):
            issues.append(loc.issue(("cost", key), f"unknown key {key!r}; allowed keys: terminal, running"))
    if not set(data) & {"terminal", "running"}:
        issues.append(loc.issue(("cost",), "needs 'terminal' and/or 'running'"))
    free_t_f = isinstance(t_f, ca.SX)
    # with a fixed final time v's last entry is a placeholder no expression can reach
    v = ca.vertcat(x, u, t_f if free_t_f else ca.SX.sym("t_f_fixed"))
    syms = {**symbols, "t_f": t_f if free_t_f else float(t_f)}
    for stage in ("terminal", "running"):
        if stage not in data:
            continue
        items = data[stage]
        # a list is a list of terms (a list literal would be a vector, never a scalar cost)
        entries = list(enumerate(items)) if isinstance(items, list) else [(None, items)]
        for i, item in entries:
            path = ("cost", stage) if i is None else ("cost", stage, i)
            label = ".".join(str(p) for p in path[:2]) + (f"[{i}]" if i is not None else "")
            term = _parse_term(
                item, syms, v, (int(x.shape[0]), int(u.shape[0])), free_t_f, stage, path, label, loc, issues
            )
            if term is not None:
                terms.append(term)
    return terms


def _parse_term(
    item: Any,
    syms: dict,
    v: Any,
    sizes: tuple[int, int],
    free_t_f: bool,
    stage: str,
    path: tuple,
    label: str,
    loc: Located,
    issues: list[SpecIssue],
) -> CostTerm | None:
    """One term (a string/number, or a mapping {kind, expr, weight}) over v, verified convex and
    allowed at its stage; ``sizes`` = (nx, nu)."""
    kind, weight, src = None, 1.0, item
    if isinstance(item, dict):
        for k in item:
            if k not in TERM_KEYS:
                issues.append(loc.issue(path + (k,), f"unknown key {k!r}; allowed keys: {', '.join(TERM_KEYS)}"))
        if "expr" not in item:
            issues.append(loc.issue(path, "missing required key 'expr'"))
            return None
        kind, src = item.get("kind"), item["expr"]
        if kind is not None and kind not in COST_KINDS:
            issues.append(loc.issue(path + ("kind",), f"must be one of {', '.join(COST_KINDS)}, got {kind!r}"))
            return None
        w = item.get("weight", 1.0)
        if (
            isinstance(w, bool)
            or not isinstance(w, (int, float))
            or not np.isfinite(w)
            or (kind not in (None, "affine") and w < 0)
        ):
            issues.append(
                loc.issue(
                    path + ("weight",),
                    f"must be a finite number{'' if kind in (None, 'affine') else ' >= 0'}, got {w!r}",
                )
            )
            return None
        weight = float(w)
    try:
        e = parse_expression(src, syms)
    except ExprError as exc:
        issues.append(loc.issue(path, str(exc)))
        return None
    e = ca.SX(e)
    term, reason = classify(e, kind, weight, v, label, stage)
    if term is None:
        issues.append(
            loc.issue(
                path,
                f"cost term {label} {reason}; the convex subproblem takes affine, "
                "convex quadratic and norm-of-affine terms",
            )
        )
        return None
    if term.kind != "affine" and term.weight < 0:  # a negative weight flips a convex term
        issues.append(
            loc.issue(
                path + ("weight",),
                f"cost term {label} is {term.kind}: its weight must be >= 0 "
                f"(a negative one makes it concave), got {term.weight:g}",
            )
        )
        return None
    touched = _touched(term, *sizes)
    if stage == "terminal" and touched["u"]:
        issues.append(
            loc.issue(path, f"a terminal cost may depend on the state (and t_f) only; {label} depends on the input")
        )
        return None
    if stage == "running" and touched["t_f"] and free_t_f:
        issues.append(
            loc.issue(
                path,
                f"a running cost may not depend on the free final time t_f ({label}); put t_f in the terminal cost",
            )
        )
        return None
    if touched["t_f"] and term.kind != "affine" and free_t_f:
        issues.append(
            loc.issue(path, f"the free final time t_f may enter the cost only affinely ({label} is {term.kind})")
        )
        return None
    return term


def _touched(term: CostTerm, nx: int, nu: int) -> dict[str, bool]:
    """Which blocks of v = [x; u; t_f] a term's data touch."""
    cols = np.zeros(nx + nu + 1, dtype=bool)
    for M in (term.H, term.L):
        if M is not None:
            cols |= np.any(M != 0, axis=0)
    if term.g is not None:
        cols |= term.g != 0
    return {"x": bool(cols[:nx].any()), "u": bool(cols[nx : nx + nu].any()), "t_f": bool(cols[-1])}
