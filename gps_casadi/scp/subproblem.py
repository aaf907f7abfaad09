"""The convex subproblem's values per iteration, and Clarabel kept updated in place.

The layout (variables, rows, cones, gather indices) is fixed once by
:func:`gps_casadi.scp.layout.build_layout`. :meth:`Subproblem.write` scatters the discretizer's
A_k, B_k, z_k, the linearized non-convex rows and the penalty targets into ``A.data``, ``b`` and
``q`` and hands them to :class:`ClarabelUpdates`, which calls Clarabel's in-place ``update``; the
sparsity pattern and the symbolic factorization are never rebuilt.

One builder serves both penalties (quadratic, so they go into P):
- PTR trust region:  w_tr (‖x − x̄‖² + ‖u − ū‖²)            (paper eq. 13)
- GPS policy region: w_trp ‖u_k − π_θ(x̄_k)‖²               (paper eq. 16)
as ``Penalty(w_x, w_u, x_target, u_target)``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp

from ..dynamics.discretize import Discretization, SymbolicDiscretizer
from ..dynamics.hessian import LagrangianHessian, hessian_support
from ..errors import SubproblemError
from ..spec.problem import Problem
from ..spec.settings import PTRSettings
from ..util.files import read_text
from .curvature import Curvature, projected_blocks
from .layout import RowBlock, SubproblemLayout, affine_data, buffers_enabled, build_layout
from .scaling import Scaling, make_scaling
from .solver import GOOD_STATUS, clarabel_settings


@dataclass(frozen=True, kw_only=True)
class SubproblemSettings:
    """The PTR settings a :class:`Subproblem` reads, and nothing more: it sees a ``PTRSettings``
    only through this record, so these fields are its cache key (gps_casadi.scp.workspace) and a
    new read is a new field here, never a key written beside it."""

    nu_scale: float  # ν = nu_scale (ν⁺ − ν⁻): the dynamics rows' vc columns and q's vc prices
    buffers: str  # virtual buffers on the linearized non-convex rows (new variables and rows)
    quaternion_final: str  # which final quaternion components are fixed (the variables)
    scaling: str | tuple  # S_x, S_u, S_s, σ_J: q's vc prices and the trust region's weights
    clarabel: tuple[tuple[str, Any], ...]  # the solver's settings
    w_nu: float  # the ν weight of a write that gives none
    curvature: str  # "lagrangian": P has room for the nodes' Lagrangian blocks (scp/curvature.py)

    @classmethod
    def of(cls, ptr: PTRSettings | SubproblemSettings) -> SubproblemSettings:
        """The fields of ``ptr`` this record declares (``ptr`` itself when it is one)."""
        if isinstance(ptr, SubproblemSettings):
            return ptr
        return cls(**{f.name: getattr(ptr, f.name) for f in dataclasses.fields(cls)})


@dataclass
class Penalty:
    """Σ_k Σ_j w_x,j (x_k,j − x_target,k,j)² + Σ_k Σ_j w_u,j (u_k,j − u_target,k,j)² + w_t (t_f − t_target)²
    (targets: (K, nx), (K, nu)); a weight w_x, w_u is one number for every column or one per
    column; the time term only with a free final time."""

    w_x: float | np.ndarray
    w_u: float | np.ndarray
    x_target: np.ndarray
    u_target: np.ndarray
    w_t: float = 0.0
    t_target: float = 0.0

    @classmethod
    def trust_region(
        cls,
        w_tr: float,
        X_ref: np.ndarray,
        U_ref: np.ndarray,
        t_f: float | None = None,
        *,
        scaling: Scaling | None = None,
    ) -> Penalty:
        """PTR: w_tr (‖x − x̄‖² + ‖u − ū‖² + (t_f − t̄_f)²), the last with a free final time; with
        ``scaling`` the state and input terms take their scaled form
        σ_J w_tr (‖S_x⁻¹(x − x̄)‖² + ‖S_u⁻¹(u − ū)‖²) (gps_casadi.scp.scaling)."""
        w_x, w_u = (w_tr, w_tr) if scaling is None else scaling.trust_weights(w_tr)
        if t_f is None:
            return cls(w_x, w_u, X_ref, U_ref)
        return cls(w_x, w_u, X_ref, U_ref, w_tr, float(t_f))

    @classmethod
    def policy(cls, w_trp: float, X_ref: np.ndarray, U_policy: np.ndarray, t_policy: float | None = None) -> Penalty:
        """GPS: w_trp (‖u_k − π_θ(x̄_k)‖² + (t_f − π_t(x_0))²) (no state term; the time term with
        a free final time, π_t the policy's time head)."""
        if t_policy is None:
            return cls(0.0, w_trp, X_ref, U_policy)
        return cls(0.0, w_trp, X_ref, U_policy, w_trp, float(t_policy))

    def value(self, X: np.ndarray, U: np.ndarray, t_f: float | None = None) -> float:
        if np.ndim(self.w_x) == 0 and np.ndim(self.w_u) == 0:
            v = float(self.w_x * np.sum((X - self.x_target) ** 2) + self.w_u * np.sum((U - self.u_target) ** 2))
        else:
            v = float(np.sum(self.w_x * (X - self.x_target) ** 2) + np.sum(self.w_u * (U - self.u_target) ** 2))
        return v + (self.w_t * (t_f - self.t_target) ** 2 if t_f is not None else 0.0)

    @property
    def key(self) -> tuple[bytes, bytes, float]:
        """The weights as bytes (and w_t): P changes iff this does."""
        return (
            np.asarray(self.w_x, dtype=float).tobytes(),
            np.asarray(self.w_u, dtype=float).tobytes(),
            float(self.w_t),
        )

    @property
    def per_column(self) -> bool:
        return bool(np.ndim(self.w_x) or np.ndim(self.w_u))


@dataclass
class Solution:
    X: np.ndarray
    U: np.ndarray
    vc: np.ndarray  # (K-1, nx) virtual control
    status: str
    ipm_iterations: int
    solve_time: float  # Clarabel's own time [s]
    objective: float  # ½zᵀPz + qᵀz + constant of the penalty
    t_in_clarabel: float = float("nan")  # wall time inside Clarabel's calls: build/update + solve [s]
    vb: np.ndarray | None = None  # (K, ns) virtual buffers used: pos(C_k x_k + D_k u_k + r_k)
    t_f: float | None = None  # the free final time (None: fixed)
    # the status with which the in-place updated solver failed before a new solver (its own
    # equilibration) solved this subproblem again (Subproblem.solve, record 0047); "" otherwise
    refreshed: str = ""


def usable(sol: Solution) -> bool:
    """A good status and finite values: a solution an SCP step can take."""
    return sol.status in GOOD_STATUS and bool(np.all(np.isfinite(sol.X)) and np.all(np.isfinite(sol.U)))


class ClarabelUpdates:
    """A Clarabel solver kept in step with (P, q, A, b) by in-place updates, and timed.

    Memoryviews, not the arrays, go to ``update``: this Clarabel binding reads a numpy array
    element by element as numpy scalars (0.47 ms for the four vectors here), a memoryview as
    plain floats (0.19 ms); the values written are identical (tests/test_subproblem.py). P changes only
    with the penalty weights, so after its first update it is sent only then. (The first is
    always sent: the constructor's multi-pass equilibration and update's one-shot scaling round
    differently, ~6e-9 in the solution, and sending it keeps every iterate bitwise what it was;
    repeating an identical P changes nothing.)

    A ``fresh`` request (the first write of a trajectory) builds a new solver only while
    Clarabel equilibrates: the equilibration scaling is the one state a solver carries from one
    problem to the next. With ``equilibrate_enable = False`` an update solves bitwise what a new
    solver would (tests/test_subproblem.py), so the solver is kept: a new trajectory then costs an
    update (~0.3 ms) instead of a construction (~2.3 ms: KKT assembly and ordering).
    """

    def __init__(self, cones: list, settings: clarabel.DefaultSettings):
        self.cones = cones
        self.settings = settings
        self.solver: clarabel.DefaultSolver | None = None
        self._P_sent = False  # has update() sent P since the solver was built?
        self.updated = False  # has the solver been updated in place since it was built?
        self.t_write = self.t_solve = float("nan")  # wall time of the last calls into Clarabel

    def send(
        self, P: sp.csc_matrix, q: np.ndarray, A: sp.csc_matrix, b: np.ndarray, P_changed: bool, fresh: bool
    ) -> None:
        """Build a solver (first time, or ``fresh``) or update the one there is."""
        t0 = time.perf_counter()
        if self.solver is None or (fresh and self.settings.equilibrate_enable):
            self.solver = clarabel.DefaultSolver(P, q, A, b, self.cones, self.settings)
            self._P_sent = self.updated = False
        else:
            self.updated = True
            mv = memoryview
            update = {"q": mv(q), "A": mv(A.data), "b": mv(b)}  # type: ignore[arg-type]  # numpy: no __buffer__ stub before 3.12
            if P_changed or not self._P_sent:
                update["P"] = mv(P.data)
                self._P_sent = True
            self.solver.update(**update)
        self.t_write = time.perf_counter() - t0

    def solve(self) -> tuple[object, list[float]]:
        """Clarabel's solution and its x (this binding's getter builds a Python list: part of
        getting Clarabel's answer, so it is timed with the solve)."""
        if self.solver is None:
            raise SubproblemError("write() must be called before solve()")
        t0 = time.perf_counter()
        sol = self.solver.solve()
        x = sol.x
        self.t_solve = time.perf_counter() - t0
        return sol, x

    @property
    def t_in_clarabel(self) -> float:
        return self.t_write + self.t_solve

    @property
    def rebuild_may_help(self) -> bool:
        """Whether a new solver could solve the data differently from this one: it was updated
        in place since it was built and Clarabel equilibrates. ``update`` keeps the equilibration
        scaling computed for the data the solver was built with; without equilibration an update
        solves bitwise what a new solver would (tests/test_subproblem.py)."""
        return self.updated and bool(self.settings.equilibrate_enable)


class Subproblem:
    """The subproblem of one problem: its values per iteration, over a fixed layout."""

    def __init__(
        self,
        problem: Problem,
        sym: SymbolicDiscretizer,
        ptr: PTRSettings | SubproblemSettings | None = None,
        settings: clarabel.DefaultSettings | None = None,
        layout: SubproblemLayout | None = None,
    ):
        # ``ptr`` (default: the problem's own) is read through SubproblemSettings only
        ptr = SubproblemSettings.of(ptr if ptr is not None else problem.ptr)
        self.key = ptr
        self.problem = problem
        self.sym = sym
        self.lay = layout or build_layout(
            problem,
            sym,
            ptr.nu_scale,
            buffers_enabled(ptr.buffers, sym),
            ptr.quaternion_final,
            curvature=hessian_support(problem.model, problem.t_f, problem.K, problem.substeps)
            if ptr.curvature == "lagrangian"
            else None,
        )
        lay, var = self.lay, self.lay.var
        self.scaling = make_scaling(problem, sym, ptr.scaling)
        self.settings = settings or clarabel_settings(**dict(ptr.clarabel))
        self.clarabel = ClarabelUpdates(lay.cones, self.settings)
        self.w_nu = float(ptr.w_nu)
        self.A = lay.A.copy()
        self.P = lay.penalty.P.copy()
        self.q = lay.q_cost.copy()
        self.b = lay.b_const.copy()
        # per-iteration values first, then the constants (see build_layout); a working buffer
        # only: the subproblem itself is A.data, gathered from it at the commit
        self.source = np.concatenate([np.zeros(lay.off.n), lay.const_values])
        self.x_fixed = np.zeros(var.fixed_flat_index.size)
        self._penalty_const = 0.0
        # index arrays and scratch reused by every write / unpack
        self._xf = np.zeros((var.K, var.nx))
        fin = ~np.isnan(var.final_values)
        self._xf[var.K - 1, fin] = var.final_values[fin]
        self._x_free = np.flatnonzero(var.x_index.ravel() >= 0)  # flat (k, j) of the free x
        self._x_free_var = var.x_index.ravel()[self._x_free]  # their variable indices
        self._nc_has = lay.nc_rows >= 0
        self._u_var = var.u_index.ravel()
        self._x0_bytes = b""  # x_0 of the last committed write (b"": none yet)
        self._nc_rows = lay.nc_rows[self._nc_has]
        self._fixed_rows = lay.A_fixed.indices.astype(np.int64)
        self._fixed_cols = np.repeat(np.arange(lay.A_fixed.shape[1]), np.diff(lay.A_fixed.indptr))
        self._vc_q = self._vc_prices()
        self.last_solution: Any = None  # Clarabel's last answer, untyped (diagnosis of a failure)
        self._q_w_nu: float | None = None  # q's constant part for the last w_ν
        self._q_vc = self.q
        # Penalty.key of the weights in P.data, and the Δt̄ a running quadratic is scaled by there
        self._P_weights: tuple[tuple[bytes, bytes, float], float | None] | None = None
        self.last_disc: Discretization | None = None
        self.curvature: Curvature | None = None  # the Lagrangian term of the last write (None: none)
        self._vc_gathers(sym)

    def _vc_prices(self) -> np.ndarray:
        """q's factor of w_ν: s_vc on vc± and on the buffers (priced like the virtual control),
        times σ_J / S_x,j and σ_J / S_s,i with scaling (w_ν Σ‖S_x⁻¹ ν‖₁ + Σ vb / S_s)."""
        lay, var, sc = self.lay, self.lay.var, self.scaling
        vc_q = np.zeros(var.n_var)
        if sc.identity:
            vc_q[var.vc_pos.ravel()] = lay.vc_scale
            vc_q[var.vc_neg.ravel()] = lay.vc_scale
            vc_q[var.buffer_columns] = lay.vc_scale
            return vc_q
        price = lay.vc_scale * np.broadcast_to(sc.vc_price(), var.vc_pos.shape)
        vc_q[var.vc_pos.ravel()] = price.ravel()
        vc_q[var.vc_neg.ravel()] = price.ravel()
        if var.vb_index is not None:
            has = var.vb_index >= 0
            vc_q[var.vb_index[has]] = lay.vc_scale * np.broadcast_to(sc.vb_price(), has.shape)[has]
        return vc_q

    def _vc_gathers(self, sym: SymbolicDiscretizer) -> None:
        """Index arrays of :meth:`virtual_control`: flat gathers of x_k[col], u_k[col] and the
        (k, row) each product adds to (no BLAS call: it is slow on caches Clarabel just evicted,
        ~130 µs against ~40)."""
        var = self.lay.var
        Ap, Bp = sym.A_pattern, sym.B_pattern
        k = np.arange(var.K - 1)[:, None]
        self._A_take = (k * var.nx + Ap.cols[None, :]).ravel()  # into X.ravel()
        self._B_take = (k * var.nu + Bp.cols[None, :]).ravel()  # into U.ravel()
        self._AB_rows = np.concatenate(
            [(k * var.nx + Ap.rows[None, :]).ravel(), (k * var.nx + Bp.rows[None, :]).ravel()]
        )

    def virtual_control(
        self, X: np.ndarray, U: np.ndarray, disc: Discretization | None = None, t_f: float | None = None
    ) -> np.ndarray:
        """vc_k = x_{k+1} − A_k x_k − B_k u_k (− S_k t_f) − z_k (K-1, nx), on the linearization
        ``disc`` (default: the last written one), from the nonzeros by one bincount."""
        d = disc if disc is not None else self.last_disc
        if d is None:
            raise SubproblemError("virtual_control needs a discretization: write() one first")
        var = self.lay.var
        w = np.concatenate([d.A_nz.ravel() * X.ravel()[self._A_take], d.B_nz.ravel() * U.ravel()[self._B_take]])
        # float with weights (numpy's stub says an int array)
        AX: np.ndarray = np.bincount(self._AB_rows, weights=w, minlength=(var.K - 1) * var.nx).reshape(
            var.K - 1, var.nx
        )
        if d.S_nz is not None:  # free final time: + S_k t_f
            AX[:, self.sym.time_pattern().rows] += d.S_nz * (d.reference_t_f() if t_f is None else t_f)
        return X[1:] - AX - d.z

    @property
    def buffered(self) -> bool:
        """Whether the non-convex rows carry virtual buffers (``ptr.buffers`` resolved)."""
        return self.lay.var.vb_index is not None

    def linearized_violation(
        self, X: np.ndarray, U: np.ndarray, disc: Discretization | None = None, t_f: float | None = None
    ) -> np.ndarray:
        """pos(C_k x_k + D_k u_k (+ E_k t_f) + r_k) (K, ns): by how much (X, U) (and a free t_f)
        leaves the linearized non-convex rows of ``disc`` (default: the last written). With buffers
        these are the buffers actually used, 0 on rows the layout left out (no free variable)."""
        d = disc if disc is not None else self.last_disc
        if d is None:
            raise SubproblemError("linearized_violation needs a discretization: write() one first")
        Cp, Dp = self.sym.C_pattern, self.sym.D_pattern
        K, ns = d.r.shape
        k = np.arange(K)[:, None] * ns
        rows = np.concatenate([(k + Cp.rows[None, :]).ravel(), (k + Dp.rows[None, :]).ravel()])
        w = np.concatenate([(d.C_nz * X[:, Cp.cols]).ravel(), (d.D_nz * U[:, Dp.cols]).ravel()])
        lin: np.ndarray = d.r + np.bincount(rows, weights=w, minlength=K * ns).reshape(K, ns)
        if d.E_nz is not None and d.E_pattern is not None:  # free final time: + E_k t_f
            lin[:, d.E_pattern.rows] += d.E_nz * (d.reference_t_f() if t_f is None else t_f)
        return np.where(self._nc_has, np.maximum(lin, 0.0), 0.0)

    def write(
        self,
        x0: np.ndarray,
        disc: Discretization,
        penalty: Penalty,
        w_nu: float | None = None,
        fresh: bool = False,
        curvature: Curvature | None = None,
    ) -> None:
        """Write one iteration's values (paper eqs. 9–16) into A.data, b, q and P.data, with the
        virtual-control weight ``w_nu`` (default: the settings' w_ν) and, with ``ptr.curvature:
        lagrangian``, the Lagrangian's term ½ Σ_k Δ_kᵀ H_k⁺ Δ_k about its reference
        (gps_casadi.scp.curvature; None: none this time).

        ``fresh`` builds a new Clarabel solver instead of updating in place. Clarabel's ``update``
        keeps the equilibration scaling computed at the first solve, so the first write of every
        new trajectory is fresh: a trajectory's iterates then depend on its own history only, not
        on what the same worker solved before (the local pool and Dask give identical results).

        Everything is assembled into scratch arrays and checked for finiteness before anything is
        committed, so a rejected write leaves the previous subproblem (and the solver) intact.
        """
        lay, var = self.lay, self.lay.var
        w_nu = self.w_nu if w_nu is None else float(w_nu)
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (var.nx,):
            raise SubproblemError(f"x_0 must have shape ({var.nx},) (the model's states), got {x0.shape}")
        if (var.t_f_index >= 0) != (disc.S_nz is not None):
            raise SubproblemError("the discretization and the subproblem disagree on a free final time")
        new_x0 = x0.tobytes() != self._x0_bytes  # (a bytes compare: ~20x array_equal)
        if new_x0:
            self._check_dropped(x0)  # x_0 is fixed within a PTR run: checked once per trajectory
        src = self._write_sources(disc)
        xf, x_fixed = self._fixed_values(x0, new_x0)
        b = self._b(disc, src, x_fixed)
        q, const = self._q(penalty, w_nu, x_fixed)
        P_run: np.ndarray | None = None  # the running quadratic's P data at Δt = 1 (free final time)
        P_scale: float | None = None  # ... and the Δt̄ it is scaled by
        if lay.running is not None:
            dt_ref, c_run = self._running(disc, q, x_fixed)
            const += c_run
            if lay.running.P_data is not None:
                P_run, P_scale = lay.running.P_data, dt_ref
        if curvature is not None:
            if lay.curvature is None:
                raise SubproblemError("a curvature term was written to a subproblem without ptr.curvature: lagrangian")
            const += self._curvature_q(curvature, q)
        # One finiteness test for everything Clarabel would see (a sum is non-finite iff an entry
        # is, or it overflowed); the per-input diagnosis runs only when it fails.
        if not np.isfinite(
            np.sum(src[: lay.off.n])
            + np.sum(b)
            + np.sum(q)
            + const
            + np.sum(x0)
            + np.sum(penalty.w_x)
            + np.sum(penalty.w_u)
            + (sum(float(np.sum(H)) for H in curvature.blocks) if curvature is not None else 0.0)
        ):
            self._raise_non_finite(x0, disc, penalty)

        # commit (w_nu is not kept: a write without one uses the settings' w_ν, whatever came before)
        np.take(src, lay.gather, out=self.A.data)
        self.b, self.q = b, q
        if new_x0:
            self._xf = xf
            self.x_fixed[:] = x_fixed
            self._x0_bytes = x0.tobytes()
        # P changes with the penalty's weights and, with a running quadratic and a free final
        # time, with Δt̄ (a fixed final time's P is never sent again after the first write)
        key = (penalty.key, P_scale)
        # the curvature's blocks change every write: P is then written in full each time
        P_changed = key != self._P_weights or lay.curvature is not None
        if P_changed:
            self._write_P(penalty, P_run, P_scale, curvature)
            self._P_weights = key
        self._penalty_const = const
        self.last_disc = disc
        self.curvature = curvature
        self.clarabel.send(self.P, self.q, self.A, self.b, P_changed, fresh)

    def _write_P(
        self, penalty: Penalty, P_run: np.ndarray | None, P_scale: float | None, curvature: Curvature | None
    ) -> None:
        """P.data: the quadratic cost (and a free final time's running quadratic at Δt̄), the
        penalty's diagonal and, with one, the curvature's blocks."""
        lay = self.lay
        w_x, w_u = self._entry_weights(penalty)
        base = lay.penalty.base  # the quadratic cost's P shares the pattern (layout.py)
        if P_run is not None and P_scale is not None and base is not None:
            base = base + P_scale * P_run  # every entry: the running quadratic is off the diagonal too
            self.P.data[:] = base
        elif lay.curvature is not None and base is not None:
            self.P.data[:] = base  # the last write's curvature off the diagonal, cleared
        if base is None:
            self.P.data[lay.penalty.x_pos] = 2.0 * w_x
            self.P.data[lay.penalty.u_pos] = 2.0 * w_u
        else:
            self.P.data[lay.penalty.x_pos] = base[lay.penalty.x_pos] + 2.0 * w_x
            self.P.data[lay.penalty.u_pos] = base[lay.penalty.u_pos] + 2.0 * w_u
        if lay.penalty.t_pos >= 0:
            t_base = base[lay.penalty.t_pos] if base is not None else 0.0
            self.P.data[lay.penalty.t_pos] = t_base + 2.0 * penalty.w_t
        if curvature is not None:
            self._curvature_P(curvature)

    def _curvature_q(self, curvature: Curvature, q: np.ndarray) -> float:
        """½ΔᵀH⁺Δ = ½zᵀH⁺z − (H⁺z̄)ᵀz + ½z̄ᵀH⁺z̄ over each node's free entries: q −= H⁺z̄ in place;
        returns the constant."""
        pat = self.lay.curvature
        assert pat is not None
        const = 0.0
        for k, (Hk, idx, loc) in enumerate(zip(curvature.blocks, pat.index, pat.local, strict=True)):
            zk = np.concatenate([curvature.X[k], curvature.U[k]])[loc]
            g = Hk @ zk
            q[idx] -= g
            const += 0.5 * float(zk @ g)
        return const

    def _curvature_P(self, curvature: Curvature) -> None:
        """P.data += H⁺'s upper triangles (P is ½zᵀPz's: an entry is H⁺'s own)."""
        pat = self.lay.curvature
        assert pat is not None
        for Hk, (a, b), pos in zip(curvature.blocks, pat.pairs, pat.pos, strict=True):
            self.P.data[pos] += Hk[a, b]

    def lagrangian_curvature(
        self, hessian: LagrangianHessian, X: np.ndarray, U: np.ndarray, eps_nu: float
    ) -> Curvature | None:
        """The :class:`Curvature` at the reference (X, U) from the multipliers of the last solve,
        or None when there is none to use: no solve yet, a failed one, or one that needed
        Σ‖S_x⁻¹ν‖₁ > ε_ν (gps_casadi/scp/curvature.py). The caller says whether that solve was
        this trajectory's."""
        sol, lay = self.last_solution, self.lay
        if sol is None or lay.curvature is None or str(sol.status) not in GOOD_STATUS:
            return None
        z, x = np.asarray(sol.z), np.asarray(sol.x)
        var = lay.var
        vc = lay.vc_scale * (x[var.vc_pos] - x[var.vc_neg])
        if not np.all(np.isfinite(z)) or self.scaling.virtual_control(vc) > eps_nu:
            return None
        has = lay.nc_rows >= 0
        mu = np.where(has, z[np.maximum(lay.nc_rows, 0)], 0.0) if has.size else None
        H = hessian.blocks(X, U, z[lay.dyn_rows], mu)
        return Curvature(projected_blocks(H, self.scaling, lay.curvature.local), np.array(X), np.array(U))

    def curvature_value(self, X: np.ndarray, U: np.ndarray) -> float:
        """The last write's Lagrangian term ½ Σ_k Δ_kᵀ H_k⁺ Δ_k at (X, U) (0 without one)."""
        if self.curvature is None or self.lay.curvature is None:
            return 0.0
        return self.curvature.value(X, U, self.lay.curvature.local)

    def _entry_weights(self, penalty: Penalty) -> tuple[float | np.ndarray, float | np.ndarray]:
        """The weights per free x entry (row-major (k, j), P's x_pos order) and per u entry, or
        the scalars themselves when the penalty has one weight for every column."""
        if not penalty.per_column:
            return penalty.w_x, penalty.w_u
        var = self.lay.var
        w_x = np.broadcast_to(penalty.w_x, (var.K, var.nx)).ravel()[self._x_free]
        return w_x, np.broadcast_to(penalty.w_u, (var.K, var.nu)).ravel()

    def _write_sources(self, disc: Discretization) -> np.ndarray:
        """The per-iteration values in source order: −A_k, −B_k, C_k, D_k nonzeros (eqs. 9, 11)."""
        off = self.lay.off
        src = self.source
        np.negative(disc.A_nz.ravel(), out=src[off.A : off.B])
        np.negative(disc.B_nz.ravel(), out=src[off.B : off.C])
        src[off.C : off.D] = disc.C_nz.ravel()
        s_end = off.E if off.nnz_E else off.n
        src[off.D : off.S if off.nnz_S else s_end] = disc.D_nz.ravel()
        if off.nnz_S:
            np.negative(disc.S_nonzeros().ravel(), out=src[off.S : s_end])
        if off.nnz_E and disc.E_nz is not None:  # the between-node rows' E_k = ∂s/∂t_f (free t_f)
            src[off.E : off.n] = disc.E_nz.ravel()
        return src

    def _fixed_values(self, x0: np.ndarray, new_x0: bool) -> tuple[np.ndarray, np.ndarray]:
        """The fixed x entries (x_0 and the fixed final values) in A_fixed's column order."""
        if not new_x0:
            return self._xf, self.x_fixed
        xf = self._xf.copy()
        xf[0] = x0
        return xf, xf.ravel()[self.lay.var.fixed_flat_index]

    def _b(self, disc: Discretization, src: np.ndarray, x_fixed: np.ndarray) -> np.ndarray:
        """b: z_k on the dynamics rows, −r_k on the non-convex rows, minus A_fixed x_fixed.

        The fixed values' columns move to b: b −= A_fixed x_fixed. A bincount over A_fixed's
        nonzeros in CSC order adds in the order of scipy's CSC matvec (bitwise the same b)
        without its ~70 µs of call overhead."""
        lay = self.lay
        b = lay.b_const.copy()
        b[lay.dyn_rows.ravel()] = disc.z.ravel()
        b[self._nc_rows] = -disc.r[self._nc_has]
        fixed_data = src[lay.gather_fixed]
        b -= np.bincount(self._fixed_rows, weights=fixed_data * x_fixed[self._fixed_cols], minlength=b.size)
        return b

    def _q(self, penalty: Penalty, w_nu: float, x_fixed: np.ndarray) -> tuple[np.ndarray, float]:
        """q = q_J + w_ν s_vc 1_vc − 2 w target, and the penalty's constant (plus, with a
        quadratic cost, its terms in the boundary values: q_fixed x_fixed and a constant).

        ½ zᵀ P z + qᵀ z with P = 2w on the diagonal and q = −2 w target; the constant is the
        free part from expanding the square plus the fixed entries' deviation from their targets
        (not variables, but part of the penalty's value)."""
        if w_nu != self._q_w_nu:
            self._q_vc, self._q_w_nu = self.lay.q_cost + w_nu * self._vc_q, w_nu
        q = self._q_vc.copy()
        quad = self.lay.quadratic
        if quad is not None:  # a quadratic cost coupling free and boundary values
            q += quad.q_fixed @ x_fixed
        free = self._x_free
        w_x, w_u = self._entry_weights(penalty)
        q[self._x_free_var] += -2.0 * w_x * penalty.x_target.ravel()[free]
        q[self._u_var] += -2.0 * w_u * penalty.u_target.ravel()
        xt, ut = penalty.x_target.ravel(), penalty.u_target.ravel()
        fixed = self.lay.var.fixed_flat_index
        xt_free, dfix = xt[free], x_fixed - xt[fixed]
        if not penalty.per_column:
            const = float(penalty.w_x * (xt_free @ xt_free + dfix @ dfix) + penalty.w_u * (ut @ ut))
        else:
            var = self.lay.var
            w_fix = np.broadcast_to(penalty.w_x, (var.K, var.nx)).ravel()[fixed]
            const = float(w_x @ xt_free**2 + w_fix @ dfix**2 + w_u @ ut**2)
        if quad is not None:
            const += quad.constant(x_fixed)
        if self.lay.var.t_f_index >= 0:  # w_t (t_f − t_target)²
            q[self.lay.var.t_f_index] += -2.0 * penalty.w_t * penalty.t_target
            const += penalty.w_t * penalty.t_target**2
        return q, const

    def _running(self, disc: Discretization, q: np.ndarray, x_fixed: np.ndarray) -> tuple[float, float]:
        """Free final time: the running cost linearized about the reference (spec/cost.py),

            Δt · R(z) ≈ Δt̄ R(z) + R(z̄) (Δt − Δt̄),   Δt = t_f / (K − 1),  Δt̄ = t̄_f / (K − 1),

        added to ``q`` in place (Δt̄ times the running q, and R(z̄) / (K − 1) on t_f); returns
        (Δt̄, the objective's constant: Δt̄ times R's boundary-value part, minus R(z̄) Δt̄). The
        running quadratic's P is scaled by Δt̄ in write()."""
        run, var, problem = self.lay.running, self.lay.var, self.problem
        assert run is not None
        X_ref, U_ref, t_ref = disc.reference()
        dt_ref = t_ref / (var.K - 1)
        R_ref = problem.running_sum(X_ref, U_ref)
        q += dt_ref * run.q
        if run.quadratic is not None:
            q += dt_ref * (run.quadratic.q_fixed @ x_fixed)
        q[var.t_f_index] += R_ref / (var.K - 1)
        return dt_ref, dt_ref * run.constant(x_fixed, problem) - R_ref * dt_ref

    def _raise_non_finite(self, x0: np.ndarray, disc: Discretization, penalty: Penalty) -> None:
        """Name the first input with a non-finite entry (the slow path of write's one-sum test):
        the reference first (a NaN guess), then what the dynamics and constraints made of it."""
        for name, arr in (
            ("x_0", x0),
            ("x target", penalty.x_target),
            ("u target", penalty.u_target),
            ("penalty weights", np.concatenate([np.ravel(penalty.w_x), np.ravel(penalty.w_u)])),
            ("A_k", disc.A_nz),
            ("B_k", disc.B_nz),
            ("S_k", disc.S_nz if disc.S_nz is not None else 0.0),
            ("z_k", disc.z),
            ("C_k", disc.C_nz),
            ("D_k", disc.D_nz),
            ("r_k", disc.r),
        ):
            if not np.all(np.isfinite(arr)):
                bad = np.argwhere(~np.isfinite(np.atleast_1d(arr)))[0].tolist()
                if name in ("C_k", "D_k", "r_k"):
                    hint = (
                        f"the linearization of non-convex constraint {self._nonconvex_at(name, bad)} is "
                        "undefined at the reference (gps_casadi.scp.linearization.linearize moves such "
                        "points; this write was given the raw discretization)"
                    )
                elif name in ("x_0", "x target", "u target", "penalty weights"):
                    hint = "the initial state, the reference (the initial guess) or a weight is not finite"
                else:
                    hint = self._undefined_dynamics_hint(penalty.x_target, bad[0])
                raise SubproblemError(f"non-finite value in {name} at index {bad}: {hint}")
        raise SubproblemError("the subproblem data overflow to inf (|values| near 1e308); check the scaling")

    def _undefined_dynamics_hint(self, X_ref: np.ndarray, k: int) -> str:
        """Why the dynamics are not finite at the (finite) reference of node ``k``: for a model
        with a mass state ``m`` (the rocket divides by it) a mass <= 0 there is named, otherwise
        the reference's largest component."""
        names = self.problem.model.state_names
        x = np.asarray(X_ref, dtype=float)
        if x.ndim != 2 or not 0 <= k < len(x):
            return "the reference left the region where the model's dynamics are defined"
        if "m" in names and x[k, names.index("m")] <= 0:
            return f"the reference's mass m = {x[k, names.index('m')]:.3g} <= 0 at node {k}"
        j = int(np.argmax(np.abs(x[k])))
        return (
            f"the reference left the region where the model's dynamics are defined at node {k} "
            f"(its largest component {names[j]} = {x[k, j]:.3g})"
        )

    def _nonconvex_at(self, name: str, index: list[int]) -> str:
        """'obstacle' at node 10: the constraint and node of an entry of C_k / D_k nonzeros or r_k."""
        k, p = index
        row = p if name == "r_k" else int((self.sym.C_pattern if name == "C_k" else self.sym.D_pattern).rows[p])
        cname, r = self.sym.nonconvex_row(row)
        return f"{cname!r}" + (f" (row {r})" if r else "") + f" at node {k}"

    def _check_dropped(self, x0: np.ndarray) -> None:
        """Constraints whose every variable is fixed are not rows; check the fixed values instead."""
        if not self.lay.dropped:
            return
        model = self.problem.model
        var = self.lay.var
        u0 = np.zeros(model.nu)
        for name, k in self.lay.dropped:
            c = next(c for c in model.constraints if c.name == name)
            if c.kind == "nonconvex" or k not in (0, var.K - 1):
                continue
            x = x0 if k == 0 else np.where(np.isnan(var.final_values), 0.0, var.final_values)
            G_x, G_u, g_0 = affine_data(c)
            val = G_x @ x + G_u @ u0 + g_0
            bad = (val[0] < -1e-9 or np.linalg.norm(val[1:]) > val[0] + 1e-9) if c.kind == "soc" else np.any(val > 1e-9)
            if bad:
                where = "initial" if k == 0 else "final"
                raise SubproblemError(
                    f"constraint {name!r} is violated by the fixed {where} state at node {k} "
                    f"(value {np.round(val, 6).tolist()}); no trajectory can satisfy it"
                )

    def solve(self) -> Solution:
        """Clarabel's solution of the subproblem last written.

        A solution that is not :func:`usable` from a solver updated in place, where Clarabel
        equilibrates, is solved again at once by a new solver built from the same data, and
        carries the first status in ``refreshed`` (decision record 0047). Why: ``update`` keeps
        the equilibration scaling of the data the solver was built with (a trajectory's first
        subproblem, at the first w_tr), and the adaptive trust region lowers w_tr, the trust
        block of P with it, by up to 1e5; the planar quadrotor's subproblem that the updated
        solver failed with NumericalError, replayed by a new solver, is solved in 21 IPM
        iterations. A failure of the new solver too is the caller's (PTR's retries)."""
        sol, x = self.clarabel.solve()
        out = self._unpack(sol, x)
        if usable(out) or not self.clarabel.rebuild_may_help:
            return out
        t_first = self.clarabel.t_in_clarabel
        self.clarabel.send(self.P, self.q, self.A, self.b, P_changed=True, fresh=True)
        sol, x = self.clarabel.solve()
        again = self._unpack(sol, x)
        again.refreshed = out.status
        again.t_in_clarabel += t_first  # both solvers' time in Clarabel
        return again

    def _unpack(self, sol: Any, x: list[float]) -> Solution:  # Clarabel's solution object is untyped
        var = self.lay.var
        z = np.fromiter(x, dtype=float, count=var.n_var)
        X = self._xf.copy()  # the fixed entries: x_0 and the fixed final values
        X.ravel()[self._x_free] = z[self._x_free_var]
        U = z[var.u_index]
        # The virtual control actually used: the dynamics residual. It equals s_vc (vc⁺ − vc⁻) up
        # to the zero cone's feasibility tolerance, which with a scaled vc (s_vc < 1) is ~1e-9 per
        # row: small, but not negligible next to ε_ν = 1e-6 summed over 420 rows.
        t_f = float(z[var.t_f_index]) if var.t_f_index >= 0 else None
        vc = self.virtual_control(X, U, t_f=t_f)
        self.last_solution = sol
        vb = self.linearized_violation(X, U, t_f=t_f) if self.buffered else None
        return Solution(
            X,
            U,
            vc,
            str(sol.status),
            int(sol.iterations),
            float(sol.solve_time),
            float(sol.obj_val) + self._penalty_const,
            self.clarabel.t_in_clarabel,
            vb,
            t_f,
        )

    def diagnosis(self) -> dict:
        """:func:`diagnose` of the last solve (empty before any)."""
        sol = self.last_solution
        if sol is None:
            return {}
        return diagnose(
            str(sol.status), np.asarray(sol.x), np.asarray(sol.z), np.asarray(sol.s), self.A, self.b, self.lay.blocks
        )

    def save(self, path: str | Path) -> Path:
        """Dump the current subproblem (P, q, A, b, cones, settings) as JSON for replay, with the
        rows by constraint name and node and the diagnosis of its last solve (:func:`diagnose`)."""
        path = Path(path)
        cones = [{"type": type(c).__name__, "dim": int(c.dim)} for c in self.lay.cones]
        data = {
            "format": "gps-casadi subproblem v1 (Clarabel native form: min ½zᵀPz+qᵀz, Az+s=b, s∈K)",
            "P": _csc_json(self.P),
            "q": self.q.tolist(),
            "A": _csc_json(self.A),
            "b": self.b.tolist(),
            "cones": cones,
            "rows": [
                {"name": b.name, "node": b.node, "cone": b.cone, "first_row": b.first_row, "n_rows": b.n_rows}
                for b in self.lay.blocks
            ],
            "settings": {
                k: getattr(self.settings, k)
                for k in (
                    "presolve_enable",
                    "input_sparse_dropzeros",
                    "tol_gap_abs",
                    "tol_gap_rel",
                    "tol_feas",
                    "max_iter",
                    "static_regularization_constant",
                    "iterative_refinement_enable",
                    "equilibrate_enable",
                )
            },
            "diagnosis": self.diagnosis(),
        }
        path.write_text(json.dumps(data))
        return path


def _row_blocks(blocks: list[RowBlock], n_rows: int) -> np.ndarray:
    """The index of the block of every row (−1 for a row in no block)."""
    owner = np.full(n_rows, -1, dtype=np.int64)
    for i, b in enumerate(blocks):
        owner[b.first_row : b.first_row + b.n_rows] = i
    return owner


def _by_block(weights: np.ndarray, blocks: list[RowBlock], owner: np.ndarray, top: int) -> list[dict]:
    """The ``top`` blocks of largest max-weight (weights > 0 only), as named rows."""
    best: dict[int, tuple[float, int]] = {}
    for row in np.flatnonzero(weights > 0):
        i = int(owner[row])
        if i >= 0 and weights[row] > best.get(i, (0.0, -1))[0]:
            best[i] = (float(weights[row]), int(row))
    ranked = sorted(best.items(), key=lambda kv: -kv[1][0])[:top]
    return [
        {"name": blocks[i].name, "node": blocks[i].node, "cone": blocks[i].cone, "row": row, "weight": w}
        for i, (w, row) in ranked
    ]


def diagnose(
    status: str,
    x: np.ndarray,
    z: np.ndarray,
    s: np.ndarray,
    A: sp.csc_matrix,
    b: np.ndarray,
    blocks: list[RowBlock],
    top: int = 12,
    rel_tol: float = 1e-6,
) -> dict:
    """Which constraint rows (by name and node) explain a solve's outcome.

    - ``infeasible`` (status PrimalInfeasible): Clarabel's z is then a Farkas certificate,
      Aᵀz = 0, bᵀz < 0, z ∈ K*: the rows with z_i ≠ 0 are constraints that cannot hold together.
      Weight |z_i| / max|z|, rows below ``rel_tol`` left out.
    - ``active``: rows whose slack s_i is ≤ rel_tol (1 + |b_i|) with the largest multipliers z_i,
      weight z_i / max z (the constraints that bind, or pushed hardest at a failing last iterate).
    - ``residual``: the rows the last iterate violates most, |A x + s − b|_i (a solve that stopped
      early: MaxIterations, InsufficientProgress, NumericalError).

    Each list holds the ``top`` blocks of largest weight, with the weight of their largest row.
    """
    owner = _row_blocks(blocks, b.size)
    out: dict = {"status": status}
    az = np.abs(z)
    if status == "PrimalInfeasible" and az.max(initial=0.0) > 0:
        w = az / az.max()
        out["infeasible"] = _by_block(np.where(w > rel_tol, w, 0.0), blocks, owner, top)
    active = (np.abs(s) <= rel_tol * (1 + np.abs(b))) & (z > 0)
    zmax = z[active].max(initial=0.0)
    out["active"] = _by_block(np.where(active, z / zmax, 0.0) if zmax > 0 else np.zeros_like(z), blocks, owner, top)
    if status not in ("Solved", "AlmostSolved"):
        res = np.abs(A @ x + s - b)
        out["residual"] = _by_block(np.where(res > rel_tol, res, 0.0), blocks, owner, top)
    return out


def format_diagnosis(diag: dict) -> str:
    """The diagnosis as text: one line per named row block."""
    lines = [f"status {diag.get('status', '?')}"]
    for key, title in (
        ("infeasible", "rows of the infeasibility certificate (|z| / max|z|)"),
        ("residual", "rows the last iterate violates most (|Ax + s − b|)"),
        ("active", "active rows with the largest multipliers (z / max z)"),
    ):
        if diag.get(key):
            lines.append(title + ":")
            lines += [
                f"  {r['name']:<24} node {r['node']:>4}  {r['cone']:<7} row {r['row']:>6}  {r['weight']:.3g}"
                for r in diag[key]
            ]
    return "\n".join(lines)


def _csc_json(M: sp.csc_matrix) -> dict:
    return {"shape": list(M.shape), "indptr": M.indptr.tolist(), "indices": M.indices.tolist(), "data": M.data.tolist()}


def load_saved(path: str | Path) -> tuple[sp.csc_matrix, np.ndarray, sp.csc_matrix, np.ndarray, list, dict]:
    """Read a subproblem written by :meth:`Subproblem.save` (for ``tools/replay_subproblem.py``)."""
    d = json.loads(read_text(path, "text"))  # bounded: a regular file within the text limit

    def csc(m: dict) -> sp.csc_matrix:
        return sp.csc_matrix(
            (np.array(m["data"]), np.array(m["indices"]), np.array(m["indptr"])), shape=tuple(m["shape"])
        )

    make = {
        "ZeroConeT": clarabel.ZeroConeT,
        "NonnegativeConeT": clarabel.NonnegativeConeT,
        "SecondOrderConeT": clarabel.SecondOrderConeT,
    }
    cones = [make[c["type"]](c["dim"]) for c in d["cones"]]
    return csc(d["P"]), np.array(d["q"]), csc(d["A"]), np.array(d["b"]), cones, d["settings"]


def load_saved_rows(path: str | Path) -> tuple[list[RowBlock], dict]:
    """The named row blocks and the saved diagnosis of a file written by :meth:`Subproblem.save`."""
    d = json.loads(read_text(path, "text"))  # bounded: a regular file within the text limit
    return [RowBlock(**r) for r in d.get("rows", [])], d.get("diagnosis", {})
