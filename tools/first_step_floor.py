"""How far a trained policy's rollouts are from being confirmed by PTR's first subproblem.

For every state of a run's set (default ``test``) the deployed policy is rolled out through the
RK4 map, and the floor on the first PTR step's Σ‖Δ‖² is computed (gps_casadi.scp.step_floor):
the smallest step, in the subproblem's scaled units, that meets the linearized dynamics and the
fixed final components with ν = 0. The paper's rule can hold at iteration 1 only where the
floor is ≤ ε_tr, so 1 + (share of states with floor > ε_tr) bounds the mean iterations to the
paper's rule from below, whatever w_tr and w_ν. The floor of each state group's final error
alone says which part of the landing to improve. Under ``ptr.quaternion_final: all`` the first
subproblem also pays ν = 1 − q̄ · q_f ≈ ‖q̄_v‖²/2 for the final quaternion's fourth row, which fails the rule's
Σ‖ν‖₁ ≤ ε_ν on its own; the share where it does is printed. ``--ptr`` also runs PTR to the
paper's rule from every rollout and prints the measured first step beside its floor (a floor only where that step's ν is ≈ 0: far from
the final conditions the subproblem may pay ν instead of stepping), the share
confirmed by the first subproblem and the mean iterations; ``--quaternion-final`` replaces the
run's ``ptr.quaternion_final`` (to compare the two formulations on one policy).

    python tools/first_step_floor.py runs/rocket --ptr
    python tools/first_step_floor.py runs/rocket --ptr --quaternion-final all
    python tools/first_step_floor.py runs/rocket --set validation --json floor.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def quantiles(a: np.ndarray) -> str:
    q = np.quantile(a, [0.1, 0.25, 0.5, 0.75, 0.9])
    return " / ".join(f"{v:.2e}" for v in q)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--set", default="test", help="initial-state set of the run (default test)")
    ap.add_argument("--count", type=int, default=0, help="first N states of the set (default all)")
    ap.add_argument("--policy", default="gps", help="policy of the run (gps or imitation)")
    ap.add_argument("--ptr", action="store_true", help="also run PTR to the paper's rule and compare")
    ap.add_argument("--quaternion-final", choices=("vector", "all"), help="replace the run's ptr.quaternion_final")
    ap.add_argument("--json", type=Path, help="write the per-state figures here")
    args = ap.parse_args(argv)

    from gps_casadi.errors import GpsCasadiError
    from gps_casadi.evaluation.run import load_run
    from gps_casadi.learning.deploy import deployed_projection, final_times, rollout
    from gps_casadi.learning.network import load_policy
    from gps_casadi.scp.batch import ProblemRef, worker_context
    from gps_casadi.scp.ptr import solve_ptr
    from gps_casadi.scp.step_floor import quaternion_row_nu, step_floor

    try:
        problem, sets, policies = load_run(args.run_dir)
        if args.set not in sets:
            raise SystemExit(f"{args.run_dir}: no initial-state set {args.set!r}; the run has {sorted(sets)}")
        if args.policy not in policies:
            raise SystemExit(f"{args.run_dir}: no policy {args.policy!r}; the run has {sorted(policies)}")
        X0 = sets[args.set][: args.count or None]
        if args.quaternion_final:
            problem = problem.with_settings(ptr=problem.ptr.with_overrides(quaternion_final=args.quaternion_final))
        policy = load_policy(policies[args.policy], problem.model.nx, problem.model.nu)[0]
    except GpsCasadiError as exc:
        print(exc, file=sys.stderr)
        return 2
    ctx = worker_context(ProblemRef.of(problem), problem.ptr)
    X, U = rollout(policy, problem, ctx.disc, X0, deployed_projection(problem))
    T = final_times(policy, problem, X0)
    paper = problem.ptr.with_overrides(stop="paper")
    eps = problem.ptr.eps_tr
    floors, groups, steps, nus, iterations, step_nu = [], [], [], [], [], []
    for i in range(len(X0)):
        t_f = None if T is None else float(T[i])
        d = ctx.disc.discretize(X[i], U[i], t_f)
        f = step_floor(problem, d, X[i], ctx.sub.scaling, t_f)
        floors.append(f.total)
        groups.append(f.by_group)
        nus.append(quaternion_row_nu(problem, X[i]))
        if args.ptr:
            r = solve_ptr(problem, ctx.disc, ctx.sub, X0[i], X[i], U[i], paper, t_f=t_f)
            steps.append(r.records[0].dtr if r.records else float("nan"))
            step_nu.append(r.records[0].vc if r.records else float("nan"))
            iterations.append(r.paper_iterations if r.converged else -1)
    fl = np.array(floors)
    print(
        f"{args.run_dir} ({args.policy} policy), set {args.set}, {len(fl)} states, eps_tr {eps:g}, "
        f"quaternion_final {problem.ptr.quaternion_final}"
    )
    print(f"  floor of the first step, quantiles 10/25/50/75/90 %: {quantiles(fl)}")
    for name in groups[0]:
        print(f"  {name:>6} final error alone:                       {quantiles(np.array([g[name] for g in groups]))}")
    nu = np.array(nus)
    blocked = (fl > eps) | (nu > problem.ptr.eps_nu)
    if problem.ptr.quaternion_final == "all":
        print(
            f"  quaternion_final: all: nu of the quaternion's fourth row > eps_nu on {100 * np.mean(nu > problem.ptr.eps_nu):.0f} %"
        )
    above = float(np.mean(blocked))
    print(
        f"  not confirmable by the first step on {100 * above:.0f} %: mean iterations to the paper's rule >= {1 + above:.2f}"
    )
    out: dict = {
        "run": str(args.run_dir),
        "set": args.set,
        "eps_tr": eps,
        "floor": floors,
        "by_group": groups,
        "quaternion_row_nu": nus,
    }
    if args.ptr:
        st = np.array(steps)
        print(f"  measured first step, quantiles:                   {quantiles(st)}")
        print(
            f"  first step <= eps_tr on {100 * np.mean(st <= eps):.0f} %; median floor / step {np.median(fl / st):.3f}"
        )
        it = np.array(iterations)
        ok = it > 0
        print(
            f"  PTR to the paper's rule: {ok.sum()}/{len(it)} converged, mean {it[ok].mean():.2f} iterations, "
            f"{100 * np.mean(it == 1):.0f} % confirmed by the first subproblem"
        )
        if problem.ptr.quaternion_final == "all":
            pay = np.array(step_nu)
            has = nu > 0
            print(
                f"  first step's nu / (|q_v|^2/2): median {np.median(pay[has] / nu[has]):.4f}, "
                f"correlation {np.corrcoef(pay[has], nu[has])[0, 1]:.4f}"
            )
        out["first_step"] = steps
        out["paper_iterations"] = iterations
        out["first_step_nu"] = step_nu
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
