"""How far a trained policy's rollouts are from being confirmed by PTR's first subproblem.

For every initial state the deployed policy is rolled out through the RK4 map, and the floor on
the first PTR step's Σ‖Δ‖² is computed (gps_casadi.scp.step_floor): the smallest step, in the
subproblem's scaled units, that meets the linearized dynamics and the fixed final components
with ν = 0. The paper's rule (Σ‖ν‖₁ ≤ ε_ν and Σ‖Δ‖² ≤ ε_tr) can hold at iteration 1 only where
the floor is ≤ ε_tr, so 1 + (share of states with floor > ε_tr) bounds the mean iterations to
the paper's rule from below, whatever w_tr and w_ν. The floor of each state group's final error
alone says which part of the landing to improve. Under ``ptr.quaternion_final: all`` the first
subproblem also pays ν = 1 − q̄ · q_f ≈ ‖q̄_v‖²/2 for the final quaternion's fourth row, which
fails the rule on its own; the share where it does is reported. With ``ptr=True`` PTR also runs to
the paper's rule from every rollout, and its measured first step stands beside the floor (a floor
only where that step's ν is ≈ 0: far from the final conditions the subproblem may pay ν instead
of stepping). ``python tools/first_step_floor.py RUN`` prints :func:`report_lines`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..learning.deploy import deployed_projection, final_times, rollout
from ..learning.network import Policy, load_policy
from ..scp.ptr import solve_ptr
from ..scp.step_floor import quaternion_row_nu, step_floor
from ..scp.workspace import compile_problem
from ..spec.problem import Problem
from .run import load_run


@dataclass(frozen=True)
class FirstStepReport:
    """Per state: the floor of the first step's Σ‖Δ‖² (in all and per group's final error alone),
    the quaternion row's ν; with PTR, the measured first step, its ν and the iterations to the
    paper's rule (−1 where PTR did not converge)."""

    eps_tr: float
    eps_nu: float
    quaternion_final: str
    floor: list[float]
    by_group: list[dict[str, float]]
    quaternion_row_nu: list[float]
    first_step: list[float] | None = None
    first_step_nu: list[float] | None = None
    paper_iterations: list[int] | None = None

    def blocked(self) -> np.ndarray:
        """Where the first subproblem cannot confirm the rollout: floor > ε_tr or the quaternion
        row's ν > ε_ν."""
        return (np.array(self.floor) > self.eps_tr) | (np.array(self.quaternion_row_nu) > self.eps_nu)

    def as_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "eps_tr": self.eps_tr,
            "floor": self.floor,
            "by_group": self.by_group,
            "quaternion_row_nu": self.quaternion_row_nu,
        }
        if self.first_step is not None:
            out |= {
                "first_step": self.first_step,
                "paper_iterations": self.paper_iterations,
                "first_step_nu": self.first_step_nu,
            }
        return out


def run_policy_states(
    run_dir: Path, set_name: str = "test", count: int = 0, policy_name: str = "gps", quaternion_final: str | None = None
) -> tuple[Problem, Policy, np.ndarray]:
    """(problem, policy, initial states) of a run: its set ``set_name`` (the first ``count``
    states; 0: all) and its policy ``policy_name``, the problem's ``ptr.quaternion_final``
    replaced when given."""
    problem, sets, policies = load_run(run_dir)
    if set_name not in sets:
        raise InputError(f"{run_dir}: no initial-state set {set_name!r}; the run has {sorted(sets)}")
    if policy_name not in policies:
        raise InputError(f"{run_dir}: no policy {policy_name!r}; the run has {sorted(policies)}")
    if quaternion_final:
        problem = problem.with_settings(ptr=problem.ptr.with_overrides(quaternion_final=quaternion_final))
    policy = load_policy(policies[policy_name], problem.model.nx, problem.model.nu)[0]
    return problem, policy, sets[set_name][: count or None]


