"""How far a run's policy starts PTR from the optimum, and how far its references do.

The optimal stop from a near-optimal start needs as many iterations as the start is far from the
optimum along PTR's slow directions. This tool separates the two reasons a policy's rollouts can
be far: the references it was trained on (GPS's last trajectories, ``X``, ``U`` of the run's last
checkpoint) and the fit (the closed loop of the deployed network, Proj ∘ π_θ, not following them).
For ``--count`` training states, chosen with a seeded generator, it runs PTR with the problem's
default pair

- from the reference itself: iterations to the optimal stop and to the paper's rule, and the
  reference's cost above the optimum it reaches;
- from the deployed policy's RK4 rollout from the same initial state: the same figures;

and the same from the rollouts of the run's ``--set`` (default ``test``), and prints the RMS input
error of the deployed policy along the references,
sqrt(mean_k ‖Proj_k(π_θ(x̄_k)) − ū_k‖²), and the distribution of the deployed policy's final
error in the first state group with fixed final values (the rocket's position) on ``--set``
(mean, median, 95th percentile, the worst ten and the rest).

``--refit plain|time|wide|project-labels`` first fits the network again on the last iteration's
samples from the last checkpoint (``--steps`` Adam steps, the run's lr down to its
``polish_lr_final``, its batch and the polish's batch seed 1000 · gps.seed + 999: the polish's
schedule) and reports the refitted policy:
``plain`` continues the checkpoint's network and optimizer; ``time`` adds the node time t_k as an
input (a zero-initialized column: the same function at the start); ``wide`` doubles every hidden
layer (the new units' outputs start at zero: again the same function); ``project-labels`` fits
the labels projected onto the input-only constraints. A refit is an experiment, not a run: it
writes nothing into the run directory.

    python tools/fit_gap.py runs/precise_deep
    python tools/fit_gap.py runs/precise_deep --refit wide --steps 30000
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

Controller = Callable[[int, np.ndarray], np.ndarray]  # (node k, states n × nx) -> raw inputs n × nu


def closed_loop(problem, disc, pi: Controller, projection, X0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RK4 rollouts u_k = Proj_k(π(k, x_k)), x_{k+1} = F(x_k, u_k) (fixed final time)."""
    n, K = len(X0), problem.K
    X = np.zeros((n, K, problem.model.nx))
    U = np.zeros((n, K, problem.model.nu))
    X[:, 0] = X0
    for k in range(K):
        u = pi(k, X[:, k])
        U[:, k] = u if projection is None else projection(k, u)
        if k < K - 1:
            for i in range(n):
                X[i, k + 1] = disc.step(k, X[i, k], U[i, k], None)
    return X, U


