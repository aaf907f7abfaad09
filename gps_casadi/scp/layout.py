"""The subproblem's layout: variables, constraint rows, cones and the penalty pattern, built once.

The convex subproblem (paper eqs. 8–13, 15–16) in Clarabel's native form

    minimize    ½ zᵀ P z + qᵀ z
    subject to  A z + s = b,   s ∈ K = {0}^{n_eq} × R_+^{n_ineq} × SOC × ... × SOC

Variables z = [x (free entries), u (all nodes), vc⁺, vc⁻]. Fixed boundary values (x_0 and the
fixed components of x_{K-1}, :func:`imposed_final`) are substituted: they are not variables, and
their columns move to b as b = b_base − A_fixed x_fixed. The virtual control is
vc = s_vc (vc⁺ − vc⁻) with vc± ≥ 0, so that w_ν ‖vc‖₁ = w_ν s_vc Σ (vc⁺ + vc⁻) at the optimum.

:func:`build_layout` assembles the rows as a sequence of named steps, in Clarabel's cone order:

1. :func:`add_dynamics` (zero cone):     x_{k+1} − A_k x_k − B_k u_k − vc_k = z_k       (eq. 9)
2. :func:`add_linear` (nonnegative):     G_x x_k + G_u u_k + s = −g_0
3. :func:`add_nonconvex` (nonnegative):  C_k x_k + D_k u_k + s = −r_k                    (eq. 11)
   :func:`add_time_dilation` (free t_f):  −S_k t_f on those rows (dynamics/discretize.py)
4. :func:`add_vc_bounds` (nonnegative):  −vc± + s = 0
5. :func:`add_buffers` (nonnegative, with ``ptr.buffers``): a virtual buffer vb_k ≥ 0 on every
   non-convex row of step 3, which becomes C_k x_k + D_k u_k − s_vc vb_k ≤ −r_k;
   :func:`add_time_bounds` (free t_f): t_f_min ≤ t_f ≤ t_f_max
6. :func:`add_cost_nonneg` (nonnegative): t ± (L v_k + l) ≥ 0, the 1- and ∞-norm cost terms
7. :func:`add_soc` (one SOC per node):   −[b_x; a_x] x_k − [b_u; a_u] u_k + s = [b_0; a_0]
8. :func:`add_cost_soc` (SOC):           [t; L v_k + l] ∈ SOC, the 2-norm cost terms

The cost (spec/cost.py) is qᵀz for the affine terms and the norms' epigraph variables t (appended
to z after vc⁻, :func:`cost_variables`), and ½ zᵀ P z for the quadratic terms, whose upper
triangle shares P's one fixed pattern with the penalty's diagonal (:func:`penalty_pattern`).

The buffers are variables after all others (so a layout without them is the same as before,
entry for entry) and cost w_ν s_vc Σ vb, like the virtual control: a linearized non-convex row
can then always be met, at a price, so no linearization makes a subproblem infeasible.

Every entry of A has a *source*: an index into the per-iteration value vector (the nonzeros of
A_k, B_k, C_k, D_k, in that order) or, after it, into the constants. An iteration's A.data is then
one gather, ``A.data = source[gather]`` (:class:`~gps_casadi.scp.subproblem.Subproblem`). Each
constraint's rows are recorded by name and node (:attr:`SubproblemLayout.blocks`), so a failing
subproblem can say which rows are which.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import clarabel
import numpy as np
import scipy.sparse as sp

from ..dynamics.discretize import SymbolicDiscretizer
from ..errors import SubproblemError
from ..spec.cost import CostTerm
from ..spec.model import Constraint, resolve_where
from ..spec.problem import Problem

Entry = tuple[int, int]  # (column, source): column >= 0 a variable, < 0 a fixed x entry −(col) − 1


@dataclass(frozen=True)
class VariableLayout:
    """Where every x_k[j], u_k[j] and vc±_k[j] lives in z (−1 where x_k[j] is a fixed value)."""

    K: int
    nx: int
    nu: int
    n_var: int
    x_index: np.ndarray  # (K, nx) variable index of x_k[j], or -1 where fixed
    u_index: np.ndarray  # (K, nu)
    vc_pos: np.ndarray  # (K-1, nx) index of vc⁺
    vc_neg: np.ndarray  # (K-1, nx) index of vc⁻
    fixed_mask: np.ndarray  # (K, nx) True where x_k[j] is a boundary value
    final_values: np.ndarray  # (nx,) fixed final values (NaN where free)
    fixed_flat_index: np.ndarray  # flat (K*nx) positions of the fixed entries = columns of A_fixed
    fixed_col: np.ndarray  # (K*nx,) column of A_fixed of a fixed entry, or -1
    t_f_index: int = -1  # the free final time's variable (−1: t_f is fixed)
    vb_index: np.ndarray | None = None  # (K, ns) index of the virtual buffer of each non-convex
    # row, -1 where absent; None without buffers

    @property
    def buffer_columns(self) -> np.ndarray:
        """The variable indices of all virtual buffers (empty without buffers)."""
        if self.vb_index is None:
            return np.zeros(0, dtype=np.int64)
        return self.vb_index[self.vb_index >= 0]

    def xcol(self, k: int, j: int) -> int:
        """The column of x_k[j]: a variable index, or −(column of A_fixed) − 1 for a fixed value."""
        return int(self.x_index[k, j]) if self.x_index[k, j] >= 0 else -int(self.fixed_col[k * self.nx + j]) - 1


def imposed_final(problem: Problem, quaternion_final: str = "vector") -> dict[int, float]:
    """The final components the subproblem fixes: ``problem.final_fixed``, except (with
    ``ptr.quaternion_final: vector``) one component of a unit quaternion fixed whole, the one of
    largest magnitude in the target (the scalar part of the identity), which the unit norm then
    fixes.

    On the unit sphere three components fix the fourth, but not to first order: the dynamics
    linearized at a guess whose final attitude is off preserve the norm, q̄ · Δq = 0, while fixing
    all four asks, for the identity target, q̄ · Δq = q̄_w (1 − q̄_w) − ‖q̄_v‖² ≈ −‖q̄_v‖²/2. The
    virtual control pays that ‖q̄_v‖²/2 (measured on policy rollouts: ν of the first step over
    ‖q̄_v‖²/2, median 1.0002), which exceeds ε_ν = 1e-6 from a 0.16° error on: such a rollout was
    never confirmed by the first subproblem, however small its step. The component left free is
    a variable like any other state, set by the dynamics, which keep the norm (decision record
    0027 in docs/decisions/)."""
    final = dict(problem.final_fixed)
    if quaternion_final == "all":
        return final
    for idx in fixed_quaternions(problem):
        del final[max(idx, key=lambda i: (abs(final[i]), -i))]  # ties: the first (scalar) part
    return final


def fixed_quaternions(problem: Problem) -> list[list[int]]:
    """The state indices of every unit quaternion whose four components ``boundary.final`` fixes."""
    final = problem.final_fixed
    return [
        list(range(g.slice.start, g.slice.stop))
        for g in problem.model.states
        if g.quaternion and all(i in final for i in range(g.slice.start, g.slice.stop))
    ]


def variable_layout(problem: Problem, quaternion_final: str = "vector") -> VariableLayout:
    """Free x entries in (k, j) order, then every u, then vc⁺ and vc⁻ of every interval."""
    K, nx, nu = problem.K, problem.model.nx, problem.model.nu
    fixed = np.zeros((K, nx), dtype=bool)
    fixed[0, :] = True
    final_values = np.full(nx, np.nan)
    for j, v in imposed_final(problem, quaternion_final).items():
        fixed[K - 1, j] = True
        final_values[j] = v
    x_index = np.full((K, nx), -1, dtype=np.int64)
    free = ~fixed.ravel()
    x_index.ravel()[free] = np.arange(int(free.sum()))
    n = int(free.sum())
    u_index = np.arange(n, n + K * nu).reshape(K, nu)
    n += K * nu
    vc_pos = np.arange(n, n + (K - 1) * nx).reshape(K - 1, nx)
    n += (K - 1) * nx
    vc_neg = np.arange(n, n + (K - 1) * nx).reshape(K - 1, nx)
    n += (K - 1) * nx
    fixed_flat = np.flatnonzero(fixed.ravel())
    fixed_col = np.full(K * nx, -1, dtype=np.int64)
    fixed_col[fixed_flat] = np.arange(fixed_flat.size)
    t_f_index = -1
    if problem.free_t_f is not None:  # one more variable: the final time (time dilation)
        t_f_index, n = n, n + 1
    return VariableLayout(
        K, nx, nu, n, x_index, u_index, vc_pos, vc_neg, fixed, final_values, fixed_flat, fixed_col, t_f_index
    )


@dataclass(frozen=True)
class SourceOffsets:
    """Offsets of the per-iteration values in the source vector: A_k, B_k, C_k, D_k nonzeros."""

    A: int
    B: int
    C: int
    D: int
    n: int  # size of the per-iteration part
    nnz_A: int
    nnz_B: int
    nnz_C: int
    nnz_D: int
    S: int = 0  # the free final time's S_k = ∂F/∂t_f nonzeros, after D_k's
    nnz_S: int = 0
    E: int = 0  # the free final time's E_k = ∂s/∂t_f nonzeros (between-node rows), after S_k's
    nnz_E: int = 0

    @classmethod
    def of(cls, sym: SymbolicDiscretizer, K: int) -> SourceOffsets:
        a, b, c, d = sym.A_pattern.nnz, sym.B_pattern.nnz, sym.C_pattern.nnz, sym.D_pattern.nnz
        off_B = (K - 1) * a
        off_C = off_B + (K - 1) * b
        off_D = off_C + K * c
        off_S = off_D + K * d
        e = sym.S_pattern.nnz if sym.S_pattern is not None else 0
        off_E = off_S + (K - 1) * e
        n_E = sym.E_pattern.nnz if sym.E_pattern is not None else 0
        return cls(0, off_B, off_C, off_D, off_E + K * n_E, a, b, c, d, off_S, e, off_E, n_E)


@dataclass(frozen=True)
class RowBlock:
    """The rows one constraint contributes at one node (for diagnosis of a failing subproblem)."""

    name: str  # "dynamics", a constraint name, or "virtual control >= 0"
    node: int  # k (for dynamics the interval k → k+1)
    cone: str  # "zero" | "nonneg" | "soc"
    first_row: int
    n_rows: int


@dataclass
class _Assembler:
    """COO entries of A with their sources, b's constant part, and the cones, row by row."""

    var: VariableLayout
    rows: list[int] = field(default_factory=list)
    cols: list[int] = field(default_factory=list)
    srcs: list[int] = field(default_factory=list)  # >= 0: per-iteration value; < 0: constant
    b: list[float] = field(default_factory=list)
    consts: list[float] = field(default_factory=list)
    cones: list = field(default_factory=list)
    blocks: list[RowBlock] = field(default_factory=list)
    dropped: list[tuple[str, int]] = field(default_factory=list)

    @property
    def n_rows(self) -> int:
        return len(self.b)

    def const(self, v: float) -> int:
        """The source of a constant coefficient (numbered −1, −2, ... until resolved)."""
        self.consts.append(float(v))
        return -len(self.consts)

    def add_row(self, entries: list[Entry], b: float) -> int:
        row = self.n_rows
        for c, s in entries:
            self.rows.append(row)
            self.cols.append(c)
            self.srcs.append(s)
        self.b.append(b)
        return row

    def block(self, name: str, node: int, cone: str, first_row: int) -> None:
        self.blocks.append(RowBlock(name, node, cone, first_row, self.n_rows - first_row))


