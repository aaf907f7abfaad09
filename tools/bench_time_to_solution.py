#!/usr/bin/env python
"""Time to a solution for one initial state in a warm process: initial guess + PTR (paper stop).

For every test state and initializer, in a process where the discretizer, the subproblem and the
policies are already loaded (the deployment situation: one state arrives, a trajectory is
wanted), the wall time of

    (X, U) = initializer.guess(x0);  solve_ptr(problem, disc, sub, x0, X, U, paper stop)

is measured ``--repeats`` times per state, the initializers interleaved so that a machine's load
affects all alike. Initializers: the GPS policy with the compiled rollout
(``gps_casadi.learning.fastpolicy``: one CasADi call for the unprojected closed loop, the
projection's fix-up only where needed), the same policy exported to C (``gps-casadi export-c``)
and called through ctypes (``gps_casadi.export.loaded``), the policy through
``gps_casadi.learning.deploy.rollout`` (torch, node by node) for comparison, and straight-line;
each with the problem's Clarabel settings and with the other choice of equilibration (off: the
solver is kept from one trajectory to the next, decision record 0023 in docs/decisions/).
Reported: median and 95th percentile of the total, median of the guess alone, mean PTR
iterations. The result is written as a dated
Markdown file with the environment and git commit.

    python tools/bench_time_to_solution.py RUN_DIR [--states 20] [--repeats 5] [--out FILE]
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from common import REPO, commit, environment


def _environment() -> dict[str, str]:
    """The record's environment (tools/common.py), the load average and the commit."""
    return {
        **environment(),
        "load average (1, 5, 15 min)": " ".join(f"{x:.2f}" for x in os.getloadavg()),
        "git commit": commit(),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--states", type=int, default=20, help="first N test states of the run")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", type=Path, help="default docs/results/<date>/time-to-solution.md")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from gps_casadi.evaluation.run import load_run
    from gps_casadi.export.loaded import CInitializer
    from gps_casadi.learning.deploy import PolicyInitializer
    from gps_casadi.learning.fastpolicy import FastPolicyInitializer
    from gps_casadi.learning.network import load_policy
    from gps_casadi.scp.initial import interpolation
    from gps_casadi.scp.ptr import solve_ptr
    from gps_casadi.scp.solver import clarabel_settings
    from gps_casadi.scp.subproblem import Subproblem
    from gps_casadi.scp.workspace import problem_discretizer

    problem, sets, policies = load_run(args.run_dir)
    X0 = sets["test"][: args.states]
    disc, _ = problem_discretizer(problem)
    # the problem's own Clarabel settings, and the other choice of equilibration beside them (off,
    # Clarabel keeps its solver from one trajectory to the next: scp/subproblem.py ClarabelUpdates)
    own = dict(problem.ptr.clarabel)
    equilibrates = bool(own.get("equilibrate_enable", True))
    tag = {True: "equilibrated", False: "not equilibrated, solver kept"}
    subs = {
        tag[equilibrates]: Subproblem(problem, disc.sym),
        tag[not equilibrates]: Subproblem(
            problem, disc.sym, settings=clarabel_settings(**{**own, "equilibrate_enable": not equilibrates})
        ),
    }
    settings = problem.ptr.with_overrides(stop="paper")
    gps_policy = load_policy(policies["gps"])[0]
    fast = FastPolicyInitializer(problem, gps_policy, "gps", disc)
    c_init = CInitializer.from_run(problem, args.run_dir, Path(tempfile.mkdtemp(prefix="tts_c_")), "tts")
    line = interpolation(problem, "straight-line")
    variants = {
        f"policy (compiled rollout), {tag[equilibrates]}": (fast, subs[tag[equilibrates]]),
        f"policy (compiled rollout), {tag[not equilibrates]}": (fast, subs[tag[not equilibrates]]),
        f"policy (exported C through ctypes), {tag[equilibrates]}": (c_init, subs[tag[equilibrates]]),
        f"policy (exported C through ctypes), {tag[not equilibrates]}": (c_init, subs[tag[not equilibrates]]),
        f"policy (torch rollout), {tag[equilibrates]}": (
            PolicyInitializer(problem, gps_policy, "gps"),
            subs[tag[equilibrates]],
        ),
        f"straight-line, {tag[equilibrates]}": (line, subs[tag[equilibrates]]),
        f"straight-line, {tag[not equilibrates]}": (line, subs[tag[not equilibrates]]),
    }
    inits = {k: v[0] for k, v in variants.items()}
    total = {k: [] for k in inits}
    guess = {k: [] for k in inits}
    its = {k: [] for k in inits}
    fails = {k: 0 for k in inits}
    for init, sub in variants.values():  # warm-up: first calls build caches
        g = init.guess(X0[0])
        solve_ptr(problem, disc, sub, X0[0], g[0], g[1], settings)
    for x0 in X0:
        for _ in range(args.repeats):
            for name, (init, sub) in variants.items():
                t0 = time.perf_counter()
                X, U = init.guess(x0)
                t1 = time.perf_counter()
                r = solve_ptr(problem, disc, sub, x0, X, U, settings)
                t2 = time.perf_counter()
                total[name].append(t2 - t0)
                guess[name].append(t1 - t0)
                its[name].append(r.iterations)
                fails[name] += not r.converged
    date = dt.date.today().isoformat()
    out = args.out or REPO / "docs" / "results" / date / "time-to-solution.md"
    lines = [
        f"# Time to a solution, one state in a warm process ({date})",
        "",
        (
            f"Run `{args.run_dir}` (problem `{problem.file}`), the first {len(X0)} test states, "
            f"{args.repeats} repeats each, initializers interleaved; PTR with the paper's stop at "
            f"(w_nu, w_tr) = ({settings.w_nu:g}, {settings.w_tr:g}). Command: "
            f"`python tools/bench_time_to_solution.py {args.run_dir} --states {args.states} "
            f"--repeats {args.repeats}`."
        ),
        "",
        (
            "| initializer | total median [ms] | total p95 [ms] | guess median [ms] | PTR iterations mean | "
            "not converged |"
        ),
        "|---|---|---|---|---|---|",
    ]
    for name in inits:
        t, g = np.array(total[name]) * 1e3, np.array(guess[name]) * 1e3
        lines.append(
            f"| {name} | {np.median(t):.2f} | {np.percentile(t, 95):.2f} | {np.median(g):.3f} | "
            f"{np.mean(its[name]):.2f} | {fails[name]} of {len(t)} |"
        )
    lines += ["", "Environment:", ""] + [f"- {k}: {v}" for k, v in _environment().items()] + [""]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines))
    print("\n".join(lines))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
