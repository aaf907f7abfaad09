"""Does the policy land where its teacher would?  The samples' law flown from the policy's own states.

The labels GPS trains on (the perturbed samples and the on-policy rollouts, ``gps.on_policy``)
follow one law per training trajectory: the reference plus its LTV-LQR feedback,

    u_k = û_k + K_k (x_k − x̂_k),   K_k from (A_k, B_k) at the reference and ``gps.lqr``'s Q, R, Q_f,

the reference (x̂, û) being the run's last checkpoint's. This tool rolls the deployed policy
(network and input projection) from the first ``--count`` training states' initial states, hands
over to that law at node k0 (each of ``--from``), projects its inputs as the deployed policy's
are, and prints the mean final errors of every group with fixed final values. If the law lands no
closer from the policy's states than the policy does, the landing is limited by the teacher, not
by the fit; ``--Q-f-factor`` and ``--Q-f-states`` (and ``--Q-states``) try other weights of it
without a run. k0 = 0 flies the law from the references' own initial states (where the
references are exact, x = x̂ and u = û all the way; the printed largest RK4 defect says how exact
they are); k0 = K − 1 is the policy itself.

    python tools/teacher_gap.py runs/precise_deep
    python tools/teacher_gap.py runs/precise_deep --Q-f-factor 100 --Q-f-states q=30,w=10
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fit_gap import mean_final_errors  # noqa: E402  (the sibling tool's final-error line)


def weights_map(text: str) -> tuple[tuple[str, float], ...]:
    """``"q=30,w=10"`` → ``(("q", 30.0), ("w", 10.0))``."""
    out = []
    for item in filter(None, (s.strip() for s in text.split(","))):
        name, sep, value = item.partition("=")
        if not sep:
            raise argparse.ArgumentTypeError(f"expected name=weight, got {item!r}")
        out.append((name.strip(), float(value)))
    return tuple(out)


@dataclass
class Case:
    """The references (Xr, Ur), the deployed policy's rollouts (Xp) from their initial states,
    the samples' gains K_k per reference, and what flies them: the RK4 map and the projection."""

    disc: Any
    projection: Callable[[int, np.ndarray], np.ndarray] | None
    Xr: np.ndarray
    Ur: np.ndarray
    Xp: np.ndarray
    gains: list[np.ndarray]
    defect: float  # max_k ||x̂_{k+1} − F(x̂_k, û_k)||_inf over the references


def load_case(problem, policy, Q, R, Qf, Xr: np.ndarray, Ur: np.ndarray) -> Case:
    """Roll the deployed policy from the references' initial states and compute each reference's
    LTV-LQR gains with weights (Q, R, Q_f) at its own Jacobians."""
    from gps_casadi.learning.deploy import deployed_projection, rollout
    from gps_casadi.learning.lqr import lqr_gains
    from gps_casadi.scp.batch import ProblemRef, worker_context

    disc = worker_context(ProblemRef.of(problem), problem.ptr).disc
    projection = deployed_projection(problem)
    Xp, _ = rollout(policy, problem, disc, Xr[:, 0], projection)
    gains, defect = [], 0.0
    for i in range(len(Xr)):
        d = disc.discretize(Xr[i], Ur[i])
        gains.append(lqr_gains(d.A, d.B, Q, R, Qf))
        for k in range(problem.K - 1):
            defect = max(defect, float(np.abs(Xr[i, k + 1] - disc.step(k, Xr[i, k], Ur[i, k], None)).max()))
    return Case(disc, projection, Xr, Ur, Xp, gains, defect)


def teacher_rollouts(problem, case: Case, k0: int) -> np.ndarray:
    """States of the policy's rollouts to node k0, then of u_k = û_k + K_k (x_k − x̂_k) through
    the projection and the RK4 map to the last node."""
    X = case.Xp.copy()
    for i in range(len(X)):
        for k in range(k0, problem.K - 1):
            u = (case.Ur[i, k] + case.gains[i][k] @ (X[i, k] - case.Xr[i, k]))[None]
            u = u if case.projection is None else case.projection(k, u)
            X[i, k + 1] = case.disc.step(k, X[i, k], u[0], None)
    return X


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path, help="a standalone run (its last checkpoint's references)")
    ap.add_argument("--count", type=int, default=100, help="first N training states (default 100)")
    ap.add_argument("--from", dest="nodes", default="5,10,15,20", help="nodes k0 of the hand-over (default 5,10,15,20)")
    ap.add_argument("--Q-f-factor", type=float, help="replace gps.lqr.Q_f_factor")
    ap.add_argument("--Q-f-states", type=weights_map, help="replace gps.lqr.Q_f_states, e.g. q=30,w=10")
    ap.add_argument("--Q-states", type=weights_map, help="replace gps.lqr.Q_states")
    args = ap.parse_args(argv)

    import torch

    from gps_casadi.errors import GpsCasadiError
    from gps_casadi.evaluation.run import load_run
    from gps_casadi.learning.gps import lqr_weights
    from gps_casadi.learning.network import load_policy

    try:
        problem, _, policies = load_run(args.run_dir)
        if problem.free_t_f is not None:
            raise SystemExit(f"{args.run_dir}: a free final time is not supported by this tool (fixed t_f only)")
        ckpts = sorted((args.run_dir / "checkpoints").glob("iter_*.pt"))
        if not ckpts:
            raise SystemExit(f"{args.run_dir}: no checkpoints/iter_*.pt (an ensemble's are under members/m<j>/)")
        nodes = [int(s) for s in args.nodes.split(",")]
        if any(not 0 <= k < problem.K for k in nodes):
            raise SystemExit(f"--from {args.nodes}: nodes must lie in 0..{problem.K - 1} (K = {problem.K})")
        policy = load_policy(policies["gps"], problem.model.nx, problem.model.nu)[0]
        overrides = {"Q_f_factor": args.Q_f_factor, "Q_f_states": args.Q_f_states, "Q_states": args.Q_states}
        lqr = replace(problem.gps.lqr, **{k: v for k, v in overrides.items() if v is not None})
        Q, R, Qf = lqr_weights(problem.with_settings(gps=replace(problem.gps, lqr=lqr)))
    except GpsCasadiError as exc:
        print(exc, file=sys.stderr)
        return 2
    obj = torch.load(ckpts[-1], weights_only=True)
    case = load_case(problem, policy, Q, R, Qf, obj["X"].numpy()[: args.count], obj["U"].numpy()[: args.count])

    qf = ", ".join(f"{w:g}" for w in np.diag(Qf))
    print(f"{args.run_dir}: {len(case.Xr)} training states, references of {ckpts[-1].name}; Q_f diagonal [{qf}]")
    print(f"  the references themselves: {mean_final_errors(problem, case.Xr)} (largest RK4 defect {case.defect:.1e})")
    print(f"  the policy alone: {mean_final_errors(problem, case.Xp)}")
    for k0 in nodes:
        X = teacher_rollouts(problem, case, k0)
        print(f"  the policy to node {k0:2d}, the samples' law after: {mean_final_errors(problem, X)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
