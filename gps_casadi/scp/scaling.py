"""Scaling of the subproblem's measures (``ptr.scaling``): w_tr, w_ν and the stop tolerances in
units of the vehicle's own typical magnitudes (decision record 0020 in docs/decisions/).

PTR is written for variables of order one. With the affine change x = S_x x̂ + c_x, u = S_u û + c_u
(S diagonal) and the cost J = σ_J Ĵ, the scaled subproblem's penalties are

    w_tr Σ_k ‖S_x⁻¹ Δx_k‖² + ‖S_u⁻¹ Δu_k‖²     and     w_ν Σ_k ‖S_x⁻¹ ν_k‖₁ + Σ_{k,i} vb_{k,i} / S_s,i

next to Ĵ; the offsets c cancel in every difference (Δx, ν, vb), so only S and σ_J remain.
Multiplied through by σ_J the subproblem keeps its variables and rows and gets per-component
weights: a diagonal trust region W_x = σ_J w_tr S_x⁻², W_u = σ_J w_tr S_u⁻² (P's diagonal, the
same sparsity pattern) and a virtual-control price σ_J w_ν / S_x,j per component (in q). The stop
rule measures ν, vb and Δ in the same scaled units, and the optimal stop's defect test reads
max |S_x⁻¹ (x_{k+1} − F(x_k, u_k))|. ``scaling: none`` is the identity (S = 1, σ_J = 1) and keeps
every number bitwise what it was.

``scaling: auto`` derives S from the problem (:func:`auto_scaling`):

- a state column: the largest |value| in the initial-state sets and the fixed final conditions,
  at least the magnitude a kinematic chain needs (ẋ_i = a x_j + …, a constant: x_j must move x_i
  across its range in t_f, S_j ≥ S_i / (|a| t_f)); the largest over its group (norms of a group
  stay round), 1 for a quaternion;
- an input column: the bound of an input-only constraint (‖u_g‖ ≤ b, |u_j| ≤ b), else the scale
  of the norm it bounds (a slack s ≥ ‖a‖), else a kinematic chain into the states
  (S_u,j ≥ S_i / (|a| t_f)), else 1;
- a non-convex row: the largest scale of the variables it involves (a keep-out row is a length);
- σ_J = Σ |c_f| S_x + Σ_k (|c_x| S_x + |c_u| S_u), the cost of a trajectory of typical
  magnitudes (1 for a zero cost).

Any of it can be overridden: ``scaling: {x: {px: 10, v: 2}, u: {a: 1}, cost: 20}`` (columns or
groups; the rest stays automatic).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..dynamics.discretize import SymbolicDiscretizer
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

    @classmethod
    def none(cls, nx: int, nu: int, ns: int) -> Scaling:
        return cls(np.ones(nx), np.ones(nu), np.ones(ns), 1.0, identity=True)

    def trust_weights(self, w_tr: float) -> tuple[float | np.ndarray, float | np.ndarray]:
        """(W_x, W_u) per column: σ_J w_tr S⁻² (the scalar w_tr itself without scaling)."""
        if self.identity:
            return w_tr, w_tr
        return self.cost * w_tr / self.x**2, self.cost * w_tr / self.u**2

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
    # a chain may feed a chain (θ̇ = ω, ω̇ = ...): two passes settle chains of length ≤ 3
    for _ in range(2):
        sx = _group_max(model.states, np.maximum(sx, _chain_floor(chain_x, sx, problem.t_f)))
    sx = _apply(sx, model.states, dict(overrides.get("x", ())), model)
    su = _input_magnitudes(model, sx, chain_u, problem.t_f)
    su = _apply(su, model.inputs, dict(overrides.get("u", ())), model)
    rows = _row_scales(sym, sx, su)
    cx, cu = problem.cost_running
    sigma = float(np.abs(problem.cost_terminal) @ sx + problem.K * (np.abs(cx) @ sx + np.abs(cu) @ su))
    cost = float(overrides.get("cost", sigma if sigma > 0 else 1.0))
    return Scaling(sx, su, rows, cost)


def _state_magnitudes(problem: Problem) -> np.ndarray:
    """max |x_j| over every initial-state set and the fixed final values (0 where none is known)."""
    m = np.zeros(problem.model.nx)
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


def _input_magnitudes(model: Model, sx: np.ndarray, chain_u: np.ndarray, t_f: float) -> np.ndarray:
    """S_u: input-only bounds, then the norm a slack input bounds, then chains into the states."""
    su = np.zeros(model.nu)
    slack: list[tuple[np.ndarray, np.ndarray]] = []  # (columns bounded, columns in the norm)
    for c in model.constraints:
        if c.G_x is None or c.G_u is None or c.g_0 is None or np.any(c.G_x):
            continue  # non-convex, or it involves the state: no bound on the inputs alone
        G_u, g_0 = c.G_u, c.g_0
        if c.kind == "soc":  # rows [b; a]: ‖a_u u + a_0‖ ≤ b_u u + b_0
            b_u, a_u = G_u[0], G_u[1:]
            cols = np.flatnonzero(np.any(a_u != 0, axis=0))
            if not np.any(b_u) and g_0[0] > 0 and cols.size:
                # ‖a_u u + a_0‖ ≤ b_0: each column at most b_0 / |a| in size
                su[cols] = np.maximum(su[cols], g_0[0] / np.abs(a_u[:, cols]).max(axis=0))
            elif np.any(b_u):
                slack.append((np.flatnonzero(b_u), cols))
        elif c.kind == "linear":
            for r in range(c.rows):
                nz = np.flatnonzero(G_u[r])
                if nz.size == 1 and g_0[r] != 0:
                    j = nz[0]  # G_u[r, j] u_j + g_0 ≤ 0: a bound |g_0 / G_u| on u_j
                    su[j] = max(su[j], abs(g_0[r] / G_u[r, j]))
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
