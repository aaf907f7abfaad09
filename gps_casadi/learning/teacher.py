"""Does the policy land where its teacher would?  The samples' law flown from the policy's states.

The labels GPS trains on (the perturbed samples and the on-policy rollouts, ``gps.on_policy``)
follow one law per training trajectory: the reference plus its LTV-LQR feedback,

    u_k = û_k + K_k (x_k − x̂_k),   K_k from (A_k, B_k) at the reference and ``gps.lqr``'s Q, R, Q_f,

the reference (x̂, û) being a run's last checkpoint's. The deployed policy (network and input
projection) is rolled out from the references' initial states, handed over to that law at node
k0, the law's inputs projected as the deployed policy's are. If the law lands no closer from the
policy's states than the policy does, the landing is limited by the teacher, not by the fit
(decision record 0032). k0 = 0 flies the law from the references' own initial states (where
they are exact, x = x̂ and u = û all the way; :attr:`TeacherCase.defect` says how exact they
are); k0 = K − 1 is the policy itself. ``python tools/teacher_gap.py RUN`` prints the figures.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..dynamics.metrics import final_errors
from ..errors import InputError
from ..scp.workspace import compile_problem
from ..spec.problem import Problem
from .deploy import deployed_projection, rollout
from .gps import lqr_weights
from .lqr import lqr_gains
from .network import Policy, torch_load

Weights = tuple[tuple[str, float], ...]


@dataclass(frozen=True)
class TeacherCase:
    """The references (Xr, Ur), the deployed policy's rollouts (Xp) from their initial states,
    the samples' gains K_k per reference, and what flies them: the RK4 map and the projection."""

    disc: Any
    projection: Callable[[int, np.ndarray], np.ndarray] | None
    Xr: np.ndarray
    Ur: np.ndarray
    Xp: np.ndarray
    gains: list[np.ndarray]
    defect: float  # max_k ||x̂_{k+1} − F(x̂_k, û_k)||_inf over the references


def parse_weights(text: str) -> Weights:
    """``"q=30,w=10"`` → ``(("q", 30.0), ("w", 10.0))`` (weights by state component or group)."""
    out = []
    for item in filter(None, (s.strip() for s in text.split(","))):
        name, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            out.append((name.strip(), float(value)))
        except ValueError:
            raise InputError(f"weights {text!r}: expected name=weight, got {item!r}") from None
    return tuple(out)


def last_references(run_dir: Path) -> tuple[str, np.ndarray, np.ndarray]:
    """(file name, X, U) of the references of a standalone run's last checkpoint."""
    path = _checkpoint(run_dir, None)
    obj = torch_load(path)  # bounded: a regular file within the binary limit
    return path.name, obj["X"].numpy(), obj["U"].numpy()


def checkpoint_teacher(problem: Problem, run_dir: Path, iteration: int) -> tuple[str, Policy, np.ndarray, np.ndarray]:
    """(file name, policy, X, U) of GPS iteration ``iteration``'s checkpoint: the network as that
    iteration's fit left it (before any polish) and the references its samples were drawn around,
    so that the teacher can be measured during a run, or at an iteration other than the last."""
    path = _checkpoint(run_dir, iteration)
    obj = torch_load(path)  # bounded: a regular file within the binary limit
    g, m = problem.gps, problem.model
    policy = Policy(m.nx, m.nu, list(g.network.hidden), g.network.activation)
    try:
        policy.load_state_dict(obj["policy"])
    except (KeyError, RuntimeError) as exc:
        first = (str(exc).splitlines() or [""])[0][:200]
        raise InputError(f"{path}: policy: expected the network gps.network describes, got {first}") from None
    return path.name, policy, obj["X"].numpy(), obj["U"].numpy()


