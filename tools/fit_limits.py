"""Where the policy's fit loses: states it was trained on, the node it acts at, its size.

    python tools/fit_limits.py RUN_DIR [--variants 3x128 3x128+t 4x128 3x256 3x128@66000]
                               [--steps 30000] [--states 100] [--record NAME]

Three questions about a finished GPS run, answered on its own data (decision record 0062):

1. **Does it generalize?** The run's deployed policy (network, then the input projection) flown
   through PTR's RK4 map from ``--states`` of its training states (drawn from the uniform part
   when the set has one, and from the rest) and from its test states: Table 2's means for each.
   If the training states land no closer than the test states, more or wider training states
   cannot help, and the loss is the fit's on the states it has.
2. **Where is the error?** The deployed policy's squared error against the labels of the run's
   last samples file, in the fit's scaled units ‖(Proj(π_θ(x)) − u)/σ_u‖² / n_u, per node k.
3. **Would a time input or a larger network fit closer?** Networks fitted from scratch on the
   same rows with the run's batch, learning rates (lr → polish_lr_final over the steps), seed
   and polish loss, in float32 on one thread, one after the other: ``WxH`` hidden layers
   (``3x128``: three of 128), ``+t`` with τ_k = k / (K − 1) as one more input (a fixed-t_f
   optimum is a time-varying law, which a state feedback must infer from the state), ``@N``
   for N steps instead of ``--steps`` (an equal-time comparison). The table gives each one's
   seconds, final training loss (mean of the last 200 batches) and per-node error over the
   applied nodes 0..K−2 (the last node's input is never applied), against the first variant.

Writes docs/results/<date>/<NAME>.md (default ``fit-limits``) with the command, commit and
environment. The fits take about 4 ms per step for 3 × 128 on the rocket's 1.1 M rows here.
"""

from __future__ import annotations

import argparse
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from common import last_samples, recording_console, write_record
from rich.table import Table

from gps_casadi.dynamics.metrics import rollout_metrics
from gps_casadi.formats.rundir import RunDir, load_run_problem
from gps_casadi.learning.deploy import deployed_projection, final_times, rollout
from gps_casadi.learning.network import FitPlan, Policy, Trainer, load_policy
from gps_casadi.learning.projection import InputProjection
from gps_casadi.learning.projection_torch import polish_loss
from gps_casadi.scp.workspace import problem_discretizer
from gps_casadi.spec.problem import Problem

VARIANT = re.compile(r"^(\d+)x(\d+)(\+t)?(?:@(\d+))?$")


@dataclass(frozen=True)
class Variant:
    """A network to fit from scratch: ``layers`` × ``width``, with the time input or not."""

    name: str
    hidden: list[int]
    time_input: bool
    steps: int | None


def parse_variant(text: str) -> Variant:
    m = VARIANT.match(text)
    if m is None:
        raise SystemExit(f"--variants: expected LAYERSxWIDTH[+t][@STEPS] (e.g. 3x128+t@66000), got {text!r}")
    layers, width, t, steps = m.groups()
    return Variant(text, [int(width)] * int(layers), t is not None, int(steps) if steps else None)


def state_subsets(problem: Problem, count: int, seed: int = 0) -> dict[str, np.ndarray]:
    """``count`` training states (the uniform part's and the rest's, when the set has both) and
    the first ``count`` test states."""
    rng = np.random.default_rng(seed)
    train = problem.sets["train"].states
    spec = problem.raw.get("initial_states", {}).get("train", {})
    uniform = int(spec.get("count", 0)) if "grid" in spec and "uniform" in spec else 0
    out: dict[str, np.ndarray] = {}
    if 0 < uniform < len(train):  # the grid first, then the uniform states (spec/states.py)
        parts = {"train (grid)": train[: len(train) - uniform], "train (uniform)": train[len(train) - uniform :]}
    else:
        parts = {"train": train}
    for name, S in parts.items():
        out[name] = S[rng.choice(len(S), min(count, len(S)), replace=False)]
    out["test"] = problem.sets["test"].states[:count]
    return out


def per_node_error(problem: Problem, U_hat: np.ndarray, u: np.ndarray, k: np.ndarray, u_std: np.ndarray) -> np.ndarray:
    """mean over the rows of node k of ‖(Proj_k(û) − u)/σ_u‖² / n_u, for every k."""
    proj = InputProjection(problem.model, problem.K)
    err = np.zeros(problem.K)
    for kk in range(problem.K):
        s = k == kk
        err[kk] = np.mean(((proj(kk, U_hat[s]) - u[s]) / u_std) ** 2)
    return err


