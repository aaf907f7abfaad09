"""Where does the deployed policy's input projection cut the raw network's inputs, and what does it cost?

solve_ivp rollouts of a run's GPS policy from its first ``--count`` test states, the raw network
and the deployed one (network + input projection), as ``evaluate`` makes them
(gps_casadi.evaluation.run.ivp_rollouts). Printed: for the raw network each violation entry's
share of nodes violated and its mean / max value (the model's normalized c_k), by node third;
for both the mean final errors per fixed final component, signed (a bias shows as a mean far
from zero) and in absolute value, and the rollouts that miss the final conditions
(``evaluation.final_tol``, gps_casadi.evaluation.metrics.meets_final) by component.

    python tools/projection_gap.py /tmp/rk/full3 --count 30
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from common import recording_console, write_record

from gps_casadi.errors import GpsCasadiError
from gps_casadi.evaluation import metrics as M
from gps_casadi.evaluation.run import ivp_rollouts, load_run
from gps_casadi.util.parallel import make_executor


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--count", type=int, default=30)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--record", help="write docs/results/<today>/<RECORD>.md")
    args = ap.parse_args(argv)
    console = recording_console()
    try:
        problem, sets, policies = load_run(args.run_dir)
    except GpsCasadiError as exc:
        print(exc, file=sys.stderr)
        return exc.exit_code
    X0 = sets["test"][: args.count]
    ex = make_executor(args.workers)
    try:
        roll = {
            v: ivp_rollouts(problem, policies["gps"], X0, proj, ex)
            for v, proj in (("network", False), ("deployed", True))
        }
    finally:
        ex.close()
    names, H = M.violation_history(problem, roll["network"][0], roll["network"][1])
    K = problem.K
    thirds = [(0, K // 3), (K // 3, 2 * K // 3), (2 * K // 3, K)]
    console.print(
        f"{args.run_dir}: raw network, {len(X0)} test states, violation entries (share of nodes > 1e-9; mean / max of those)"
    )
    for j, name in enumerate(names):
        parts = []
        for a, b in thirds:
            h = H[:, a:b, j]
            h = h[np.isfinite(h)]
            v = h[h > 1e-9]
            parts.append(
                f"nodes {a}-{b - 1}: {v.size / max(h.size, 1):.0%}"
                + (f" {v.mean():.3f} / {v.max():.3f}" if v.size else "")
            )
        console.print(f"  {name}: " + "; ".join(parts))
    xf = problem.final_state_target()
    fixed = np.flatnonzero(~np.isnan(xf))
    cols = [problem.model.state_names[i] for i in fixed]
    console.print("final error x(t_f) − x_f per fixed component, mean signed / mean |.|:")
    console.print("| policy | " + " | ".join(cols) + " |")
    console.print("|---|" + "---|" * len(cols))
    for v, (X, _U, _) in roll.items():
        e = X[:, -1, fixed] - xf[fixed]
        console.print(
            f"| {v} | "
            + " | ".join(f"{m:+.4f} / {a:.4f}" for m, a in zip(e.mean(0), np.abs(e).mean(0), strict=True))
            + " |"
        )
    tol = M.final_tolerances(problem, M.state_scales(problem), problem.settings.evaluation.final_tol)
    for v, (X, _U, _) in roll.items():  # the evaluation's misses (metrics.final_misses), by component
        names, over = M.final_misses(problem, X, tol)
        per = {c: int(n) for c, n in zip(names, over.sum(axis=0), strict=True) if n}
        console.print(f"{v}: {int(over.any(axis=1).sum())} of {len(X0)} miss the final conditions; by component {per}")
    T = {v: np.linalg.norm(U[:, :, :3], axis=-1) for v, (_, U, _) in roll.items()}
    console.print(
        f"mean thrust magnitude: network {T['network'].mean():.4f}, deployed {T['deployed'].mean():.4f}; "
        f"per node third, deployed − network: "
        + ", ".join(f"{(T['deployed'][:, a:b] - T['network'][:, a:b]).mean():+.4f}" for a, b in thirds)
    )
    if args.record:
        write_record(console, args.record)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
