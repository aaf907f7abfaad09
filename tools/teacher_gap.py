"""Does the policy land where its teacher would?  The samples' law flown from the policy's own states.

The deployed policy is flown from the first ``--count`` training states' initial states of a
run, handed over at node k0 (each of ``--from``) to the law its labels follow, the reference
plus its LTV-LQR feedback u_k = û_k + K_k (x_k − x̂_k) around the run's last references, the
inputs projected as the deployed policy's are; printed are the mean final errors of every group
with fixed final values (gps_casadi.learning.teacher, decision record 0032). ``--Q-f-factor``,
``--Q-f-states`` and ``--Q-states`` try other weights of the law without a run.

    python tools/teacher_gap.py runs/precise_deep
    python tools/teacher_gap.py runs/precise_deep --Q-f-factor 100 --Q-f-states q=30,w=10
    python tools/teacher_gap.py runs/rocket --iteration 6 --count 60 --Q-f-factor 1000
    python tools/teacher_gap.py runs/rocket --from 5,10,15,20,25,28,29 --record rocket-teacher-handover

``--iteration N`` takes the policy and the references of GPS iteration N's checkpoint (before
any polish; also while the run goes on) instead of the run's policy.pt and last references.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from common import record_if_asked, recording_console

from gps_casadi.errors import GpsCasadiError
from gps_casadi.evaluation.run import load_run
from gps_casadi.formats.rundir import load_run_problem
from gps_casadi.learning.network import load_policy
from gps_casadi.learning.teacher import (
    check_handover,
    checkpoint_teacher,
    last_references,
    mean_final_errors,
    parse_weights,
    teacher_case,
    teacher_rollouts,
    teacher_weights,
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path, help="a standalone run (its last checkpoint's references)")
    ap.add_argument("--count", type=int, default=100, help="N training states (default 100)")
    ap.add_argument(
        "--offset", type=int, default=0, help="start at training state OFFSET (rocket.yaml: 729, its uniform states)"
    )
    ap.add_argument("--from", dest="nodes", default="5,10,15,20", help="nodes k0 of the hand-over (default 5,10,15,20)")
    ap.add_argument("--iteration", type=int, help="GPS iteration N's checkpoint: its policy and references")
    ap.add_argument("--Q-f-factor", type=float, help="replace gps.lqr.Q_f_factor")
    ap.add_argument("--Q-f-states", help="replace gps.lqr.Q_f_states, e.g. q=30,w=10")
    ap.add_argument("--Q-states", help="replace gps.lqr.Q_states")
    ap.add_argument("--R-factor", type=float, default=1.0, help="multiply the law's input weight R (cheaper inputs)")
    ap.add_argument("--record", help="also write docs/results/<date>/RECORD.md (command, commit, environment)")
    args = ap.parse_args(argv)
    console = recording_console()

    def say(text: str) -> None:
        console.print(text, markup=False, highlight=False)

    try:
        nodes = [int(s) for s in args.nodes.split(",")]
        if args.iteration is None:
            problem, _, policies = load_run(args.run_dir)
            name, Xr, Ur = last_references(args.run_dir)
            policy = load_policy(policies["gps"], problem.model.nx, problem.model.nu)[0]
        else:
            problem = load_run_problem(args.run_dir)
            name, policy, Xr, Ur = checkpoint_teacher(problem, args.run_dir, args.iteration)
        check_handover(problem, nodes)
        weights = {
            k: parse_weights(v) if v else None
            for k, v in (("Q_f_states", args.Q_f_states), ("Q_states", args.Q_states))
        }
        Q, R, Qf = teacher_weights(problem, args.Q_f_factor, **weights)
        R = R * args.R_factor
    except GpsCasadiError as exc:
        print(exc, file=sys.stderr)
        return exc.exit_code
    case = teacher_case(
        problem,
        policy,
        Q,
        R,
        Qf,
        Xr[args.offset : args.offset + args.count],
        Ur[args.offset : args.offset + args.count],
    )
    qf = ", ".join(f"{w:g}" for w in np.diag(Qf)) + ("" if args.R_factor == 1 else f"; R x {args.R_factor:g}")
    say(f"{args.run_dir}: {len(case.Xr)} training states from {args.offset}, references of {name}; Q_f diagonal [{qf}]")
    say(f"  the references themselves: {mean_final_errors(problem, case.Xr)} (largest RK4 defect {case.defect:.1e})")
    say(f"  the policy alone: {mean_final_errors(problem, case.Xp)}")
    for k0 in nodes:
        X = teacher_rollouts(problem, case, k0)
        say(f"  the policy to node {k0:2d}, the samples' law after: {mean_final_errors(problem, X)}")
    record_if_asked(console, args.record)
    return 0


if __name__ == "__main__":
    sys.exit(main())