def first_step_report(problem: Problem, policy: Policy, X0: np.ndarray, ptr: bool = False) -> FirstStepReport:
    """The floors of the deployed policy's rollouts from ``X0`` and, with ``ptr``, PTR to the
    paper's rule from each (the problem's own pair)."""
    ctx = compile_problem(problem, problem.ptr)
    X, U = rollout(policy, problem, ctx.disc, X0, deployed_projection(problem))
    T = final_times(policy, problem, X0)
    paper = problem.ptr.with_overrides(stop="paper")
    floors, groups, nus, steps, step_nu, iterations = [], [], [], [], [], []
    for i in range(len(X0)):
        t_f = None if T is None else float(T[i])
        d = ctx.disc.discretize(X[i], U[i], t_f)
        f = step_floor(problem, d, X[i], ctx.sub.scaling, t_f)
        floors.append(f.total)
        groups.append(f.by_group)
        nus.append(quaternion_row_nu(problem, X[i]))
        if ptr:
            r = solve_ptr(problem, ctx.disc, ctx.sub, X0[i], X[i], U[i], paper, t_f=t_f)
            steps.append(r.records[0].dtr if r.records else float("nan"))
            step_nu.append(r.records[0].vc if r.records else float("nan"))
            iterations.append(r.paper_iterations if r.converged else -1)
    return FirstStepReport(
        eps_tr=problem.ptr.eps_tr,
        eps_nu=problem.ptr.eps_nu,
        quaternion_final=problem.ptr.quaternion_final,
        floor=floors,
        by_group=groups,
        quaternion_row_nu=nus,
        first_step=steps if ptr else None,
        first_step_nu=step_nu if ptr else None,
        paper_iterations=iterations if ptr else None,
    )


def _quantiles(a: np.ndarray) -> str:
    """The 10/25/50/75/90 % quantiles."""
    return " / ".join(f"{v:.2e}" for v in np.quantile(a, [0.1, 0.25, 0.5, 0.75, 0.9]))


def report_lines(report: FirstStepReport) -> list[str]:
    """The report as text: the floor's quantiles, per group, the share not confirmable at the
    first step (the bound on the mean iterations) and, with PTR, the measured first step."""
    fl, nu = np.array(report.floor), np.array(report.quaternion_row_nu)
    eps = report.eps_tr
    lines = [f"  floor of the first step, quantiles 10/25/50/75/90 %: {_quantiles(fl)}"]
    for name in report.by_group[0] if report.by_group else ():
        per = np.array([g[name] for g in report.by_group])
        lines.append(f"  {name:>6} final error alone:                       {_quantiles(per)}")
    if report.quaternion_final == "all":
        share = 100 * np.mean(nu > report.eps_nu)
        lines.append(f"  quaternion_final: all: nu of the quaternion's fourth row > eps_nu on {share:.0f} %")
    above = float(np.mean(report.blocked()))
    lines.append(
        f"  not confirmable by the first step on {100 * above:.0f} %: mean iterations to the paper's rule >= {1 + above:.2f}"
    )
    if report.first_step is None or report.paper_iterations is None or report.first_step_nu is None:
        return lines
    st, it = np.array(report.first_step), np.array(report.paper_iterations)
    ok = it > 0
    lines += [
        f"  measured first step, quantiles:                   {_quantiles(st)}",
        f"  first step <= eps_tr on {100 * np.mean(st <= eps):.0f} %; median floor / step {np.median(fl / st):.3f}",
        f"  PTR to the paper's rule: {ok.sum()}/{len(it)} converged, mean {it[ok].mean():.2f} iterations, "
        f"{100 * np.mean(it == 1):.0f} % confirmed by the first subproblem",
    ]
    if report.quaternion_final == "all":
        pay, has = np.array(report.first_step_nu), nu > 0
        lines.append(
            f"  first step's nu / (|q_v|^2/2): median {np.median(pay[has] / nu[has]):.4f}, "
            f"correlation {np.corrcoef(pay[has], nu[has])[0, 1]:.4f}"
        )
    return lines
