"""An ensemble of policies as one network: π(x) = (1/n) Σ_j π_j(x).

``gps.ensemble: n`` trains n GPS runs that differ only in their seed (gps.seed + j: the network's
initialization, the samples' draws and the batches) and deploys the mean of their networks. Each
member's error between its training points is partly its own draw; the mean keeps what they
share (decision record 0028 in docs/decisions/ measures it on the rocket).

:func:`merge_policies` writes the mean as one :class:`~gps_casadi.learning.network.Policy` — a
wider MLP whose hidden layers hold the members side by side — so that everything that takes a
policy (PTR's initializer, ``evaluate``, ``export-c``, the fast rollouts) takes an ensemble
unchanged. With member j's layers (W_jl, b_jl), normalizations (μ_xj, σ_xj, μ_uj, σ_uj):

    first layer     W_1 = [W_j1 diag(1/σ_xj)]_j stacked,  b_1 = [b_j1 − W_j1 (μ_xj/σ_xj)]_j
    hidden layers   W_l = blockdiag_j(W_jl),               b_l = [b_jl]_j
    last layer      W_L = [(1/n) diag(σ_uj) W_jL]_j side by side,
                    b_L = (1/n) Σ_j (σ_uj ∘ b_jL + μ_uj),

with the merged normalization μ_x = 0, σ_x = 1, μ_u = 0, σ_u = 1. Every member's hidden units see
the same values as in the member (the activation acts unit by unit, the blocks off the diagonal
are zero), so the merged output is the members' mean up to rounding (tests: ≤ 1e-12). With a free
final time the time heads, affine in x_0, merge the same way into one affine head.
"""

from __future__ import annotations

import dataclasses
import io
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.linalg import block_diag

from ..errors import InputError
from ..formats.rundir import RunDir
from ..spec.problem import Problem
from ..util.parallel import DaskExecutor
from .gps import GPSRun, GPSState, IterationLog, SamplesFile, _update_task, read_samples
from .network import FitPlan, Policy, TimeHead, Trainer, problem_fit_plan, save_policy


