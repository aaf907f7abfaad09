"""Constraints that hold between the nodes: continuous-time satisfaction (CT-SCvx, Elango et al.).

A constraint g(x, u) ≤ 0 imposed at the nodes only can be cut between them (a path grazing a
keep-out zone's chord). With ``continuous: true`` (or a bound b > 0) in the model, the violation's
squared positive part is integrated as an augmented state along the interval, with u held:

    ẋ = f(t, x, u_k),   ẏ = Σ_i pos(g_i(x, u_k))²,   y(t_k) = 0,

by RK4 with ``SAMPLING`` times the dynamics' substeps (below), so Q_k(x_k, u_k) = y(t_{k+1}) is y's growth over
interval k (y itself is no decision variable: nothing depends on it, so its growth is a function
of x_k and u_k alone, and bounding it is bounding y_{k+1} − y_k as in CT-SCvx). pos(·)² makes Q
continuously differentiable, and Q = 0 exactly when g ≤ 0 all along the interval (up to RK4's
sampling of it). The bound is imposed on the RMS violation over the interval, m_k = Q_k / Δt:

    sqrt(m_k + η²) − sqrt(b² + η²) ≤ 0,   η = b / 10   (⟺ sqrt(m_k) ≤ b),

a non-convex row at nodes 0..K−2, linearized, buffered and compiled with the others. The square
root keeps the row in the units of g, about linear in the incursion's depth, so its
linearization makes Newton-like progress (Q itself grows like the depth squared, and a bound on
it would be met ever more slowly); η keeps the root differentiable at m = 0.

Where the path stays out, Q is zero in a whole neighbourhood: the row's gradient is zero and its
linearization says nothing about the zone until a step has entered it. PTR then learns of a cut
only from the ratio test, and its optimal stop crept along a zone's edge for 300 iterations. So
each such constraint has a second row at the same nodes, the closest approach over the interval,

    max_j g(x(t_k + j h)) − b ≤ 0,   j = 1 … n − 1,   h = Δt / n,   n = SAMPLING · substeps,

at the RK4 states of the same finer step (x_j a function of x_k and u_k). Its gradient is that
of the sample nearest the zone, non-zero where the path passes outside, so the linearization
holds a step off the zone before it cuts in, as a node constraint does; the integral row still
bounds what happens between these samples.

**Free final time.** In dilated time t = σ τ (dynamics/discretize.py) both rows are built on the
dilated model, state [x; σ] with dx/dτ = σ f and dσ/dτ = 0, over Δτ = 1/(K − 1): the augmented
integral is dy/dτ = Σ pos(g)², and m_k = y(τ_{k+1}) / Δτ is the same time average as above (the
σ of dt = σ dτ cancels between Q_k and Δt). The interval's states now depend on σ as well, so
the rows are functions of (x_k, u_k, σ) and are linearized in t_f too, as the dynamics rows are
through S_k.
"""

from __future__ import annotations

import casadi as ca

from ..spec.model import Constraint, Model
from .rk4 import rk4_step

ETA_FRACTION = 0.1  # η = b / 10: the root's smoothing, well below the bound
# The integral samples g at the RK4 stages only: a path can cut a zone of radius R between two
# samples s apart by up to s² / (8R) unseen (s = 0.046 m on the point mass at 4 substeps: up to
# 3e-4, seen 2e-4 at the optimal stop). The integral therefore takes this many RK4 steps per
# dynamics substep (s / 4: hidden cuts ≤ 2e-5 there); the dynamics keep their own substeps.
SAMPLING = 4


def between_node_constraints(model: Model, dt: float, substeps: int, dilated: Model | None = None) -> list[Constraint]:
    """One non-convex row per constraint with ``continuous`` > 0: the RMS bound above, at the nodes
    where an interval starts (0..K−2). Named ``<name> (between nodes)``.

    ``dilated``: the free final time's dilated model (``dt`` is then Δτ), whose state [x; σ]
    starts with ``model.x``: the rows are then expressions in x, u and σ (module docstring)."""
    cts = [c for c in model.constraints if c.continuous > 0]
    if not cts:
        return []
    if ca.depends_on(model.f, model.t):
        raise ValueError(
            "continuous: true needs time-invariant dynamics (the interval integral is "
            "a function of (x_k, u_k) only); the dynamics depend on t"
        )
    flow = dilated if dilated is not None else model  # the model whose interval is integrated
    out = []
    y = ca.SX.sym("y_ct")
    for c in cts:
        g = _row_expr(model, c)
        ydot = ca.sum1(ca.fmax(g, 0) ** 2)
        f_aug = ca.Function("f_ct", [flow.t, ca.vertcat(flow.x, y), flow.u], [ca.vertcat(flow.f, ydot)])
        end = rk4_step(f_aug, flow.t, ca.vertcat(flow.x, 0), flow.u, dt, SAMPLING * substeps)
        m = end[flow.nx] / dt
        b = c.continuous
        eta = ETA_FRACTION * b
        row = ca.sqrt(m + eta**2) - ca.sqrt(b**2 + eta**2)
        row = ca.substitute(row, flow.t, 0)  # f does not depend on t (checked above)
        out.append(Constraint(f"{c.name}{BETWEEN}", "nonconvex", "all_but_last", row))
    for c in cts:
        out.append(
            Constraint(
                f"{c.name}{CLOSEST}",
                "nonconvex",
                "all_but_last",
                _closest_approach(model, flow, c, dt, SAMPLING * substeps),
            )
        )
    return out


BETWEEN = " (between nodes)"  # the name suffix of the RMS row
CLOSEST = " (closest between nodes)"  # ... and of the closest-approach row


def between_node_rms(row: float, bound: float) -> float:
    """sqrt(m_k), the RMS of pos(g) over an interval, from the RMS row's value
    sqrt(m + η²) − sqrt(b² + η²) (the inverse of the row; 0 where the path stays out)."""
    eta = ETA_FRACTION * bound
    m = (row + (bound**2 + eta**2) ** 0.5) ** 2 - eta**2
    return max(m, 0.0) ** 0.5


def _row_expr(model: Model, c: Constraint) -> ca.SX:
    """The constraint's g(x, u) (≤ 0 holds): its SX for a non-convex row, else G_x x + G_u u + g_0."""
    if c.kind == "nonconvex":
        return c.expr
    if c.G_x is None or c.G_u is None or c.g_0 is None:
        raise AssertionError(f"internal: {c.kind} constraint {c.name} has no affine data G_x, G_u, g_0")
    return ca.mtimes(c.G_x, model.x) + ca.mtimes(c.G_u, model.u) + c.g_0


def _closest_approach(model: Model, flow: Model, c: Constraint, dt: float, n: int) -> ca.SX:
    """max over the components of g and the interior RK4 states x_1 … x_{n−1} of one interval
    (steps of Δt / n from x_k, u_k held, integrating ``flow``: the model or its dilation, whose
    state starts with x) of g(x_j, u_k), minus the bound b."""
    g = _row_expr(model, c)
    g_of = ca.Function("g", [model.x, model.u], [g])
    x, samples = flow.x, []
    for _ in range(n - 1):
        x = rk4_step(flow.f_function(), flow.t, x, flow.u, dt / n, 1)
        samples.append(g_of(x if flow is model else x[: model.nx], flow.u))
    return ca.substitute(ca.mmax(ca.vertcat(*samples)) - c.continuous, flow.t, 0)
