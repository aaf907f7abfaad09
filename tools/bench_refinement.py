#!/usr/bin/env python
"""The PTR subproblem's Clarabel settings side by side: iterative refinement on against off.

    python tools/bench_refinement.py [--problem problems/rocket.yaml] [--set test] [--states 8]
                                     [--rounds 3] [--variant NAME:KEY=VALUE,...] [--record NAME]

Two measurements, every variant in the same process and alternating (so the host's state falls
on all of them alike):

1. **PTR from straight-line** (optimal stop, the problem's PTR settings with the variant's
   ``ptr.clarabel`` keys on top) on the first ``--states`` states of ``--set``, the variants in
   turn state by state after one uncounted warm-up run each: converged states, iterations to the
   paper rule and to the optimal stop, the final cost, and PTR's wall time.
2. **The same subproblems**: every subproblem the first variant's PTR wrote (its P, q, A, b,
   captured as sent to Clarabel) solved again by a new Clarabel solver per variant, ``--rounds``
   times in alternation: the median solve time, the interior-point iterations, the statuses, and
   the objective against a tight solve (tolerances 1e-10, refinement on) of the same data,
   relative to max(1, |J|).

The variants default to refinement off and on (decision record 0065), each on top of the file's
own ``ptr.clarabel``; ``--variant`` replaces them (values read as YAML, so ``true``, ``1e-10``).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from pathlib import Path

import clarabel
import numpy as np
import yaml
from common import record_if_asked, recording_console
from rich.table import Table

from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.solver import clarabel_settings
from gps_casadi.scp.subproblem import Subproblem
from gps_casadi.scp.workspace import problem_discretizer
from gps_casadi.spec.problem import Problem, load_problem
from gps_casadi.spec.settings import clarabel_overrides

REPO = Path(__file__).resolve().parents[1]
DEFAULT_VARIANTS = ("off:iterative_refinement_enable=false", "on:iterative_refinement_enable=true")
TIGHT = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "max_iter": 500}


@dataclasses.dataclass(frozen=True)
class Variant:
    name: str
    overrides: dict  # ptr.clarabel keys on top of the file's


def parse_variant(text: str) -> Variant:
    """``NAME:KEY=VALUE,KEY=VALUE`` (an empty list: the file's own settings), checked and typed as
    ``ptr.clarabel`` is (a number such as ``1e-10``, which YAML reads as text, is a number)."""
    name, _, pairs = text.partition(":")
    out = {}
    for pair in filter(None, pairs.split(",")):
        key, _, value = pair.partition("=")
        v = yaml.safe_load(value)
        if isinstance(v, str):
            try:
                v = float(v)
            except ValueError:
                pass
        out[key.strip()] = v
    return Variant(name, dict(clarabel_overrides(out)))


def with_clarabel(problem: Problem, overrides: dict) -> Problem:
    """``problem`` with ``overrides`` on top of its ``ptr.clarabel`` and the optimal stop."""
    keys = {**dict(problem.ptr.clarabel), **overrides}
    ptr = problem.ptr.with_overrides(stop="optimal", clarabel=tuple(sorted(keys.items())))
    return problem.with_settings(ptr=ptr)


class Runner:
    """One variant's PTR: its problem, discretizer and subproblem, built once."""

    def __init__(self, problem: Problem, captured: list | None):
        self.problem = problem
        self.disc, _ = problem_discretizer(problem)
        self.sub = Subproblem(problem, self.disc.sym, problem.ptr)
        self.guess = interpolation(problem, "straight-line")
        self.captured = captured

    def run(self, x0: np.ndarray, record: bool = True) -> dict:
        """PTR from straight-line for ``x0``; with ``record`` (and a list to fill) every (P, q, A,
        b) sent to Clarabel is kept."""
        send = self.sub.clarabel.send
        if record and self.captured is not None:
            captured = self.captured

            def recording(P, q, A, b, P_changed, fresh):  # noqa: ANN001, ANN202 - ClarabelUpdates.send's
                captured.append((P.copy(), q.copy(), A.copy(), b.copy()))
                return send(P, q, A, b, P_changed, fresh)

            self.sub.clarabel.send = recording  # type: ignore[method-assign]
        try:
            t0 = time.perf_counter()
            r = solve_ptr(self.problem, self.disc, self.sub, x0, *self.guess.guess(x0), self.problem.ptr)
            seconds = time.perf_counter() - t0
        finally:
            self.sub.clarabel.send = send  # type: ignore[method-assign]
        return {
            "converged": r.converged,
            "paper": r.paper_iterations,
            "optimal": r.iterations,
            "cost": self.problem.cost(r.X, r.U, r.t_f),
            "seconds": seconds,
        }


def solve_once(data: tuple, cones: list, settings: clarabel.DefaultSettings) -> tuple[float, int, str, float]:
    P, q, A, b = data
    solver = clarabel.DefaultSolver(P, q, A, b, cones, settings)
    t0 = time.perf_counter()
    sol = solver.solve()
    return time.perf_counter() - t0, int(sol.iterations), str(sol.status), float(sol.obj_val)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", type=Path, default=REPO / "problems" / "rocket.yaml")
    ap.add_argument("--set", default="test")
    ap.add_argument("--states", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--variant", action="append", default=[], help="NAME:KEY=VALUE,... (ptr.clarabel keys)")
    ap.add_argument("--record", default=None, help="write docs/results/<date>/NAME.md")
    args = ap.parse_args(argv)
    console = recording_console()
    base = load_problem(args.problem)
    X0 = base.sets[args.set].states[: args.states]
    variants = [parse_variant(v) for v in (args.variant or DEFAULT_VARIANTS)]
    problems = [with_clarabel(base, v.overrides) for v in variants]
    console.print(f"{args.problem.name}: {len(X0)} {args.set} states, PTR from straight-line, optimal stop")

    captured: list = []
    runners = [Runner(p, captured if j == 0 else None) for j, p in enumerate(problems)]
    for r in runners:  # warm-up, not counted: each variant's first solver and first solve
        r.run(X0[0], record=False)
    runs: list[list[dict]] = [[] for _ in runners]
    for x0 in X0:  # the variants alternate state by state
        for r, out in zip(runners, runs, strict=True):
            out.append(r.run(x0))
    t = Table("variant", "ptr.clarabel", "converged", "paper rule, mean", "optimal stop, mean",
              "cost mean", "max |Δcost| vs first", "PTR wall [s]", "wall / first")  # fmt: skip
    for v, p, r in zip(variants, problems, runs, strict=True):
        d = max(abs(a["cost"] - b["cost"]) for a, b in zip(r, runs[0], strict=True))
        wall = sum(x["seconds"] for x in r)
        t.add_row(
            v.name,
            str(dict(p.ptr.clarabel)),
            f"{sum(x['converged'] for x in r)}/{len(r)}",
            f"{np.mean([x['paper'] for x in r]):.2f}",
            f"{np.mean([x['optimal'] for x in r]):.2f}",
            f"{np.mean([x['cost'] for x in r]):.6f}",
            f"{d:.1e}",
            f"{wall:.2f}",
            f"{wall / sum(x['seconds'] for x in runs[0]):.2f}",
        )
    console.print(t)

    cones = runners[0].sub.lay.cones  # one layout: the variants differ in Clarabel's settings only
    settings = [r.sub.settings for r in runners]
    tight = [solve_once(c, cones, clarabel_settings(**TIGHT))[3] for c in captured]
    stats: list[dict] = [{"t": [], "ipm": [], "status": {}, "err": []} for _ in variants]
    for _ in range(args.rounds):
        for i, c in enumerate(captured):
            for s, st in zip(settings, stats, strict=True):
                sec, ipm, status, obj = solve_once(c, cones, s)
                st["t"].append(sec)
                st["ipm"].append(ipm)
                st["status"][status] = st["status"].get(status, 0) + 1
                st["err"].append(abs(obj - tight[i]) / max(1.0, abs(tight[i])))
    t = Table("variant", "solve median [ms]", "÷ first", "IPM iterations mean", "ms per IPM iteration",
              "statuses", "|J − J_tight| / max(1, |J|): median / max")  # fmt: skip
    first = statistics.median(stats[0]["t"])
    for v, st in zip(variants, stats, strict=True):
        med = statistics.median(st["t"])
        t.add_row(
            v.name,
            f"{1e3 * med:.2f}",
            f"{med / first:.2f}",
            f"{np.mean(st['ipm']):.2f}",
            f"{1e3 * sum(st['t']) / sum(st['ipm']):.3f}",
            ", ".join(f"{k} {n // args.rounds}" for k, n in sorted(st["status"].items())),
            f"{np.median(st['err']):.1e} / {max(st['err']):.1e}",
        )
    console.print(f"the {len(captured)} subproblems of the first variant's PTR, {args.rounds} rounds in alternation")
    console.print(t)
    record_if_asked(console, args.record)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
