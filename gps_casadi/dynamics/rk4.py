"""The classical RK4 step with a zero-order-hold input: the integrator every map is built from."""

from __future__ import annotations

import casadi as ca


def rk4_step(f: ca.Function, t: ca.SX, x: ca.SX, u: ca.SX, dt: float, substeps: int) -> ca.SX:
    """M classical RK4 substeps of h = dt / M with u held constant."""
    h = dt / substeps
    for i in range(substeps):
        ti = t + i * h
        k1 = f(ti, x, u)
        k2 = f(ti + h / 2, x + h / 2 * k1, u)
        k3 = f(ti + h / 2, x + h / 2 * k2, u)
        k4 = f(ti + h, x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x
