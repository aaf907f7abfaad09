"""The imitation-learning baseline of the paper's section 4.

1. Full PTR solutions (straight-line guess, the paper's stop) from the training states — the ones
   GPS's data set already holds (``datasets.npz``) — and from the validation states.
2. Around each training solution (x̂, û), ``gps.imitation.samples`` (100 in the paper) LQR-perturbed
   samples through the model linearized there (paper eq. 17, :mod:`gps_casadi.learning.lqr`), with
   ν̂_k = x̂_{k+1} − F(x̂_k, û_k) so that zero noise reproduces the solution. The noise follows
   GPS's schedule: block j of S = ``gps.samples`` samples has σ·decay^j, so 100 samples at S = 20
   are exactly the noise levels of GPS's first 5 iterations, as the paper's count (20 × 5) implies.
3. The same network (:class:`gps_casadi.learning.network.Policy`, same seed, normalization from these
   samples) fitted by :func:`gps_casadi.learning.network.fit` on Σ‖u − π_θ(x)‖² over all samples, in
   chunks of ``check_every`` Adam steps (one "epoch" each) with the learning rate decaying
   geometrically from lr to lr_final over all ``steps``.
4. After every chunk the deployed policy (with the input projection) is rolled out through the
   RK4 map from the validation states and scored by the selection objective

       J_sel = mean_i [ J(X_i, U_i) + P · ( max_k ‖c_k(X_i, U_i)‖_∞ + ‖(x_{i,K−1} − x_f)_fixed‖₂ ) ],

   P = :data:`PENALTY` = 100 (cost differences between policies are ~1e-2, so any violation or
   landing miss dominates); the final error is over the fixed final components in state units.
   The chunk with the lowest J_sel is kept. Beside it the log records the paper's own wording,
   the regression loss (eq. 18) on the validation PTR solutions' (x, u) pairs, and which chunk
   that would have selected.

Free final time (as GPS does, gps_casadi.learning.gps): every training solution carries its t_f
(``train_ptr_T`` of ``datasets.npz``); its samples go through the model linearized at that t_f
and held there (z'_k = z_k + S_k t_f); the policy's time head (network.TimeHead) is the ridge fit
of those t_f on the training states, fixed before the network is fitted, so every chunk's
rollouts (and J_sel) run on the horizon t_f = clip(π_t(x_0), min, max) the deployed policy uses.
"""

from __future__ import annotations

import copy
import json
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from ..errors import RunError
from ..formats.rundir import RunDir
from ..scp.batch import solve_batch
from ..scp.initial import interpolation
from ..scp.workspace import ProblemRef, problem_discretizer, workspace_of
from ..spec.problem import Problem
from ..util.atomic import atomic_text
from ..util.parallel import SerialExecutor
from .deploy import deployed_projection, final_times
from .fastpolicy import NumpyPolicy, fast_rollout
from .gps import lqr_weights, sigma_vectors
from .lqr import held_last_input, linear_samples, lqr_gains, perturb_initial
from .network import FitPlan, Policy, Trainer, fit_time_head, problem_fit_plan, save_policy
from .selection import PENALTY as PENALTY  # re-exported: the baseline's rule
from .selection import selection_objective


