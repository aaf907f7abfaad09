"""``gps-casadi rollout``: a trained policy's closed-loop rollouts through the nonlinear dynamics."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..dynamics.metrics import rollout_metrics
from ..formats.rundir import load_run_problem
from ..formats.trajectories import save_trajectories
from ..spec.states import read_states_csv
from .console import out


def _cmd_rollout(args: argparse.Namespace) -> int:
    # torch lives in the learning layer: imported only by the verbs that learn
    from ..learning.deploy import deployed_projection, final_times, policy_rollout_ivp
    from ..learning.network import load_policy

    run = Path(args.run_dir)
    problem = load_run_problem(run)  # the run's own copies, never the user's (maybe edited) files
    policy, _ = load_policy(run / "policy.pt")
    X0 = read_states_csv(args.states, problem.model)
    X, U = policy_rollout_ivp(problem, policy, X0, deployed_projection(problem))
    T = final_times(policy, problem, X0)
    save_trajectories(args.out, problem, X, U, **({} if T is None else {"t_f": T}))
    m = rollout_metrics(problem, X, U, T)
    out.print_json(json.dumps(m)) if args.json else out.print(
        ", ".join(f"{k} {v:.5f}" for k, v in m.items()) + f"; wrote {args.out}", markup=False)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    ro = sub.add_parser("rollout", help="roll a trained policy out through the nonlinear dynamics")
    ro.add_argument("run_dir", type=Path)
    ro.add_argument("--states", type=Path, required=True)
    ro.add_argument("--out", type=Path, required=True)
    ro.set_defaults(fn=_cmd_rollout)
