"""The ``gps-casadi`` command line.

Exit codes: 0 success; 1 failure of a run (for example no trajectory converged); 2 bad input
(spec, CSV, run directory); 3 code generation or compiler failure; 4 subproblem failure;
130 interrupted. Errors are printed as one message, without a traceback.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from rich.console import Console
from rich.text import Text

from .errors import GpsCasadiError

console = Console(stderr=True, highlight=False, soft_wrap=True)
out = Console(highlight=False, soft_wrap=True)


def _cmd_build(args: argparse.Namespace) -> int:
    from .discretize import load_discretizer
    from .spec import load_problem

    problem = load_problem(args.problem)
    t0 = time.perf_counter()
    _, res = load_discretizer(problem.model, problem.t_f, problem.K, problem.substeps)
    info = {"problem": str(args.problem), "model": problem.model.name, "kind": res.kind,
            "cache_dir": str(res.cache_dir) if res.cache_dir else None,
            "library": str(res.library) if res.library else None, "hit": res.hit,
            "key": res.key, "seconds": round(time.perf_counter() - t0, 4)}
    if args.json:
        out.print_json(json.dumps(info))
    else:
        state = "cache hit" if res.hit else ("built" if res.kind == "compiled" else "no compiler: CasADi VM")
        out.print(f"[bold]{problem.model.name}[/] K={problem.K} substeps={problem.substeps}: {state} "
                  f"in {info['seconds']:.3f} s")
        if res.library:
            out.print(f"  cache entry: {res.cache_dir}\n  library:     {res.library}", markup=False)
    return 0


def _cmd_codegen(args: argparse.Namespace) -> int:
    from .codegen import write_standalone
    from .discretize import standalone_function
    from .spec import load_problem

    problem = load_problem(args.problem)
    m = problem.model
    fn = standalone_function(m, problem.t_f, problem.K, problem.substeps)
    files = write_standalone(fn, m.nx, m.nu, Path(args.out))
    out.print(f"wrote {len(files)} files to {args.out}: " + ", ".join(f.name for f in files))
    out.print(f"  build: make -C {args.out}   run: echo '<{m.nx} x values> <{m.nu} u values>' | {args.out}/demo", markup=False)
    out.print(f"  x = [{', '.join(m.state_names)}], u = [{', '.join(m.input_names)}], dt = {problem.t_f / (problem.K - 1):g}", markup=False)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gps-casadi", description=__doc__.splitlines()[0])
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--json", action="store_true", help="machine-readable output where supported")
    sub = p.add_subparsers(dest="verb", required=True)

    b = sub.add_parser("build", help="generate and compile the discretizer; print the cache entry")
    b.add_argument("problem", type=Path)
    b.set_defaults(fn=_cmd_build)

    c = sub.add_parser("codegen", help="write standalone C (sources, header, Makefile, demo)")
    c.add_argument("problem", type=Path)
    c.add_argument("--out", type=Path, required=True)
    c.set_defaults(fn=_cmd_codegen)

    from . import cli_solve

    cli_solve.register(sub)
    from . import cli_evaluate

    cli_evaluate.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except GpsCasadiError as exc:
        console.print(Text("error: ", style="bold red") + Text(str(exc)), highlight=False, soft_wrap=True)
        return exc.exit_code
    except KeyboardInterrupt:
        console.print("[yellow]interrupted[/]")
        return 130


if __name__ == "__main__":
    sys.exit(main())
