"""Time per InputProjection call, closed form against the general path, and per one-state rollout.

    python tools/bench_projection.py [RUN_DIR | --problem FILE] [--repeat R] [--record NAME]

Without RUN_DIR, ``--problem`` (default tests/data/rocket_tiny.yaml; e.g. tests/data/rover_tiny.yaml
for the rover's boxes) is trained into a temporary directory first. The projection is timed on
the raw outputs among 300 draws v ~ N(0, 3² I) (+ 2 e_z on the rocket, the thrust's nominal
direction) that violate the input constraints at node 0 (feasible ones are returned by the
residual test alone), one call per point, as the rollout makes them: the deployed path (the
closed form where ``InputProjection.closed_form``, else the general one) and the general path
(Clarabel and the KKT polish, ``closed_form=False``) on the same points, with the largest
difference between the two outside the polar cone of a cone (where they differ by design). The rollout is ``PolicyInitializer.guess`` on the run's first test
state. Writes docs/results/<date>/<NAME>.md (default ``projection-benchmark`` for the rocket,
``projection-benchmark-<model>`` otherwise) with the command, the commit and the environment.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from common import TINY, recording_console, tiny_run, write_record

from gps_casadi.formats.rundir import load_run_problem
from gps_casadi.learning.deploy import PolicyInitializer
from gps_casadi.learning.projection import FEASIBLE_TOL, InputProjection

ROCKET = "rocket6dof"


def _best_of(fn, repeat: int) -> float:
    """The fastest of ``repeat`` timings of fn() (the machine is shared: the minimum is the cost)."""
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def raw_outputs(proj: InputProjection, rocket: bool, n: int = 300, seed: int = 5) -> np.ndarray:
    """The infeasible ones (at node 0) among n draws of N(0, 3² I), shifted by 2 e_z on the rocket."""
    V = np.random.default_rng(seed).normal(0.0, 3.0, (n, proj.nu))
    if rocket:
        V += [0.0, 0.0, 2.0]
    return V[proj.residual(0, V) > FEASIBLE_TOL]


def _in_polar_cone(proj: InputProjection, V: np.ndarray) -> np.ndarray:
    """Rows of V whose part on the cone's inputs lies in its polar cone, τ‖w‖ ≤ −t (none without a
    closed-form cone): there the closed form and the general path differ by design (docs/export-c.md)."""
    form = proj.forms[0] if proj.closed_form else None
    if form is None or form.axis is None:
        return np.zeros(len(V), dtype=bool)
    VS = V[:, list(form.support)]
    t = VS @ np.asarray(form.axis)
    return form.tan * np.linalg.norm(VS - np.outer(t, form.axis), axis=1) <= -t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", nargs="?")
    ap.add_argument("--problem", type=Path, default=TINY, help="trained first when no RUN_DIR is given")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--record", help="name of the result file (default projection-benchmark[-<model>])")
    a = ap.parse_args()
    console = recording_console()
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(a.run_dir) if a.run_dir else tiny_run(Path(tmp), problem=a.problem)
        problem = load_run_problem(run)
        model = problem.model.name
        proj = InputProjection(problem.model, problem.K)
        general = InputProjection(problem.model, problem.K, closed_form=False)
        V = raw_outputs(proj, model == ROCKET)
        t_proj = _best_of(lambda: [proj(0, v[None]) for v in V], a.repeat) / len(V)
        t_gen = _best_of(lambda: [general(0, v[None]) for v in V], a.repeat) / len(V)
        regular = V[~_in_polar_cone(proj, V)]
        diff = max(float(np.abs(proj(0, v[None]) - general(0, v[None])).max()) for v in regular)
        init = PolicyInitializer.from_run(problem, run)
        x0 = problem.sets["test"].states[0]
        init.guess(x0)  # warm-up (torch, the compiled map)
        t_roll = _best_of(lambda: init.guess(x0), a.repeat)
    path = "closed form" if proj.closed_form else "general"
    console.print(f"model {model}, input-only rows ({', '.join(proj.names)}); deployed path: {path}")
    console.print(f"projection: {t_proj * 1e6:.1f} us per call ({len(V)} infeasible raw outputs, {path})")
    console.print(f"general:    {t_gen * 1e6:.1f} us per call (Clarabel and polish, the same points)")
    console.print(
        f"ratio:      {t_gen / t_proj:.1f}x; max |deployed - general| {diff:.1e} ({len(regular)} points outside the "
        "polar cone of a cone, where the two paths differ by design)"
    )
    console.print(f"rollout:    {t_roll * 1e3:.2f} ms per one-state rollout (K = {problem.K})")
    source = f"run directory `{a.run_dir}`" if a.run_dir else f"a fresh `run` of `{a.problem}`"
    name = a.record or ("projection-benchmark" if model == ROCKET else f"projection-benchmark-{model}")
    write_record(console, name, note=f"Policy from {source}; best of {a.repeat} passes.")


if __name__ == "__main__":
    main()
