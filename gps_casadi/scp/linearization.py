"""Linearizations that always exist: the non-convex rows' singular points detected and moved.

A non-convex constraint s(x, u) ≤ 0 is linearized at the reference (x̄_k, ū_k) as
C_k x + D_k u + r_k ≤ 0 with C_k = ∂s/∂x, D_k = ∂s/∂u, r_k = s − C_k x̄_k − D_k ū_k. At some
references that linearization is *singular*:

- **non-finite**: ∂s is 0/0 or ∞, e.g. r − ‖p − c‖ at p = c (a straight-line guess through a
  keep-out zone's centre) or T_min − ‖T‖ at T = 0;
- **zero gradient at a violated row**: ∂s = 0 with s ≥ 0, e.g. r² − ‖p − c‖² at p = c. The
  linearized row is then the constant s ≤ 0: nothing the subproblem does can meet it, and a
  buffer would just pay for it forever, so PTR would never leave the point.

(A zero gradient at a satisfied row, s < 0, is harmless: the row is the true 0 ≤ −s.)

:func:`linearize` discretizes at the reference and, for each singular (constraint row, node),
takes that row's C_k, D_k, r_k from a linearization at a deterministic nearby point instead:

    x̃_k = x̄_k + δ_x ⊙ d_x,   ũ_k = ū_k + δ_u ⊙ d_u,   δ = step · max(1, |x̄_k|) per entry,

with the fixed direction d_j = (−1)^j / (j + 1) (not parallel to the axes nor to the diagonal, on
which straight-line guesses tend to run; the same on every run, so iterates are reproducible).
The moved row is a first-order model of s about x̃_k, within O(δ) of x̄_k, and for r − ‖p − c‖ it
is the half-plane d̂ᵀ(p − c) ≥ r: the zone is left on the side of d. Each singular row is
reported by name and node (:class:`Singular`); a row still singular at the moved point raises a
:class:`~gps_casadi.errors.SubproblemError` naming it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..dynamics.discretize import Discretization, Discretizer, Pattern, SymbolicDiscretizer
from ..errors import SubproblemError

STEP = 1e-3  # relative size of the move: large enough that a zero gradient becomes a usable one


@dataclass(frozen=True)
class Singular:
    """One singular linearized row: constraint ``name`` (row ``row`` of it) at node ``node``."""

    name: str
    row: int
    node: int
    reason: str  # "non-finite" | "zero gradient"

    def __str__(self) -> str:
        return f"{self.name}[{self.row}] at node {self.node} ({self.reason})"


def singular_rows(d: Discretization, sym: SymbolicDiscretizer) -> list[tuple[int, int, str]]:
    """(node k, stacked row i, reason) of every singular linearized non-convex row of ``d``."""
    if sym.nonconvex_rows == 0:
        return []
    E_sum = d.E_nz.sum() if d.E_nz is not None else 0.0
    if np.isfinite(d.C_nz.sum() + d.D_nz.sum() + E_sum + d.r.sum() + d.s.sum()) and not np.any(d.s >= 0.0):
        return []  # the common case, in ~10 µs: everything finite and no row violated at the reference
    K, ns = d.r.shape
    finite = np.isfinite(d.r) & np.isfinite(d.s)
    grad2 = np.zeros((K, ns))
    for P, nz in _gradient_blocks(d, sym):
        if P.nnz == 0:
            continue
        bad = ~np.isfinite(nz)
        for k, p in zip(*np.nonzero(bad), strict=False):
            finite[k, P.rows[p]] = False
        k_idx = np.repeat(np.arange(K), P.nnz)
        flat = k_idx * ns + np.tile(P.rows, K)
        grad2 += np.bincount(flat, weights=np.where(bad, 0.0, nz).ravel() ** 2, minlength=K * ns).reshape(K, ns)
    out = [(int(k), int(i), "non-finite") for k, i in zip(*np.nonzero(~finite), strict=False)]
    zero = finite & (grad2 == 0.0) & (d.s >= 0.0)
    out += [(int(k), int(i), "zero gradient") for k, i in zip(*np.nonzero(zero), strict=False)]
    return sorted(out)


def _gradient_blocks(d: Discretization, sym: SymbolicDiscretizer) -> list[tuple[Pattern, np.ndarray]]:
    """(pattern, nonzeros) of the rows' gradient: C_k, D_k and, with a free final time and
    between-node rows, E_k = ∂s/∂t_f (a column: its pattern's cols are all 0)."""
    blocks = [(sym.C_pattern, d.C_nz), (sym.D_pattern, d.D_nz)]
    if d.E_nz is not None and d.E_pattern is not None:
        blocks.append((d.E_pattern, d.E_nz))
    return blocks


def direction(n: int) -> np.ndarray:
    """The fixed direction d_j = (−1)^j / (j + 1), j = 0..n−1, of the move."""
    j = np.arange(n)
    return (-1.0) ** j / (j + 1.0)


def moved_reference(
    X: np.ndarray, U: np.ndarray, nodes: list[int], step: float = STEP
) -> tuple[np.ndarray, np.ndarray]:
    """(X, U) with the given nodes moved by δ ⊙ d, δ = step · max(1, |value|) per entry."""
    Xm, Um = X.copy(), U.copy()
    dx, du = direction(X.shape[1]), direction(U.shape[1])
    for k in nodes:
        Xm[k] += step * np.maximum(1.0, np.abs(X[k])) * dx
        Um[k] += step * np.maximum(1.0, np.abs(U[k])) * du
    return Xm, Um


def _replace_rows(d: Discretization, dm: Discretization, sym: SymbolicDiscretizer, rows: list[tuple[int, int]]) -> None:
    """Copy the (node, row) linearizations of ``dm`` into ``d`` (C_k, D_k, E_k nonzeros, r_k, s)."""
    pairs = list(zip(_gradient_blocks(d, sym), _gradient_blocks(dm, sym), strict=True))
    for k, i in rows:
        for (P, nz), (_, nz_m) in pairs:
            p = np.flatnonzero(P.rows == i)
            nz[k, p] = nz_m[k, p]
        d.r[k, i] = dm.r[k, i]
        d.s[k, i] = dm.s[k, i]


def linearize(
    disc: Discretizer, X: np.ndarray, U: np.ndarray, t_f: float | None = None
) -> tuple[Discretization, list[Singular]]:
    """The discretization at (X, U) (and t_f, with a free final time) with every singular
    non-convex row re-linearized at a moved reference (module docstring), and the rows that were
    singular."""
    d = disc.discretize(X, U, t_f)
    sym = disc.sym
    bad = singular_rows(d, sym)
    if not bad:
        return d, []
    nodes = sorted({k for k, _, _ in bad})
    dm = disc.discretize(*moved_reference(X, U, nodes), t_f)
    _replace_rows(d, dm, sym, [(k, i) for k, i, _ in bad])
    singular = [Singular(*sym.nonconvex_row(i), k, reason) for k, i, reason in bad]
    still = [(k, i, reason) for k, i, reason in singular_rows(d, sym) if (k, i) in {(b[0], b[1]) for b in bad}]
    if still:
        names = ", ".join(str(Singular(*sym.nonconvex_row(i), k, reason)) for k, i, reason in still)
        raise SubproblemError(
            f"the linearization of a non-convex constraint is singular at the reference and "
            f"at a point moved by {STEP:g} (relative) from it: {names}; the constraint is "
            "undefined near the reference (check the guess and the expression)"
        )
    return d, singular
