"""The trajectory between the nodes (``dynamics/verify.py`` ``between_nodes``): the dense output
of ``solve_ivp``'s own DOP853 stepping, bit for bit, and bounded like every integration (steps,
evaluations, wall time, finite derivatives). docs/reliability.md, guarantee 11.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from scipy.integrate import solve_ivp


def test_between_nodes_is_solve_ivps_dense_output_bit_for_bit(quick_problem):
    """The bounded dense output steps and interpolates as solve_ivp(dense_output=True) does."""
    from gps_casadi.dynamics.verify import between_nodes
    from gps_casadi.scp.initial import Interpolation

    p = quick_problem
    X, U = Interpolation(p).guess(p.sets["test"].states[0])[:2]
    f, t = p.model.f_function(), p.node_times(None)
    for interior, points in ((True, 20), (False, 7)):
        ours = between_nodes(p, X, U, points, 1e-10, 1e-10, interior=interior)
        assert len(ours) == p.K - 1
        for k in range(p.K - 1):
            sol = solve_ivp(
                lambda s, x, u=U[k]: np.asarray(f(s, x, u)).ravel(),
                (t[k], t[k + 1]),
                X[k],
                method="DOP853",
                rtol=1e-10,
                atol=1e-10,
                dense_output=True,
            )
            times = np.linspace(t[k], t[k + 1], points + 2)[1:-1] if interior else np.linspace(t[k], t[k + 1], points)
            assert np.array_equal(sol.sol(times), ours[k]), (interior, k)


@pytest.mark.parametrize(
    "change, words",
    [
        (lambda X, U: X.__setitem__((3, 11), 1e200), "interval 3"),  # wx = 1e200 at node 3: spins without end
        (lambda X, U: U.__setitem__((5, 0), np.nan), "interval 5 stopped at t = .*: the derivative is not finite"),
        (lambda X, U: X.__setitem__((0, 1), np.inf), "interval 0: the state is not finite"),
    ],
)
def test_between_nodes_is_bounded_like_every_integration(quick_problem, change, words):
    """Before: between_nodes called solve_ivp without a step, time or finiteness bound."""
    from gps_casadi.dynamics.verify import IntegrationError, between_nodes
    from gps_casadi.scp.initial import Interpolation

    p = quick_problem
    X, U = (np.array(a) for a in Interpolation(p).guess(p.sets["test"].states[0])[:2])
    change(X, U)
    t0 = time.perf_counter()
    with pytest.raises(IntegrationError, match=words):
        between_nodes(p, X, U, 5)
    assert time.perf_counter() - t0 < 7


def test_the_dense_integration_stops_at_its_step_budget():
    from gps_casadi.dynamics.verify import IntegrationError, bounded_dop853_dense

    t0 = time.perf_counter()
    with pytest.raises(IntegrationError, match=r"reached only t = .* within 50 steps"):
        bounded_dop853_dense(
            lambda t, x: np.array([np.cos(1e4 * t)]) * 1e4, 0.0, 10.0, np.zeros(1), 1e-12, 1e-12, "x", 50
        )
    assert time.perf_counter() - t0 < 2
