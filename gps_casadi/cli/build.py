"""``gps-casadi build`` (compile the discretizer into the cache) and ``codegen`` (standalone C)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from ..dynamics.discretize import standalone_function
from ..dynamics.standalone import write_standalone
from ..errors import InputError
from ..scp.workspace import problem_discretizer
from ..spec.problem import load_problem
from ..util.files import check_output_dir
from .console import out


def _cmd_build(args: argparse.Namespace) -> int:
    problem = load_problem(args.problem)
    t0 = time.perf_counter()
    # `build` exists to produce the compiled library: without a compiler it fails (exit 3)
    # rather than report success on the VM; the other verbs fall back to the VM with a warning
    _, res = problem_discretizer(problem, allow_vm=False)
    info = {
        "problem": str(args.problem),
        "model": problem.model.name,
        "kind": res.kind,
        "cache_dir": str(res.cache_dir) if res.cache_dir else None,
        "library": str(res.library) if res.library else None,
        "hit": res.hit,
        "key": res.key,
        "seconds": round(time.perf_counter() - t0, 4),
    }
    if args.json:
        out.print_json(json.dumps(info))
    else:
        state = "cache hit" if res.hit else ("built" if res.kind == "compiled" else "no compiler: CasADi VM")
        out.print(
            f"[bold]{problem.model.name}[/] K={problem.K} substeps={problem.substeps}: {state} "
            f"in {info['seconds']:.3f} s"
        )
        if res.library:
            out.print(f"  cache entry: {res.cache_dir}\n  library:     {res.library}", markup=False)
    return 0


def _cmd_codegen(args: argparse.Namespace) -> int:
    check_output_dir(args.out)
    problem = load_problem(args.problem)
    m = problem.model
    if problem.free_t_f is not None:
        # the standalone kernel has a fixed Δt; the dilated one (with ∂F/∂t_f) is not exported yet
        raise InputError(
            f"{problem.file}: codegen writes the fixed-Δt kernel; this problem's final time is free "
            "(horizon.t_f {min, max, guess}); give horizon.t_f a number to export it"
        )
    fn = standalone_function(m, problem.t_f, problem.K, problem.substeps)
    files = write_standalone(fn, m.nx, m.nu, Path(args.out))
    out.print(f"wrote {len(files)} files to {args.out}: " + ", ".join(f.name for f in files))
    out.print(
        f"  build: make -C {args.out}   run: echo '<{m.nx} x values> <{m.nu} u values>' | {args.out}/demo", markup=False
    )
    out.print(
        f"  x = [{', '.join(m.state_names)}], u = [{', '.join(m.input_names)}], dt = {problem.t_f / (problem.K - 1):g}",
        markup=False,
    )
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    b = sub.add_parser("build", help="generate and compile the discretizer; print the cache entry")
    b.add_argument("problem", type=Path)
    b.set_defaults(fn=_cmd_build)
    c = sub.add_parser("codegen", help="write standalone C (sources, header, Makefile, demo)")
    c.add_argument("problem", type=Path)
    c.add_argument("--out", type=Path, required=True)
    c.set_defaults(fn=_cmd_codegen)
