"""Why a state did not converge, and what to try: the console's account of an unconverged PTR run.

For every state that ``solve`` did not converge, from its iteration records and its last iterate:

- ν = Σ‖vc_k‖₁ of the last iterate against ε_ν (and the buffers used, Σ vb, with ``ptr.buffers``);
- the paper rule's step measure against ε_tr: Σ‖Δ‖² of the last step, under the adaptive trust
  region as ``adaptive.step_measure`` counts a step taken above the first iteration's weight
  (gps_casadi.scp.trust_region ``step_measure``, the one PTR stops by);
- the constraint rows violated (g > tol) and active (|g| ≤ tol) at the last iterate, by name and
  node: g(x_k, u_k) of the model's rows (‖a‖ − b for a second-order cone), and the between-node
  rows of ``continuous`` constraints from the discretizer;
- w_tr at the end;
- the restarts made after an infeasible stall (``ptr.restart``: the records' ``restart``);
- one suggestion, from the first of these that holds: the subproblem failed; an infeasible stall
  (gps_casadi.scp.trust_region ``infeasible_stall``: ν constant above ε_ν at steps within ε_tr,
  the linearization's least residual) with the restarts spent or off; ν above ε_ν; a
  between-node RMS row violated (a looser ``continuous`` bound: with the default b = 1e-6 the
  row's linearization is steep near m = 0 and PTR can cycle on it); the iterates alternating
  between two points; a row violated; still moving.

Singular linearizations (gps_casadi.scp.linearization) are counted over every run and named,
and so are the restarts, converged or not (:func:`restart_summary`).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..dynamics.continuous import BETWEEN, between_node_rms
from ..dynamics.discretize import Discretizer
from ..scp import trust_region
from ..scp.batch import BatchResult
from ..scp.workspace import problem_discretizer
from ..spec.model import resolve_where
from ..spec.problem import Problem
from ..spec.settings import PTRSettings

MAX_EXPLAINED = 10  # unconverged states explained on the console (all of them in --json)
ROW_TOL = 1e-6  # |g| ≤ this: an active row; g > this: a violated one (the units of g)
LOOSER = 100.0  # the between-node bound suggested for a row that holds PTR, × the current one
RMS_TOUCH = 1e-3  # a between-node RMS above this fraction of its bound: the path touches the zone
CYCLE_RTOL = 1e-9  # J_i = J_{i−2} to this (relative): the iterates alternate between two points


@dataclass(frozen=True)
class RowState:
    """A constraint at the last iterate: its largest value over its nodes and where."""

    name: str
    value: float  # max_k g (≤ 0 holds)
    node: int
    active: bool = False  # at its bound: |g| ≤ ROW_TOL (a between-node RMS row: any incursion)
    bound: float = 0.0  # a between-node RMS row's bound b (``continuous``); 0 for the others

    def __str__(self) -> str:
        return f"{self.name} ({self.value:+.2e} at node {self.node})"


@dataclass(frozen=True)
class Unconverged:
    """What held one state: the measures of its last iteration and a suggestion."""

    index: int
    status: str
    iterations: int
    nu: float
    vb: float
    step: float
    w_tr: float
    violated: tuple[RowState, ...]
    active: tuple[RowState, ...]
    suggestion: str
    restarts: tuple[str, ...] = ()  # ptr.restart: "iteration i: why" of each restart made

    def lines(self, settings: PTRSettings) -> list[str]:
        """The console lines: measures, rows, then the suggestion."""
        head = (
            f"#{self.index} ({self.status} after {self.iterations} iterations): "
            f"ν = {self.nu:.2e} (ε_ν {settings.eps_nu:g}), step {self.step:.2e} (ε_tr {settings.eps_tr:g}), "
            f"w_tr = {self.w_tr:.3g}"
        )
        if self.vb > 0.0:
            head += f", buffers {self.vb:.2e}"
        out = [head]
        if self.violated:
            out.append("  violated: " + ", ".join(map(str, self.violated)))
        if self.active:
            out.append("  active: " + ", ".join(r.name for r in self.active))
        out.extend(f"  restarted at {r}" for r in self.restarts)
        out.append(f"  try: {self.suggestion}")
        return out

    def as_dict(self) -> dict:
        return {
            "trajectory": self.index,
            "status": self.status,
            "nu": self.nu,
            "step": self.step,
            "w_tr": self.w_tr,
            "violated": [r.name for r in self.violated],
            "active": [r.name for r in self.active],
            "restarts": list(self.restarts),
            "suggestion": self.suggestion,
        }


def step_measure(settings: PTRSettings, dtr: float, w_tr: float) -> float:
    """The paper rule's Σ‖Δ‖² of a step taken at ``w_tr``: PTR's own measure
    (:func:`gps_casadi.scp.trust_region.step_measure`), so the account and the stop agree."""
    if settings.trust_region != "adaptive":
        return dtr
    return trust_region.step_measure(dtr, w_tr, settings.w_tr, settings.adaptive.step_measure)


def constraint_rows(
    problem: Problem, disc: Discretizer, X: np.ndarray, U: np.ndarray, t_f: float | None
) -> list[RowState]:
    """Every constraint's largest value over its nodes at (X, U): the model's rows, g(x_k, u_k)
    (‖a‖ − b for a cone), and the between-node rows from the discretizer (with t_f if free)."""
    model, K = problem.model, problem.K
    out: list[RowState] = []
    for c in model.constraints:
        nodes = resolve_where(c.where, K)
        if not nodes:
            continue
        G = np.asarray(ca.Function("g", [model.x, model.u], [c.expr]).map(K)(X.T, U.T)).T  # (K, rows)
        g = np.linalg.norm(G[:, 1:], axis=1) - G[:, 0] if c.kind == "soc" else G.max(axis=1)
        k = nodes[int(np.argmax(g[nodes]))]
        out.append(RowState(c.name, float(g[k]), int(k), abs(float(g[k])) <= ROW_TOL))
    own = {c.name for c in model.constraints}
    bounds = {c.name + BETWEEN: c.continuous for c in model.constraints if c.continuous > 0}
    extra = [c for c in disc.sym.nonconvex if c.name not in own]
    if extra:
        s = disc.discretize(X, U, t_f).s
        r0 = 0
        for c in disc.sym.nonconvex:
            if c not in extra:
                r0 += c.rows
                continue
            nodes = resolve_where(c.where, K)
            g = s[:, r0 : r0 + c.rows].max(axis=1)
            k = nodes[int(np.argmax(g[nodes]))]
            if c.name in bounds:  # the RMS row: its value at no incursion is −b + O(η), not 0
                rms = between_node_rms(float(g[k]), bounds[c.name])
                touching = rms > RMS_TOUCH * bounds[c.name]
                active = touching and float(g[k]) <= ROW_TOL
                out.append(RowState(c.name, float(g[k]), int(k), active, bounds[c.name]))
            else:
                out.append(RowState(c.name, float(g[k]), int(k), abs(float(g[k])) <= ROW_TOL))
            r0 += c.rows
    return out


def restarts_of(records: list[dict]) -> tuple[str, ...]:
    """ "iteration i: why" of every restart a run made (its records' ``restart``, ptr.restart)."""
    return tuple(f"iteration {r['iteration']}: {r['restart']}" for r in records if r.get("restart"))


def stalled_infeasible(settings: PTRSettings, records: list[dict]) -> bool:
    """Whether the run ended in an infeasible stall: PTR's own test
    (:func:`gps_casadi.scp.trust_region.infeasible_stall`) on its last iterations' Σν + Σ vb and
    step measures (without the iterate's own defect, which the log does not hold)."""
    tail = records[-trust_region.STALL_WINDOW :]
    nu = [float(r.get("vc", float("nan"))) + float(r.get("vb", 0.0)) for r in tail]
    steps = [
        step_measure(settings, float(r.get("dtr", float("nan"))), float(r.get("w_tr", settings.w_tr))) for r in tail
    ]
    return trust_region.infeasible_stall(nu, steps, settings.eps_nu, settings.eps_tr)


def _alternating(records: list[dict]) -> bool:
    """Whether the last four iterates alternate between two costs J_a ≠ J_b."""
    if len(records) < 4:
        return False
    J = [float(r["cost"]) for r in records[-4:]]

    def same(a: float, b: float) -> bool:
        return abs(a - b) <= CYCLE_RTOL * max(abs(a), abs(b), 1.0)

    return same(J[3], J[1]) and same(J[2], J[0]) and not same(J[3], J[2])


def suggestion(
    settings: PTRSettings,
    status: str,
    records: list[dict],
    nu: float,
    step: float,
    violated: tuple[RowState, ...],
    failures: str,
) -> str:
    """One thing to try (module docstring: the first cause that holds)."""
    if status != "max_iterations":
        return (
            f"the subproblem failed ({status}): replay it from {failures}/ with tools/replay_subproblem.py; "
            f"a larger trust-region weight (--w-tr {10 * settings.w_tr:g}) keeps the step inside the linearization"
        )
    if stalled_infeasible(settings, records):
        made = len(restarts_of(records))
        more = (
            "the restarts are off (ptr: {restart: on} restarts from the rollout of its inputs)"
            if settings.restarts == 0
            else f"{made} of ptr.max_restarts {settings.max_restarts} restarts made (ptr: {{max_restarts: "
            f"{settings.max_restarts + 1}}})"
        )
        return (
            f"an infeasible stall: ν {nu:.1e} > ε_ν, constant at steps within ε_tr, is the least residual of the "
            f"linearization there (the inputs' pattern must change, not the step); {more}, or a guess that "
            "takes another path (--init FILE.csv with waypoints)"
        )
    if nu > settings.eps_nu:
        return (
            f"the dynamics are not met (ν {nu:.1e} > ε_ν): a larger --w-nu (now {settings.w_nu:g}) or a guess "
            "closer to a feasible trajectory (--init FILE.csv with waypoints)"
        )
    between = [r for r in violated if r.bound > 0.0]
    if between:
        r = between[0]
        base = r.name[: -len(BETWEEN)]
        return (
            f"{r.name} is violated at node {r.node} (RMS incursion {between_node_rms(r.value, r.bound):.1e} "
            f"against the bound {r.bound:g}): a looser bound, continuous: {LOOSER * r.bound:g} on {base} "
            "in the model (the RMS incursion allowed between nodes, in the constraint's units)"
        )
    if _alternating(records):
        rows = f" ({violated[0].name} violated at one of them)" if violated else ""
        looser = (
            f", or a looser ptr.eps_tr (the step {step:.1e} against {settings.eps_tr:g})"
            if step > settings.eps_tr
            else " (the step is within ε_tr: the rows' own values hold the stop)"
        )
        return (
            f"the iterates alternate between two points{rows}, the trust region at its thresholds: "
            "ptr: {trust_region: fixed} in the problem file" + looser
        )
    if violated:
        return (
            f"{violated[0].name} is violated at node {violated[0].node}: a guess that keeps it "
            "(--init FILE.csv with waypoints around it), or check it can hold with the boundary conditions"
        )
    return (
        f"feasible and still moving (step {step:.1e} > ε_tr {settings.eps_tr:g}): "
        f"--max-iterations {2 * settings.max_iterations}"
    )


def unconverged(
    problem: Problem,
    disc: Discretizer,
    settings: PTRSettings,
    index: int,
    status: str,
    records: list[dict],
    X: np.ndarray,
    U: np.ndarray,
    t_f: float | None,
    failures: str,
) -> Unconverged:
    """What held state ``index`` (its records and last iterate)."""
    last = records[-1] if records else {}
    nu = float(last.get("vc", float("nan")))
    vb = float(last.get("vb", 0.0))
    w_tr = float(last.get("w_tr", settings.w_tr))
    step = step_measure(settings, float(last.get("dtr", float("nan"))), w_tr)
    rows = constraint_rows(problem, disc, X, U, t_f) if np.all(np.isfinite(X)) else []
    violated = tuple(sorted((r for r in rows if r.value > ROW_TOL), key=lambda r: -r.value))
    active = tuple(r for r in rows if r.active)
    return Unconverged(
        index,
        status,
        len(records),
        nu,
        vb,
        step,
        w_tr,
        violated,
        active,
        suggestion(settings, status, records, nu, step, violated, failures),
        restarts_of(records),
    )


def singular_summary(records: list[list[dict]]) -> str | None:
    """One line: how many singular rows were re-linearized at a moved point, on how many states,
    and which constraints (None when there were none)."""
    names: Counter[str] = Counter()
    states, first = 0, ""
    for recs in records:
        seen = [s for r in recs for s in r.get("singular", ())]
        states += bool(seen)
        first = first or (seen[0] if seen else "")
        names.update(s.rsplit(" at node", 1)[0].rsplit("[", 1)[0] for s in seen)  # "name[row] at node k (...)"
    n = sum(names.values())
    if not n:
        return None
    which = ", ".join(f"{name} ×{k}" for name, k in names.most_common())
    return (
        f"singular linearizations: {n} row{'s' if n != 1 else ''} re-linearized at a moved point on "
        f"{states} state{'s' if states != 1 else ''} ({which}; first: {first}); each is in the .jsonl"
    )


def restart_summary(res: BatchResult) -> str | None:
    """One line: which states restarted (ptr.restart: after an infeasible stall or a failed subproblem), when, and
    whether they converged (None when none did)."""
    made = [(i, restarts_of(recs)) for i, recs in enumerate(res.records)]
    made = [(i, r) for i, r in made if r]
    if not made:
        return None
    each = ", ".join(
        f"#{i} at iteration{'s' if len(r) > 1 else ''} {', '.join(s.split(':', 1)[0].split()[-1] for s in r)}"
        f" ({'converged' if res.converged[i] else 'not converged'})"
        for i, r in made
    )
    first = made[0][1][0].split(": ", 1)[1]
    return (
        f"restarts (ptr.restart): {len(made)} state{'s' if len(made) != 1 else ''} ({each}; first: "
        f"{first}); each is in the .jsonl"
    )


def explain(problem: Problem, settings: PTRSettings, res: BatchResult, failures: str) -> list[Unconverged]:
    """What held each unconverged state of a batch (:func:`unconverged`), in order."""
    failed = np.flatnonzero(~res.converged)
    if not failed.size:
        return []
    disc, _ = problem_discretizer(problem)
    return [
        unconverged(
            problem,
            disc,
            settings,
            int(i),
            str(res.status[i]),
            res.records[i],
            res.X[i],
            res.U[i],
            None if res.t_f is None else float(res.t_f[i]),
            failures,
        )
        for i in failed
    ]