def _has_free(entries: list[Entry]) -> bool:
    return any(c >= 0 for c, _ in entries)


def affine_data(c: Constraint) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(G_x, G_u, g_0)`` of a linear or soc constraint (only non-convex ones have none)."""
    if c.G_x is None or c.G_u is None or c.g_0 is None:
        raise SubproblemError(f"internal: {c.kind} constraint {c.name!r} has no affine data G_x, G_u, g_0")
    return c.G_x, c.G_u, c.g_0


def _affine_entries(asm: _Assembler, c: Constraint, k: int, r: int, sign: float) -> list[Entry]:
    """sign · (G_x[r] x_k + G_u[r] u_k) as entries with constant sources (structural nonzeros only)."""
    var = asm.var
    G_x, G_u, _ = affine_data(c)
    ents = [(var.xcol(k, j), asm.const(sign * G_x[r, j])) for j in range(var.nx) if G_x[r, j] != 0]
    ents += [(int(var.u_index[k, j]), asm.const(sign * G_u[r, j])) for j in range(var.nu) if G_u[r, j] != 0]
    return ents


def add_dynamics(asm: _Assembler, sym: SymbolicDiscretizer, off: SourceOffsets, vc_scale: float) -> np.ndarray:
    """Zero cone, one row per (k, i): x_{k+1}[i] − A_k[i,:] x_k − B_k[i,:] u_k − vc_k[i] = z_k[i]
    (paper eq. 9; −A_k and −B_k are written per iteration, z_k into b). Returns the rows (K-1, nx)."""
    var = asm.var
    Ap, Bp = sym.A_pattern, sym.B_pattern
    dyn_rows = np.zeros((var.K - 1, var.nx), dtype=np.int64)
    for k in range(var.K - 1):
        first = asm.n_rows
        for i in range(var.nx):
            ents = [(var.xcol(k + 1, i), asm.const(1.0))]
            ents += [
                (var.xcol(k, int(Ap.cols[p])), off.A + k * off.nnz_A + int(p)) for p in np.flatnonzero(Ap.rows == i)
            ]
            ents += [
                (int(var.u_index[k, Bp.cols[p]]), off.B + k * off.nnz_B + int(p)) for p in np.flatnonzero(Bp.rows == i)
            ]
            ents.append((int(var.vc_pos[k, i]), asm.const(-vc_scale)))
            ents.append((int(var.vc_neg[k, i]), asm.const(vc_scale)))
            dyn_rows[k, i] = asm.add_row(ents, 0.0)
        asm.block("dynamics", k, "zero", first)
    asm.cones.append(clarabel.ZeroConeT(asm.n_rows))
    return dyn_rows


def add_linear(asm: _Assembler, constraints: list[Constraint]) -> None:
    """Nonnegative: G_x x_k + G_u u_k + s = −g_0 at each node where the constraint applies.
    A node whose every variable is fixed has no row; it is checked on the fixed values instead."""
    for c in constraints:
        g_0 = affine_data(c)[2]
        for k in resolve_where(c.where, asm.var.K):
            first = asm.n_rows
            for r in range(c.rows):
                ents = _affine_entries(asm, c, k, r, 1.0)
                if not _has_free(ents):
                    asm.dropped.append((c.name, k))
                    continue
                asm.add_row(ents, -g_0[r])
            if asm.n_rows > first:
                asm.block(c.name, k, "nonneg", first)


def add_nonconvex(
    asm: _Assembler, constraints: list[Constraint], sym: SymbolicDiscretizer, off: SourceOffsets
) -> np.ndarray:
    """Nonnegative: C_k x_k + D_k u_k + s = −r_k, the non-convex s(x, u) ≤ 0 linearized at the
    reference (paper eq. 11; C_k, D_k and r_k written per iteration). With a free final time the
    between-node rows of ``continuous`` constraints also carry E_k t_f (E_k = ∂s/∂t_f, written
    per iteration like C_k). Returns the row of each (node, non-convex row), −1 where absent."""
    var = asm.var
    Cp, Dp = sym.C_pattern, sym.D_pattern
    Ep = sym.E_pattern if var.t_f_index >= 0 else None
    nc_rows = np.full((var.K, sym.nonconvex_rows), -1, dtype=np.int64)
    r0 = 0
    for c in constraints:
        for k in resolve_where(c.where, var.K):
            first = asm.n_rows
            for r in range(c.rows):
                ri = r0 + r
                ents = [
                    (var.xcol(k, int(Cp.cols[p])), off.C + k * off.nnz_C + int(p))
                    for p in np.flatnonzero(Cp.rows == ri)
                ]
                ents += [
                    (int(var.u_index[k, Dp.cols[p]]), off.D + k * off.nnz_D + int(p))
                    for p in np.flatnonzero(Dp.rows == ri)
                ]
                if Ep is not None:
                    ents += [(var.t_f_index, off.E + k * off.nnz_E + int(p)) for p in np.flatnonzero(Ep.rows == ri)]
                if not _has_free(ents):
                    asm.dropped.append((c.name, k))
                    continue
                nc_rows[k, ri] = asm.add_row(ents, 0.0)
            if asm.n_rows > first:
                asm.block(c.name, k, "nonneg", first)
        r0 += c.rows
    return nc_rows


def add_time_dilation(asm: _Assembler, sym: SymbolicDiscretizer, off: SourceOffsets, dyn_rows: np.ndarray) -> None:
    """Free final time: −S_k[i] t_f on the dynamics rows already built (x_{k+1} − A_k x_k −
    B_k u_k − S_k t_f − vc_k = z_k; −S_k written per iteration like −A_k, −B_k)."""
    var = asm.var
    if var.t_f_index < 0:
        return
    Sp = sym.time_pattern()
    for k in range(var.K - 1):
        for p, i in enumerate(Sp.rows):
            asm.rows.append(int(dyn_rows[k, i]))
            asm.cols.append(var.t_f_index)
            asm.srcs.append(off.S + k * off.nnz_S + p)


def add_time_bounds(asm: _Assembler, problem: Problem) -> None:
    """Nonnegative: t_f_min ≤ t_f ≤ t_f_max (A z + s = b with A = ±1, b = t_f_max, −t_f_min)."""
    var, free = asm.var, problem.free_t_f
    if var.t_f_index < 0 or free is None:
        return
    first = asm.n_rows
    asm.add_row([(var.t_f_index, asm.const(1.0))], free.max)
    asm.add_row([(var.t_f_index, asm.const(-1.0))], -free.min)
    asm.block("t_f bounds", -1, "nonneg", first)


def add_vc_bounds(asm: _Assembler) -> None:
    """Nonnegative: −vc± + s = 0, i.e. vc⁺ ≥ 0 and vc⁻ ≥ 0."""
    first = asm.n_rows
    for idx in np.concatenate([asm.var.vc_pos.ravel(), asm.var.vc_neg.ravel()]):
        asm.add_row([(int(idx), asm.const(-1.0))], 0.0)
    asm.block("virtual control >= 0", -1, "nonneg", first)


def add_buffers(asm: _Assembler, nc_rows: np.ndarray, vc_scale: float) -> np.ndarray:
    """Virtual buffers: a new variable vb ≥ 0 for every non-convex row of :func:`add_nonconvex`,
    entering it as −s_vc vb, so that the row reads C_k x_k + D_k u_k − s_vc vb_k ≤ −r_k; and the
    nonnegative rows −vb + s = 0. The buffers get the columns after every existing variable (the
    assembler's layout is replaced by the extended one). Returns vb_index (K, ns), −1 where the
    non-convex row is absent."""
    var = asm.var
    has = nc_rows >= 0
    vb_index = np.full(nc_rows.shape, -1, dtype=np.int64)
    vb_index[has] = var.n_var + np.arange(int(has.sum()))
    for row, col in zip(nc_rows[has], vb_index[has], strict=False):
        # an entry appended to an existing row: the COO lists are sorted into CSC at the end
        asm.rows.append(int(row))
        asm.cols.append(int(col))
        asm.srcs.append(asm.const(-vc_scale))
    asm.var = dataclasses.replace(var, n_var=var.n_var + int(has.sum()), vb_index=vb_index)
    first = asm.n_rows
    for col in vb_index[has]:
        asm.add_row([(int(col), asm.const(-1.0))], 0.0)
    if asm.n_rows > first:
        asm.block("virtual buffer >= 0", -1, "nonneg", first)
    return vb_index


def buffers_enabled(setting: str, sym: SymbolicDiscretizer) -> bool:
    """``ptr.buffers`` resolved: ``auto`` is on when a non-convex constraint involves the state.

    A linearized row in the input alone (the rocket's thrust_min, a half-space of thrusts inside
    the T_max ball) can be met at every node whatever the state does; a row in the state competes
    with the fixed boundary states and the dynamics, and can make the subproblem infeasible."""
    if setting == "auto":
        return sym.C_pattern.nnz > 0
    return setting == "on"


def add_soc(asm: _Assembler, constraints: list[Constraint]) -> dict[str, int]:
    """One second-order cone per node: −[b_x; a_x] x_k − [b_u; a_u] u_k + s = [b_0; a_0], s ∈ SOC,
    i.e. ‖a(x, u)‖ ≤ b(x, u). Returns the count of cones and of their rows."""
    counts = {"soc": 0, "soc_rows": 0}
    for c in constraints:
        g_0 = affine_data(c)[2]
        for k in resolve_where(c.where, asm.var.K):
            block = [_affine_entries(asm, c, k, r, -1.0) for r in range(c.rows)]
            if not any(_has_free(e) for e in block):
                asm.dropped.append((c.name, k))
                continue
            first = asm.n_rows
            for r, ents in enumerate(block):
                asm.add_row(ents, g_0[r])
            asm.cones.append(clarabel.SecondOrderConeT(c.rows))
            asm.block(c.name, k, "soc", first)
            counts["soc"] += 1
            counts["soc_rows"] += c.rows
    return counts


@dataclass(frozen=True)
class PenaltyPattern:
    """P: diagonal over the free x and all u (explicit zeros kept, so that the PTR trust region
    and the GPS policy penalty share one pattern); positions of those entries in P.data."""

    P: sp.csc_matrix
    x_pos: np.ndarray  # positions in P.data of the free x entries, in row-major (k, j) order
    u_pos: np.ndarray
    base: np.ndarray | None = None  # P.data of the quadratic cost (None: no quadratic cost)
    t_pos: int = -1  # position in P.data of a free final time's diagonal entry


def penalty_pattern(var: VariableLayout, P_cost: sp.csc_matrix | None = None) -> PenaltyPattern:
    """The penalty's diagonal pattern, merged with the quadratic cost's upper triangle when there
    is one: one fixed CSC pattern, the cost's values in ``base``, the penalty writing only the
    diagonal positions (P.data[pos] = base[pos] + 2w)."""
    xs = np.sort(var.x_index[var.x_index >= 0])
    us = var.u_index.ravel()
    diag = np.concatenate([xs, us])
    if var.t_f_index >= 0:  # the final time's trust-region term w (t_f − t̄_f)²
        diag = np.append(diag, var.t_f_index)
        P_cost = P_cost if P_cost is not None else sp.csc_matrix((var.n_var, var.n_var))
    if P_cost is not None:
        return _merged_pattern(var, P_cost, diag, xs, us)
    P = sp.csc_matrix((np.zeros(diag.size), (diag, diag)), shape=(var.n_var, var.n_var))
    P.sort_indices()
    pos = np.full(var.n_var, -1, dtype=np.int64)
    # a diagonal CSC stores its entries in column order: the k-th smallest column is data[k]
    pos[np.sort(diag)] = np.arange(diag.size)
    return PenaltyPattern(P, pos[var.x_index[var.x_index >= 0]], pos[us])


def _merged_pattern(
    var: VariableLayout, P_cost: sp.csc_matrix, diag: np.ndarray, xs: np.ndarray, us: np.ndarray
) -> PenaltyPattern:
    C = P_cost.tocoo()
    rows = np.concatenate([diag, C.row])
    cols = np.concatenate([diag, C.col])
    vals = np.concatenate([np.zeros(diag.size), C.data])
    P = sp.csc_matrix((vals, (rows, cols)), shape=(var.n_var, var.n_var))  # sums duplicates, keeps zeros
    P.sort_indices()
    col_of = np.repeat(np.arange(var.n_var), np.diff(P.indptr))
    on_diag = np.flatnonzero(P.indices == col_of)
    pos = np.full(var.n_var, -1, dtype=np.int64)
    pos[col_of[on_diag]] = on_diag
    t_pos = int(pos[var.t_f_index]) if var.t_f_index >= 0 else -1
    return PenaltyPattern(P, pos[var.x_index[var.x_index >= 0]], pos[us], base=P.data.copy(), t_pos=t_pos)


CostWeights = tuple[float, float]  # (weight of the terminal terms, Δt of the running terms)


def stage_weights(problem: Problem, weights: CostWeights | None) -> CostWeights:
    """``weights``, or the problem's own (1, Δt) (with a free final time the guess's Δt)."""
    return (1.0, problem.dt) if weights is None else weights


def cost_vector(problem: Problem, var: VariableLayout, weights: CostWeights | None = None) -> np.ndarray:
    """q of the affine cost J = c_f' x_{K-1} + Σ_{k=0}^{K-2} Δt (c_x' x_k + c_u' u_k) over the
    variables (the running terms on the nodes where the ZOH input acts; spec/cost.py);
    ``weights`` (w_T, Δt) replace the terminal weight 1 and the problem's Δt."""
    q = np.zeros(var.n_var)
    cx, cu = problem.cost_running
    w_T, dt = stage_weights(problem, weights)
    for k in range(var.K):
        w = dt if k < var.K - 1 else 0.0
        for j in range(var.nx):
            cj = w * cx[j] + (w_T * problem.cost_terminal[j] if k == var.K - 1 else 0.0)
            if cj != 0 and var.x_index[k, j] >= 0:
                q[var.x_index[k, j]] += cj
        if k < var.K - 1:
            for j in range(var.nu):
                q[var.u_index[k, j]] += w * cu[j]
    return q