def refit(problem, run_dir: Path, variant: str, steps: int) -> Controller:
    """The network of the run's last checkpoint fitted again on its last samples (see the module
    docstring for the variants); returns the refitted controller."""
    import torch
    from torch import nn

    from gps_casadi.learning.gps import projected_labels
    from gps_casadi.learning.network import Policy, make_optimizer

    g = problem.gps
    ckpt = sorted((run_dir / "checkpoints").glob("iter_*.pt"))[-1]
    obj = torch.load(ckpt, weights_only=True)
    it = int(obj["iteration"]) - 1  # iter_N.pt holds N iterations; their last samples are samples_{N-1}
    base = Policy(problem.model.nx, problem.model.nu, list(g.network.hidden), g.network.activation)
    base.load_state_dict(obj["policy"])
    with np.load(run_dir / "checkpoints" / f"samples_{it:03d}.npz") as f:
        Xs, Us = f["X"], f["U"]
    if variant == "project-labels":
        Us = projected_labels(problem, problem.sources.digest(), Us)
    N, K, nx = Xs.shape
    t_f = float(problem.t_f)
    Y = (torch.as_tensor(Us.reshape(-1, Us.shape[-1])) - base.u_mean) / base.u_std
    normalized: Callable[[torch.Tensor], torch.Tensor]
    opt: torch.optim.Optimizer
    if variant == "time":
        old_first = base.net[0]
        assert isinstance(old_first, nn.Linear)
        first = nn.Linear(nx + 1, old_first.out_features).double()
        with torch.no_grad():
            first.weight.zero_()
            first.weight[:, :nx] = old_first.weight
            first.bias.copy_(old_first.bias)
        net = nn.Sequential(first, *list(base.net)[1:])

        def normalized(rows: torch.Tensor) -> torch.Tensor:
            x = (rows[:, :nx] - base.x_mean) / base.x_std
            return net(torch.cat([x, (rows[:, nx:] - t_f / 2) / (t_f / 2)], dim=1))

        t_k = np.broadcast_to((np.arange(K) * t_f / (K - 1))[None, :, None], (N, K, 1))
        inputs = torch.as_tensor(np.concatenate([Xs, t_k], axis=2).reshape(-1, nx + 1))
        opt = torch.optim.Adam(net.parameters(), lr=g.train.lr)
    else:
        pol = widened(base) if variant == "wide" else base
        normalized = pol.normalized
        inputs = torch.as_tensor(Xs.reshape(-1, nx))
        opt = make_optimizer(pol, g.train.lr)
        if variant != "wide":  # the checkpoint's optimizer fits the checkpoint's network only
            opt.load_state_dict(obj["optimizer"])
    _adam(normalized, opt, torch.cat([inputs, Y], dim=1), inputs.shape[1], steps, g.train, 1000 * g.seed + 999)

    def pi(k: int, X: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            if variant == "time":
                rows = torch.as_tensor(np.concatenate([X, np.full((len(X), 1), k * t_f / (K - 1))], axis=1))
            else:
                rows = torch.as_tensor(X)
            return (normalized(rows) * base.u_std + base.u_mean).numpy()

    return pi


def widened(base):
    """``base`` with every hidden layer twice as wide, computing the same function: the new units
    take random inputs and feed nothing (zero outgoing weights)."""
    import torch

    from gps_casadi.learning.network import Policy

    new = Policy(base.nx, base.nu, [2 * h for h in base.hidden], base.activation)
    with torch.no_grad():
        for name in ("x_mean", "x_std", "u_mean", "u_std"):
            getattr(new, name).copy_(getattr(base, name))
        old = [m for m in base.net if isinstance(m, torch.nn.Linear)]
        lin = [m for m in new.net if isinstance(m, torch.nn.Linear)]
        for o, n in zip(old, lin, strict=True):
            n.weight[:, o.in_features :] = 0.0  # the previous layer's new units feed nothing
            n.weight[: o.out_features, : o.in_features] = o.weight
            n.bias.zero_()
            n.bias[: o.out_features] = o.bias
    return new


def _adam(normalized, opt, rows, n_in: int, steps: int, train, seed: int) -> None:
    """The polish's schedule: Adam on the normalized MSE, lr → polish_lr_final geometrically."""
    import torch

    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(seed)
    decay = (train.polish_lr_final / train.lr) ** (1.0 / max(steps - 1, 1))
    tail: list[float] = []  # the last 200 batches' losses, the figure `fit` reports as its loss
    for step in range(steps):
        for group in opt.param_groups:
            group["lr"] = train.lr * decay**step
        batch = rows[torch.randint(0, len(rows), (train.batch,), generator=gen)]
        loss = torch.mean((normalized(batch[:, :n_in]) - batch[:, n_in:]) ** 2)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step >= steps - 200:
            tail.append(loss.item())
    print(f"refit: {steps} Adam steps, training loss {np.mean(tail):.3e} (mean of the last 200 batches)")


def ptr_runs(problem, ctx, X0: np.ndarray, X: np.ndarray, U: np.ndarray) -> list:
    """PTR to the optimal stop (the problem's default pair) from each guess (X, U). One run per
    guess: the optimal stop goes on from where the paper's rule first holds, so its
    ``paper_iterations`` are the paper-stop run's."""
    from gps_casadi.scp.ptr import solve_ptr

    optimal = problem.ptr.with_overrides(stop="optimal")
    return [solve_ptr(problem, ctx.disc, ctx.sub, X0[i], X[i], U[i], optimal) for i in range(len(X0))]


def summarize(problem, X: np.ndarray, U: np.ndarray, runs: list) -> dict[str, float]:
    """Mean iterations to the optimal stop and to the paper's rule of ``runs`` (PTR from the
    guesses (X, U)), the share confirmed at iteration 1, and the guesses' mean cost above the
    optimum PTR reaches from them."""
    to_opt = [r.iterations if r.converged else np.nan for r in runs]
    to_paper = [r.paper_iterations if r.paper_iterations > 0 else np.nan for r in runs]
    gap = [problem.cost(X[i], U[i], None) - problem.cost(r.X, r.U, None) for i, r in enumerate(runs)]
    return {
        "optimal": float(np.nanmean(to_opt)),
        "paper": float(np.nanmean(to_paper)),
        "confirmed": float(np.mean(np.array(to_paper) == 1)),
        "converged": int(np.sum(np.isfinite(to_opt))),
        "gap": float(np.mean(gap)),
    }


def mean_final_errors(problem, X: np.ndarray) -> str:
    """``"r 0.0030, v 0.0028, ..."``: the mean final error of every state group with fixed final
    values over the trajectories X (the line the sibling tools print)."""
    from gps_casadi.dynamics.metrics import final_errors

    return ", ".join(f"{name} {e.mean():.4f}" for name, e in final_errors(problem, X).items())


def ptr_figures(problem, ctx, X0: np.ndarray, X: np.ndarray, U: np.ndarray) -> dict[str, float]:
    """:func:`summarize` of :func:`ptr_runs` from the guesses (X, U)."""
    return summarize(problem, X, U, ptr_runs(problem, ctx, X0, X, U))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path)
    ap.add_argument(
        "--count", type=int, default=100, help="training states whose references are compared (default 100)"
    )
    ap.add_argument("--set", default="test", help="set of the landing distribution (default test)")
    ap.add_argument("--refit", choices=("plain", "time", "wide", "project-labels"), help="fit the network again first")
    ap.add_argument("--steps", type=int, default=30000, help="Adam steps of --refit (default 30000)")
    args = ap.parse_args(argv)

    import torch

    from gps_casadi.dynamics.metrics import final_errors
    from gps_casadi.errors import GpsCasadiError
    from gps_casadi.evaluation.run import load_run
    from gps_casadi.learning.deploy import deployed_projection
    from gps_casadi.learning.network import load_policy
    from gps_casadi.scp.batch import ProblemRef, worker_context

    try:
        problem, sets, policies = load_run(args.run_dir)
        ckpts = sorted((args.run_dir / "checkpoints").glob("iter_*.pt"))
        if not ckpts:
            raise SystemExit(f"{args.run_dir}: no checkpoints/iter_*.pt (an ensemble's are under members/m<j>/)")
        if problem.free_t_f is not None:
            raise SystemExit(f"{args.run_dir}: a free final time is not supported by this tool (fixed t_f only)")
        policy = load_policy(policies["gps"], problem.model.nx, problem.model.nu)[0]
    except GpsCasadiError as exc:
        print(exc, file=sys.stderr)
        return 2
    obj = torch.load(ckpts[-1], weights_only=True)
    Xr, Ur = obj["X"].numpy(), obj["U"].numpy()
    ctx = worker_context(ProblemRef.of(problem), problem.ptr)
    projection = deployed_projection(problem)
    if args.refit:
        pi = refit(problem, args.run_dir, args.refit, args.steps)
    else:

        def pi(k: int, X: np.ndarray) -> np.ndarray:
            return policy(X)

    idx = np.sort(np.random.default_rng(0).choice(len(Xr), min(args.count, len(Xr)), replace=False))
    X0 = Xr[idx, 0]
    ref = ptr_figures(problem, ctx, X0, Xr[idx], Ur[idx])
    Xp, Up = closed_loop(problem, ctx.disc, pi, projection, X0)
    pol = ptr_figures(problem, ctx, X0, Xp, Up)
    label = f"{args.run_dir}" + (f" (refit {args.refit}, {args.steps} steps)" if args.refit else "")
    print(f"{label}: {len(idx)} training states of {len(Xr)}, references of checkpoint {ckpts[-1].name}")
    for name, f in (("from the references", ref), ("from the policy's rollouts", pol)):
        print(
            f"  PTR {name:<27}: optimal stop {f['optimal']:.2f} iterations ({f['converged']}/{len(idx)} converged), "
            f"paper rule {f['paper']:.2f}; start's cost above its optimum {f['gap']:.2e}"
        )
    err = np.zeros(len(Xr))
    for k in range(problem.K - 1):
        u = pi(k, Xr[:, k])
        err += np.sum(((u if projection is None else projection(k, u)) - Ur[:, k]) ** 2, axis=1)
    print(
        f"  deployed policy along all {len(Xr)} references: RMS input error {np.sqrt(err.mean() / (problem.K - 1)):.4f}"
    )
    X, U = closed_loop(problem, ctx.disc, pi, projection, sets[args.set])
    on_set = ptr_figures(problem, ctx, sets[args.set], X, U)
    print(
        f"  PTR from the policy's rollouts on {args.set}: optimal stop {on_set['optimal']:.2f} iterations "
        f"({on_set['converged']}/{len(X)} converged), paper rule {on_set['paper']:.2f} "
        f"({100 * on_set['confirmed']:.0f} % confirmed by the first subproblem); cost above the optimum {on_set['gap']:.2e}"
    )
    e = next(iter(final_errors(problem, X).values()))
    worst = np.sort(e)[::-1]
    print(
        f"  {args.set} ({len(e)} states), final error of the first group with fixed final values: mean {e.mean():.4f}, "
        f"median {np.median(e):.4f}, 95 % {np.quantile(e, 0.95):.4f}, worst ten {worst[:10].mean():.4f}, "
        f"the rest {worst[10:].mean():.4f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
