"""The optimal mode's steps under ``ptr.curvature``'s term and ``gps.optimal_guard`` (decision
records 0059 and 0060), side by side in one run.

1. **The optimal mode's steps** (gps_casadi.learning.gps.optimal_mode_steps), as a GPS update
   takes them: on the first ``--states`` test states, the optimum J* (PTR with the term from
   straight-line, floor w_tr 1e-6, no stall stop, 120 iterations: converged to ~1e-9), then a
   policy-penalized step toward inputs perturbed by ``--noise`` × each input's largest |u|
   (``gps.w_trp``), then 1, 2, 3, 5, 10 plain steps at ``gps.optimal_w_tr``; per variant (the
   term ``none`` or ``lagrangian``, the guard ``on``, the defect guard, or ``merit``, PTR's ratio
   test) the relative gap (J − J*) / |J*| and the scaled defect of the reference returned, and how
   many are at the optimum (|gap| ≤ 1e-6, defect ≤ ``ptr.optimal.defect_tol``).
2. **PTR from straight-line** with the optimal stop (the problem's settings otherwise) on the same
   states, without and with the term: converged, iterations to the paper rule and to the stop,
   the cost at the stop.
3. **From the paper rule's solution** (the GPS references' start, ``gps.start: solutions``): 5, 10
   and 20 plain steps as in 1 (no penalized step) per variant, and 10 with ``none`` followed by 10
   with ``lagrangian`` under the defect guard (record 0059's last stretch); the median relative gap
   to J* and the median scaled defect of the reference returned.

    python tools/curvature_steps.py --problem problems/rocket.yaml --states 8
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import time
import types
from pathlib import Path

import numpy as np
from common import recording_console, write_record
from rich.table import Table

from gps_casadi.learning.gps import _gps_scaling, optimal_guard, optimal_merit, optimal_mode_steps
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.linearization import linearize
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.subproblem import Penalty
from gps_casadi.scp.workspace import compile_problem
from gps_casadi.spec.problem import Problem, load_problem

REPO = Path(__file__).resolve().parents[1]
STEPS = (1, 2, 3, 5, 10)
CURVATURES = ("none", "lagrangian")
# (ptr.curvature of the steps, gps.optimal_guard)
VARIANTS = (("none", "on"), ("lagrangian", "on"), ("none", "merit"), ("lagrangian", "merit"))


def optimum(p: Problem, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The optimum to ~1e-9: PTR with the term, a low floor and no stall stop."""
    s = p.ptr.with_overrides(stop="optimal", curvature="lagrangian")
    s = dc.replace(
        s,
        adaptive=dc.replace(s.adaptive, w_tr_min=1e-6),
        optimal=dc.replace(s.optimal, stall_window=10000, patience=10000, max_iterations=120),
    )
    ws = compile_problem(p, s)
    X, U = interpolation(p, "straight-line").guess(x0)
    r = solve_ptr(ws.problem, ws.disc, ws.sub, x0, X, U, s)
    return r.X, r.U


def update_steps(p: Problem, ws, s, x0, X, U, m: int, guard: str = "on") -> tuple[np.ndarray, np.ndarray]:
    """``m`` of the optimal mode's plain steps from (X, U) on ``ws``'s subproblem, as an update
    takes them (the problem's ``gps.optimal_w_tr``, the ``guard`` as ``gps.optimal_guard``, PTR
    settings ``s``)."""
    g = p.with_settings(gps=dc.replace(p.gps, optimal_guard=guard))
    item = types.SimpleNamespace(
        optimal_steps=m,
        optimal_guard=optimal_guard(g),
        optimal_merit=optimal_merit(g),
        optimal_w_tr=p.gps.optimal_w_tr,
        optimal_until_settled=False,
        x0=x0,
        w_nu=p.ptr.w_nu,
        ptr=s,
    )
    sc = _gps_scaling(p, ws.sub.scaling)
    Xh, Uh, _, _ = optimal_mode_steps(item, p, ws.disc, ws.sub, sc, X, U, None)  # type: ignore[arg-type]
    return Xh, Uh


def steps_after_penalized(
    p: Problem, variant: tuple[str, str], x0, Xs, Us, U_target, J_star
) -> list[tuple[float, float]]:
    curv, guard = variant
    s = p.ptr.with_overrides(curvature=curv)
    ws = compile_problem(p, s)
    d, _ = linearize(ws.disc, Xs, Us, None)
    out = []
    for m in STEPS:
        ws.sub.write(x0, d, Penalty.policy(p.gps.w_trp, Xs, U_target, None), fresh=True)
        sol = ws.sub.solve()
        Xh, Uh = update_steps(p, ws, s, x0, sol.X, sol.U, m, guard)
        D = Xh[1:] - ws.disc.step_all(Xh, Uh, None)
        out.append(((p.cost(Xh, Uh) - J_star) / abs(J_star), ws.sub.scaling.defect(D)))
    return out


FAR_STEPS = (5, 10, 20)