# ---------------------------------------------------------------------------------------------
# Quadratic and norm cost terms (spec/cost.py): quadratics into P, norms into cones
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NormEpigraph:
    """The epigraph of one norm term at one node: w ‖L v_k + l‖_p ≤ w Σ t, t = ``t_index``.

    norm2: one t with [t; L v + l] ∈ SOC; norm_inf: one t with −t ≤ (L v + l)_i ≤ t;
    norm1: one t_i per row with −t_i ≤ (L v + l)_i ≤ t_i (then ‖·‖₁ = Σ t_i at the optimum)."""

    term: CostTerm
    node: int
    weight: float  # w · (Δt for a running term, 1 for a terminal one)
    t_index: np.ndarray  # the epigraph variables in z


def cost_nodes(problem: Problem, term: CostTerm, weights: CostWeights | None = None) -> list[tuple[int, float]]:
    """(node, quadrature weight) of a term: (K−1, 1) terminal; (k, Δt), k = 0..K−2, running
    (``weights`` (w_T, Δt) in place of 1 and the problem's Δt)."""
    w_T, dt = stage_weights(problem, weights)
    if term.stage == "terminal":
        return [(problem.K - 1, w_T)]
    return [(k, dt) for k in range(problem.K - 1)]


def _v_columns(var: VariableLayout, k: int) -> list[int | None]:
    """The columns of v_k = [x_k; u_k; t_f] (t_f: None when fixed, a constant of the problem)."""
    t_f = var.t_f_index if var.t_f_index >= 0 else None
    return [var.xcol(k, j) for j in range(var.nx)] + [int(var.u_index[k, j]) for j in range(var.nu)] + [t_f]