def merge_policies(members: Sequence[Policy]) -> Policy:
    """One Policy equal to the mean of ``members`` (same nx, nu, depth and activation)."""
    if not members:
        raise ValueError("an ensemble needs at least one member")
    first = members[0]
    for j, m in enumerate(members):
        if (m.nx, m.nu, len(m.hidden), m.activation) != (first.nx, first.nu, len(first.hidden), first.activation):
            raise InputError(
                f"ensemble member {j}: a {m.nx} -> {m.nu} network of {len(m.hidden)} hidden layers ({m.activation}); "
                f"member 0 is {first.nx} -> {first.nu} with {len(first.hidden)} ({first.activation})"
            )
    n = len(members)
    layers = [m.layers() for m in members]
    norms = [m.normalization() for m in members]
    depth = len(layers[0])
    merged_W: list[np.ndarray] = []
    merged_b: list[np.ndarray] = []
    for li in range(depth):
        parts = [lay[li] for lay in layers]
        if li == 0:
            parts = [_fold_input(W, b, nm) for (W, b), nm in zip(parts, norms, strict=True)]
        if li == depth - 1:
            parts = [_fold_output(W, b, nm, n) for (W, b), nm in zip(parts, norms, strict=True)]
        Ws, bs = [W for W, _ in parts], [b for _, b in parts]
        if depth == 1:  # no hidden layer: the members' affine maps, summed (the 1/n is folded in)
            W, b = sum(Ws[1:], Ws[0]), sum(bs[1:], bs[0])
        elif li == 0:  # every member reads the same input: its units stacked
            W, b = np.vstack(Ws), np.concatenate(bs)
        elif li == depth - 1:  # every member's output, summed
            W, b = np.hstack(Ws), sum(bs[1:], bs[0])
        else:  # each member's units read only its own
            W, b = block_diag(*Ws), np.concatenate(bs)
        merged_W.append(W)
        merged_b.append(b)
    hidden = [int(W.shape[0]) for W in merged_W[:-1]]
    out = Policy(first.nx, first.nu, hidden, first.activation)
    linears = [m for m in out.net if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for lin, W, b in zip(linears, merged_W, merged_b, strict=True):
            lin.weight.copy_(torch.as_tensor(W))
            lin.bias.copy_(torch.as_tensor(b))
    heads = [m.time_head for m in members]
    if any(h is not None for h in heads):
        if any(h is None for h in heads):
            raise InputError("ensemble: some members have a time head (free final time) and others not")
        out.time_head = merge_time_heads([h for h in heads if h is not None])
    return out


def _fold_input(W: np.ndarray, b: np.ndarray, norm: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """W (x − μ_x)/σ_x + b = W' x + b' with W' = W diag(1/σ_x), b' = b − W (μ_x/σ_x)."""
    return W / norm["x_std"], b - W @ (norm["x_mean"] / norm["x_std"])


def _fold_output(W: np.ndarray, b: np.ndarray, norm: dict[str, np.ndarray], n: int) -> tuple[np.ndarray, np.ndarray]:
    """(1/n)(σ_u ∘ (W h + b) + μ_u) = W' h + b' with W' = diag(σ_u) W / n, b' = (σ_u ∘ b + μ_u)/n."""
    return norm["u_std"][:, None] * W / n, (norm["u_std"] * b + norm["u_mean"]) / n


def merge_time_heads(heads: Sequence[TimeHead]) -> TimeHead:
    """The mean of affine heads t_j = c_j0 + Σ_i c_ji (x_i − μ_ji)/σ_ji as one head with μ = 0, σ = 1."""
    n = len(heads)
    slope = sum((h.coef[1:] / h.std for h in heads), np.zeros_like(heads[0].mean)) / n
    c0 = sum(float(h.coef[0] - np.sum(h.coef[1:] * h.mean / h.std)) for h in heads) / n
    nx = len(heads[0].mean)
    return TimeHead(np.zeros(nx), np.ones(nx), np.concatenate([[c0], slope]))


def member_dir(run_dir: Path, j: int) -> Path:
    """The run directory of ensemble member j (its checkpoints, log.jsonl, policy.pt, polish.json)."""
    return RunDir(run_dir).member(j).root


def member_problem(problem: Problem, j: int) -> Problem:
    """Member j's problem: the ensemble's with gps.seed + j (and one member)."""
    g = problem.gps
    return problem.with_settings(gps=dataclasses.replace(g, seed=g.seed + j, ensemble=1))


def ensemble_schedule(problem: Problem, executor: object) -> str:
    """``gps.ensemble_schedule`` checked against ``executor``: ``sequential`` or ``lockstep``.

    Lockstep under a Dask scheduler is refused: each member's fit reads its samples files from
    the run directory on this machine. So is a fit plan other than one thread on the CPU (the
    fits share the cores; ``execution.fit_threads: 0`` and ``execution.device: auto`` resolve
    here, after the executor)."""
    if problem.gps.ensemble_schedule == "sequential":
        return "sequential"
    if isinstance(executor, DaskExecutor):
        raise InputError(
            f"{problem.file}: gps.ensemble_schedule: expected sequential under a Dask scheduler, got lockstep "
            "(each member's fit reads its samples files in the run directory on this machine)"
        )
    plan = problem_fit_plan(problem, executor, alone=False)
    if plan.threads != 1 or plan.device != "cpu":
        raise InputError(
            f"{problem.file}: gps.ensemble_schedule: lockstep runs each member's fit on one CPU thread of a "
            f"worker process; the fit plan is {plan.threads} thread(s) on {plan.device} "
            "(execution.fit_threads, execution.device): set them to 1 and cpu, or the schedule to sequential"
        )
    return "lockstep"


def run_ensemble(
    problem: Problem,
    run_dir: Path,
    executor,
    say: Callable[[str], None] = print,
    progress=None,
    stop_after: int | None = None,
    on_iteration: Callable[[int, IterationLog], None] | None = None,
) -> list[GPSState]:
    """Train the ``gps.ensemble`` members, one after the other or in lockstep
    (:func:`ensemble_schedule`; each member resumes from its own checkpoints: an interrupted
    ensemble continues where it stopped), then write the mean of their networks as
    ``run_dir/policy.pt``. The members share the run's data sets (``run_dir/datasets.npz``,
    computed once). Either schedule trains each member bitwise as alone. Returns the members'
    final states."""
    n = problem.gps.ensemble
    schedule = ensemble_schedule(problem, executor)
    if schedule == "lockstep":
        say(f"ensemble of {n} in lockstep: one map of every member's trajectories per iteration, the fits in parallel")
        states, policies = _lockstep(problem, run_dir, executor, say, progress, stop_after, on_iteration)
    else:
        states, policies = [], []
        for j in range(n):
            run = _member_run(problem, run_dir, executor, j, say, progress)
            states.append(run.run(resume=True, stop_after=stop_after, on_iteration=_tagged(on_iteration, j)))
            policies.append(run.policy)
    merged = merge_policies(policies)
    save_policy(
        merged,
        RunDir(run_dir).policy,
        {
            "problem": str(problem.file),
            "ensemble": n,
            "seeds": [problem.gps.seed + j for j in range(n)],
            "iterations": [s.iteration for s in states],
        },
    )
    return states


def _member_run(
    problem: Problem, run_dir: Path, executor, j: int, say: Callable[[str], None], progress, alone: bool = True
) -> GPSRun:
    """Member j's GPSRun (its seed's network initialization: GPSRun seeds torch first); ``alone``
    False: its fits share the cores with the other members' (lockstep)."""
    mp = member_problem(problem, j)
    say(f"ensemble member {j + 1} of {problem.gps.ensemble} (gps.seed {mp.gps.seed}): {member_dir(run_dir, j)}")
    return GPSRun(
        mp,
        member_dir(run_dir, j),
        executor,
        say=_prefixed(say, f"member {j + 1}: "),
        progress=progress,
        data_dir=run_dir,
        fit_alone=alone,
    )


def _lockstep(
    problem: Problem,
    run_dir: Path,
    executor,
    say: Callable[[str], None],
    progress,
    stop_after: int | None,
    on_iteration: Callable[[int, IterationLog], None] | None,
) -> tuple[list[GPSState], list[Policy]]:
    """The members' GPS iterations side by side: per round, every active member's trajectory
    updates in ONE executor map, then their fits as one map (one member per worker process,
    :func:`_fit_member`), then each member's validation and checkpoint in this process.

    Each member runs exactly :meth:`GPSRun.run`'s phases in its order, on its own state, so its
    iterates, samples, fits and checkpoints are bitwise those of the member trained alone; the
    members may stand at different iterations (resumed from checkpoints of different ages) or
    stop at different ones (ε_J). In the logs, t_update and t_train are the shared phases' wall
    times."""
    n = problem.gps.ensemble
    runs = [_member_run(problem, run_dir, executor, j, say, progress, alone=False) for j in range(n)]
    states = [run.start(resume=True) for run in runs]
    ran = [False] * n  # GPSRun.run's stop_after: a call runs at least one iteration when one is due

    def due(j: int) -> bool:
        st = states[j]
        return runs[j].active(st) and not (stop_after is not None and ran[j] and st.iteration >= stop_after)

    while active := [j for j in range(n) if due(j)]:
        t0 = time.perf_counter()
        items = [runs[j].update_items(states[j]) for j in active]
        label = _round_label(active, [states[j].iteration for j in active])
        total = sum(len(it) for it in items)
        adv = progress(f"{label}: trajectory update + samples", total) if progress else None
        flat = executor.map(_update_task, [item for its in items for item in its], adv)
        t_update = time.perf_counter() - t0
        results, at = [], 0
        for j, its in zip(active, items, strict=True):
            results.append(flat[at : at + len(its)])
            at += len(its)
            runs[j].absorb(states[j], results[-1])
        t1 = time.perf_counter()
        fits = executor.map(_fit_member, [member_fit(runs[j], states[j].iteration) for j in active])
        t_train = time.perf_counter() - t1
        for j, res, out in zip(active, results, fits, strict=True):
            run = runs[j]
            run.policy.load_state_dict(_unpack(out["policy"]))
            run.trainer.load_state_dict(_unpack(out["optimizer"]))
            run.conclude(states[j], res, out["rows"], out["fit"], t_update, t_train, _tagged(on_iteration, j))
            ran[j] = True
    return [run.finish(st) for run, st in zip(runs, states, strict=True)], [run.policy for run in runs]


def _round_label(active: list[int], iterations: list[int]) -> str:
    """``GPS 3, members 1-2`` (every active member at one iteration), else each member's own."""
    if len(set(iterations)) == 1:
        return f"GPS {iterations[0] + 1}, members {', '.join(str(j + 1) for j in active)}"
    return ", ".join(f"member {j + 1} GPS {it + 1}" for j, it in zip(active, iterations, strict=True))


@dataclass(frozen=True)
class MemberFit:
    """A member's policy update as it travels to a worker process: the network's shape, its
    weights and normalization, Adam's state, the fit plan, the samples files to read and
    :meth:`GPSRun.fit`'s arguments (the states as torch.save bytes: exact)."""

    nx: int
    nu: int
    hidden: tuple[int, ...]
    activation: str
    policy: bytes  # Policy.state_dict(): the layers and the normalization buffers
    optimizer: bytes  # Trainer.state_dict(): Adam's moments and step
    plan: FitPlan
    lr_init: float  # gps.train.lr, the Trainer's optimizer as constructed
    samples: tuple[SamplesFile, ...]  # the samples files of the iteration (gps.train.samples_from)
    normalize: bool  # the first iteration: the normalization from these samples
    steps: int
    batch: int
    lr: float
    lr_final: float
    seed: int


def member_fit(run: GPSRun, it: int) -> MemberFit:
    """The fit :meth:`GPSRun.fit` would run at iteration ``it`` (0-based), as a task."""
    g, pol = run.g, run.policy
    tr = g.train
    return MemberFit(
        nx=pol.nx,
        nu=pol.nu,
        hidden=tuple(pol.hidden),
        activation=pol.activation,
        policy=_pack(pol.state_dict()),
        optimizer=_pack(run.trainer.state_dict()),
        plan=run.trainer.plan,
        lr_init=tr.lr,
        samples=tuple(run.samples_files(it)),
        normalize=it == 0,
        steps=tr.steps_at(it),
        batch=tr.batch,
        lr=tr.lr,
        lr_final=tr.lr_final,
        seed=g.seed * 1000 + it,
    )


def _fit_member(task: MemberFit) -> dict:
    """In a worker: the member's policy and Adam rebuilt from their states (as a resumed run
    does), its samples read (bounded), :meth:`GPSRun.fit`'s steps; the new states back."""
    with torch.random.fork_rng(devices=[]):  # its initial draws are overwritten: torch's stream untouched
        policy = Policy(task.nx, task.nu, list(task.hidden), task.activation)
    policy.load_state_dict(_unpack(task.policy))
    trainer = Trainer(policy, task.lr_init, task.plan)
    trainer.load_state_dict(_unpack(task.optimizer))
    xs, us = read_samples(list(task.samples))
    if task.normalize:
        policy.set_normalization(xs, us)
    fr = trainer.fit(xs, us, task.steps, task.batch, task.lr, task.lr_final, seed=task.seed)
    return {
        "policy": _pack(policy.state_dict()),
        "optimizer": _pack(trainer.state_dict()),
        "fit": fr,
        "rows": int(xs.shape[0]),
    }


def _pack(obj: object) -> bytes:
    """torch.save bytes (tensors exactly, whatever the pickler between the processes)."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def _unpack(data: bytes) -> Any:
    return torch.load(io.BytesIO(data), weights_only=True)


def _tagged(on_iteration: Callable[[int, IterationLog], None] | None, j: int) -> Callable[[IterationLog], None] | None:
    """GPSRun's per-iteration callback for member j."""
    if on_iteration is None:
        return None
    cb = on_iteration

    def tagged(log: IterationLog) -> None:
        cb(j, log)

    return tagged


def _prefixed(say: Callable[[str], None], prefix: str) -> Callable[[str], None]:
    """``say`` with every message prefixed (which member is speaking)."""

    def prefixed(message: str) -> None:
        say(prefix + message)

    return prefixed
