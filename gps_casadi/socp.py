"""The convex subproblem (paper eqs. 8–13, 15–16) as a sparse SOCP in Clarabel's native form.

    minimize    ½ zᵀ P z + qᵀ z
    subject to  A z + s = b,   s ∈ K = {0}^{n_eq} × R_+^{n_ineq} × SOC × ... × SOC

Structure once, values per iteration: :class:`SubproblemStructure` fixes, from the model's
dimensions, constraint kinds and horizon, the variable layout, the CSC patterns of A and of the
upper-triangular P (explicit zeros kept), the cone list in Clarabel's order, and integer gather
indices. :meth:`Subproblem.write` scatters the discretizer's A_k, B_k, z_k, the linearized
non-convex rows and the penalty targets into ``A.data``, ``b`` and ``q`` and calls Clarabel's
in-place ``update``; the sparsity pattern and the symbolic factorization are never rebuilt.

Variables z = [x (free entries), u (all nodes), ν⁺, ν⁻]. Fixed boundary values (x_0 and the fixed
components of x_{K-1}) are substituted: they are not variables, and their columns move to b as
b = b_base − A_fixed x_fixed. The virtual control is ν = s_ν (ν⁺ − ν⁻) with ν± ≥ 0, so that
w_ν ‖ν‖₁ = w_ν s_ν Σ (ν⁺ + ν⁻) at the optimum.

Rows:
- dynamics (zero cone):    x_{k+1} − A_k x_k − B_k u_k − ν_k = z_k              (paper eq. 9)
- linear (nonnegative):    G_x x_k + G_u u_k + s = −g_0
- nonconvex (nonnegative): C_k x_k + D_k u_k + s = −r_k                          (paper eq. 11)
- ν± ≥ 0 (nonnegative):    −ν± + s = 0
- soc:                     −[b_x; a_x] x_k − [b_u; a_u] u_k + s = [b_0; a_0],  s ∈ SOC

One builder serves both penalties (quadratic, so they go into P):
- PTR trust region:  w_tr (‖x − x̄‖² + ‖u − ū‖²)            (paper eq. 13)
- GPS policy region: w_trp ‖u_k − π_θ(x̄_k)‖²               (paper eq. 16)
as ``Penalty(w_x, w_u, x_target, u_target)``.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import clarabel
import numpy as np
import scipy.sparse as sp

from .discretize import Discretization, SymbolicDiscretizer
from .errors import SubproblemError
from .model import resolve_where
from .spec import Problem


def clarabel_settings(verbose: bool = False, **overrides: float) -> clarabel.DefaultSettings:
    """The one place where solver settings are chosen.

    Presolve and zero-dropping are off: the pattern must stay fixed for in-place updates, and
    an entry of A_k that happens to be zero at one reference is structural at the next.
    """
    s = clarabel.DefaultSettings()
    s.verbose = verbose
    s.presolve_enable = False
    s.input_sparse_dropzeros = False
    s.max_threads = 1
    for k, v in overrides.items():
        setattr(s, k, v)
    return s


@dataclass
class Penalty:
    """w_x Σ_k ‖x_k − x_target,k‖² + w_u Σ_k ‖u_k − u_target,k‖² (targets: (K, nx), (K, nu))."""

    w_x: float
    w_u: float
    x_target: np.ndarray
    u_target: np.ndarray

    @classmethod
    def trust_region(cls, w_tr: float, X_ref: np.ndarray, U_ref: np.ndarray) -> Penalty:
        """PTR: w_tr (‖x − x̄‖² + ‖u − ū‖²)."""
        return cls(w_tr, w_tr, X_ref, U_ref)

    @classmethod
    def policy(cls, w_trp: float, X_ref: np.ndarray, U_policy: np.ndarray) -> Penalty:
        """GPS: w_trp ‖u_k − π_θ(x̄_k)‖² (no state term)."""
        return cls(0.0, w_trp, X_ref, U_policy)

    def value(self, X: np.ndarray, U: np.ndarray) -> float:
        return float(self.w_x * np.sum((X - self.x_target) ** 2) + self.w_u * np.sum((U - self.u_target) ** 2))


@dataclass
class SubproblemStructure:
    """Everything about the SOCP that does not change between iterations or trajectories."""

    K: int
    nx: int
    nu: int
    n_var: int
    x_index: np.ndarray        # (K, nx) variable index of x_k[j], or -1 where fixed
    u_index: np.ndarray        # (K, nu)
    nu_pos: np.ndarray         # (K-1, nx) index of ν⁺
    nu_neg: np.ndarray         # (K-1, nx) index of ν⁻
    fixed_mask: np.ndarray     # (K, nx) True where x_k[j] is a boundary value
    final_values: np.ndarray   # (nx,) fixed final values (NaN where free)
    nu_scale: float
    # CSC of A over the free variables and of A_fixed over the fixed x entries
    A: sp.csc_matrix
    A_fixed: sp.csc_matrix
    gather: np.ndarray         # A.data = source[gather]
    gather_fixed: np.ndarray   # A_fixed.data = source[gather_fixed]
    n_const: int
    const_values: np.ndarray
    fixed_flat_index: np.ndarray  # flat (K*nx) positions of the fixed entries, column order of A_fixed
    b_const: np.ndarray
    dyn_rows: np.ndarray       # (K-1, nx) row of the dynamics constraint
    nc_rows: np.ndarray        # (K, ns) row of nonconvex constraint, -1 where absent
    dropped: list[tuple[str, int]]  # constraints at nodes with no free variable (checked on write)
    cones: list
    cone_summary: dict[str, int]
    P: sp.csc_matrix
    P_x_pos: np.ndarray        # positions in P.data of the free x entries (diagonal)
    P_u_pos: np.ndarray
    q_const: np.ndarray
    nnz_A_src: int
    nnz_B_src: int
    nnz_C_src: int
    nnz_D_src: int
    n_src: int                 # size of the per-iteration part of the source vector

    @property
    def n_rows(self) -> int:
        return int(self.A.shape[0])


def build_structure(problem: Problem, sym: SymbolicDiscretizer) -> SubproblemStructure:
    """Variable layout, CSC patterns, cones and gather indices (once per problem)."""
    model = problem.model
    K, nx, nu = problem.K, model.nx, model.nu
    nu_scale = float(problem.ptr.get("nu_scale", 1.0))
    fixed = np.zeros((K, nx), dtype=bool)
    fixed[0, :] = True
    final_values = np.full(nx, np.nan)
    for j, v in problem.final_fixed.items():
        fixed[K - 1, j] = True
        final_values[j] = v

    # --- variable layout
    x_index = np.full((K, nx), -1, dtype=np.int64)
    n = 0
    for k in range(K):
        for j in range(nx):
            if not fixed[k, j]:
                x_index[k, j] = n
                n += 1
    u_index = np.arange(n, n + K * nu).reshape(K, nu)
    n += K * nu
    nu_pos = np.arange(n, n + (K - 1) * nx).reshape(K - 1, nx)
    n += (K - 1) * nx
    nu_neg = np.arange(n, n + (K - 1) * nx).reshape(K - 1, nx)
    n += (K - 1) * nx
    n_var = n

    # Fixed x entries get "columns" in A_fixed, numbered in flat (k, j) order.
    fixed_flat = np.flatnonzero(fixed.ravel())
    fixed_col = np.full(K * nx, -1, dtype=np.int64)
    fixed_col[fixed_flat] = np.arange(fixed_flat.size)

    # --- sources of values: constants first, then A_k, B_k, C_k, D_k nonzeros
    Ap, Bp, Cp, Dp = sym.A_pattern, sym.B_pattern, sym.C_pattern, sym.D_pattern
    consts: list[float] = []
    off_A = 0
    off_B = off_A + (K - 1) * Ap.nnz
    off_C = off_B + (K - 1) * Bp.nnz
    off_D = off_C + K * Cp.nnz
    n_src = off_D + K * Dp.nnz

    rows: list[int] = []
    cols: list[int] = []          # >= 0: free variable; < 0: -(fixed column) - 1
    srcs: list[int] = []          # index into the full source vector (consts appended later)
    b_const: list[float] = []

    def const(v: float) -> int:
        consts.append(float(v))
        return -len(consts)       # negative: constant number (resolved below)

    def xcol(k: int, j: int) -> int:
        return int(x_index[k, j]) if x_index[k, j] >= 0 else -int(fixed_col[k * nx + j]) - 1

    def add_row_entries(row: int, entries: list[tuple[int, int]]) -> None:
        for c, s in entries:
            rows.append(row)
            cols.append(c)
            srcs.append(s)

    def has_free(entries: list[tuple[int, int]]) -> bool:
        return any(c >= 0 for c, _ in entries)

    row = 0
    cones: list = []
    summary = {"zero": 0, "nonneg": 0, "soc": 0, "soc_rows": 0}

    # 1. dynamics (zero cone)
    dyn_rows = np.zeros((K - 1, nx), dtype=np.int64)
    for k in range(K - 1):
        for i in range(nx):
            ents = [(xcol(k + 1, i), const(1.0))]
            for p in np.flatnonzero(Ap.rows == i):
                ents.append((xcol(k, int(Ap.cols[p])), _src(off_A, k, Ap.nnz, p)))
            for p in np.flatnonzero(Bp.rows == i):
                ents.append((int(u_index[k, Bp.cols[p]]), _src(off_B, k, Bp.nnz, p)))
            ents.append((int(nu_pos[k, i]), const(-nu_scale)))
            ents.append((int(nu_neg[k, i]), const(nu_scale)))
            add_row_entries(row, ents)
            b_const.append(0.0)   # z_k is written per iteration
            dyn_rows[k, i] = row
            row += 1
    n_zero = row
    cones.append(clarabel.ZeroConeT(n_zero))
    summary["zero"] = n_zero

    # 2. nonnegative rows: linear, nonconvex, ν± >= 0
    dropped: list[tuple[str, int]] = []
    lin = [c for c in model.constraints if c.kind == "linear"]
    for c in lin:
        for k in resolve_where(c.where, K):
            for r in range(c.rows):
                ents = [(xcol(k, j), const(c.G_x[r, j])) for j in range(nx) if c.G_x[r, j] != 0]
                ents += [(int(u_index[k, j]), const(c.G_u[r, j])) for j in range(nu) if c.G_u[r, j] != 0]
                if not has_free(ents):
                    dropped.append((c.name, k))
                    continue
                add_row_entries(row, ents)
                b_const.append(-c.g_0[r])
                row += 1
    nc = [c for c in model.constraints if c.kind == "nonconvex"]
    ns = sym.nonconvex_rows
    nc_rows = np.full((K, ns), -1, dtype=np.int64)
    r0 = 0
    for c in nc:
        for k in resolve_where(c.where, K):
            for r in range(c.rows):
                ri = r0 + r
                ents = [(xcol(k, int(Cp.cols[p])), _src(off_C, k, Cp.nnz, p)) for p in np.flatnonzero(Cp.rows == ri)]
                ents += [(int(u_index[k, Dp.cols[p]]), _src(off_D, k, Dp.nnz, p)) for p in np.flatnonzero(Dp.rows == ri)]
                if not has_free(ents):
                    dropped.append((c.name, k))
                    continue
                add_row_entries(row, ents)
                b_const.append(0.0)  # −r_k written per iteration
                nc_rows[k, ri] = row
                row += 1
        r0 += c.rows
    for idx in np.concatenate([nu_pos.ravel(), nu_neg.ravel()]):
        add_row_entries(row, [(int(idx), const(-1.0))])
        b_const.append(0.0)
        row += 1
    n_nonneg = row - n_zero
    cones.append(clarabel.NonnegativeConeT(n_nonneg))
    summary["nonneg"] = n_nonneg

    # 3. second-order cones
    for c in model.constraints:
        if c.kind != "soc":
            continue
        for k in resolve_where(c.where, K):
            block = []
            for r in range(c.rows):
                ents = [(xcol(k, j), const(-c.G_x[r, j])) for j in range(nx) if c.G_x[r, j] != 0]
                ents += [(int(u_index[k, j]), const(-c.G_u[r, j])) for j in range(nu) if c.G_u[r, j] != 0]
                block.append(ents)
            if not any(has_free(e) for e in block):
                dropped.append((c.name, k))
                continue
            for r, ents in enumerate(block):
                add_row_entries(row, ents)
                b_const.append(c.g_0[r])
                row += 1
            cones.append(clarabel.SecondOrderConeT(c.rows))
            summary["soc"] += 1
            summary["soc_rows"] += c.rows
    n_rows = row

    # --- resolve sources: constants live after the per-iteration arrays
    src = np.array(srcs, dtype=np.int64)
    is_const = src < 0
    src[is_const] = n_src + (-src[is_const] - 1)
    rows_a = np.array(rows, dtype=np.int64)
    cols_a = np.array(cols, dtype=np.int64)
    free = cols_a >= 0

    A, gather = _csc_with_gather(rows_a[free], cols_a[free], src[free], (n_rows, n_var))
    A_fixed, gather_fixed = _csc_with_gather(rows_a[~free], -cols_a[~free] - 1, src[~free],
                                             (n_rows, fixed_flat.size))

    # --- P: diagonal over free x and all u (explicit zeros kept so GPS can reuse the pattern)
    xs = np.sort(x_index[x_index >= 0])
    us = u_index.ravel()
    diag = np.concatenate([xs, us])
    P = sp.csc_matrix((np.zeros(diag.size), (diag, diag)), shape=(n_var, n_var))
    P.sort_indices()
    pos = np.full(n_var, -1, dtype=np.int64)
    # a diagonal CSC stores its entries in column order: the k-th smallest column is data[k]
    pos[np.sort(diag)] = np.arange(diag.size)
    P_x_pos = pos[x_index[x_index >= 0]]  # in row-major (k, j) order of the free entries
    P_u_pos = pos[us]

    # --- constant part of q: the original cost J and the ν weights
    q_const = np.zeros(n_var)
    cx, cu = problem.cost_running
    for k in range(K):
        for j in range(nx):
            cj = cx[j] + (problem.cost_terminal[j] if k == K - 1 else 0.0)
            if cj != 0 and x_index[k, j] >= 0:
                q_const[x_index[k, j]] += cj
        for j in range(nu):
            q_const[u_index[k, j]] += cu[j]

    return SubproblemStructure(
        K, nx, nu, n_var, x_index, u_index, nu_pos, nu_neg, fixed, final_values, nu_scale,
        A, A_fixed, gather, gather_fixed, len(consts), np.array(consts), fixed_flat,
        np.array(b_const), dyn_rows, nc_rows, dropped, cones, summary, P, P_x_pos, P_u_pos, q_const,
        Ap.nnz, Bp.nnz, Cp.nnz, Dp.nnz, n_src)


def _src(offset: int, k: int, nnz: int, p: int) -> int:
    """Index in the source vector of nonzero p of the node-k matrix."""
    return offset + k * nnz + int(p)


def _csc_with_gather(rows: np.ndarray, cols: np.ndarray, src: np.ndarray, shape: tuple[int, int]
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


@dataclass
class Solution:
    X: np.ndarray
    U: np.ndarray
    nu: np.ndarray            # (K-1, nx) virtual control
    status: str
    ipm_iterations: int
    solve_time: float         # Clarabel's own time [s]
    objective: float          # ½zᵀPz + qᵀz + constant of the penalty
    t_in_clarabel: float = float("nan")  # wall time inside Clarabel's calls: build/update + solve [s]


class Subproblem:
    """A Clarabel solver over a fixed structure, updated in place every iteration."""

    def __init__(self, problem: Problem, sym: SymbolicDiscretizer, settings: clarabel.DefaultSettings | None = None,
                 structure: SubproblemStructure | None = None):
        self.problem = problem
        self.st = structure or build_structure(problem, sym)
        self.settings = settings or clarabel_settings(**problem.ptr.get("clarabel", {}))
        st = self.st
        self.w_nu = float(problem.ptr["w_nu"])
        self.A = st.A.copy()
        self.P = st.P.copy()
        self.q = st.q_const.copy()
        self.b = st.b_const.copy()
        # per-iteration values first, then the constants (see build_structure); a working buffer
        # only: the subproblem itself is A.data, gathered from it at the commit
        self.source = np.concatenate([np.zeros(st.n_src), st.const_values])
        self.solver: clarabel.DefaultSolver | None = None
        self.x_fixed = np.zeros(st.fixed_flat_index.size)
        self._penalty_const = 0.0
        self._P_updated = False  # has update() sent P since the solver was built?
        # wall times of the last calls into Clarabel (constructor or update; solve)
        self.t_clarabel_write = self.t_clarabel_solve = float("nan")
        # index arrays and scratch reused by every write / unpack
        self._xf = np.zeros((st.K, st.nx))
        fin = ~np.isnan(st.final_values)
        self._xf[st.K - 1, fin] = st.final_values[fin]
        self._x_free = np.flatnonzero(st.x_index.ravel() >= 0)     # flat (k, j) of the free x
        self._x_free_var = st.x_index.ravel()[self._x_free]        # their variable indices
        self._nc_has = st.nc_rows >= 0
        self._u_var = st.u_index.ravel()
        self._x0_bytes = b""  # x_0 of the last committed write (b"": none yet)
        self._nc_rows = st.nc_rows[self._nc_has]
        self._fixed_rows = st.A_fixed.indices.astype(np.int64)
        self._fixed_cols = np.repeat(np.arange(st.A_fixed.shape[1]), np.diff(st.A_fixed.indptr))
        self._nu_q = np.zeros(st.n_var)
        self._nu_q[st.nu_pos.ravel()] = st.nu_scale
        self._nu_q[st.nu_neg.ravel()] = st.nu_scale
        self._q_base = st.q_const.copy()
        self._q_w_nu, self._q_nu = None, self._q_base  # q's constant part for the last w_ν
        self._P_weights: tuple[float, float] | None = None  # (w_x, w_u) written into P.data
        # ν = x_{k+1} − A_k x_k − B_k u_k − z_k from the nonzeros: flat gathers of x_k[col], u_k[col],
        # products, and one bincount into (k, row) (no BLAS call: it is slow on caches Clarabel just
        # evicted, ~130 µs against ~40)
        Ap, Bp = sym.A_pattern, sym.B_pattern
        k = np.arange(st.K - 1)[:, None]
        self._A_take = (k * st.nx + Ap.cols[None, :]).ravel()   # into X.ravel()
        self._B_take = (k * st.nu + Bp.cols[None, :]).ravel()   # into U.ravel()
        self._AB_rows = np.concatenate([(k * st.nx + Ap.rows[None, :]).ravel(), (k * st.nx + Bp.rows[None, :]).ravel()])

    def write(self, x0: np.ndarray, disc: Discretization, penalty: Penalty, w_nu: float | None = None,
              fresh: bool = False) -> None:
        """Write one iteration's values (paper eqs. 9–16) into A.data, b, q and P.data.

        ``fresh`` builds a new Clarabel solver instead of updating in place. Clarabel's ``update``
        keeps the equilibration scaling computed at the first solve, so the first write of every
        new trajectory is fresh: a trajectory's iterates then depend on its own history only, not
        on what the same worker solved before (the local pool and Dask give identical results).

        Everything is assembled into scratch arrays and checked for finiteness before anything is
        committed, so a rejected write leaves the previous subproblem (and the solver) intact.
        """
        st = self.st
        w_nu = self.w_nu if w_nu is None else float(w_nu)
        K = st.K
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (st.nx,):
            raise SubproblemError(f"x_0 must have shape ({st.nx},) (the model's states), got {x0.shape}")
        new_x0 = x0.tobytes() != self._x0_bytes  # (a bytes compare: ~20x array_equal)
        if new_x0:
            self._check_dropped(x0)  # x_0 is fixed within a PTR run: checked once per trajectory
        n_var_src = st.n_src
        a = (K - 1) * st.nnz_A_src
        b_ = a + (K - 1) * st.nnz_B_src
        c = b_ + K * st.nnz_C_src
        src = self.source
        np.negative(disc.A_nz.ravel(), out=src[:a])
        np.negative(disc.B_nz.ravel(), out=src[a:b_])
        src[b_:c] = disc.C_nz.ravel()
        src[c:n_var_src] = disc.D_nz.ravel()

        # fixed boundary values x_0 and the fixed final components move to b: b −= A_fixed x_fixed.
        # bincount over A_fixed's nonzeros in CSC order adds in the order of scipy's CSC matvec
        # (bitwise the same b) without its ~70 µs of call overhead.
        if new_x0:
            xf = self._xf.copy()
            xf[0] = x0
            x_fixed = xf.ravel()[st.fixed_flat_index]
        else:
            x_fixed = self.x_fixed
        fixed_data = src[st.gather_fixed]
        b = st.b_const.copy()
        b[st.dyn_rows.ravel()] = disc.z.ravel()
        b[self._nc_rows] = -disc.r[self._nc_has]
        b -= np.bincount(self._fixed_rows, weights=fixed_data * x_fixed[self._fixed_cols], minlength=b.size)

        # penalties: ½ zᵀ P z + qᵀ z  with  P = 2w on the diagonal, q = −2 w target
        free = self._x_free
        P_changed = (penalty.w_x, penalty.w_u) != self._P_weights
        if w_nu != self._q_w_nu:
            self._q_nu, self._q_w_nu = self._q_base + w_nu * self._nu_q, w_nu
        q = self._q_nu.copy()
        q[self._x_free_var] += -2.0 * penalty.w_x * penalty.x_target.ravel()[free]
        q[self._u_var] += -2.0 * penalty.w_u * penalty.u_target.ravel()
        # constant of the penalty: the free part from expanding the square, and the fixed entries'
        # deviation from their targets (not variables, but part of the penalty's value)
        xt, ut = penalty.x_target.ravel(), penalty.u_target.ravel()
        xt_free, dfix = xt[free], x_fixed - xt[st.fixed_flat_index]
        const = float(penalty.w_x * (xt_free @ xt_free + dfix @ dfix) + penalty.w_u * (ut @ ut))
        # One finiteness test for everything Clarabel would see (a sum is non-finite iff an entry
        # is, or it overflowed); the per-input diagnosis runs only when it fails.
        if not np.isfinite(np.sum(src[:n_var_src]) + np.sum(b) + np.sum(q) + const + np.sum(x0)
                           + penalty.w_x + penalty.w_u):
            self._raise_non_finite(x0, disc, penalty)

        # commit
        self.w_nu = w_nu
        np.take(src, st.gather, out=self.A.data)
        self.b, self.q = b, q
        if new_x0:
            self._xf = xf
            self.x_fixed[:] = x_fixed
            self._x0_bytes = x0.tobytes()
        if P_changed:
            self.P.data[st.P_x_pos] = 2.0 * penalty.w_x
            self.P.data[st.P_u_pos] = 2.0 * penalty.w_u
            self._P_weights = (penalty.w_x, penalty.w_u)
        self._penalty_const = const
        self.last_disc = disc
        t0 = time.perf_counter()
        if self.solver is None or fresh:
            self.solver = clarabel.DefaultSolver(self.P, self.q, self.A, self.b, st.cones, self.settings)
            self._P_updated = False
        else:
            # memoryviews, not the arrays: this Clarabel binding reads a numpy array element by
            # element as numpy scalars (0.47 ms for the four vectors here), a memoryview as plain
            # floats (0.19 ms); the values written are identical (tests/test_socp.py).
            # P changes only with the penalty weights, so after its first update it is sent only
            # then. (The first is always sent: the constructor's multi-pass equilibration and
            # update's one-shot scaling round differently, ~6e-9 in the solution, and sending it
            # keeps every iterate bitwise what it was; repeating an identical P changes nothing.)
            mv = memoryview
            update = {"q": mv(q), "A": mv(self.A.data), "b": mv(b)}
            if P_changed or not self._P_updated:
                update["P"] = mv(self.P.data)
                self._P_updated = True
            self.solver.update(**update)
        self.t_clarabel_write = time.perf_counter() - t0  # the constructor or update call

    def _raise_non_finite(self, x0: np.ndarray, disc: Discretization, penalty: Penalty) -> None:
        """Name the first input with a non-finite entry (the slow path of write's one-sum test)."""
        for name, arr in (("A_k", disc.A_nz), ("B_k", disc.B_nz), ("z_k", disc.z), ("C_k", disc.C_nz),
                          ("D_k", disc.D_nz), ("r_k", disc.r), ("x_0", x0), ("x target", penalty.x_target),
                          ("u target", penalty.u_target), ("penalty weights", np.array([penalty.w_x, penalty.w_u]))):
            if not np.all(np.isfinite(arr)):
                bad = np.argwhere(~np.isfinite(np.atleast_1d(arr)))[0].tolist()
                hint = ("the linearization of a non-convex constraint is undefined at the reference, e.g. "
                        "norm_2(T) at a zero thrust: start from a guess with nonzero input"
                        if name in ("C_k", "D_k", "r_k") else
                        "the reference left the region where the model is defined (mass <= 0? NaN guess?)")
                raise SubproblemError(f"non-finite value in {name} at index {bad}: {hint}")
        raise SubproblemError("the subproblem data overflow to inf (|values| near 1e308); check the scaling")

    def _check_dropped(self, x0: np.ndarray) -> None:
        """Constraints whose every variable is fixed are not rows; check the fixed values instead."""
        if not self.st.dropped:
            return
        model = self.problem.model
        K = self.st.K
        u0 = np.zeros(model.nu)
        for name, k in self.st.dropped:
            c = next(c for c in model.constraints if c.name == name)
            if c.kind == "nonconvex" or k not in (0, K - 1):
                continue
            x = x0 if k == 0 else np.where(np.isnan(self.st.final_values), 0.0, self.st.final_values)
            val = c.G_x @ x + c.G_u @ u0 + c.g_0
            bad = (val[0] < -1e-9 or np.linalg.norm(val[1:]) > val[0] + 1e-9) if c.kind == "soc" else np.any(val > 1e-9)
            if bad:
                where = "initial" if k == 0 else "final"
                raise SubproblemError(f"constraint {name!r} is violated by the fixed {where} state at node {k} "
                                      f"(value {np.round(val, 6).tolist()}); no trajectory can satisfy it")

    def solve(self) -> Solution:
        if self.solver is None:
            raise SubproblemError("write() must be called before solve()")
        t0 = time.perf_counter()
        sol = self.solver.solve()
        x = sol.x  # this binding's getter builds a Python list: part of getting Clarabel's answer
        self.t_clarabel_solve = time.perf_counter() - t0
        return self._unpack(sol, x)

    def _unpack(self, sol: object, x: list[float]) -> Solution:
        st = self.st
        z = np.fromiter(x, dtype=float, count=st.n_var)
        X = self._xf.copy()  # the fixed entries: x_0 and the fixed final values
        X.ravel()[self._x_free] = z[self._x_free_var]
        U = z[st.u_index]
        # The virtual control actually used: the dynamics residual ν_k = x_{k+1} − A_k x_k − B_k u_k − z_k.
        # It equals s_ν (ν⁺ − ν⁻) up to the zero cone's feasibility tolerance, which with a scaled ν
        # (s_ν < 1) is ~1e-9 per row: small, but not negligible next to ε_ν = 1e-6 summed over 420 rows.
        d = self.last_disc
        w = np.concatenate([d.A_nz.ravel() * X.ravel()[self._A_take], d.B_nz.ravel() * U.ravel()[self._B_take]])
        AX = np.bincount(self._AB_rows, weights=w, minlength=(st.K - 1) * st.nx).reshape(st.K - 1, st.nx)
        nu = X[1:] - AX - d.z
        return Solution(X, U, nu, str(sol.status), int(sol.iterations), float(sol.solve_time),
                        float(sol.obj_val) + self._penalty_const, self.t_clarabel_write + self.t_clarabel_solve)

    def save(self, path: str | Path) -> Path:
        """Dump the current subproblem (P, q, A, b, cones, settings) as JSON for replay."""
        path = Path(path)
        cones = [{"type": type(c).__name__, "dim": int(c.dim)} for c in self.st.cones]
        data = {
            "format": "gps-casadi subproblem v1 (Clarabel native form: min ½zᵀPz+qᵀz, Az+s=b, s∈K)",
            "P": _csc_json(self.P), "q": self.q.tolist(), "A": _csc_json(self.A), "b": self.b.tolist(),
            "cones": cones,
            "settings": {k: getattr(self.settings, k) for k in ("presolve_enable", "input_sparse_dropzeros",
                                                                 "tol_gap_abs", "tol_gap_rel", "tol_feas",
                                                                 "max_iter", "static_regularization_constant",
                                                                 "iterative_refinement_enable", "equilibrate_enable")},
        }
        path.write_text(json.dumps(data))
        return path


def _csc_json(M: sp.csc_matrix) -> dict:
    return {"shape": list(M.shape), "indptr": M.indptr.tolist(), "indices": M.indices.tolist(), "data": M.data.tolist()}


def load_saved(path: str | Path) -> tuple[sp.csc_matrix, np.ndarray, sp.csc_matrix, np.ndarray, list, dict]:
    """Read a subproblem written by :meth:`Subproblem.save` (for ``tools/replay_subproblem.py``)."""
    d = json.loads(Path(path).read_text())

    def csc(m: dict) -> sp.csc_matrix:
        return sp.csc_matrix((np.array(m["data"]), np.array(m["indices"]), np.array(m["indptr"])), shape=tuple(m["shape"]))

    make = {"ZeroConeT": clarabel.ZeroConeT, "NonnegativeConeT": clarabel.NonnegativeConeT,
            "SecondOrderConeT": clarabel.SecondOrderConeT}
    cones = [make[c["type"]](c["dim"]) for c in d["cones"]]
    return csc(d["P"]), np.array(d["q"]), csc(d["A"]), np.array(d["b"]), cones, d["settings"]