def cost_variables(problem: Problem, var: VariableLayout) -> tuple[VariableLayout, list[NormEpigraph]]:
    """Epigraph variables of the norm terms, appended after every other variable of z."""
    n = var.n_var
    epi: list[NormEpigraph] = []
    for term in problem.cost_terms:
        if term.kind not in ("norm2", "norm1", "norm_inf"):
            continue
        m = term.norm_data()[0].shape[0] if term.kind == "norm1" else 1
        for k, w in cost_nodes(problem, term):
            epi.append(NormEpigraph(term, k, w * term.weight, np.arange(n, n + m)))
            n += m
    return dataclasses.replace(var, n_var=n), epi


def _norm_entries(asm: _Assembler, e: NormEpigraph, r: int, coef: float) -> list[Entry]:
    """Row r of coef · L v_k as entries of A (structural nonzeros; t_f has no column yet)."""
    cols = _v_columns(asm.var, e.node)
    L = e.term.norm_data()[0]
    return [(col, asm.const(coef * L[r, a])) for a, col in enumerate(cols) if L[r, a] != 0 and col is not None]


def add_cost_nonneg(asm: _Assembler, epi: list[NormEpigraph]) -> None:
    """Nonnegative, for the 1- and ∞-norm terms: t − σ (L v_k + l)_i ≥ 0 for σ = ±1, i.e.
    A z + s = b with A = [−1 on t, σ L_i on v], b = −σ l_i (t = t_i per row for norm1, one t for
    norm_inf)."""
    for e in epi:
        if e.term.kind == "norm2":
            continue
        L, l = e.term.norm_data()  # noqa: E741 - the l of ‖L v + l‖
        first = asm.n_rows
        for sigma in (1.0, -1.0):
            for r in range(L.shape[0]):
                t = int(e.t_index[r] if e.term.kind == "norm1" else e.t_index[0])
                asm.add_row([(t, asm.const(-1.0)), *_norm_entries(asm, e, r, sigma)], -sigma * l[r])
        asm.block(f"cost {e.term.label}", e.node, "nonneg", first)