def _checkpoint(run_dir: Path, iteration: int | None) -> Path:
    """checkpoints/iter_<iteration>.pt of a standalone run (None: the last one)."""
    ckpts = sorted((Path(run_dir) / "checkpoints").glob("iter_*.pt"))
    if not ckpts:
        raise InputError(f"{run_dir}: no checkpoints/iter_*.pt (an ensemble's are under members/m<j>/)")
    if iteration is None:
        return ckpts[-1]
    path = Path(run_dir) / "checkpoints" / f"iter_{iteration:03d}.pt"
    if not path.is_file():
        have = ", ".join(str(int(c.stem.split("_")[1])) for c in ckpts)
        raise InputError(f"{run_dir}: --iteration {iteration}: no checkpoint of that iteration (the run has {have})")
    return path


def teacher_weights(
    problem: Problem,
    Q_f_factor: float | None = None,
    Q_f_states: Weights | None = None,
    Q_states: Weights | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Q, R, Q_f) of the samples' LTV-LQR (gps_casadi.learning.gps.lqr_weights), with the given
    ``gps.lqr`` keys replaced: other weights tried without a run."""
    overrides = {"Q_f_factor": Q_f_factor, "Q_f_states": Q_f_states, "Q_states": Q_states}
    lqr = replace(problem.gps.lqr, **{k: v for k, v in overrides.items() if v is not None})
    return lqr_weights(problem.with_settings(gps=replace(problem.gps, lqr=lqr)))


def check_handover(problem: Problem, nodes: Sequence[int]) -> None:
    """The law is flown with a fixed final time, from hand-over nodes in 0..K−1."""
    if problem.free_t_f is not None:
        raise InputError(f"{problem.file}: a free final time is not supported by the teacher's law (fixed t_f only)")
    if any(not 0 <= k < problem.K for k in nodes):
        raise InputError(f"hand-over nodes {list(nodes)}: nodes must lie in 0..{problem.K - 1} (K = {problem.K})")


def teacher_case(
    problem: Problem, policy: Policy, Q: np.ndarray, R: np.ndarray, Qf: np.ndarray, Xr: np.ndarray, Ur: np.ndarray
) -> TeacherCase:
    """Roll the deployed policy from the references' initial states and compute each reference's
    LTV-LQR gains with weights (Q, R, Q_f) at its own Jacobians."""
    disc = compile_problem(problem, problem.ptr).disc
    projection = deployed_projection(problem)
    Xp, _ = rollout(policy, problem, disc, Xr[:, 0], projection)
    gains, defect = [], 0.0
    for i in range(len(Xr)):
        d = disc.discretize(Xr[i], Ur[i])
        gains.append(lqr_gains(d.A, d.B, Q, R, Qf))
        for k in range(problem.K - 1):
            defect = max(defect, float(np.abs(Xr[i, k + 1] - disc.step(k, Xr[i, k], Ur[i, k], None)).max()))
    return TeacherCase(disc, projection, Xr, Ur, Xp, gains, defect)


def teacher_input(case: TeacherCase, i: int, k: int, x: np.ndarray) -> np.ndarray:
    """The samples' law of reference i at node k: u = û_k + K_k (x − x̂_k), through the projection."""
    u = (case.Ur[i, k] + case.gains[i][k] @ (x - case.Xr[i, k]))[None]
    return (u if case.projection is None else case.projection(k, u))[0]


def teacher_rollouts(problem: Problem, case: TeacherCase, k0: int) -> np.ndarray:
    """States of the policy's rollouts to node k0, then of u_k = :func:`teacher_input` through
    the RK4 map to the last node."""
    X = case.Xp.copy()
    for i in range(len(X)):
        for k in range(k0, problem.K - 1):
            X[i, k + 1] = case.disc.step(k, X[i, k], teacher_input(case, i, k, X[i, k]), None)
    return X


def mean_final_errors(problem: Problem, X: np.ndarray) -> str:
    """``"r 0.0030, v 0.0028, ..."``: the mean final error of every state group with fixed final
    values over the trajectories X."""
    return ", ".join(f"{name} {e.mean():.4f}" for name, e in final_errors(problem, X).items())