def features(x: np.ndarray, k: np.ndarray | int, K: int, time_input: bool) -> np.ndarray:
    """The network's input: x, or [x, τ] with τ = k / (K − 1)."""
    if not time_input:
        return x
    tau = np.broadcast_to(np.asarray(k, dtype=float) / (K - 1), (len(x),))[:, None]
    return np.hstack([x, tau])


def fit_variant(
    problem: Problem, v: Variant, x: np.ndarray, u: np.ndarray, k: np.ndarray, steps: int
) -> tuple[Policy, float, float]:
    """A network fitted from scratch as the run's polish fits (:class:`Trainer`: batch, lr →
    polish_lr_final, seed, the polish's loss), float32 on one thread; (policy, seconds, final loss)."""
    tr = problem.gps.train
    torch.manual_seed(problem.gps.seed)
    z = features(x, k, problem.K, v.time_input)
    pol = Policy(z.shape[1], u.shape[1], v.hidden)
    pol.set_normalization(z, u)
    trainer = Trainer(pol, tr.lr, FitPlan("float32", "cpu", 1))
    res = trainer.fit(z, u, steps, tr.batch, tr.lr, tr.polish_lr_final, problem.gps.seed, loss=polish_loss(problem))
    return pol, res.seconds, res.loss_last


def landing_table(console, problem: Problem, policy: Policy, subsets: dict[str, np.ndarray]) -> None:
    disc, _ = problem_discretizer(problem)
    projection = deployed_projection(problem)
    table = Table(title="1. the run's deployed policy from training and test states (RK4 map; Table 2's means)")
    cols: list[str] = []
    for name, X0 in subsets.items():
        X, U = rollout(policy, problem, disc, X0, projection)
        m = rollout_metrics(problem, X, U, final_times(policy, problem, X0))
        if not cols:
            cols = list(m)
            table.add_column("states")
            table.add_column("n", justify="right")
            for c in cols:
                table.add_column(c, justify="right")
        table.add_row(name, str(len(X0)), *[f"{m[c]:.5g}" for c in cols])
    console.print(table)


def node_summary(err: np.ndarray, K: int) -> list[str]:
    """Means of the per-node error over thirds of the applied nodes 0..K−2, and the largest."""
    applied = err[: K - 1]
    thirds = np.array_split(np.arange(K - 1), 3)
    return [f"{applied[t].mean():.2e}" for t in thirds] + [f"{applied.max():.2e} (k {int(applied.argmax())})"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a finished GPS run directory")
    ap.add_argument("--variants", nargs="+", default=["3x128", "3x128+t", "4x128", "3x256", "3x128@66000"])
    ap.add_argument("--steps", type=int, default=30000, help="Adam steps of a variant without @N")
    ap.add_argument("--states", type=int, default=100, help="states per subset in part 1")
    ap.add_argument("--record", default="fit-limits")
    args = ap.parse_args()
    variants = [parse_variant(s) for s in args.variants]
    console = recording_console()
    problem = load_run_problem(args.run)
    policy, _ = load_policy(RunDir(args.run).policy, problem.model.nx, problem.model.nu)
    K = problem.K

    landing_table(console, problem, policy, state_subsets(problem, args.states))

    x, u, k = last_samples(args.run)
    console.print(f"samples: {len(x)} (x, u) rows of {args.run}'s last samples file, K {K}")
    u_std = policy.u_std.numpy()
    err = per_node_error(problem, policy(x), u, k, u_std)
    console.print(
        "2. the deployed policy's error per node, ‖(Proj(π(x)) − u)/σ_u‖² / n_u: " + " ".join(f"{e:.1e}" for e in err)
    )

    table = Table(
        title=f"3. networks fitted from scratch on these rows (float32, 1 thread, {args.steps} steps unless @N)"
    )
    columns = ["variant", "steps", "s", "final loss", "÷ first", "nodes 1st third", "2nd third", "3rd third", "worst"]
    for c in columns:
        table.add_column(c, justify="right")
    first = None
    for v in variants:
        steps = v.steps or args.steps
        t0 = time.perf_counter()
        pol, seconds, loss = fit_variant(problem, v, x, u, k, steps)
        U_hat = np.empty_like(u)
        for kk in range(K):  # the time input differs per node
            s = k == kk
            U_hat[s] = pol(features(x[s], kk, K, v.time_input))
        e = per_node_error(problem, U_hat, u, k, pol.u_std.numpy())
        first = loss if first is None else first
        table.add_row(v.name, str(steps), f"{seconds:.0f}", f"{loss:.3e}", f"{loss / first:.2f}", *node_summary(e, K))
        console.print(f"{v.name}: {seconds:.0f} s fit, {time.perf_counter() - t0 - seconds:.0f} s scoring")
    console.print(table)
    write_record(console, args.record)


if __name__ == "__main__":
    main()