def add_cost_soc(asm: _Assembler, epi: list[NormEpigraph]) -> int:
    """One SOC per 2-norm term and node: s = [t; L v_k + l] ∈ SOC, i.e. A = [−1 on t; −L],
    b = [0; l]. Returns the number of cones."""
    n = 0
    for e in epi:
        if e.term.kind != "norm2":
            continue
        L, l = e.term.norm_data()  # noqa: E741 - the l of ‖L v + l‖
        first = asm.n_rows
        asm.add_row([(int(e.t_index[0]), asm.const(-1.0))], 0.0)
        for r in range(L.shape[0]):
            asm.add_row(_norm_entries(asm, e, r, -1.0), l[r])
        asm.cones.append(clarabel.SecondOrderConeT(1 + L.shape[0]))
        asm.block(f"cost {e.term.label}", e.node, "soc", first)
        n += 1
    return n


def affine_terms_q(problem: Problem, var: VariableLayout, weights: CostWeights | None = None) -> np.ndarray:
    """q of the affine terms not folded into (c_f, c_x, c_u): those in the free final time."""
    q = np.zeros(var.n_var)
    for term in problem.cost_terms:
        if term.kind != "affine":
            continue
        g = term.gradient()
        for k, w in cost_nodes(problem, term, weights):
            for a, c in enumerate(_v_columns(var, k)):
                if c is not None and c >= 0 and g[a] != 0:
                    q[c] += w * term.weight * g[a]
    return q


