"""Initial guesses behind one interface: ``Initializer.guess(x0) -> (X, U)``.

- ``straight-line`` (the paper's): states interpolated linearly from x_0 to x_f, the quaternion
  renormalized at every node; free final components (the mass) are held at their initial value.
- ``slerp``: the same, with the quaternion interpolated along the great circle.
- a trained policy's rollouts (:class:`gps_casadi.learning.deploy.PolicyInitializer`) share
  the same interface;
- a user's file (:class:`GuessFile`): a trajectory ``.npz`` or a waypoint CSV.

The input guess is ``ptr.guess_input`` evaluated at every node of the state guess (for the
rocket a hover-like thrust m |g| along body z): at a zero thrust the linearization of the T_min
constraint (∇‖T‖) does not exist, and a tiny thrust makes its linearized row nearly ``0 >= T_min``,
infeasible whatever the virtual control does.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from ..errors import InputError
from ..formats.trajectories import NUMERIC_ARRAYS, TRAJECTORY_ARRAYS
from ..spec.problem import Problem
from ..util.attitude import slerp
from ..util.files import read_npz, read_text

if TYPE_CHECKING:
    from ..dynamics.discretize import Discretizer


class Initializer(Protocol):
    name: str

    def guess(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(X, U) of shapes (K, nx), (K, nu) starting at x0."""
        ...


