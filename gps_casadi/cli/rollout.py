"""``gps-casadi rollout``: a trained policy's closed-loop rollouts through the nonlinear dynamics."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..dynamics.metrics import rollout_metrics
from ..formats.rundir import RunDir, load_run_problem
from ..formats.trajectories import save_trajectories
from ..spec.states import read_states_csv
from ..util.files import check_not_inputs, check_output_file
from .console import out
from .output import write_with_fallback


def _cmd_rollout(args: argparse.Namespace) -> int:
    # torch lives in the learning layer: imported only by the verbs that learn
    from ..learning.deploy import PolicyInitializer, deployed_projection, final_times, policy_rollout_ivp, rollout
    from ..learning.network import load_policy

    run = Path(args.run_dir)
    out_path = check_output_file(args.out)
    check_not_inputs([out_path], [run, args.states])  # never over the run or the states it reads
    # the run's own copies, never the user's (maybe edited) files; its code only if trusted
    problem = load_run_problem(run, trust_code=args.trust_code)
    policy, _ = load_policy(RunDir(run).policy, problem.model.nx, problem.model.nu)
    X0 = read_states_csv(args.states, problem.model)
    T = final_times(policy, problem, X0)
    if args.integrator == "rk4":  # the compiled RK4 map that `solve --init RUN_DIR` starts from
        init = PolicyInitializer(problem, policy, f"policy({run.name})")
        X, U = rollout(policy, problem, init.disc, X0, init.projection)
    else:
        X, U = policy_rollout_ivp(problem, policy, X0, deployed_projection(problem))
    extra = {} if T is None else {"t_f": T}
    out_path, _ = write_with_fallback(out_path, lambda path: save_trajectories(path, problem, X, U, **extra))
    m = rollout_metrics(problem, X, U, T)
    out.print_json(json.dumps(m)) if args.json else out.print(
        ", ".join(f"{k} {v:.5f}" for k, v in m.items()) + f"; wrote {out_path}", markup=False
    )
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    ro = sub.add_parser("rollout", help="roll a trained policy out through the nonlinear dynamics")
    ro.add_argument("run_dir", type=Path)
    ro.add_argument("--states", type=Path, required=True)
    ro.add_argument("--out", type=Path, required=True)
    ro.add_argument(
        "--integrator",
        choices=("dop853", "rk4"),
        default="dop853",
        help="dop853: solve_ivp on the continuous dynamics (the evaluation); rk4: the compiled "
        "RK4 map that `solve --init RUN_DIR` starts from",
    )
    ro.set_defaults(fn=_cmd_rollout)