def epigraph_q(var: VariableLayout, epi: list[NormEpigraph], weights: CostWeights | None = None) -> np.ndarray:
    """q of the norm terms: the (weighted) epigraph variables (their own weights, or w · w_T and
    w · Δt from ``weights``)."""
    q = np.zeros(var.n_var)
    for e in epi:
        if weights is None:
            q[e.t_index] += e.weight
        else:
            q[e.t_index] += (weights[0] if e.term.stage == "terminal" else weights[1]) * e.term.weight
    return q


@dataclass(frozen=True)
class QuadraticCost:
    """The quadratic terms over z: ½ zᵀ P z + qᵀ z, with the fixed x entries moved out.

    For a term w (½ vᵀ H v + gᵀ v) at node k (v = [x_k; u_k; t_f]) the free–free part of H goes to
    P (upper triangle), the free–fixed part to q through ``q_fixed`` (q += q_fixed x_fixed, with
    x_fixed the boundary values of A_fixed's columns) and g's free part to q. The fixed–fixed part,
    g's fixed part and the constants c make :meth:`constant` (so that the reported objective is
    the cost :meth:`Problem.cost` computes)."""

    P: sp.csc_matrix  # (n_var, n_var) upper-triangular
    q: np.ndarray  # (n_var,)
    q_fixed: sp.csr_matrix  # (n_var, n_fixed)
    H_fixed: sp.csr_matrix  # (n_fixed, n_fixed), full symmetric
    g_fixed: np.ndarray  # (n_fixed,)
    c: float

    def constant(self, x_fixed: np.ndarray) -> float:
        """½ x_fixedᵀ H_fixed x_fixed + g_fixedᵀ x_fixed + c."""
        return float(0.5 * x_fixed @ (self.H_fixed @ x_fixed) + self.g_fixed @ x_fixed + self.c)


def quadratic_cost(problem: Problem, var: VariableLayout, weights: CostWeights | None = None) -> QuadraticCost | None:
    """The quadratic terms' P, q and q_fixed (None when there is none: the layout stays as it was).
    With ``weights`` (w_T, Δt) a stage of weight 0 keeps its entries in P's pattern as zeros."""
    terms = [t for t in problem.cost_terms if t.kind == "quadratic"]
    if not terms:
        return None
    n_fixed = var.fixed_flat_index.size
    P, F, HF = _Triplets(), _Triplets(), _Triplets()
    q, g_fixed, c = np.zeros(var.n_var), np.zeros(n_fixed), 0.0
    for term in terms:
        H, g = term.hessian(), term.gradient()
        ia, ib = np.nonzero(H)
        for k, w in cost_nodes(problem, term, weights):
            cols = _v_columns(var, k)
            ww = w * term.weight
            c += ww * term.c
            for a, b in zip(ia, ib, strict=False):
                ca_, cb_ = cols[a], cols[b]
                if ca_ is None or cb_ is None:  # t_f: a constant with a fixed horizon (never in H)
                    continue
                h = ww * H[a, b]
                if ca_ >= 0 and cb_ >= 0:
                    if ca_ <= cb_:  # the upper triangle takes each unordered pair once
                        P.add(ca_, cb_, h)
                elif ca_ >= 0:  # ∂/∂v_a of ½ vᵀHv picks H_ab v_b with v_b a boundary value
                    F.add(ca_, -cb_ - 1, h)
                elif cb_ < 0:
                    HF.add(-ca_ - 1, -cb_ - 1, h)
            for a in np.flatnonzero(g):
                col = cols[a]
                if col is None:
                    continue
                if col >= 0:
                    q[col] += ww * g[a]
                else:
                    g_fixed[-col - 1] += ww * g[a]
    return QuadraticCost(
        P.csc((var.n_var, var.n_var)),
        q,
        F.csc((var.n_var, n_fixed)).tocsr(),
        HF.csc((n_fixed, n_fixed)).tocsr(),
        g_fixed,
        c,
    )


@dataclass(frozen=True)
class RunningCost:
    """Free final time: the running terms at Δt = 1, scaled by the reference's Δt̄ every iteration.

    The subproblem's cost is J_T(z) + Δt̄ R(z) + R(z̄) (Δt − Δt̄) (spec/cost.py), with R the running
    sum Σ_k Σ ℓ(x_k, u_k) and J_T the terminal terms (the layout's own q_cost, P base and
    quadratic hold J_T alone). R(z) over z is ``q``ᵀz + ½ zᵀ P_R z + (``q_fixed`` x_fixed)ᵀ z +
    ``g_fixed``ᵀ x_fixed + the quadratic's constant, P_R's values ``P_data`` in the penalty's
    merged pattern (None without a running quadratic)."""

    q: np.ndarray  # (n_var,)
    g_fixed: np.ndarray  # (n_fixed,) affine running coefficients on the fixed x entries (x_0)
    P_data: np.ndarray | None = None  # (nnz P,) in PenaltyPattern.P's pattern
    quadratic: QuadraticCost | None = None  # the running quadratic terms at Δt = 1

    def constant(self, x_fixed: np.ndarray, problem: Problem) -> float:
        """R's part that is not a variable: boundary values, the quadratic's and the affine constants."""
        c = float(self.g_fixed @ x_fixed) + (problem.K - 1) * problem.running_constant
        return c + (self.quadratic.constant(x_fixed) if self.quadratic is not None else 0.0)


TERMINAL_ONLY: CostWeights = (1.0, 0.0)
RUNNING_ONLY: CostWeights = (0.0, 1.0)


def split_running(problem: Problem) -> bool:
    """Whether the running cost is weighted per iteration (a free final time and a running cost)."""
    return problem.free_t_f is not None and problem.has_running_cost


