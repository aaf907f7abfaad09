"""Independent verification of trajectories by ``solve_ivp``.

Policy rollouts and solver outputs are judged on the *nonlinear continuous* dynamics integrated by
an adaptive integrator at tight tolerance (DOP853), not on the RK4 map used inside the solver.

Every integration is bounded: :func:`ivp_step` takes at most :data:`MAX_STEPS` steps and
:data:`MAX_SECONDS` of wall time per interval and stops at the first non-finite state, raising
:class:`IntegrationError` instead of shrinking its step without end (a state of 1e200, a NaN
input). Within the bounds it computes exactly what ``solve_ivp(..., method="DOP853")`` does: the
same solver object stepped the same way. :func:`between_nodes` reads the trajectory between the
nodes off the dense output of the same bounded stepping (:func:`bounded_dop853_dense`).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from scipy.integrate import DOP853, OdeSolution

from ..errors import GpsCasadiError

# DOP853 at rtol = atol = 1e-10 takes 2 steps over one interval of the quick rocket problem (its
# 4 test states, three thrusts; 130 us per evaluation of f with solve_ivp's overhead): a budget
# 1000 times that is at most 2000 x 12 evaluations, about 3 s, and the clock stops it at 5 s.
MAX_STEPS = 2_000
MAX_SECONDS = 5.0
# evaluations of f per step: DOP853's 12 stages (its FSAL stage is the next step's first), and 3
# more for a step's dense output; rejected steps repeat the 12 within the same budget
STEP_EVALUATIONS = 12
DENSE_EVALUATIONS = 15


class IntegrationError(GpsCasadiError):
    """An integration that left the finite numbers or its step and time budget (exit 1: the
    dynamics or a policy flew the state away, not a malformed file)."""

    exit_code = 1


def ivp_rhs(problem, u: np.ndarray):
    """The continuous dynamics f(t, x, u) with the input u held, as solve_ivp wants it."""
    f = problem.model.f_function()

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        return np.asarray(f(t, x, u)).ravel()

    return rhs


def ivp_step(
    problem, k: int, x: np.ndarray, u: np.ndarray, rtol: float = 1e-10, atol: float = 1e-10, t_f: float | None = None
) -> np.ndarray:
    """x(t_{k+1}) from x(t_k) = x under the input u held over [t_k, t_{k+1}), by DOP853, on the
    nodes t_k = k t_f / (K − 1) (``t_f``: a free final time's value; default the problem's)."""
    t = problem.node_times(t_f)
    return bounded_dop853(ivp_rhs(problem, u), float(t[k]), float(t[k + 1]), x, rtol, atol, f"interval {k}")


def bounded_dop853(
    rhs,
    t0: float,
    t1: float,
    x: np.ndarray,
    rtol: float,
    atol: float,
    where: str,
    max_steps: int = MAX_STEPS,
    max_seconds: float = MAX_SECONDS,
) -> np.ndarray:
    """x(t1) from x(t0) = x by DOP853 (what ``solve_ivp`` returns as ``y[:, -1]``), in at most
    ``max_steps`` steps and ``max_seconds``; a non-finite start, state or failed step is an
    :class:`IntegrationError` naming ``where``."""
    x = np.asarray(x, dtype=float)
    if t1 == t0:
        _check_start(x, where)
        return x.copy()
    return _bounded_steps(rhs, t0, t1, x, rtol, atol, where, max_steps, max_seconds).y.copy()


def bounded_dop853_dense(
    rhs,
    t0: float,
    t1: float,
    x: np.ndarray,
    rtol: float,
    atol: float,
    where: str,
    max_steps: int = MAX_STEPS,
    max_seconds: float = MAX_SECONDS,
) -> Callable[[np.ndarray], np.ndarray]:
    """x(t) on [t0, t1] from x(t0) = x: the dense output ``solve_ivp(..., dense_output=True).sol``
    returns (the same steps, the same interpolant per step, so the same bits), within the bounds
    of :func:`bounded_dop853`. The returned function maps times (m,) to states (nx, m)."""
    x = np.asarray(x, dtype=float)
    if t1 == t0:
        _check_start(x, where)
        return lambda t: np.repeat(x[:, None], np.size(t), axis=1)
    ts, interpolants = [t0], []

    def keep(solver: DOP853) -> None:
        # as solve_ivp: a step that did not move t replaces nothing (its interpolant dropped)
        if len(ts) > 1 and ts[-1] == solver.t:
            return
        interpolants.append(solver.dense_output())
        ts.append(solver.t)

    _bounded_steps(rhs, t0, t1, x, rtol, atol, where, max_steps, max_seconds, keep, DENSE_EVALUATIONS)
    return OdeSolution(np.array(ts), interpolants)


def _check_start(x: np.ndarray, where: str) -> None:
    if not np.all(np.isfinite(x)):
        raise IntegrationError(f"solve_ivp over {where}: the state is not finite ({_worst(x)})")


def _bounded_steps(
    rhs,
    t0: float,
    t1: float,
    x: np.ndarray,
    rtol: float,
    atol: float,
    where: str,
    max_steps: int,
    max_seconds: float,
    after_step: Callable[[DOP853], None] | None = None,
    evaluations: int = STEP_EVALUATIONS,
) -> DOP853:
    """The DOP853 solver of ``solve_ivp`` stepped from t0 to t1 (``after_step`` called after each
    accepted step), at most ``max_steps`` steps, ``evaluations`` × ``max_steps`` evaluations of
    ``rhs`` and ``max_seconds``, every derivative checked finite."""
    _check_start(x, where)
    deadline = time.monotonic() + max_seconds
    calls = 0

    def guarded(t: float, y: np.ndarray) -> np.ndarray:
        # inside one step DOP853 may retry without end on a NaN error estimate (its step size
        # becomes NaN): every evaluation is checked, against the clock too
        nonlocal calls
        calls += 1
        dy = rhs(t, y)
        if not np.all(np.isfinite(dy)):
            raise IntegrationError(
                f"solve_ivp over {where} stopped at t = {t:.6g}: the derivative is not finite "
                f"({_worst(np.asarray(dy, dtype=float))}; the state: {_worst(y)})"
            )
        if calls > evaluations * max_steps or time.monotonic() > deadline:
            raise IntegrationError(
                f"solve_ivp over {where} reached only t = {t:.6g} of {t1:.6g} within {max_steps} steps and "
                f"{max_seconds:g} s: the state ran away ({_worst(y)})"
            )
        return dy

    solver = DOP853(guarded, t0, x, t1, rtol=rtol, atol=atol)
    steps = 0
    while solver.status == "running":
        message = solver.step()
        steps += 1
        if solver.status == "failed" or not np.all(np.isfinite(solver.y)):
            reason = message or f"the state left the finite numbers ({_worst(solver.y)})"
            raise IntegrationError(f"solve_ivp over {where} stopped at t = {solver.t:.6g}: {reason}")
        if after_step is not None:
            after_step(solver)
        if solver.status == "running" and steps >= max_steps:
            raise IntegrationError(
                f"solve_ivp over {where} reached only t = {solver.t:.6g} of {t1:.6g} within {max_steps} steps and "
                f"{max_seconds:g} s: the state ran away ({_worst(solver.y)})"
            )
    return solver


def _worst(x: np.ndarray) -> str:
    """The component of largest magnitude (or the first non-finite one), for a message."""
    bad = np.flatnonzero(~np.isfinite(x))
    i = int(bad[0]) if bad.size else int(np.argmax(np.abs(x)))
    return f"component {i} = {x[i]:.3g}"


def propagate_zoh(
    problem, x0: np.ndarray, U: np.ndarray, rtol: float = 1e-10, atol: float = 1e-10, t_f: float | None = None
) -> np.ndarray:
    """x(t_k) under ZOH inputs U[k] on [t_k, t_{k+1}), integrated with DOP853 from x0: (K, nx)."""
    X = np.zeros((problem.K, problem.model.nx))
    X[0] = x0
    for k in range(problem.K - 1):
        X[k + 1] = ivp_step(problem, k, X[k], U[k], rtol, atol, t_f)
    return X


def node_defects(
    problem, X: np.ndarray, U: np.ndarray, rtol: float = 1e-12, atol: float = 1e-12, t_f: float | None = None
) -> np.ndarray:
    """max |x_{k+1} − φ(t_{k+1}; t_k, x_k, u_k)| per interval, φ by DOP853 (multiple shooting check),
    in physical time t_k = k t_f / (K − 1) (``t_f``: a free final time's value)."""
    return np.array(
        [np.abs(ivp_step(problem, k, X[k], U[k], rtol, atol, t_f) - X[k + 1]).max() for k in range(problem.K - 1)]
    )


def between_nodes(
    problem,
    X: np.ndarray,
    U: np.ndarray,
    points: int = 400,
    rtol: float = 1e-12,
    atol: float = 1e-12,
    t_f: float | None = None,
    interior: bool = False,
) -> list[np.ndarray]:
    """The continuous trajectory inside every interval: for each k, x(t) at ``points`` times of
    [t_k, t_{k+1}] (nx, points), t_k = k t_f / (K − 1), integrated by DOP853 from the node x_k with
    u_k held and read off the dense output (an independent check of what happens between the
    nodes). ``interior``: the ``points`` times strictly between the nodes, else from t_k to
    t_{k+1} inclusive. Bounded like every integration (:func:`bounded_dop853_dense`)."""
    t = problem.node_times(t_f)
    out = []
    for k in range(problem.K - 1):
        sol = bounded_dop853_dense(
            ivp_rhs(problem, U[k]), float(t[k]), float(t[k + 1]), X[k], rtol, atol, f"interval {k}"
        )
        times = np.linspace(t[k], t[k + 1], points + 2)[1:-1] if interior else np.linspace(t[k], t[k + 1], points)
        out.append(sol(times))
    return out
