"""Do GPS's references meet the dynamics?  Every checkpoint's references through PTR's RK4 map.

For each ``checkpoints/iter_NNN.pt`` of a run (and the training states' PTR solutions in
datasets.npz, the first references of ``gps.start: solutions``) prints, over the trajectories,
the median and the largest of max_k ‖S_x⁻¹ (x_{k+1} − F(x_k, u_k))‖∞, the nonlinear defect in
PTR's scaled units (``ptr.scaling``; raw with ``none``), and the mean cost J. A reference with a
defect well above ``ptr.optimal.defect_tol`` is a trajectory the vehicle cannot fly: its
samples' labels, and the policy fitted to them, inherit the error (decision record 0041).

    python tools/reference_defects.py runs/quick [--every 4] [--record NAME]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from common import recording_console, write_record

from gps_casadi.errors import GpsCasadiError
from gps_casadi.formats.rundir import RunDir, load_run_problem, read_datasets, read_manifest
from gps_casadi.learning.network import torch_load
from gps_casadi.scp.workspace import compile_problem


def defects(ctx, X: np.ndarray, U: np.ndarray, T: np.ndarray | None) -> np.ndarray:
    """max_k ‖S_x⁻¹ (x_{k+1} − F(x_k, u_k))‖∞ of each trajectory (N,)."""
    out = []
    for i in range(len(X)):
        t_f = None if T is None else float(T[i])
        d = ctx.disc.discretize(X[i], U[i], t_f)
        out.append(ctx.sub.scaling.defect(X[i, 1:] - d.x_next))
    return np.array(out)


def report(console, run_dir: Path, every: int) -> None:
    """Print one run's table: the PTR solutions, then every checkpoint's references."""
    run = RunDir(run_dir)
    p = load_run_problem(run.root)
    ctx = compile_problem(p, p.ptr)
    sel = slice(None, None, every)
    rows = []
    data = read_datasets(run, read_manifest(run.root), ("train_ptr_X", "train_ptr_U", "train_ptr_T"))
    if "train_ptr_X" in data:
        T = data["train_ptr_T"][sel] if p.free_t_f is not None and "train_ptr_T" in data else None
        rows.append(("PTR solutions", data["train_ptr_X"][sel], data["train_ptr_U"][sel], T))
    for path in run.checkpoint_files():
        obj = torch_load(path)
        T = obj["T"].numpy()[sel] if "T" in obj else None
        rows.append((path.name, obj["X"].numpy()[sel], obj["U"].numpy()[sel], T))
    console.print(
        f"{run_dir}: references' scaled defects (defect_tol {p.ptr.optimal.defect_tol:g}; {Path(p.file).name})"
    )
    for name, X, U, T in rows:
        d = defects(ctx, X, U, T)
        J = np.mean([p.cost(X[i], U[i], None if T is None else float(T[i])) for i in range(len(X))])
        console.print(
            f"  {name:>14}: median {np.median(d):.2e}  max {d.max():.2e}  mean J {J:.6g}  ({len(X)} trajectories)"
        )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dirs", type=Path, nargs="+", help="run directories, printed one after the other")
    ap.add_argument("--every", type=int, default=1, help="every n-th trajectory (default all)")
    ap.add_argument("--record", help="also write docs/results/<today>/NAME.md")
    ap.add_argument("--note", default="", help="a line for the record (what the runs were)")
    args = ap.parse_args(argv)
    console = recording_console()
    for run_dir in args.run_dirs:
        try:
            report(console, run_dir, args.every)
        except GpsCasadiError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    if args.record:
        write_record(console, args.record, args.note)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