def running_cost(
    problem: Problem, var: VariableLayout, epi: list[NormEpigraph], pattern: PenaltyPattern
) -> RunningCost:
    """The running terms at Δt = 1 (:class:`RunningCost`), in the layout's variables and P pattern."""
    quad = quadratic_cost(problem, var, RUNNING_ONLY)
    q = cost_vector(problem, var, RUNNING_ONLY) + epigraph_q(var, epi, RUNNING_ONLY)
    q = q + affine_terms_q(problem, var, RUNNING_ONLY)
    g_fixed = np.zeros(var.fixed_flat_index.size)
    cx = problem.cost_running[0]
    for k in range(var.K - 1):
        for j in np.flatnonzero(cx):
            if var.x_index[k, j] < 0:
                g_fixed[var.fixed_col[k * var.nx + j]] += cx[j]
    P_data = None
    if quad is not None:
        q = q + quad.q
        P_data = _in_pattern(pattern.P, quad.P)
    return RunningCost(q, g_fixed, P_data, quad)


def _in_pattern(pattern: sp.csc_matrix, M: sp.csc_matrix) -> np.ndarray:
    """M's values at their positions in ``pattern``'s data (M's nonzeros a subset of the pattern's)."""
    n = pattern.shape[0]
    pc = np.repeat(np.arange(pattern.shape[1]), np.diff(pattern.indptr))
    keys = pc * n + pattern.indices  # increasing: CSC order with sorted indices
    C = M.tocoo()
    at = np.searchsorted(keys, C.col * n + C.row)
    if np.any(at >= keys.size) or np.any(keys[np.minimum(at, keys.size - 1)] != C.col * n + C.row):
        raise SubproblemError("internal: a running quadratic entry outside P's pattern")
    out = np.zeros(pattern.nnz)
    np.add.at(out, at, C.data)
    return out


@dataclass
class _Triplets:
    """COO triplets of a sparse matrix being assembled (duplicates summed at the end)."""

    rows: list[int] = field(default_factory=list)
    cols: list[int] = field(default_factory=list)
    vals: list[float] = field(default_factory=list)

    def add(self, r: int, c: int, v: float) -> None:
        self.rows.append(r)
        self.cols.append(c)
        self.vals.append(v)

    def csc(self, shape: tuple[int, int]) -> sp.csc_matrix:
        M = sp.csc_matrix((self.vals, (self.rows, self.cols)), shape=shape)
        M.sum_duplicates()
        return M


@dataclass(frozen=True, kw_only=True)
class SubproblemLayout:
    """Everything about the SOCP that does not change between iterations or trajectories."""

    var: VariableLayout
    off: SourceOffsets
    vc_scale: float
    A: sp.csc_matrix  # over the free variables (values gathered per iteration)
    A_fixed: sp.csc_matrix  # over the fixed x entries (their columns move to b)
    gather: np.ndarray  # A.data = source[gather]
    gather_fixed: np.ndarray  # A_fixed.data = source[gather_fixed]
    const_values: np.ndarray  # the constants, stored after the per-iteration values
    b_const: np.ndarray
    dyn_rows: np.ndarray  # (K-1, nx) row of each dynamics constraint
    nc_rows: np.ndarray  # (K, ns) row of each non-convex constraint, -1 where absent
    dropped: list[tuple[str, int]]  # constraints at nodes with no free variable (checked on write)
    cones: list
    cone_summary: dict[str, int]
    blocks: list[RowBlock]
    penalty: PenaltyPattern
    q_cost: np.ndarray  # q of the original cost
    quadratic: QuadraticCost | None = None  # the quadratic cost terms (None: none)
    epigraph: tuple[NormEpigraph, ...] = ()  # the norm terms' epigraph variables
    # free final time with a running cost: the running terms at Δt = 1, weighted per iteration
    # (q_cost, quadratic and the P base then hold the terminal terms alone)
    running: RunningCost | None = None
    curvature: CurvaturePattern | None = None  # ptr.curvature: lagrangian (None: none)

    @property
    def n_rows(self) -> int:
        return int(self.A.shape[0])

    def rows_of(self, row: int) -> RowBlock | None:
        """The named block a row belongs to."""
        for b in self.blocks:
            if b.first_row <= row < b.first_row + b.n_rows:
                return b
        return None


def build_layout(
    problem: Problem,
    sym: SymbolicDiscretizer,
    vc_scale: float = 1.0,
    buffers: bool = False,
    quaternion_final: str = "vector",
    curvature: np.ndarray | None = None,
) -> SubproblemLayout:
    """Variables, CSC patterns, cones and gather indices (once per problem); ``buffers`` adds the
    virtual buffers of :func:`add_buffers`; ``quaternion_final`` as in :func:`imposed_final`;
    ``curvature`` (the blocks' support, None: none) makes room in P for the nodes' Lagrangian
    blocks (:class:`CurvaturePattern`)."""
    model = problem.model
    var, epi = cost_variables(problem, variable_layout(problem, quaternion_final))
    off = SourceOffsets.of(sym, var.K)
    asm = _Assembler(var)
    dyn_rows = add_dynamics(asm, sym, off, vc_scale)
    add_time_dilation(asm, sym, off, dyn_rows)
    n_zero = asm.n_rows
    add_linear(asm, [c for c in model.constraints if c.kind == "linear"])
    nc_rows = add_nonconvex(asm, sym.nonconvex, sym, off)
    add_vc_bounds(asm)
    if buffers:
        add_buffers(asm, nc_rows, vc_scale)
    var = asm.var
    add_time_bounds(asm, problem)
    add_cost_nonneg(asm, epi)
    n_nonneg = asm.n_rows - n_zero
    asm.cones.append(clarabel.NonnegativeConeT(n_nonneg))
    soc = add_soc(asm, [c for c in model.constraints if c.kind == "soc"])
    n_cost_soc = add_cost_soc(asm, epi)
    summary = {"zero": n_zero, "nonneg": n_nonneg, **soc}
    if epi:
        summary["cost_soc"] = n_cost_soc
    # a free final time weights the running terms per iteration (RunningCost): here the
    # terminal ones alone, the running ones' entries of P kept as zeros in its pattern
    weights = TERMINAL_ONLY if split_running(problem) else None
    quad = quadratic_cost(problem, var, weights)
    q_cost = cost_vector(problem, var, weights)
    if epi:
        q_cost = q_cost + epigraph_q(var, epi, weights)
    if any(t.kind == "affine" for t in problem.cost_terms):
        q_cost = q_cost + affine_terms_q(problem, var, weights)
    if quad is not None:
        q_cost = q_cost + quad.q
    P_cost = quad.P if quad is not None else None
    curv = None
    if curvature is not None:
        index, local, zeros = curvature_entries(var, curvature)
        P_cost = zeros if P_cost is None else _union(P_cost, zeros)
    pattern = penalty_pattern(var, P_cost)
    if curvature is not None:
        curv = curvature_pattern(var, pattern.P, index, local)
    running = running_cost(problem, var, epi, pattern) if weights is not None else None

    # resolve sources: the constants live after the per-iteration values
    src = np.array(asm.srcs, dtype=np.int64)
    is_const = src < 0
    src[is_const] = off.n + (-src[is_const] - 1)
    rows = np.array(asm.rows, dtype=np.int64)
    cols = np.array(asm.cols, dtype=np.int64)
    free = cols >= 0
    shape = (asm.n_rows, var.n_var)
    A, gather = _csc_with_gather(rows[free], cols[free], src[free], shape)
    A_fixed, gather_fixed = _csc_with_gather(
        rows[~free], -cols[~free] - 1, src[~free], (asm.n_rows, var.fixed_flat_index.size)
    )
    return SubproblemLayout(
        var=var,
        off=off,
        vc_scale=vc_scale,
        A=A,
        A_fixed=A_fixed,
        gather=gather,
        gather_fixed=gather_fixed,
        const_values=np.array(asm.consts),
        b_const=np.array(asm.b),
        dyn_rows=dyn_rows,
        nc_rows=nc_rows,
        dropped=asm.dropped,
        cones=asm.cones,
        cone_summary=summary,
        blocks=asm.blocks,
        penalty=pattern,
        q_cost=q_cost,
        quadratic=quad,
        epigraph=tuple(epi),
        running=running,
        curvature=curv,
    )


