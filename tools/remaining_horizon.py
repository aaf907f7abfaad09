"""Can the pad still be reached from where the policy flies? The optimum of the remaining horizon.

    python tools/remaining_horizon.py RUN_DIR [--from 5,10,15,20,22,24,25] [--offset 0]
                                      [--count 20] [--reference-parameters] [--record NAME]

The run's deployed policy is flown from ``--count`` training states (from ``--offset``; the
references of the run's last checkpoint) to node k; from its state x_k there, PTR solves the
remaining horizon (:func:`gps_casadi.spec.problem.tail_problem`: nodes k..K−1, the same Δt and
bounds), started from the reference's tail. Per hand-over node:

- how many of those solves converge (PTR's own stop, its limit), and in how many iterations: a
  solve that keeps its virtual control ν ≠ 0 to the limit starts where the final conditions
  cannot be met within the bounds;
- the mean final errors of the solves' inputs flown through the RK4 map: the landing of a teacher
  that re-plans from the policy's state (0 for every reachable state);
- the same of the samples' law u = û_k + K_k (x_k − x̂_k) (tools/teacher_gap.py);
- at node k the rms scaled input differences (units σ_u of the policy) between the tail's
  optimum, the samples' law and the deployed policy.

With ``--reference-parameters`` the tails are solved with the problem's
``gps.reference_parameters`` (the rocket's 19.5° gimbal), else with the model's own bounds (20°,
those the policy flies under). Decision record 0062.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from common import record_if_asked, recording_console
from rich.table import Table

from gps_casadi.dynamics.metrics import final_errors
from gps_casadi.evaluation.run import load_run
from gps_casadi.learning.deploy import control
from gps_casadi.learning.network import load_policy
from gps_casadi.learning.teacher import (
    check_handover,
    last_references,
    teacher_case,
    teacher_input,
    teacher_rollouts,
    teacher_weights,
)
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.workspace import compile_problem
from gps_casadi.spec.problem import reference_problem, tail_problem


def mean_errors(problem, X: np.ndarray) -> str:
    return ", ".join(f"{name} {e.mean():.1e}" for name, e in final_errors(problem, X).items())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a finished GPS run directory (fixed final time)")
    ap.add_argument("--from", dest="nodes", default="5,10,15,20,22,24,25", help="hand-over nodes k")
    ap.add_argument("--offset", type=int, default=0, help="first training state (rocket.yaml: 729, its uniform states)")
    ap.add_argument("--count", type=int, default=20, help="training states")
    ap.add_argument("--reference-parameters", action="store_true", help="solve the tails with gps.reference_parameters")
    ap.add_argument("--record", help="write docs/results/<date>/RECORD.md")
    args = ap.parse_args()
    console = recording_console()
    problem, _, policies = load_run(args.run)
    policy = load_policy(policies["gps"], problem.model.nx, problem.model.nu)[0]
    nodes = [int(s) for s in args.nodes.split(",")]
    check_handover(problem, nodes)
    solved = reference_problem(problem) if args.reference_parameters else problem
    name, Xr, Ur = last_references(args.run)
    Xr, Ur = Xr[args.offset : args.offset + args.count], Ur[args.offset : args.offset + args.count]
    case = teacher_case(problem, policy, *teacher_weights(problem), Xr, Ur)
    u_std = policy.u_std.numpy()
    console.print(
        f"{args.run}: the policy from {len(Xr)} training states from {args.offset} (references of {name}); "
        "tails solved with "
        + (
            f"gps.reference_parameters {dict(problem.gps.reference_parameters)}"
            if args.reference_parameters
            else "the model's own bounds"
        )
    )
    console.print(f"the policy alone: {mean_errors(problem, case.Xp)}")
    table = Table(title="the remaining horizon from the policy's state at node k")
    columns = ["k", "converged", "iterations", "s", "the tail's optimum lands", "the samples' law lands"]
    for c in [*columns, "opt − law", "π − law", "opt − π"]:
        table.add_column(c, justify="right")
    for k in nodes:
        t0 = time.perf_counter()
        tail = tail_problem(solved, k)
        ws = compile_problem(tail, tail.ptr)
        XF, conv, its, d_law, d_pol, d_opt = [], 0, [], [], [], []
        for i in range(len(Xr)):
            x0 = case.Xp[i, k]
            r = solve_ptr(tail, ws.disc, ws.sub, x0, Xr[i, k:].copy(), Ur[i, k:].copy(), tail.ptr)
            conv += bool(r.converged)
            its.append(r.iterations)
            X = case.Xp[i].copy()
            for j in range(tail.K - 1):  # the tail's inputs through the problem's own RK4 map
                X[k + j + 1] = case.disc.step(k + j, X[k + j], r.U[j], None)
            XF.append(X)
            law = teacher_input(case, i, k, x0)
            pi = control(policy, case.projection, k, x0[None])[0]
            d_law.append(np.sqrt(np.mean(((r.U[0] - law) / u_std) ** 2)))
            d_pol.append(np.sqrt(np.mean(((pi - law) / u_std) ** 2)))
            d_opt.append(np.sqrt(np.mean(((r.U[0] - pi) / u_std) ** 2)))
        table.add_row(
            str(k),
            f"{conv}/{len(Xr)}",
            f"{np.mean(its):.1f}",
            f"{time.perf_counter() - t0:.1f}",
            mean_errors(problem, np.array(XF)),
            mean_errors(problem, teacher_rollouts(problem, case, k)),
            f"{np.mean(d_law):.3f}",
            f"{np.mean(d_pol):.3f}",
            f"{np.mean(d_opt):.3f}",
        )
    console.print(table)
    record_if_asked(console, args.record)


if __name__ == "__main__":
    main()
