"""Quick figures of one policy or of the mean of several, on a run's states, without a run.

The policies (``policy.pt`` files of runs of the same problem, e.g. standalone runs with the
seeds an ensemble's members take) are merged into one network by
:func:`gps_casadi.learning.ensemble.merge_policies`, exactly what ``gps.ensemble`` deploys, and
the deployed policy (network and input projection) is rolled out through the RK4 map from the
run's ``--set`` (default ``test``). Printed: the mean final error of every state group with fixed
final values, and PTR (the problem's default pair) from the rollouts: mean iterations to the
optimal stop and to the paper's rule, the share confirmed by the first subproblem, and the
rollouts' cost above the optimum PTR reaches from them (the figures of ``tools/fit_gap.py``).

``--history N`` also prints, for the first N states, the optimal stop's iterations (all and to
the paper rule) and every iterate's cost above the last one's, with its trust-region weight:
where the iterations go (the paper rule, the continuation of w_tr, the patience).

    python tools/policy_mean.py runs/precise_deep runs/precise_deep/policy.pt runs/seed1/policy.pt
    python tools/policy_mean.py runs/precise_deep runs/precise_deep/policy.pt --history 20
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fit_gap import mean_final_errors, ptr_runs, summarize  # noqa: E402  (the sibling tool's figures)


def history(runs: list, count: int) -> None:
    """Per state of the first ``count`` PTR runs: the optimal stop's iterations and each
    iterate's J_i − J_last / w_tr."""
    for i, r in enumerate(runs[:count]):
        last = r.records[-1].cost
        steps = " ".join(f"{rec.cost - last:+.1e}/{rec.w_tr:.0e}" for rec in r.records)
        print(f"  state {i}: {r.iterations} iterations ({r.paper_iterations} to the paper rule): {steps}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path, help="a run of the problem (its problem, sets and data sets)")
    ap.add_argument("policies", type=Path, nargs="+", help="policy.pt files; more than one: their mean")
    ap.add_argument("--set", default="test", help="the run's set of initial states (default test)")
    ap.add_argument("--history", type=int, default=0, help="print the optimal stop's iterates for N states")
    args = ap.parse_args(argv)

    from gps_casadi.errors import GpsCasadiError
    from gps_casadi.evaluation.run import load_run
    from gps_casadi.learning.deploy import deployed_projection, rollout
    from gps_casadi.learning.ensemble import merge_policies
    from gps_casadi.learning.network import load_policy
    from gps_casadi.scp.batch import ProblemRef, worker_context

    try:
        problem, sets, _ = load_run(args.run_dir)
        if problem.free_t_f is not None:
            raise SystemExit(f"{args.run_dir}: a free final time is not supported by this tool (fixed t_f only)")
        if args.set not in sets:
            raise SystemExit(f"{args.run_dir}: no set {args.set!r} (the run has {', '.join(sorted(sets))})")
        members = [load_policy(f, problem.model.nx, problem.model.nu)[0] for f in args.policies]
        policy = merge_policies(members) if len(members) > 1 else members[0]
    except GpsCasadiError as exc:
        print(exc, file=sys.stderr)
        return 2
    ctx = worker_context(ProblemRef.of(problem), problem.ptr)
    projection = deployed_projection(problem)
    X0 = sets[args.set]
    X, U = rollout(policy, problem, ctx.disc, X0, projection)
    errors = mean_final_errors(problem, X)
    label = "the mean of " + ", ".join(map(str, args.policies)) if len(members) > 1 else str(args.policies[0])
    print(f"{label} on {args.set} ({len(X0)} states), RK4 rollouts of the deployed policy")
    print(f"  final errors (means): {errors}")
    runs = ptr_runs(problem, ctx, X0, X, U)
    f = summarize(problem, X, U, runs)
    print(
        f"  PTR: optimal stop {f['optimal']:.2f} iterations ({f['converged']}/{len(X0)} converged), paper rule "
        f"{f['paper']:.2f} ({100 * f['confirmed']:.0f} % confirmed by the first subproblem); "
        f"cost above the optimum {f['gap']:.2e}"
    )
    if args.history:
        history(runs, args.history)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
