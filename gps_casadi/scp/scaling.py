"""Scaling of the subproblem's measures (``ptr.scaling``): w_tr, w_ν and the stop tolerances in
units of the vehicle's own typical magnitudes (decision record 0020 in docs/decisions/).

PTR is written for variables of order one. With the affine change x = S_x x̂ + c_x, u = S_u û + c_u
(S diagonal) and the cost J = σ_J Ĵ, the scaled subproblem's penalties are

    w_tr Σ_k ‖S_x⁻¹ Δx_k‖² + ‖S_u⁻¹ Δu_k‖²     and     w_ν Σ_k ‖S_x⁻¹ ν_k‖₁ + Σ_{k,i} vb_{k,i} / S_s,i

next to Ĵ; the offsets c cancel in every difference (Δx, ν, vb), so only S and σ_J remain.
Multiplied through by σ_J the subproblem keeps its variables and rows and gets per-component
weights: a diagonal trust region W_x = σ_J w_tr S_x⁻², W_u = σ_J w_tr S_u⁻² (P's diagonal, the
same sparsity pattern; a free final time's term σ_J w_tr S_t⁻²) and a virtual-control price σ_J w_ν / S_x,j per component (in q). The stop
rule measures ν, vb and Δ in the same scaled units, and the optimal stop's defect test reads
max |S_x⁻¹ (x_{k+1} − F(x_k, u_k))|. ``scaling: none`` is the identity (S = 1, σ_J = 1) and keeps
every number bitwise what it was.

``scaling: auto`` derives S from the problem (:func:`auto_scaling`):

- a state column: the largest |value| in the initial-state sets, the fixed final conditions and
  the bounds of convex constraints on the states alone (‖v‖ ≤ v_max, v − v_max ≤ 0), at least
  the magnitude a kinematic chain needs (ẋ_i = a x_j + …, a constant: x_j must move x_i
  across its range in t_f, S_j ≥ S_i / (|a| t_f), with a free final time on the shortest horizon
  it allows, t_f.min: the rates are largest there); the largest over its group (norms of a group
  stay round), 1 for a quaternion;
- an input column: the bound of an input-only constraint (‖u_g‖ ≤ b, |u_j| ≤ b), else the scale
  of the norm it bounds (a slack s ≥ ‖a‖), else a kinematic chain into the states
  (S_u,j ≥ S_i / (|a| t_f)), else 1;
- a non-convex row: the largest scale of the variables it involves (a keep-out row is a length);
- a free final time: S_t = its guess;
- σ_J = Σ |c_f| S_x + t_f (|c_x| S_x + |c_u| S_u) plus the affine and norm cost terms at the
  same magnitudes, the cost of a trajectory of typical magnitudes (1 for a zero cost; quadratic
  terms are not counted: :func:`_cost_magnitude`).

Any of it can be overridden: ``scaling: {x: {px: 10, v: 2}, u: {a: 1}, cost: 20}`` (columns or
groups; the rest stays automatic).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..dynamics.discretize import SymbolicDiscretizer
from ..spec.cost import NORM_ORDER
from ..spec.model import Model
from ..spec.problem import Problem


@dataclass(frozen=True)
class Scaling:
    """S_x (nx,), S_u (nu,), the non-convex rows' S_s (ns,) and σ_J; ``identity`` for ``none``."""

    x: np.ndarray
    u: np.ndarray
    rows: np.ndarray
    cost: float
    identity: bool = False
    t: float = 1.0  # S_t of a free final time (its guess)

    @classmethod
    def none(cls, nx: int, nu: int, ns: int) -> Scaling:
        return cls(np.ones(nx), np.ones(nu), np.ones(ns), 1.0, identity=True)

    def trust_weights(self, w_tr: float) -> tuple[float | np.ndarray, float | np.ndarray]:
        """(W_x, W_u) per column: σ_J w_tr S⁻² (the scalar w_tr itself without scaling)."""
        if self.identity:
            return w_tr, w_tr
        return self.cost * w_tr / self.x**2, self.cost * w_tr / self.u**2

    def time_weight(self, w_tr: float) -> float:
        """The free final time's trust-region weight σ_J w_tr / S_t² (w_tr without scaling)."""
        return w_tr if self.identity else self.cost * w_tr / self.t**2

    def time_step(self, dt: float) -> float:
        """(Δt_f / S_t)², the free final time's part of the stop's Σ‖Δ‖²."""
        return dt**2 if self.identity else (dt / self.t) ** 2

    def vc_price(self) -> np.ndarray:
        """σ_J / S_x,j: the factor of w_ν on |ν_k,j|."""
        return self.cost / self.x

    def vb_price(self) -> np.ndarray:
        """σ_J / S_s,i: the factor of w_ν on the buffer of non-convex row i."""
        return self.cost / self.rows

    def step(self, dX: np.ndarray, dU: np.ndarray) -> float:
        """Σ_k ‖S_x⁻¹ Δx_k‖² + ‖S_u⁻¹ Δu_k‖² (the stop's Σ‖Δ‖²)."""
        if self.identity:
            return float(np.sum(dX**2) + np.sum(dU**2))
        return float(np.sum((dX / self.x) ** 2) + np.sum((dU / self.u) ** 2))

    def virtual_control(self, vc: np.ndarray) -> float:
        """Σ_k ‖S_x⁻¹ ν_k‖₁ of ν (K−1, nx)."""
        return float(np.abs(vc).sum()) if self.identity else float(np.abs(vc / self.x).sum())

    def buffers(self, vb: np.ndarray | None) -> float:
        """Σ_{k,i} vb_{k,i} / S_s,i of the buffers used (K, ns); 0 without buffers."""
        if vb is None:
            return 0.0
        return float(vb.sum()) if self.identity else float((vb / self.rows).sum())

    def defect(self, D: np.ndarray) -> float:
        """max |S_x⁻¹ d| over the defects d (K−1, nx) of the nonlinear dynamics."""
        return float(np.abs(D).max()) if self.identity else float(np.abs(D / self.x).max())

    def summary(self, model: Model) -> dict[str, Any]:
        """The scales by column name (for the console and the results)."""
        return {
            "x": dict(zip(model.state_names, self.x.tolist(), strict=True)),
            "u": dict(zip(model.input_names, self.u.tolist(), strict=True)),
            "cost": self.cost,
        }