class Interpolation:
    """Straight-line (``slerp=False``, the paper's) or slerp interpolation to the final state."""

    def __init__(self, problem: Problem, use_slerp: bool = False):
        self.problem = problem
        self.name = "slerp" if use_slerp else "straight-line"
        self.use_slerp = use_slerp
        self.u_guess = problem.input_guess.map(problem.K)

    def guess(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = self.problem
        K = p.K
        xf = p.final_state_target()
        free = np.isnan(xf)
        xf[free] = x0[free]
        s = np.linspace(0.0, 1.0, K)[:, None]
        X = (1 - s) * x0[None, :] + s * xf[None, :]
        qs = p.model.quaternion_slice
        if qs is not None:
            if self.use_slerp:
                X[:, qs] = slerp(x0[qs], xf[qs], s[:, 0])
            else:
                X[:, qs] /= np.linalg.norm(X[:, qs], axis=1, keepdims=True)
        U = np.asarray(self.u_guess(X.T)).T
        return X, U


def input_rollout(disc: Discretizer, x0: np.ndarray, U: np.ndarray, t_f: float | None = None) -> np.ndarray:
    """X (K, nx) with x_0 = ``x0`` and x_{k+1} = F(x_k, u_k): PTR's own RK4-ZOH map (its
    substeps, the free final time ``t_f``) rolled out with the inputs U (K, nu), a trajectory
    without defects whose states carry the inputs' consequences to the end (the final condition
    then holds only where the inputs lead there). PTR's restart after an infeasible stall
    starts from it (ptr.restart, decision record 0040). Non-finite where the dynamics blow up."""
    X = np.empty((U.shape[0], x0.shape[0]))
    X[0] = x0
    for k in range(U.shape[0] - 1):
        X[k + 1] = disc.step(k, X[k], U[k], t_f)
    return X


INTERPOLATIONS = ("straight-line", "slerp")


def interpolation(problem: Problem, name: str) -> Interpolation:
    """``straight-line`` (the paper's) or ``slerp``."""
    if name not in INTERPOLATIONS:
        raise InputError(f"--init {name}: expected one of {', '.join(INTERPOLATIONS)} or a run directory")
    return Interpolation(problem, name == "slerp")


class GuessFile:
    """A user's guess (``--init FILE``): a trajectory ``.npz`` or a waypoint CSV.

    - ``.npz`` with ``X`` and ``U``: one shared guess, X (K, nx) and U (K, nu), or one per initial
      state, X (n, K, nx) and U (n, K, nu) in the order of the states solved (:meth:`bind`); an
      optional ``t_f`` (scalar or (n,)) starts a free final time there. The output of ``solve``
      is such a file.
    - ``.csv``: a header ``t,<state>,<state>,...`` (any subset of the states) and rows of
      waypoints, t ascending. Every listed state is interpolated linearly at the node times
      t_k = k t_f / (K − 1) (held constant beyond the first and last waypoint); the other
      states come from the straight line; the inputs from ``ptr.guess_input`` at each node.
      ``t`` is in seconds. With a free final time the guess's t_f is ``horizon.t_f.guess``, or
      the last waypoint's t when that is later (the waypoints then span the guess); a waypoint
      beyond ``t_f.max`` is refused.

    x_0 of every guess is replaced by the initial state solved (it is fixed in the subproblem).
    """

    def __init__(self, problem: Problem, path: str | Path):
        self.problem = problem
        self.path = Path(path)
        self.name = f"file({self.path.name})"
        self._index: dict[bytes, int] | None = None
        # a .npz sets X, U (and maybe T), a .csv the waypoints
        self.X: np.ndarray | None = None
        self.U: np.ndarray | None = None
        self.T: np.ndarray | None = None
        self.waypoints: tuple[np.ndarray, dict[int, np.ndarray]] | None = None
        if not self.path.is_file():
            raise InputError(
                f"--init {path}: no such file (expected straight-line, slerp, a run directory, "
                "a trajectory .npz or a waypoint .csv)"
            )
        suffix = self.path.suffix.lower()
        if suffix == ".npz":
            self.X, self.U, self.T = _read_guess_npz(problem, self.path)
        elif suffix == ".csv":
            self.waypoints = _read_waypoints(problem, self.path)
            _check_waypoint_horizon(problem, self.path, self.waypoints[0])
        else:
            raise InputError(
                f"--init {path}: expected a .npz trajectory file or a .csv of waypoints, got {suffix or 'no suffix'}"
            )

    def bind(self, X0: np.ndarray) -> None:
        """The initial states about to be solved: a per-state file must hold one guess for each."""
        if self.X is not None and self.X.ndim == 3:
            if len(self.X) != len(X0):
                raise InputError(
                    f"{self.path}: holds {len(self.X)} guesses (X of shape {self.X.shape}); "
                    f"{len(X0)} initial states are solved (one guess each, in order, or one shared "
                    f"X of shape ({self.problem.K}, {self.problem.model.nx}))"
                )
            self._index = {np.asarray(x, dtype=float).tobytes(): i for i, x in enumerate(X0)}

    def _which(self, x0: np.ndarray) -> int | None:
        if self.X is None or self.X.ndim == 2:
            return None
        if self._index is None:
            raise InputError(f"{self.path}: a per-state guess file needs the states solved (bind)")
        i = self._index.get(np.asarray(x0, dtype=float).tobytes())
        if i is None:
            raise InputError(f"{self.path}: no guess for the initial state {np.round(x0, 6).tolist()}")
        return i

    def guess(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x0 = np.asarray(x0, dtype=float)
        if self.waypoints is not None:
            return self._from_waypoints(x0, self.waypoints)
        Xg, Ug = self.X, self.U
        if Xg is None or Ug is None:
            raise AssertionError(f"internal: {self.path} has neither a trajectory nor waypoints")
        i = self._which(x0)
        X = (Xg if i is None else Xg[i]).copy()
        U = (Ug if i is None else Ug[i]).copy()
        X[0] = x0
        return X, U

    def guess_t_f(self, x0: np.ndarray) -> float:
        """The file's final time (free final time), else the problem's guess (with waypoints the
        later of the guess and the last waypoint's t, the class docstring)."""
        if self.waypoints is not None:
            return waypoint_final_time(self.problem, self.waypoints[0])
        if self.T is None:
            return self.problem.t_f
        i = self._which(x0)
        return float(self.T if self.T.ndim == 0 else self.T[i if i is not None else 0])

    def _from_waypoints(
        self, x0: np.ndarray, waypoints: tuple[np.ndarray, dict[int, np.ndarray]]
    ) -> tuple[np.ndarray, np.ndarray]:
        p = self.problem
        X, _ = Interpolation(p).guess(x0)
        times, cols = waypoints
        t_nodes = p.node_times(waypoint_final_time(p, times))
        for j, values in cols.items():
            X[:, j] = np.interp(t_nodes, times, values)
        X[0] = x0
        qs = p.model.quaternion_slice
        if qs is not None:
            X[:, qs] /= np.linalg.norm(X[:, qs], axis=1, keepdims=True)
        U = np.asarray(p.input_guess.map(p.K)(X.T)).T
        return X, U


def waypoint_final_time(problem: Problem, times: np.ndarray) -> float:
    """The final time of a waypoint guess: the fixed t_f; with a free one the later of its guess
    and the last waypoint's t (seconds)."""
    if problem.free_t_f is None:
        return problem.t_f
    return max(problem.t_f, float(times[-1]))


def _check_waypoint_horizon(problem: Problem, path: Path, times: np.ndarray) -> None:
    """With a free final time, no waypoint lies beyond ``t_f.max`` (t in seconds)."""
    free = problem.free_t_f
    if free is None or times[-1] <= free.max:
        return
    first = int(np.flatnonzero(times > free.max)[0])
    rows = [
        i + 1
        for i, ln in enumerate(read_text(path, "text").splitlines())
        if ln.strip() and not ln.lstrip().startswith("#")
    ]
    raise InputError(
        f"{path}:{rows[1 + first]}: waypoint at t = {times[first]:g} s lies beyond t_f.max = {free.max:g} s "
        f"(horizon.t_f of {Path(problem.file).name}); t is in seconds"
    )


def _read_guess_npz(problem: Problem, path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """X, U (shared or per state) and an optional t_f, with shapes and finiteness checked."""
    K, nx, nu = problem.K, problem.model.nx, problem.model.nu
    data = read_npz(path, TRAJECTORY_ARRAYS, ".npz guess file", NUMERIC_ARRAYS)  # members checked before loading
    missing = [k for k in ("X", "U") if k not in data]
    if missing:
        raise InputError(
            f"{path}: missing array(s) {', '.join(missing)}; a guess file holds X and U (and optionally t_f)"
        )
    X, U = np.asarray(data["X"], dtype=float), np.asarray(data["U"], dtype=float)
    if "state_names" in data and list(data["state_names"]) != problem.model.state_names:
        raise InputError(
            f"{path}: state_names {list(data['state_names'])} do not match the model's {problem.model.state_names}"
        )
    shared = X.shape == (K, nx) and U.shape == (K, nu)
    per_state = X.ndim == 3 and X.shape[1:] == (K, nx) and U.shape == (len(X), K, nu)
    if not (shared or per_state):
        raise InputError(
            f"{path}: X and U must have shapes ({K}, {nx}) and ({K}, {nu}) (one shared guess) "
            f"or (n, {K}, {nx}) and (n, {K}, {nu}) (one per state); got {X.shape} and {U.shape}"
        )
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
        raise InputError(f"{path}: X or U contains non-finite values")
    env = problem.model.state_envelope()
    outside = np.argwhere((X < env[:, 0]) | (X > env[:, 1]))
    if outside.size:  # a finite but absurd guess (1e308) is refused like a state CSV's row
        *where, j = outside[0].tolist()
        lo, hi = env[j]
        raise InputError(
            f"{path}: X{where + [j]} ({problem.model.state_names[j]}) = {X[tuple(outside[0])]:g} is outside the "
            f"model's envelope [{lo:g}, {hi:g}]"
        )
    T = None
    if "t_f" in data:
        T = np.asarray(data["t_f"], dtype=float)
        free = problem.free_t_f
        if free is None:
            raise InputError(f"{path}: holds t_f, but the problem's final time is fixed ({problem.t_f:g})")
        if T.ndim > 1 or (T.ndim == 1 and len(T) != (len(X) if per_state else 1)) or not np.all(np.isfinite(T)):
            raise InputError(f"{path}: t_f must be a number or one per guess, got shape {T.shape}")
        if np.any(T < free.min) or np.any(T > free.max):
            raise InputError(f"{path}: t_f must lie in [{free.min:g}, {free.max:g}] (horizon.t_f), got {T.tolist()}")
    return X, U, T


def _read_waypoints(problem: Problem, path: Path) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """(times, {state index: values}) of a waypoint CSV; errors cite ``file:line``."""
    lines = [
        (i + 1, ln.strip())
        for i, ln in enumerate(read_text(path, "text").splitlines())  # the shared reader: bounded, UTF-8, BOM
        if ln.strip() and not ln.lstrip().startswith("#")
    ]
    if not lines:
        raise InputError(f"{path}: empty waypoint file (expected a header t,<state>,... and rows)")
    hline, header = lines[0]
    names = [h.strip() for h in header.split(",")]
    if names[0] != "t":
        raise InputError(f"{path}:{hline}: the first column must be t (time), got {names[0]!r}")
    states = problem.model.state_names
    for n in names[1:]:
        if n not in states:
            raise InputError(f"{path}:{hline}: unknown state column {n!r}; states: {', '.join(states)}")
    if len(names) < 2 or len(set(names)) != len(names):
        raise InputError(f"{path}:{hline}: needs t and at least one state column, each once; got {names}")
    rows = []
    for ln, text in lines[1:]:
        cells = text.split(",")
        if len(cells) != len(names):
            raise InputError(f"{path}:{ln}: expected {len(names)} values ({', '.join(names)}), got {len(cells)}")
        try:
            rows.append([float(c) for c in cells])
        except ValueError:
            raise InputError(f"{path}:{ln}: not a number in {text!r}") from None
    if not rows:
        raise InputError(f"{path}: no waypoint rows after the header")
    data = np.array(rows)
    if not np.all(np.isfinite(data)):
        raise InputError(f"{path}: non-finite waypoint values")
    env = problem.model.state_envelope()
    for c, n in enumerate(names[1:], start=1):  # a waypoint is a state: inside the model's envelope
        lo, hi = env[states.index(n)]
        off = np.flatnonzero((data[:, c] < lo) | (data[:, c] > hi))
        if off.size:
            raise InputError(
                f"{path}:{lines[1 + off[0]][0]}: column {c + 1} ({n}): {data[off[0], c]:g} is outside the "
                f"model's envelope [{lo:g}, {hi:g}]"
            )
    t = data[:, 0]
    if np.any(np.diff(t) <= 0):
        bad = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise InputError(
            f"{path}:{lines[1 + bad][0]}: times must increase strictly, got {t[bad - 1]:g} then {t[bad]:g}"
        )
    return t, {states.index(n): data[:, c + 1] for c, n in enumerate(names[1:])}
