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
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from scipy.linalg import block_diag

from ..errors import InputError
from ..formats.rundir import RunDir
from ..spec.problem import Problem
from .gps import GPSRun, GPSState, IterationLog
from .network import Policy, TimeHead, save_policy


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


def run_ensemble(
    problem: Problem,
    run_dir: Path,
    executor,
    say: Callable[[str], None] = print,
    progress=None,
    stop_after: int | None = None,
    on_iteration: Callable[[int, IterationLog], None] | None = None,
) -> list[GPSState]:
    """Train the ``gps.ensemble`` members one after the other (each resumes from its own
    checkpoints: an interrupted ensemble continues where it stopped), then write the mean of
    their networks as ``run_dir/policy.pt``. The members share the run's data sets
    (``run_dir/datasets.npz``, computed once). Returns the members' final states."""
    n = problem.gps.ensemble
    states, policies = [], []
    for j in range(n):
        mp = member_problem(problem, j)
        say(f"ensemble member {j + 1} of {n} (gps.seed {mp.gps.seed}): {member_dir(run_dir, j)}")
        run = GPSRun(
            mp,
            member_dir(run_dir, j),
            executor,
            say=_prefixed(say, f"member {j + 1}: "),
            progress=progress,
            data_dir=run_dir,
        )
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
