"""Time per InputProjection call and per one-state rollout (PolicyInitializer.guess, K=31).

    python tools/bench_projection.py [RUN_DIR] [--repeat R]

Without RUN_DIR the tiny problem tests/data/rocket_tiny.yaml is trained into a temporary
directory first. The projection is timed on 300 raw outputs v ~ N(0, 3²) + 2 e_z that violate
the rocket's input constraints (feasible ones are returned by the residual test alone), one call
per point, as the rollout makes them; the rollout on the run's test states.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tiny import tiny_run  # noqa: E402

from gps_casadi.formats.rundir import load_run_problem  # noqa: E402
from gps_casadi.learning.deploy import PolicyInitializer  # noqa: E402
from gps_casadi.learning.projection import InputProjection  # noqa: E402


def _best_of(fn, repeat: int) -> float:
    """The fastest of ``repeat`` timings of fn() (the machine is shared: the minimum is the cost)."""
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir", nargs="?")
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(a.run_dir) if a.run_dir else tiny_run(Path(tmp))
        problem = load_run_problem(run)
        proj = InputProjection(problem.model, problem.K)
        rng = np.random.default_rng(5)
        V = rng.normal(0.0, 3.0, (300, 3)) + [0.0, 0.0, 2.0]
        V = V[proj.residual(0, V) > 1e-9]
        t_proj = _best_of(lambda: [proj(0, v[None]) for v in V], a.repeat) / len(V)
        init = PolicyInitializer.from_run(problem, run)
        x0 = problem.sets["test"].states[0]
        init.guess(x0)  # warm-up (torch, the compiled map)
        t_roll = _best_of(lambda: init.guess(x0), a.repeat)
        print(f"projection: {t_proj * 1e6:.1f} us per call ({len(V)} infeasible raw outputs)")
        print(f"rollout:    {t_roll * 1e3:.2f} ms per one-state rollout (K = {problem.K})")


if __name__ == "__main__":
    main()