def _samples_task(item: dict) -> dict:
    """LQR-perturbed samples around one PTR solution (worker side; module level so that it pickles)."""
    ctx = workspace_of(item["problem"])
    p, disc = ctx.problem, ctx.disc
    X, U, x0, t_f = item["X"], item["U"], item["X"][0], item.get("t_f")
    d = disc.discretize(X, U, t_f)
    nu_hat = X[1:] - d.x_next  # the solution's own defect: zero noise reproduces it
    # x_{k+1} = A_k x_k + B_k u_k + z'_k with the solution's own t_f held: z'_k = z_k + S_k t_f
    z = d.z if t_f is None else d.z + d.S * t_f
    Q, R, Qf = item["lqr"]
    gains = lqr_gains(d.A, d.B, Q, R, Qf)
    rng = np.random.default_rng([item["seed"], 1, item["index"]])
    X0s = []
    total, S, decay = item["count"], max(item["block"], 1), item["decay"]
    for j in range(-(-total // S)):
        n = min(S, total - j * S)
        X0s.append(
            perturb_initial(
                x0, item["sigma"] * decay**j, item["sigma_euler"] * decay**j, p.model.quaternion_slice, n, rng
            )
        )
    Xs, Us = linear_samples(X, U, nu_hat, d.A, d.B, z, gains, np.concatenate(X0s))
    return {"X": np.concatenate([X[None], Xs]), "U": np.concatenate([U[None], Us])}


def imitation_samples(
    problem: Problem,
    X: np.ndarray,
    U: np.ndarray,
    executor,
    progress: Callable[[int], None] | None = None,
    T: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(x, u) pairs of the solutions and their samples: (n, nx), (n, nu), without the last node's
    under ``gps.train.last_node: skip`` (``hold``: labelled u_{K−2}); ``T`` the solutions' final times with a free one (each
    solution's samples at its own)."""
    g = problem.gps
    sig, sig_e = sigma_vectors(problem)
    ref = ProblemRef.of(problem)
    lqr = lqr_weights(problem)  # once: derived weights resolve the problem's scaling
    items = [
        {
            "problem": ref,
            "index": i,
            "X": X[i],
            "U": U[i],
            "lqr": lqr,
            "sigma": sig,
            "sigma_euler": sig_e,
            "count": g.imitation.samples,
            "block": g.samples,
            "decay": g.sigma_decay,
            "seed": g.seed,
            "t_f": None if T is None else float(T[i]),
        }
        for i in range(len(X))
    ]
    res = executor.map(_samples_task, items, progress)
    nodes = slice(0, -1) if g.train.last_node == "skip" else slice(None)
    held = g.train.last_node == "hold"  # u_{K-1} := u_{K-2} (lqr.held_last_input)
    xs = np.concatenate([r["X"][:, nodes].reshape(-1, problem.model.nx) for r in res])
    us = np.concatenate(
        [(held_last_input(r["U"]) if held else r["U"])[:, nodes].reshape(-1, problem.model.nu) for r in res]
    )
    return xs, us


@dataclass
class Checkpoint:
    step: int
    train_loss: float
    objective: float  # J_sel (module docstring)
    cost: float
    max_violation: float
    final_error: float
    val_regression: float  # eq. 18 on the validation PTR solutions (normalized, mean over pairs)


def regression_loss(policy: Policy, X: np.ndarray, U: np.ndarray) -> float:
    """Mean normalized ‖u − π_θ(x)‖² over the (x, u) pairs of trajectories (paper eq. 18, as in fit)."""
    x = torch.as_tensor(X.reshape(-1, X.shape[-1]))
    y = (torch.as_tensor(U.reshape(-1, U.shape[-1])) - policy.u_mean) / policy.u_std
    with torch.no_grad():
        return float(torch.mean((policy.normalized(x) - y) ** 2))


@dataclass(frozen=True)
class ImitationFit:
    """The baseline as computed, before anything is written: the kept network (policy.pt's
    content, :meth:`Policy.to_file`), its metadata, the checkpoints' log and the summary."""

    policy: dict
    meta: dict
    log: list[Checkpoint]
    info: dict


def train_imitation(
    problem: Problem,
    run_dir: Path,
    data: dict[str, np.ndarray],
    executor,
    progress=None,
    say: Callable[[str], None] = print,
) -> dict:
    """Train the baseline; writes ``imitation.pt`` (policy.pt's format) and ``imitation_log.jsonl``.

    ``progress(description, total)`` returns an ``advance(n)`` callable (or is None)."""
    return write_imitation(problem, run_dir, fit_imitation(problem, data, executor, progress), say)


def imitation_data(data: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The data sets the baseline reads (what :func:`imitation_task` carries to a worker)."""
    keys = ("train", "validation", "train_ptr_X", "train_ptr_U", "train_ptr_T")
    return {k: data[k] for k in keys if k in data}


def imitation_task(item: dict) -> ImitationFit:
    """:func:`fit_imitation` in a worker process (module level: it pickles): the problem from its
    contents (``ProblemRef``), every map in that process, the fit on ``item["plan"]``, the plan the
    caller would have used itself, so the result is the caller's own bit for bit."""
    problem = workspace_of(item["problem"]).problem
    return fit_imitation(problem, item["data"], SerialExecutor(), None, item["plan"])


def background_imitation(problem: Problem, data: dict[str, np.ndarray], executor) -> Future | None:
    """The baseline's fit on a spare worker of ``executor`` (:meth:`LocalExecutor.background`)
    while this process runs a single-threaded phase (GPS's polish), or None: no spare worker,
    or a fit that would want more than one CPU thread (the two would share the cores)."""
    plan = problem_fit_plan(problem, executor, alone=False)
    if plan.device != "cpu" or plan.threads != 1:
        return None
    item = {"problem": ProblemRef.of(problem), "data": imitation_data(data), "plan": plan}
    return executor.background(imitation_task, item)


def write_imitation(problem: Problem, run_dir: Path, fit: ImitationFit, say: Callable[[str], None] = print) -> dict:
    """``imitation.pt`` and ``imitation_log.jsonl`` of a computed baseline; returns its summary."""
    run_dir = Path(run_dir)
    policy = Policy.from_file(fit.policy, problem.model.nx, problem.model.nu, "imitation")
    save_policy(policy, RunDir(run_dir).imitation, {"problem": str(problem.file), **fit.meta})
    atomic_text(RunDir(run_dir).imitation_log, "".join(json.dumps(asdict(c)) + "\n" for c in fit.log))
    info = fit.info
    say(
        f"imitation: {info['samples']} (x, u) pairs from {info['train_trajectories']} PTR solutions; kept the "
        f"checkpoint at step {info['selected_step']} of {info['steps']} (J_sel {info['objective']:.5f}; the "
        f"validation regression loss would pick step {info['paper_rule_step']}) in "
        f"{info['seconds_data'] + info['seconds_training']:.1f} s"
    )
    return info


def fit_imitation(
    problem: Problem, data: dict[str, np.ndarray], executor, progress=None, plan: FitPlan | None = None
) -> ImitationFit:
    """The baseline (steps 1-4 of the module docstring) on ``executor``'s maps, the fit on
    ``plan`` (None: the problem's, :func:`problem_fit_plan`)."""
    t0 = time.perf_counter()
    g, cfg = problem.gps, problem.gps.imitation
    settings = problem.ptr.with_overrides(stop="paper")
    free = problem.free_t_f is not None
    T_train = data.get("train_ptr_T") if free else None
    if free and T_train is None:
        raise RunError(
            "the data sets hold no final times of the training solutions (train_ptr_T): "
            "datasets.npz predates the free-final-time imitation baseline; remove it to compute it again"
        )
    Xv0 = data["validation"]
    init = interpolation(problem, "straight-line")
    adv = progress("imitation: PTR on the validation states", len(Xv0)) if progress else None
    val = solve_batch(problem, Xv0, [init.guess(x) for x in Xv0], settings, executor, progress=adv)
    adv = progress("imitation: LQR samples", len(data["train"])) if progress else None
    xs, us = imitation_samples(problem, data["train_ptr_X"], data["train_ptr_U"], executor, adv, T_train)
    t_data = time.perf_counter() - t0

    torch.manual_seed(g.seed)
    policy = Policy(problem.model.nx, problem.model.nu, list(g.network.hidden), g.network.activation)
    policy.set_normalization(xs, us)
    if T_train is not None:  # the time head: the solutions' final times against the training states
        policy.time_head = fit_time_head(data["train"], T_train)
    plan = problem_fit_plan(problem, executor, alone=False) if plan is None else plan
    trainer = Trainer(policy, g.train.lr, plan)  # decision record 0037
    disc, _ = problem_discretizer(problem)
    projection = deployed_projection(problem)
    T_val = final_times(policy, problem, Xv0)  # the rollouts' horizons (the head is fixed)
    lr, lr_final, steps, every = g.train.lr, g.train.lr_final, cfg.steps, cfg.check_every
    decay = (lr_final / lr) ** (1.0 / max(steps - 1, 1))
    log: list[Checkpoint] = []
    best: tuple[float, int, dict] | None = None
    adv = progress("imitation: supervised training", steps) if progress else None
    t1 = time.perf_counter()
    done = 0
    while done < steps:
        n = min(every, steps - done)
        # one chunk of the global schedule lr·decay^step, step = done .. done+n-1
        fr = trainer.fit(
            xs,
            us,
            n,
            g.train.batch,
            lr * decay**done,
            lr * decay ** (done + n - 1),
            seed=g.seed * 1000 + 500 + done // every,
        )
        done += n
        X, U = fast_rollout(NumpyPolicy(policy), problem, disc, Xv0, projection, T_val)
        sel = selection_objective(problem, X, U, T_val)
        log.append(
            Checkpoint(
                done,
                fr.loss_last,
                sel["objective"],
                sel["cost"],
                sel["max_violation"],
                sel["final_error"],
                regression_loss(policy, val.X[val.converged], val.U[val.converged]),
            )
        )
        if best is None or sel["objective"] < best[0]:
            best = (sel["objective"], done, copy.deepcopy(policy.state_dict()))
        if adv:
            adv(n)
    t_train = time.perf_counter() - t1
    assert best is not None
    policy.load_state_dict(best[2])
    paper_pick = min(log, key=lambda c: c.val_regression).step
    info = {
        "samples": int(xs.shape[0]),
        "train_trajectories": len(data["train"]),
        "validation_converged": int(val.converged.sum()),
        "selected_step": best[1],
        "objective": best[0],
        "paper_rule_step": paper_pick,
        "steps": steps,
        "check_every": every,
        "seconds_data": t_data,
        "seconds_training": t_train,
    }
    if T_val is not None:  # the validation rollouts' horizons (the time head's)
        info["validation_t_f"] = [float(t) for t in T_val]
    meta = {"selected_step": best[1], "objective": best[0], "kind": "imitation"}
    return ImitationFit(policy.to_file(), meta, log, info)
