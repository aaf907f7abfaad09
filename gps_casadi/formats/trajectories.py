"""The trajectory ``.npz`` format (docs/formats.md).

``X`` (n, K, nx), ``U`` (n, K, nu), ``t`` (K,), ``state_names``, ``input_names``; solver outputs
add ``converged`` (n,), ``iterations`` (n,), ``status`` (n,) and whatever else is passed. With a
free final time ``t`` is per trajectory, (n, K), t_k = k t_f / (K − 1), and ``t_f`` (n,) is saved.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..spec.problem import Problem
from ..util.atomic import atomic_npz
from ..util.files import read_npz

# Every array a trajectory file may hold (docs/formats.md): what `solve` and `rollout` write; a
# guess file (`solve --init FILE.npz`) may be one of them, or X and U (and t_f) alone.
TRAJECTORY_ARRAYS = (
    "X",
    "U",
    "t",
    "state_names",
    "input_names",
    "converged",
    "iterations",
    "status",
    "paper_iterations",
    "cost",
    "X_paper",
    "U_paper",
    "t_f",
)
NUMERIC_ARRAYS = ("X", "U", "t", "converged", "iterations", "paper_iterations", "cost", "X_paper", "U_paper", "t_f")


def save_trajectories(path: str | Path, problem: Problem, X: np.ndarray, U: np.ndarray, **extra: np.ndarray) -> Path:
    """Write atomically (temporary file, then rename). A ``t_f`` (n,) in ``extra`` (free final
    time) makes ``t`` the (n, K) node times of every trajectory."""
    t = problem.times
    if extra.get("t_f") is not None:
        t = (
            np.stack([problem.node_times(tf) for tf in np.asarray(extra["t_f"], dtype=float)])
            if len(extra["t_f"])
            else np.zeros((0, problem.K))
        )
    data = {
        "X": X,
        "U": U,
        "t": t,
        "state_names": np.array(problem.model.state_names),
        "input_names": np.array(problem.model.input_names),
    }
    data.update({k: np.asarray(v) for k, v in extra.items()})
    return atomic_npz(path, **data)


def load_trajectories(path: str | Path, problem: Problem | None = None) -> dict[str, np.ndarray]:
    """Read a trajectory file; with ``problem``, check names and shapes against it."""
    path = Path(path)
    data = read_npz(path, TRAJECTORY_ARRAYS, ".npz trajectory file", NUMERIC_ARRAYS)  # members checked before loading
    for key in ("X", "U", "t", "state_names", "input_names"):
        if key not in data:
            raise InputError(
                f"{path}: missing array {key!r}; a trajectory file holds X, U, t, state_names, input_names"
            )
    if problem is not None:
        names = list(problem.model.state_names)
        if list(data["state_names"]) != names:
            raise InputError(f"{path}: state_names {list(data['state_names'])} do not match the model's {names}")
        K = problem.K
        if data["X"].ndim != 3 or data["X"].shape[1:] != (K, len(names)):
            raise InputError(f"{path}: X must have shape (n, {K}, {len(names)}), got {data['X'].shape}")
    return data
