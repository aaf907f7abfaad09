"""The vehicle suite: PTR from straight-line with the schema's defaults on every suite problem.

    python tools/bench_suite.py [--vehicles cartpole,dubins] [--states N] [--settings after]
                                [--limit 100] [--out docs/results/<date>/suite.md]

Every problem of :data:`SUITE` (``problems/<name>.yaml``) is solved from straight-line on its
``test`` set (the first N states with ``--states``) with the problem's own PTR settings, in
which a suite problem sets nothing but ``guess_input`` (the rocket pins the paper's), with the
iteration limit of both stops at ``--limit`` and ``stop: optimal``: the paper rule's iterate is
the one where it first held in the same run (a paper-stop run is that run cut there).

``--settings`` picks the PTR defaults: ``after`` (the schema's, this tree's), ``before`` (the
defaults of record 0035 that the schema had until record 0040, recovered through the fields that
select them: :func:`before_settings`), or ``both`` side by side with their iteration ratios. The
table counts the states whose run restarted after an infeasible stall (``ptr.restart``).

Each converged trajectory is checked independently of PTR's RK4 map: the solve_ivp (DOP853,
1e-12) defect at every node, every model violation (normalized, paper Table 2) at the nodes
where it applies, and, for the constraints declared ``continuous``, the same violation densely
between the nodes (``--dense`` points per interval of the solve_ivp solution with the input
held). The table goes to the console; ``--out`` writes it with the command, commit and
environment as a dated result file, and the per-state numbers and iteration-log summaries of
the failures beside it as JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gps_casadi.dynamics.verify import between_nodes, node_defects
from gps_casadi.errors import GpsCasadiError
from gps_casadi.scp.initial import Interpolation
from gps_casadi.scp.ptr import PTRResult, solve_ptr
from gps_casadi.scp.workspace import compile_problem
from gps_casadi.spec.model import resolve_where
from gps_casadi.spec.problem import Problem, load_problem
from gps_casadi.spec.settings import PTRSettings

REPO = Path(__file__).resolve().parents[1]

# name -> what it is (the problem file is problems/<name>.yaml)
SUITE: dict[str, str] = {
    "rocket_quick": "6-DoF rocket landing, min fuel, fixed t_f (pinned paper settings)",
    "lander_quick": "3-DoF lander, min fuel, thrust lower bound, glide slope",
    "quadrotor_quick": "3-D point-mass quadrotor, 2 keep-out cylinders, ∫‖a+g‖²",
    "rover_mintime_quick": "unicycle rover, min time + effort, free t_f",
    "cartpole_quick": "cart-pole swing-up, ∫F², t_f = 2, force and track bounds",
    "pendulum_quick": "torque-limited pendulum swing-up (τ_max < mgl), ∫τ²",
    "planar_quadrotor_quick": "planar quadrotor, min time, 2 keep-out circles (continuous), free t_f",
    "dubins_quick": "Dubins car, min time among 2 circles, free t_f",
    "bicycle_quick": "kinematic bicycle passing a parked car, road edges (continuous)",
    "spacecraft_quick": "attitude slew (quaternion), Sun keep-out cone (continuous)",
    "gates_quadrotor_quick": "3-D quadrotor with quadratic drag through 2 gates, min time",
    "double_integrator_quick": "double integrator, min fuel ∫‖a‖₁ + 0.2 t_f, free t_f",
    "vessel_quick": "underactuated surface vessel docking (unactuated sway), quay wall (continuous)",
    "truck_trailer_quick": "truck and trailer reversing onto a bay (unstable), no jackknife (continuous)",
}
SHIPPED = ("rocket_quick", "lander_quick", "quadrotor_quick", "rover_mintime_quick")


def before_settings(ptr: PTRSettings) -> PTRSettings:
    """The PTR defaults before decision record 0040 (those of record 0035) on top of ``ptr``: the
    fields record 0040 added or changed, at the values that select the earlier code path. Pinned settings
    (the rocket's fixed trust region) do not read them."""
    if ptr.trust_region != "adaptive":
        return ptr  # the pinned paper settings (the rocket): `restart: auto` is off there already
    return dataclasses.replace(
        ptr,
        adaptive=dataclasses.replace(ptr.adaptive, **BEFORE_ADAPTIVE),
        optimal=dataclasses.replace(ptr.optimal, **BEFORE_OPTIMAL),
        **BEFORE_PTR,
    )


# record 0035's PTR, in the fields that record 0040 added or changed (record 0033's defaults,
# which record 0035 replaced: reject_weight streak, watchdog 0, extrapolate 1, in its record)
BEFORE_PTR: dict[str, object] = {"restart": "off"}  # no restart after an infeasible stall
BEFORE_OPTIMAL: dict[str, object] = {}
BEFORE_ADAPTIVE: dict[str, object] = {}


@dataclass
class StateRun:
    """One state's run and its independent checks."""

    converged: bool
    status: str
    iterations: int  # to the optimal stop (the limit when not converged)
    paper_iterations: int  # -1: the paper rule never held
    cost: float
    cost_paper: float
    t_f: float | None
    defect: float  # max solve_ivp node defect of the optimal-stop iterate
    defect_paper: float
    node_violation: float  # max normalized violation at the nodes (optimal-stop iterate)
    node_violation_paper: float
    between_violation: float  # max over continuous constraints between the nodes (nan: none)
    seconds: float
    tail: dict = field(default_factory=dict)  # the iteration log's summary (w_tr, ρ, Σ‖Δ‖², ν)
    restarts: list[str] = field(default_factory=list)  # ptr.restart: why each restart was made


def settings_for(problem: Problem, which: str, limit: int, adaptive: dict | None = None) -> PTRSettings:
    """The problem's PTR settings (``before``: with the earlier defaults) with both stops'
    limits at ``limit`` and the optimal stop (``adaptive``: fields of the ratio test replaced,
    for experiments)."""
    ptr = problem.ptr if which == "after" else before_settings(problem.ptr)
    if adaptive:
        top = {k[4:]: v for k, v in adaptive.items() if k.startswith("ptr.")}
        opt = {k[8:]: v for k, v in adaptive.items() if k.startswith("optimal.")}
        inner = {k: v for k, v in adaptive.items() if "." not in k}
        ptr = dataclasses.replace(
            ptr,
            adaptive=dataclasses.replace(ptr.adaptive, **inner),
            optimal=dataclasses.replace(ptr.optimal, **opt),
            **top,
        )
    return dataclasses.replace(
        ptr, stop="optimal", max_iterations=limit, optimal=dataclasses.replace(ptr.optimal, max_iterations=limit)
    )


def node_violation(problem: Problem, X: np.ndarray, U: np.ndarray) -> float:
    """max over the model's violations of its normalized value at the nodes where it applies."""
    model = problem.model
    if not model.violations:
        return 0.0
    C = np.asarray(model.violation_function().map(problem.K)(X.T, U.T)).T
    worst = 0.0
    for j, v in enumerate(model.violations):
        nodes = resolve_where(v.where, problem.K)
        if nodes:
            worst = max(worst, float(C[nodes, j].max()))
    return worst


def continuous_violations(problem: Problem) -> list[int]:
    """Indices of the violations that belong to a constraint declared ``continuous``."""
    names = {c.name for c in problem.model.constraints if c.continuous > 0}
    return [j for j, v in enumerate(problem.model.violations) if v.name in names]


def between_violation(
    problem: Problem, X: np.ndarray, U: np.ndarray, t_f: float | None, points: int, rows: list[int]
) -> float:
    """max over intervals of the continuous constraints' normalized violations along the
    solve_ivp solution from each node x_k with u_k held, at ``points`` interior times."""
    if not rows:
        return float("nan")
    c = problem.model.violation_function().map(points)
    worst = 0.0
    for k, Xs in enumerate(between_nodes(problem, X, U, points, 1e-10, 1e-10, t_f, interior=True)):
        C = np.asarray(c(Xs, np.repeat(U[k][:, None], points, axis=1)))
        worst = max(worst, float(C[rows].max()))
    return worst


def log_tail(res: PTRResult, n: int = 10) -> dict:
    """What held an unconverged run: the last ``n`` iterations' w_tr, ρ, Σ‖Δ‖², Σν, J."""
    recs = res.records[-n:]
    return {
        "w_tr": [r.w_tr for r in recs],
        "rho": [r.rho for r in recs],
        "dtr": [r.dtr for r in recs],
        "vc": [r.vc for r in recs],
        "vb": [r.vb for r in recs],
        "cost": [r.cost for r in recs],
        "accepted": [r.accepted for r in recs],
        "paper_iterations": res.paper_iterations,
    }


def run_state(problem: Problem, ctx_settings: PTRSettings, x0: np.ndarray, points: int, rows: list[int]) -> StateRun:
    """PTR from straight-line for ``x0`` with ``ctx_settings`` and the checks of its iterates."""
    ctx = compile_problem(problem, ctx_settings)
    X, U = Interpolation(problem).guess(x0)
    t0 = time.perf_counter()
    nan = float("nan")
    try:
        res = solve_ptr(problem, ctx.disc, ctx.sub, x0, X, U, ctx_settings, t_f=None)
    except GpsCasadiError as exc:  # a subproblem that cannot be written: counted as a failure
        return StateRun(False, f"error: {exc}", 0, -1, nan, nan, None, nan, nan, nan, nan, nan, 0.0)
    seconds = time.perf_counter() - t0
    out = StateRun(
        res.converged,
        res.status,
        res.iterations,
        res.paper_iterations,
        problem.cost(res.X, res.U, res.t_f),
        nan,
        res.t_f,
        nan,
        nan,
        nan,
        nan,
        nan,
        seconds,
    )
    if res.converged:
        out.defect = float(node_defects(problem, res.X, res.U, t_f=res.t_f).max())
        out.node_violation = node_violation(problem, res.X, res.U)
        out.between_violation = between_violation(problem, res.X, res.U, res.t_f, points, rows)
    if res.X_paper is not None and res.U_paper is not None:
        out.cost_paper = problem.cost(res.X_paper, res.U_paper, res.t_f_paper)
        out.defect_paper = float(node_defects(problem, res.X_paper, res.U_paper, t_f=res.t_f_paper).max())
        out.node_violation_paper = node_violation(problem, res.X_paper, res.U_paper)
    if not res.converged or res.paper_iterations < 0:
        out.tail = log_tail(res)
    out.restarts = [f"iteration {r.iteration}: {r.restart}" for r in res.records if r.restart]
    return out


@dataclass
class VehicleRow:
    """One vehicle's line of the suite table."""

    name: str
    settings: str
    n: int
    paper_converged: int
    optimal_converged: int
    paper_mean: float
    paper_max: int
    optimal_mean: float
    optimal_max: int
    defect_optimal: float
    defect_paper: float
    node_violation: float
    node_violation_paper: float
    between_violation: float
    seconds: float
    states: list[StateRun]

    @property
    def restarted(self) -> int:
        """The states whose run restarted after an infeasible stall (ptr.restart)."""
        return sum(bool(s.restarts) for s in self.states)


def _nanmax(values: list[float]) -> float:
    finite = [v for v in values if np.isfinite(v)]
    return max(finite) if finite else float("nan")


def measure(
    name: str, which: str, n_states: int | None, limit: int, points: int, adaptive: dict | None = None
) -> VehicleRow:
    """The suite's row for ``problems/<name>.yaml`` with the ``which`` defaults."""
    problem = load_problem(REPO / "problems" / f"{name}.yaml")
    X0 = problem.sets["test"].states
    if n_states is not None:
        X0 = X0[:n_states]
    settings = settings_for(problem, which, limit, adaptive)
    rows = continuous_violations(problem)
    t0 = time.perf_counter()
    runs = [run_state(problem, settings, x0, points, rows) for x0 in X0]
    seconds = time.perf_counter() - t0
    paper = [r.paper_iterations for r in runs if r.paper_iterations > 0]
    opt = [r.iterations for r in runs if r.converged]
    return VehicleRow(
        name,
        which,
        len(runs),
        len(paper),
        len(opt),
        float(np.mean(paper)) if paper else float("nan"),
        max(paper) if paper else -1,
        float(np.mean(opt)) if opt else float("nan"),
        max(opt) if opt else -1,
        _nanmax([r.defect for r in runs]),
        _nanmax([r.defect_paper for r in runs]),
        _nanmax([r.node_violation for r in runs]),
        _nanmax([r.node_violation_paper for r in runs]),
        _nanmax([r.between_violation for r in runs]),
        seconds,
        runs,
    )


def _e(v: float) -> str:
    return "–" if not np.isfinite(v) else f"{v:.1e}"


def _it(mean: float, worst: int) -> str:
    return "–" if not np.isfinite(mean) else f"{mean:.1f} / {worst}"


HEADER = (
    "| vehicle | defaults | paper conv. | paper iter. mean / max | optimal conv. | optimal iter. mean / max "
    "| solve_ivp defect (optimal; paper) | node violation (optimal; paper) | between nodes (continuous) "
    "| restarted | time [s] |"
)


def table(rows: list[VehicleRow]) -> list[str]:
    """The suite table in Markdown."""
    lines = [HEADER, "|" + "---|" * 11]
    for r in rows:
        lines.append(
            f"| {r.name} | {r.settings} | {r.paper_converged}/{r.n} | {_it(r.paper_mean, r.paper_max)} | "
            f"{r.optimal_converged}/{r.n} | {_it(r.optimal_mean, r.optimal_max)} | "
            f"{_e(r.defect_optimal)}; {_e(r.defect_paper)} | {_e(r.node_violation)}; {_e(r.node_violation_paper)} | "
            f"{_e(r.between_violation)} | {r.restarted}/{r.n} | {r.seconds:.1f} |"
        )
    return lines


def ratios(rows: list[VehicleRow]) -> list[str]:
    """after / before iteration ratios per vehicle, state by state (where both converged)."""
    by = {(r.name, r.settings): r for r in rows}
    lines = [
        "| vehicle | paper iter. after / before (mean of per-state ratios; max) | "
        "optimal iter. after / before (mean; max) |",
        "|---|---|---|",
    ]
    for name in dict.fromkeys(r.name for r in rows):
        b, a = by.get((name, "before")), by.get((name, "after"))
        if a is None or b is None:
            continue
        cells = []
        for pick in (lambda s: s.paper_iterations if s.paper_iterations > 0 else -1, lambda s: s.iterations):
            rs = [
                pick(sa) / pick(sb)
                for sa, sb in zip(a.states, b.states, strict=True)
                if pick(sa) > 0 and pick(sb) > 0 and sa.converged and sb.converged
            ]
            cells.append(f"{np.mean(rs):.2f}; {max(rs):.2f}" if rs else "–")
        lines.append(f"| {name} | {cells[0]} | {cells[1]} |")
    return lines


def failures(rows: list[VehicleRow]) -> list[str]:
    """One line per state that did not converge in either stop: what its log ended with."""
    lines = []
    for r in rows:
        for i, s in enumerate(r.states):
            if s.converged and s.paper_iterations > 0:
                continue
            t = s.tail
            lines.append(
                f"- {r.name} ({r.settings}) state {i}: {s.status}, paper rule at {s.paper_iterations}; last w_tr "
                f"{_fmt(t.get('w_tr'))}, ρ {_fmt(t.get('rho'))}, Σ‖Δ‖² {_fmt(t.get('dtr'))}, Σν {_fmt(t.get('vc'))}"
            )
    return lines


def restart_lines(rows: list[VehicleRow]) -> list[str]:
    """One line per state whose run restarted: when and why (its records' ``restart``)."""
    return [
        f"- {r.name} ({r.settings}) state {i}: {'; '.join(s.restarts)}; "
        + (f"converged at {s.iterations} (paper rule at {s.paper_iterations})" if s.converged else s.status)
        for r in rows
        for i, s in enumerate(r.states)
        if s.restarts
    ]


def _fmt(values: list[float] | None) -> str:
    return "[]" if not values else "[" + ", ".join(f"{v:.2g}" for v in values[-5:]) + "]"


def _adaptive_fields(pairs: list[str]) -> dict:
    """``--adaptive KEY=VALUE`` pairs, the value read as a number where it is one."""
    out: dict = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        try:
            out[key] = int(value)
        except ValueError:
            try:
                out[key] = float(value)
            except ValueError:
                out[key] = value
    return out


def environment() -> dict[str, str]:
    """Machine, versions and commit: what decides the timings and the bits."""
    import casadi
    import clarabel
    import scipy

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=False).stdout.strip()

    cpu = platform.processor() or "unknown"
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        cpu = next((ln.split(":", 1)[1].strip() for ln in cpuinfo.read_text().splitlines() if "model name" in ln), cpu)
    return {
        "commit": git("rev-parse", "HEAD")
        + (" (dirty)" if git("status", "--porcelain", "--untracked-files=no") else ""),
        "machine": f"{platform.machine()} {cpu}, {os.cpu_count()} cores (shared)",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "casadi": casadi.__version__,
        "clarabel": getattr(clarabel, "__version__", "?"),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", default=",".join(SUITE), help="comma-separated suite names")
    ap.add_argument("--states", type=int, default=None, help="the first N test states only")
    ap.add_argument("--settings", choices=("after", "before", "both"), default="after")
    ap.add_argument("--limit", type=int, default=100, help="iteration limit of both stops")
    ap.add_argument("--dense", type=int, default=50, help="check points per interval between the nodes")
    ap.add_argument(
        "--adaptive",
        action="append",
        default=[],
        help="KEY=VALUE: a ratio-test field (ptr.KEY, optimal.KEY: a PTR or optimal-stop field) replaced, for experiments",
    )
    ap.add_argument("--out", type=Path, default=None, help="write the dated Markdown result (and .json)")
    args = ap.parse_args(argv)
    names = [n for n in args.vehicles.split(",") if n]
    unknown = [n for n in names if n not in SUITE]
    if unknown:
        ap.error(f"unknown vehicles {unknown}; the suite: {', '.join(SUITE)}")
    which = ("before", "after") if args.settings == "both" else (args.settings,)
    rows = []
    for name in names:
        for w in which:
            row = measure(name, w, args.states, args.limit, args.dense, _adaptive_fields(args.adaptive))
            rows.append(row)
            print(table([row])[-1], flush=True)
    lines = table(rows)
    if args.settings == "both":
        lines += ["", *ratios(rows)]
    restarted = restart_lines(rows)
    if restarted:
        lines += ["", "Restarted states (ptr.restart):", "", *restarted]
    fails = failures(rows)
    if fails:
        lines += ["", "Unconverged states (the last iterations of their logs):", "", *fails]
    print("\n".join(lines))
    if args.out is not None:
        env = environment()
        text = [
            f"# Vehicle suite, {datetime.date.today().isoformat()}",
            "",
            "Command: `python "
            + " ".join([f"tools/{Path(__file__).name}", *(argv if argv is not None else sys.argv[1:])])
            + "`",
            "",
            *[f"- {k}: {v}" for k, v in env.items()],
            "",
            "| vehicle | what |",
            "|---|---|",
            *[f"| {n} | {SUITE[n]} |" for n in names],
            "",
            *lines,
            "",
        ]
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text("\n".join(text))
        payload = {"environment": env, "rows": [dataclasses.asdict(r) for r in rows]}
        args.out.with_suffix(".json").write_text(json.dumps(payload, indent=1, default=float))
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