def make_scaling(problem: Problem, sym: SymbolicDiscretizer, setting: Any) -> Scaling:
    """``ptr.scaling`` resolved: ``none``, ``auto``, or a mapping of overrides on top of ``auto``."""
    model = problem.model
    if setting == "none":
        return Scaling.none(model.nx, model.nu, sym.nonconvex_rows)
    overrides = dict(setting) if not isinstance(setting, str) else {}
    return auto_scaling(problem, sym, overrides)


def auto_scaling(problem: Problem, sym: SymbolicDiscretizer, overrides: dict[str, Any]) -> Scaling:
    """S_x, S_u, S_s and σ_J from the problem (module docstring), overrides applied last."""
    model = problem.model
    chain_x, chain_u = _kinematic_chains(model)
    sx = _state_magnitudes(problem)
    # the rates a chain needs are largest on the shortest horizon the problem allows (a free
    # final time may shrink to its min: the double integrator's min ∫a² dt + λ t_f ends at a
    # third of its guess, with accelerations 30x the guess horizon's average rate)
    t_chain = problem.free_t_f.min if problem.free_t_f is not None else problem.t_f
    # a chain may feed a chain (θ̇ = ω, ω̇ = ...): two passes settle chains of length ≤ 3
    for _ in range(2):
        sx = _group_max(model.states, np.maximum(sx, _chain_floor(chain_x, sx, t_chain)))
    sx = _apply(sx, model.states, dict(overrides.get("x", ())), model)
    su = _input_magnitudes(model, sx, chain_u, t_chain)
    su = _apply(su, model.inputs, dict(overrides.get("u", ())), model)
    rows = _row_scales(sym, sx, su)
    st = problem.free_t_f.guess if problem.free_t_f is not None else 1.0
    sigma = _cost_magnitude(problem, sx, su, st)
    cost = float(overrides.get("cost", sigma if sigma > 0 else 1.0))
    return Scaling(sx, su, rows, cost, t=st)


