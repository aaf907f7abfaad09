"""Are a GPS run's references at the optimum?  Their cost against PTR's optimal stop, per iteration.

For the first ``--count`` training states of a standalone run (``datasets.npz``'s ``train``, the
order the references are stored in) and each checkpoint ``iter_<i>.pt`` asked for, the
reference's cost J(X̂, Û) and its scaled nonlinear defect max_k ‖S_x⁻¹ (x̂_{k+1} − F(x̂_k, û_k))‖∞
are compared with J_opt, the lower of PTR's optimal stop (``ptr.stop: optimal``, the problem's
settings) from straight-line and from the last iteration's reference itself. Printed per
iteration: the gap J(X̂) − J_opt (mean / median / max), the share within ``evaluation.gap_tol``,
and the mean defect. A reference short of the optimum by about the rollouts' gap means the
policy learnt a suboptimal target; a reference at the optimum puts the gap in the fit.

    python tools/reference_optimality.py /tmp/rk/full3 --count 30 --iterations 1,6,10
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from common import recording_console, write_record

from gps_casadi.errors import GpsCasadiError
from gps_casadi.evaluation.run import load_run
from gps_casadi.formats.rundir import RunDir, read_datasets, read_manifest
from gps_casadi.learning.gps import problem_scaling
from gps_casadi.learning.network import torch_load
from gps_casadi.scp.batch import solve_batch
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.scaling import Scaling
from gps_casadi.scp.workspace import problem_discretizer
from gps_casadi.util.parallel import make_executor


def references(run_dir: Path, it: int) -> tuple[np.ndarray, np.ndarray]:
    """(X, U) of the references after GPS iteration ``it`` (1-based; 0: the initial PTR solutions)."""
    if it == 0:
        data = read_datasets(RunDir(run_dir), read_manifest(run_dir), ("train_ptr_X", "train_ptr_U"))
        return data["train_ptr_X"], data["train_ptr_U"]
    obj = torch_load(run_dir / "checkpoints" / f"iter_{it:03d}.pt")
    return obj["X"].numpy(), obj["U"].numpy()


def scaled_defects(problem, X: np.ndarray, U: np.ndarray, sc: Scaling) -> np.ndarray:
    """Per trajectory max_k ‖S_x⁻¹ (x_{k+1} − F(x_k, u_k))‖∞, PTR's optimal-stop measure."""
    disc, _ = problem_discretizer(problem)
    return np.array([sc.defect(x[1:] - disc.step_all(x, u, None)) for x, u in zip(X, U, strict=True)])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--count", type=int, default=30, help="first N training states (default 30)")
    ap.add_argument("--iterations", default="0,6,10", help="GPS iterations (1-based; 0 = initial), default 0,6,10")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--record", help="write docs/results/<today>/<RECORD>.md")
    args = ap.parse_args(argv)
    console = recording_console()
    try:
        problem, _, _ = load_run(args.run_dir)
        data = read_datasets(RunDir(args.run_dir), read_manifest(args.run_dir), ("train",))
        its = [int(s) for s in args.iterations.split(",")]
        refs = {i: references(args.run_dir, i) for i in its}
    except GpsCasadiError as exc:
        print(exc, file=sys.stderr)
        return exc.exit_code
    n = args.count
    X0 = data["train"][:n]
    sc = problem_scaling(problem)
    settings = problem.ptr.with_overrides(stop="optimal")
    ex = make_executor(args.workers)
    try:
        line = interpolation(problem, "straight-line")
        from_line = solve_batch(problem, X0, [line.guess(x) for x in X0], settings, ex)
        Xl, Ul = refs[max(its)]
        from_ref = solve_batch(problem, X0, list(zip(Xl[:n], Ul[:n], strict=True)), settings, ex)
    finally:
        ex.close()
    J_opt = np.where(from_line.converged, from_line.cost, np.inf)
    J_opt = np.minimum(J_opt, np.where(from_ref.converged, from_ref.cost, np.inf))
    console.print(
        f"{args.run_dir}: first {n} training states; optimal stop converged from straight-line "
        f"{from_line.converged.sum()}/{n} ({from_line.iterations.mean():.1f} iterations), from iteration "
        f"{max(its)}'s references {from_ref.converged.sum()}/{n} ({from_ref.iterations.mean():.1f}); "
        f"J_opt the lower; the two differ by {np.abs(from_line.cost - from_ref.cost).max():.2e} at most"
    )
    tol = problem.settings.evaluation.gap_tol
    console.print(
        "| references of | J mean | gap J − J_opt mean / median / max | within gap_tol | scaled defect mean / max |"
    )
    console.print("|---|---|---|---|---|")
    ok = np.isfinite(J_opt)
    for i in its:
        X, U = refs[i]
        J = np.array([problem.cost(x, u, None) for x, u in zip(X[:n], U[:n], strict=True)])
        gap = (J - J_opt)[ok]
        dfc = scaled_defects(problem, X[:n], U[:n], sc)
        console.print(
            f"| {'initial PTR (paper rule)' if i == 0 else f'iteration {i}'} | {J.mean():.5f} | "
            f"{gap.mean():.2e} / {np.median(gap):.2e} / {gap.max():.2e} | {np.mean(gap <= tol):.0%} | "
            f"{dfc.mean():.1e} / {dfc.max():.1e} |"
        )
    if args.record:
        write_record(console, args.record)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
