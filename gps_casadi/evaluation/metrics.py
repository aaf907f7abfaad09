"""Table 2 of the paper, per trajectory and as distributions.

For a trajectory (x_k, u_k), k = 0..K−1, of a policy rolled out through ``solve_ivp`` (ZOH inputs):

- ``cost``: J(X, U) of the problem (for the rocket −m(t_f)); with a free final time at the
  rollout's own t_f (the policy's time head), which is then a column too (``t_f``);
- ``max_violation``: max_k ‖c_k‖_∞ over the model's normalized violation entries, each only at
  the nodes of its ``where``;
- ``final_<g>``: ‖x_g(t_f) − x_g,f‖₂ for every state group g with fixed final components (only
  those components), in the group's unit; a quaternion group is compared as roll/pitch/yaw in
  degrees (``final_<g>_euler_deg``), a group in rad units is converted to degrees
  (``final_<g>_deg``). The names and units come from the model, never from a fixed list.

Each metric is summarized over the trajectories of a set by its mean (the paper's number), its
median, 95th percentile (linear interpolation between order statistics, numpy's default) and max.

A rollout *meets the final conditions* (:func:`meets_final`) when every fixed final component j
ends within ``evaluation.final_tol`` · S_x,j of its value, S_x the state magnitudes of
``ptr.scaling: auto`` (gps_casadi.scp.scaling: the largest |x_j| over the initial-state sets, the
final conditions and the state bounds, by group, 1 for a quaternion). Only such rollouts have a
gap to the optimum worth the name: one that misses the target may end cheaper than the optimum
(a cart-pole left hanging spends nothing), so the others are counted as misses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..dynamics.metrics import final_errors, max_violation
from ..scp.scaling import make_scaling
from ..scp.workspace import problem_discretizer
from ..spec.model import resolve_where

STATISTICS = ("mean", "median", "p95", "max")


@dataclass(frozen=True)
class Column:
    """One Table 2 row: the metric key, a label and its unit."""

    key: str
    label: str
    unit: str


def columns(problem) -> list[Column]:
    """The Table 2 metrics of this problem, in the order of the model's state groups.

    Mirrors :func:`gps_casadi.evaluate.final_errors`: a group appears when at least one of its
    components has a fixed final value."""
    cols = [Column("cost", "J (cost)", "-"), Column("max_violation", "max_k ‖c_k‖∞", "-")]
    if getattr(problem, "free_t_f", None) is not None:  # the policy's predicted final time (its time head)
        cols.append(Column("t_f", "t_f (final time)", "time"))
    xf = problem.final_state_target()
    for g in problem.model.states:
        if np.all(np.isnan(xf[g.slice])):
            continue
        if g.quaternion:
            cols.append(Column(f"final_{g.name}_euler_deg", f"‖Δθ_e({g.name})_f‖", "deg"))
        elif g.unit.startswith("rad"):
            cols.append(Column(f"final_{g.name}_deg", f"‖Δ{g.name}_f‖", "deg" + g.unit[3:]))
        else:
            cols.append(Column(f"final_{g.name}", f"‖Δ{g.name}_f‖", g.unit))
    return cols


def per_trajectory(problem, X: np.ndarray, U: np.ndarray, T: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Every Table 2 metric for every trajectory: {key: (n,)}; X (n, K, nx), U (n, K, nu); with a
    free final time T (n,) their final times (the cost at each one's own, and ``t_f``)."""
    out = {
        "cost": np.array(
            [problem.cost(x, u, None if T is None else T[i]) for i, (x, u) in enumerate(zip(X, U, strict=False))]
        ),
        "max_violation": max_violation(problem, X, U),
    }
    if T is not None:
        out["t_f"] = np.asarray(T, dtype=float)
    out.update({f"final_{k}": v for k, v in final_errors(problem, X).items()})
    return out


def distribution(values: np.ndarray) -> dict[str, float]:
    """mean, median, 95th percentile and max of a sample (NaN for an empty one)."""
    v = np.asarray(values, float)
    if v.size == 0:
        return {s: float("nan") for s in STATISTICS}
    return {
        "mean": float(v.mean()),
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
    }


def summarize(metrics: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """{key: distribution} of :func:`per_trajectory`'s output."""
    return {k: distribution(v) for k, v in metrics.items()}


def violation_history(problem, X: np.ndarray, U: np.ndarray) -> tuple[list[str], np.ndarray]:
    """c_k per violation entry and node: names and (n, K, n_violations), NaN where an entry does not apply."""
    model = problem.model
    c = model.violation_function().map(problem.K)
    n, K = len(X), problem.K
    H = np.full((n, K, len(model.violations)), np.nan)
    for i in range(n):
        C = np.asarray(c(X[i].T, U[i].T)).T
        for j, v in enumerate(model.violations):
            nodes = resolve_where(v.where, K)
            H[i, nodes, j] = C[nodes, j]
    return [v.name for v in model.violations], H


def state_scales(problem) -> np.ndarray:
    """S_x (nx,) of ``ptr.scaling: auto`` with the file's overrides; ``auto`` also when the file
    pins ``none`` (the yardstick of :func:`meets_final` is the vehicle's magnitudes, whatever units
    PTR's weights are in)."""
    setting = "auto" if problem.ptr.scaling == "none" else problem.ptr.scaling
    disc, _ = problem_discretizer(problem)
    return make_scaling(problem, disc.sym, setting).x


def final_tolerances(problem, scales: np.ndarray, tol: float) -> np.ndarray:
    """tol · S_x,j on the components with a fixed final value, NaN on the free ones (nx,)."""
    xf = problem.final_state_target()
    return np.where(np.isnan(xf), np.nan, tol * np.asarray(scales, float))


def meets_final(problem, X: np.ndarray, tolerances: np.ndarray) -> np.ndarray:
    """(n,) bool: |x_j(t_f) − x_f,j| ≤ tolerances_j on every fixed final component j of each
    trajectory X (n, K, nx) (its last node: with a free final time, the rollout's own t_f)."""
    return np.logical_not(final_misses(problem, X, tolerances)[1].any(axis=1))


def final_misses(problem, X: np.ndarray, tolerances: np.ndarray) -> tuple[list[str], np.ndarray]:
    """The fixed final components' names and (n, n_fixed) bool: where |x_j(t_f) − x_f,j| >
    tolerances_j, per trajectory X (n, K, nx) and component j. A rollout misses the final
    conditions where any of its row is True (:func:`meets_final`); the columns say which."""
    xf = problem.final_state_target()
    fixed = ~np.isnan(xf)
    err = np.abs(np.asarray(X, float)[:, -1, fixed] - xf[fixed][None, :])
    names = [n for n, f in zip(problem.model.state_names, fixed, strict=True) if f]
    return names, ~(err <= np.asarray(tolerances, float)[fixed][None, :])


def group_tolerances(problem, tolerances: np.ndarray) -> dict[str, float]:
    """The largest tolerance of each state group with fixed final components, for the report
    (in the group's unit: S_x is one number per group, so it is each component's)."""
    out = {}
    for g in problem.model.states:
        t = np.asarray(tolerances, float)[g.slice]
        if np.any(np.isfinite(t)):
            out[g.name] = float(np.nanmax(t))
    return out