def _cost_magnitude(problem: Problem, sx: np.ndarray, su: np.ndarray, st: float) -> float:
    """σ_J: the cost's terms of degree one at typical magnitudes, Σ |c| S over the affine part,
    the affine terms (|w| |g|ᵀ S over v = [x; u; t_f], t_f's column at S_t when t_f is free)
    and the norm terms (|w| ‖ |L| S ‖_p), a running term times (K − 1) Δt = t_f.

    Quadratic terms are left out: their value at magnitudes taken from bounds is far above the
    cost near a solution (∫ ‖a + g‖² dt of the quadrotor, a_max = 15: 2.7e3 against J ≈ 6.7), and
    a σ_J that large makes the trust region so tight that the paper's rule holds after two tiny
    steps (docs/results/2026-12-15/defaults.md). A cost of quadratic terms only gets σ_J = 1;
    ``scaling: {cost: σ_J}`` sets it."""
    cx, cu = problem.cost_running
    # the running part is Σ_{k<K-1} Δt (c_x x_k + c_u u_k): (K − 1) Δt = t_f times the integrand
    sigma = float(np.abs(problem.cost_terminal) @ sx + problem.t_f * (np.abs(cx) @ sx + np.abs(cu) @ su))
    sv = np.concatenate([sx, su, [st if problem.free_t_f is not None else 0.0]])
    for term in problem.cost_terms:
        if term.kind == "affine":
            m = abs(term.weight) * float(np.abs(term.gradient()) @ sv)
        elif term.kind in NORM_ORDER:
            L, _ = term.norm_data()
            m = abs(term.weight) * float(np.linalg.norm(np.abs(L) @ sv, ord=NORM_ORDER[term.kind]))
        else:
            continue  # quadratic: see above
        sigma += m * (problem.t_f if term.stage == "running" else 1.0)
    return sigma


def _state_magnitudes(problem: Problem) -> np.ndarray:
    """max |x_j| over every initial-state set, the fixed final values and the bounds of the
    convex constraints on the states alone (|v| ≤ v_max; 0 where none is known)."""
    m = _bounds(problem.model, "x")[0]
    for s in problem.sets.values():
        if s.states.size:
            m = np.maximum(m, np.abs(s.states).max(axis=0))
    for j, v in problem.final_fixed.items():
        m[j] = max(m[j], abs(v))
    return m


def _kinematic_chains(model: Model) -> tuple[np.ndarray, np.ndarray]:
    """|∂f_i/∂x_j| and |∂f_i/∂u_j| where the entry is a constant (≠ 0), else 0: the linear
    couplings ẋ_i = a x_j + … of a kinematic chain (ṗ = v) or a linear input (v̇ = a)."""
    out = []
    for z in (model.x, model.u):
        J = ca.jacobian(model.f, z)
        a = np.zeros(J.shape)
        for i in range(J.shape[0]):
            for j in range(J.shape[1]):
                e = J[i, j]
                if e.is_constant() and float(e) != 0.0:
                    a[i, j] = abs(float(e))
        out.append(a)
    np.fill_diagonal(out[0], 0.0)  # ẋ_i = a x_i + …: a state does not set its own scale
    return out[0], out[1]


