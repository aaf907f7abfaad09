"""The ``gps-casadi`` command line.

Exit codes: 0 success; 1 failure of a run (for example no trajectory converged); 2 bad input
(spec, CSV, run directory); 3 code generation or compiler failure; 4 subproblem failure;
130 interrupted. Errors are printed as one message, without a traceback.

Every verb lives in its own module with a ``register(subparsers)`` function; :data:`VERBS` is the
one list of them. Global options (``--quiet``, ``--json``) come before the verb.
"""
from __future__ import annotations

import argparse
import sys

from ..errors import GpsCasadiError
from . import build, export, rollout, run, solve
from .console import err, print_error

VERBS = (build, solve, run, rollout, export)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gps-casadi", description=(__doc__ or "").splitlines()[0])
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--json", action="store_true", help="machine-readable output where supported")
    sub = p.add_subparsers(dest="verb", required=True)
    for verb in VERBS:
        verb.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except GpsCasadiError as exc:
        print_error(str(exc))
        return exc.exit_code
    except KeyboardInterrupt:
        err.print("[yellow]interrupted[/]")
        return 130


if __name__ == "__main__":
    sys.exit(main())