def plain_steps(p: Problem, variant: tuple[str, str], x0, X, U, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``m`` plain steps from (X, U) as an update takes them, the first with the multipliers of
    a trust-region solve at (X, U) (there is no penalized step before them here)."""
    curv, guard = variant
    s = p.ptr.with_overrides(curvature=curv)
    ws = compile_problem(p, s)
    d, _ = linearize(ws.disc, X, U, None)
    ws.sub.write(x0, d, Penalty.trust_region(p.gps.optimal_w_tr, X, U, scaling=ws.sub.scaling), fresh=True)
    ws.sub.solve()
    return update_steps(p, ws, s, x0, X, U, m, guard)


def from_paper_rule(p: Problem, x0: np.ndarray, J_star: float) -> dict[str, list[tuple[float, float]]]:
    """Table 3's rows for one state: (relative gap, scaled defect) at the start and after
    FAR_STEPS plain steps, per variant."""
    ws = compile_problem(p, p.ptr)
    X, U = interpolation(p, "straight-line").guess(x0)
    r = solve_ptr(ws.problem, ws.disc, ws.sub, x0, X, U, p.ptr)

    def measure(XU: tuple[np.ndarray, np.ndarray]) -> tuple[float, float]:
        D = XU[0][1:] - ws.disc.step_all(XU[0], XU[1], None)
        return (p.cost(*XU) - J_star) / abs(J_star), ws.sub.scaling.defect(D)

    start = measure((r.X, r.U))
    rows = {
        f"{c} / {g}": [start] + [measure(plain_steps(p, (c, g), x0, r.X, r.U, m)) for m in FAR_STEPS]
        for c, g in VARIANTS
    }
    half = plain_steps(p, ("none", "on"), x0, r.X, r.U, 10)
    nan = (float("nan"), float("nan"))
    rows["none 10, then lagrangian 10 / on"] = [
        start,
        nan,
        measure(half),
        measure(plain_steps(p, ("lagrangian", "on"), x0, *half, 10)),
    ]
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", type=Path, default=REPO / "problems" / "rocket.yaml")
    ap.add_argument("--states", type=int, default=8)
    ap.add_argument("--noise", type=float, default=0.02)
    ap.add_argument("--no-record", action="store_true")
    args = ap.parse_args()
    p = load_problem(args.problem)
    con = recording_console(160)
    X0 = p.sets["test"].states[: args.states]
    tol = p.ptr.optimal.defect_tol
    gaps: dict[tuple[str, str], list] = {v: [] for v in VARIANTS}
    ptr_rows: dict[str, list] = {c: [] for c in CURVATURES}
    far: dict[str, list] = {}
    for i, x0 in enumerate(X0):
        Xs, Us = optimum(p, x0)
        J_star = p.cost(Xs, Us)
        rng = np.random.default_rng(i)
        U_target = Us + args.noise * rng.standard_normal(Us.shape) * np.abs(Us).max(axis=0)
        for v in VARIANTS:
            gaps[v].append(steps_after_penalized(p, v, x0, Xs, Us, U_target, J_star))
        for c in CURVATURES:
            s = p.ptr.with_overrides(stop="optimal", curvature=c)
            ws = compile_problem(p, s)
            X, U = interpolation(p, "straight-line").guess(x0)
            t0 = time.perf_counter()
            r = solve_ptr(ws.problem, ws.disc, ws.sub, x0, X, U, s)
            gap = (p.cost(r.X, r.U) - J_star) / abs(J_star)
            ptr_rows[c].append((r.converged, r.paper_iterations, r.iterations, gap, time.perf_counter() - t0))
        for k, v in from_paper_rule(p, x0, J_star).items():
            far.setdefault(k, []).append(v)
    t = Table(
        title=f"{args.problem.name}: the optimal mode's steps after a policy-penalized step ({len(X0)} test states)"
    )
    t.add_column("curvature / guard")
    for m in STEPS:
        t.add_column(f"{m} steps: at the optimum / median |gap|", justify="right")
    for v in VARIANTS:
        a = np.array(gaps[v])
        ok = (np.abs(a[:, :, 0]) <= 1e-6) & (a[:, :, 1] <= tol)
        med = np.median(np.abs(a[:, :, 0]), axis=0)
        t.add_row(" / ".join(v), *[f"{int(ok[:, j].sum())}/{len(a)} / {med[j]:.1e}" for j in range(len(STEPS))])
    con.print(t)
    t2 = Table(title=f"{args.problem.name}: PTR from straight-line, optimal stop ({len(X0)} test states)")
    for col in ("ptr.curvature", "converged", "paper rule", "stop", "gap to J* median / max", "s / state"):
        t2.add_column(col, justify="right")
    for c in CURVATURES:
        a = np.array(ptr_rows[c], dtype=float)
        t2.add_row(
            c,
            f"{int(a[:, 0].sum())}/{len(a)}",
            f"{a[:, 1].mean():.2f}",
            f"{a[:, 2].mean():.1f}",
            f"{np.median(a[:, 3]):.1e} / {a[:, 3].max():.1e}",
            f"{a[:, 4].mean():.2f}",
        )
    con.print(t2)
    t3 = Table(
        title=f"{args.problem.name}: plain steps from the paper rule's solution, median relative gap to J* / "
        "median scaled defect"
    )
    for col in ("curvature / guard", "start", *[f"{m} steps" for m in FAR_STEPS]):
        t3.add_column(col, justify="right")
    for k, rows in far.items():
        a = np.array(rows, dtype=float)  # (states, 1 + len(FAR_STEPS), 2)
        med = np.median(a, axis=0)
        t3.add_row(k, *["–" if np.isnan(g) else f"{g:.2e} / {e:.0e}" for g, e in med])
    con.print(t3)
    if not args.no_record:
        write_record(con, f"curvature-steps-{args.problem.stem}")


if __name__ == "__main__":
    main()