def _chain_floor(chain: np.ndarray, sx: np.ndarray, t_f: float) -> np.ndarray:
    """min over the states i that column j drives of S_i / (|a_ij| t_f) (0 where it drives none)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        need = np.where(chain > 0, sx[:, None] / (chain * t_f), np.inf)
    floor = need.min(axis=0, initial=np.inf)
    return np.where(np.isfinite(floor), floor, 0.0)


def _group_max(groups: tuple, s: np.ndarray) -> np.ndarray:
    """The largest scale of each group for all its columns; 1 for a quaternion and where 0."""
    out = s.copy()
    for g in groups:
        sl = slice(g.start, g.start + g.size)
        out[sl] = 1.0 if g.quaternion else out[sl].max()
    return np.where(out > 0, out, 1.0)


def _bounds(model: Model, on: str) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """The magnitudes that the convex constraints on the states alone (``on="x"``) or on the
    inputs alone (``"u"``) put on their columns: ‖a z + a_0‖ ≤ b_0 bounds each column by
    b_0 / |a|, a row a z_j + g_0 ≤ 0 bounds z_j by |g_0 / a|; and the norms a variable bounds,
    ‖a z + a_0‖ ≤ b z + b_0, as (columns bounded, columns in the norm)."""
    n = model.nx if on == "x" else model.nu
    m = np.zeros(n)
    slack: list[tuple[np.ndarray, np.ndarray]] = []
    for c in model.constraints:
        if c.G_x is None or c.G_u is None or c.g_0 is None:
            continue  # non-convex
        G, other = (c.G_x, c.G_u) if on == "x" else (c.G_u, c.G_x)
        if np.any(other):
            continue  # it involves both: no bound on one kind alone
        g_0 = c.g_0
        if c.kind == "soc":  # rows [b; a]: ‖a z + a_0‖ ≤ b z + b_0
            b, a = G[0], G[1:]
            cols = np.flatnonzero(np.any(a != 0, axis=0))
            if not np.any(b) and g_0[0] > 0 and cols.size:
                # ‖a z + a_0‖ ≤ b_0: each column at most b_0 / |a| in size
                m[cols] = np.maximum(m[cols], g_0[0] / np.abs(a[:, cols]).max(axis=0))
            elif np.any(b):
                slack.append((np.flatnonzero(b), cols))
        elif c.kind == "linear":
            for r in range(c.rows):
                nz = np.flatnonzero(G[r])
                if nz.size == 1 and g_0[r] != 0:
                    j = nz[0]  # G[r, j] z_j + g_0 ≤ 0: a bound |g_0 / G| on z_j
                    m[j] = max(m[j], abs(g_0[r] / G[r, j]))
    return m, slack


def _input_magnitudes(model: Model, sx: np.ndarray, chain_u: np.ndarray, t_f: float) -> np.ndarray:
    """S_u: input-only bounds, then the norm a slack input bounds, then chains into the states."""
    su, slack = _bounds(model, "u")
    for bounded, cols in slack:
        known = su[cols][su[cols] > 0]
        if known.size:
            su[bounded] = np.maximum(su[bounded], known.max())
    unknown = su == 0
    su[unknown] = _chain_floor(chain_u, sx, t_f)[unknown]
    return _group_max(model.inputs, su)


def _apply(s: np.ndarray, groups: tuple, overrides: dict[str, float], model: Model) -> np.ndarray:
    """Overrides by column or group name (checked against the model when the problem loads)."""
    out = s.copy()
    names = [n for g in groups for n in g.names]
    for key, v in overrides.items():
        g = next((g for g in groups if g.name == key), None)
        if g is not None:
            out[g.start : g.start + g.size] = v
        elif key in names:
            out[names.index(key)] = v
    return out


def _row_scales(sym: SymbolicDiscretizer, sx: np.ndarray, su: np.ndarray) -> np.ndarray:
    """S_s,i: the largest scale of the variables non-convex row i involves (1 for none)."""
    s = np.zeros(sym.nonconvex_rows)
    for pat, scale in ((sym.C_pattern, sx), (sym.D_pattern, su)):
        np.maximum.at(s, pat.rows, scale[pat.cols])
    return np.where(s > 0, s, 1.0)