@dataclass(frozen=True)
class CurvaturePattern:
    """Where the Lagrangian's blocks H_k (``ptr.curvature: lagrangian``) live in P: node k's free
    variables (x_k's free entries, then u_k) and, for each upper-triangle pair (a, b), a ≤ b in
    the block's own order, the position in P.data of (min(i_a, i_b), max(i_a, i_b))."""

    index: tuple[np.ndarray, ...]  # per node: the variable indices of the block
    local: tuple[np.ndarray, ...]  # per node: the block's own (nx + nu) index of each of them
    pairs: tuple[tuple[np.ndarray, np.ndarray], ...]  # per node: (a, b) of the upper triangle
    pos: tuple[np.ndarray, ...]  # per node: their positions in P.data


def curvature_entries(
    var: VariableLayout, support: np.ndarray
) -> tuple[list[np.ndarray], list[np.ndarray], sp.csc_matrix]:
    """Node k's free variables among ``support`` (the (nx + nu) entries the blocks can be nonzero
    in: gps_casadi.dynamics.hessian.hessian_support) and their block indices, and the blocks'
    upper triangles as an all-zero pattern (merged into P's by :func:`penalty_pattern`)."""
    index, local, rows, cols = [], [], [], []
    for k in range(var.K):
        blk = np.concatenate([var.x_index[k], var.u_index[k]])
        free = support[blk[support] >= 0]
        idx = blk[free]
        index.append(idx)
        local.append(free)
        a, b = np.triu_indices(idx.size)
        rows.append(np.minimum(idx[a], idx[b]))
        cols.append(np.maximum(idx[a], idx[b]))
    r, c = np.concatenate(rows), np.concatenate(cols)
    zeros = sp.csc_matrix((np.zeros(r.size), (r, c)), shape=(var.n_var, var.n_var))
    return index, local, zeros


def _union(M: sp.csc_matrix, Z: sp.csc_matrix) -> sp.csc_matrix:
    """M with Z's pattern added as explicit zeros (a sparse sum would drop them)."""
    a, b = M.tocoo(), Z.tocoo()
    rows, cols = np.concatenate([a.row, b.row]), np.concatenate([a.col, b.col])
    return sp.csc_matrix((np.concatenate([a.data, np.zeros(b.nnz)]), (rows, cols)), shape=M.shape)


def curvature_pattern(
    var: VariableLayout, P: sp.csc_matrix, index: list[np.ndarray], local: list[np.ndarray]
) -> CurvaturePattern:
    """:class:`CurvaturePattern` in the merged pattern ``P`` (sorted indices)."""
    n = P.shape[0]
    keys = np.repeat(np.arange(P.shape[1]), np.diff(P.indptr)) * n + P.indices
    pairs, pos = [], []
    for idx in index:
        a, b = np.triu_indices(idx.size)
        lo, hi = np.minimum(idx[a], idx[b]), np.maximum(idx[a], idx[b])
        at = np.searchsorted(keys, hi * n + lo)
        if np.any(keys[np.minimum(at, keys.size - 1)] != hi * n + lo):
            raise SubproblemError("internal: a curvature entry outside P's pattern")
        pairs.append((a, b))
        pos.append(at)
    return CurvaturePattern(tuple(index), tuple(local), tuple(pairs), tuple(pos))


def _csc_with_gather(
    rows: np.ndarray, cols: np.ndarray, src: np.ndarray, shape: tuple[int, int]
) -> tuple[sp.csc_matrix, np.ndarray]:
    """A CSC pattern from COO entries and the source index of every CSC nonzero."""
    order = np.lexsort((rows, cols))  # column-major, rows ascending: CSC order
    rows, cols, src = rows[order], cols[order], src[order]
    if rows.size > 1:
        dup = (np.diff(rows) == 0) & (np.diff(cols) == 0)
        if dup.any():
            raise SubproblemError("internal: duplicate entries in the constraint matrix")
    indptr = np.zeros(shape[1] + 1, dtype=np.int64)
    np.add.at(indptr, cols + 1, 1)
    indptr = np.cumsum(indptr)
    M = sp.csc_matrix((np.zeros(rows.size), rows.astype(np.int64), indptr), shape=shape)
    return M, src
