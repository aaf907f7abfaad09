"""``ptr.curvature: none`` against ``lagrangian`` (decision record 0059), side by side in one run.

1. **The optimal mode's steps** (gps_casadi.learning.gps.optimal_mode_steps), as a GPS update
   takes them: on the first ``--states`` test states, the optimum J* (PTR with the term from
   straight-line, floor w_tr 1e-6, no stall stop, 120 iterations: converged to ~1e-9), then a
   policy-penalized step toward inputs perturbed by ``--noise`` × each input's largest |u|
   (``gps.w_trp``), then 1, 2, 3, 5, 10 plain steps at ``gps.optimal_w_tr`` with the problem's
   guard; per variant the relative gap (J − J*) / |J*| and the scaled defect of the reference
   returned, and how many are at the optimum (|gap| ≤ 1e-6, defect ≤ ``ptr.optimal.defect_tol``).
2. **PTR from straight-line** with the optimal stop (the problem's settings otherwise) on the same
   states: converged, iterations to the paper rule and to the stop, the cost at the stop.
3. **From the paper rule's solution** (the GPS references' start, ``gps.start: solutions``): 5, 10
   and 20 plain steps as in 1 (no penalized step) with ``none``, with ``lagrangian``, and 10 with
   ``none`` followed by 10 with ``lagrangian`` (the term over the last stretch only); the median
   relative gap to J*.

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

from gps_casadi.learning.gps import _gps_scaling, optimal_guard, optimal_mode_steps
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.linearization import linearize
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.subproblem import Penalty
from gps_casadi.scp.workspace import compile_problem
from gps_casadi.spec.problem import Problem, load_problem

REPO = Path(__file__).resolve().parents[1]
STEPS = (1, 2, 3, 5, 10)
VARIANTS = ("none", "lagrangian")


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


def update_steps(p: Problem, ws, s, x0, X, U, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``m`` of the optimal mode's plain steps from (X, U) on ``ws``'s subproblem, as an update
    takes them (the problem's ``gps.optimal_w_tr`` and guard, PTR settings ``s``)."""
    item = types.SimpleNamespace(
        optimal_steps=m,
        optimal_guard=optimal_guard(p),
        optimal_w_tr=p.gps.optimal_w_tr,
        optimal_until_settled=False,
        x0=x0,
        w_nu=p.ptr.w_nu,
        ptr=s,
    )
    sc = _gps_scaling(p, ws.sub.scaling)
    Xh, Uh, _, _ = optimal_mode_steps(item, p, ws.disc, ws.sub, sc, X, U, None)  # type: ignore[arg-type]
    return Xh, Uh


def steps_after_penalized(p: Problem, curv: str, x0, Xs, Us, U_target, J_star) -> list[tuple[float, float]]:
    s = p.ptr.with_overrides(curvature=curv)
    ws = compile_problem(p, s)
    d, _ = linearize(ws.disc, Xs, Us, None)
    out = []
    for m in STEPS:
        ws.sub.write(x0, d, Penalty.policy(p.gps.w_trp, Xs, U_target, None), fresh=True)
        sol = ws.sub.solve()
        Xh, Uh = update_steps(p, ws, s, x0, sol.X, sol.U, m)
        D = Xh[1:] - ws.disc.step_all(Xh, Uh, None)
        out.append(((p.cost(Xh, Uh) - J_star) / abs(J_star), ws.sub.scaling.defect(D)))
    return out


FAR_STEPS = (5, 10, 20)


def plain_steps(p: Problem, curv: str, x0, X, U, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``m`` plain steps from (X, U) as an update takes them, the first with the multipliers of
    a trust-region solve at (X, U) (there is no penalized step before them here)."""
    s = p.ptr.with_overrides(curvature=curv)
    ws = compile_problem(p, s)
    d, _ = linearize(ws.disc, X, U, None)
    ws.sub.write(x0, d, Penalty.trust_region(p.gps.optimal_w_tr, X, U, scaling=ws.sub.scaling), fresh=True)
    ws.sub.solve()
    return update_steps(p, ws, s, x0, X, U, m)


def from_paper_rule(p: Problem, x0: np.ndarray, J_star: float) -> dict[str, list[float]]:
    """Table 3's rows for one state: the relative gaps after FAR_STEPS plain steps per variant."""
    ws = compile_problem(p, p.ptr)
    X, U = interpolation(p, "straight-line").guess(x0)
    r = solve_ptr(ws.problem, ws.disc, ws.sub, x0, X, U, p.ptr)

    def gap(XU: tuple[np.ndarray, np.ndarray]) -> float:
        return (p.cost(*XU) - J_star) / abs(J_star)

    start = gap((r.X, r.U))
    half = plain_steps(p, "none", x0, r.X, r.U, 10)
    return {
        "none": [start] + [gap(plain_steps(p, "none", x0, r.X, r.U, m)) for m in FAR_STEPS],
        "lagrangian": [start] + [gap(plain_steps(p, "lagrangian", x0, r.X, r.U, m)) for m in FAR_STEPS],
        "none 10, then lagrangian": [start, float("nan"), gap(half), gap(plain_steps(p, "lagrangian", x0, *half, 10))],
    }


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
    gaps: dict[str, list] = {c: [] for c in VARIANTS}
    ptr_rows: dict[str, list] = {c: [] for c in VARIANTS}
    far: dict[str, list] = {}
    for i, x0 in enumerate(X0):
        Xs, Us = optimum(p, x0)
        J_star = p.cost(Xs, Us)
        rng = np.random.default_rng(i)
        U_target = Us + args.noise * rng.standard_normal(Us.shape) * np.abs(Us).max(axis=0)
        for c in VARIANTS:
            gaps[c].append(steps_after_penalized(p, c, x0, Xs, Us, U_target, J_star))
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
    t.add_column("ptr.curvature")
    for m in STEPS:
        t.add_column(f"{m} steps: at the optimum / median |gap|", justify="right")
    for c in VARIANTS:
        a = np.array(gaps[c])
        ok = (np.abs(a[:, :, 0]) <= 1e-6) & (a[:, :, 1] <= tol)
        med = np.median(np.abs(a[:, :, 0]), axis=0)
        t.add_row(c, *[f"{int(ok[:, j].sum())}/{len(a)} / {med[j]:.1e}" for j in range(len(STEPS))])
    con.print(t)
    t2 = Table(title=f"{args.problem.name}: PTR from straight-line, optimal stop ({len(X0)} test states)")
    for col in ("ptr.curvature", "converged", "paper rule", "stop", "gap to J* median / max", "s / state"):
        t2.add_column(col, justify="right")
    for c in VARIANTS:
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
    t3 = Table(title=f"{args.problem.name}: plain steps from the paper rule's solution, median relative gap to J*")
    for col in ("ptr.curvature", "start", *[f"{m} steps" for m in FAR_STEPS]):
        t3.add_column(col, justify="right")
    for k, v in far.items():
        med = [np.median([row[j] for row in v]) for j in range(1 + len(FAR_STEPS))]
        t3.add_row(k, *["–" if np.isnan(g) else f"{g:.2e}" for g in med])
    con.print(t3)
    if not args.no_record:
        write_record(con, f"curvature-steps-{args.problem.stem}")


if __name__ == "__main__":
    main()
