"""How far a trained policy's rollouts are from being confirmed by PTR's first subproblem.

For every state of a run's set (default ``test``) the deployed policy is rolled out through the
RK4 map and the floor on the first PTR step's Σ‖Δ‖² is computed: the smallest step that meets
the linearized dynamics and the fixed final components with ν = 0, so 1 + (share of states with
floor > ε_tr) bounds the mean iterations to the paper's rule from below
(gps_casadi.evaluation.first_step, decision record 0027). ``--ptr`` also runs PTR to the paper's
rule from every rollout and prints the measured first step beside its floor;
``--quaternion-final`` replaces the run's ``ptr.quaternion_final`` (to compare the two
formulations on one policy).

    python tools/first_step_floor.py runs/rocket --ptr
    python tools/first_step_floor.py runs/rocket --ptr --quaternion-final all
    python tools/first_step_floor.py runs/rocket --set validation --json floor.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gps_casadi.errors import GpsCasadiError
from gps_casadi.evaluation.first_step import first_step_report, report_lines, run_policy_states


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
    try:
        problem, policy, X0 = run_policy_states(args.run_dir, args.set, args.count, args.policy, args.quaternion_final)
    except GpsCasadiError as exc:
        print(exc, file=sys.stderr)
        return exc.exit_code
    report = first_step_report(problem, policy, X0, ptr=args.ptr)
    print(
        f"{args.run_dir} ({args.policy} policy), set {args.set}, {len(report.floor)} states, "
        f"eps_tr {report.eps_tr:g}, quaternion_final {report.quaternion_final}"
    )
    print("\n".join(report_lines(report)))
    if args.json:
        out = {"run": str(args.run_dir), "set": args.set, **report.as_json()}
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
