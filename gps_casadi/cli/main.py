"""The ``gps-casadi`` command line.

Exit codes: 0 success; 1 failure of a run (for example no trajectory converged); 2 bad input
(spec, CSV, run directory); 3 code generation or compiler failure; 4 subproblem failure;
130 interrupted. Errors are printed as one message, without a traceback; an exception nothing
anticipated is a bug, reported in one line with exit 1 (``--debug`` shows its traceback).

Every verb lives in its own module with a ``register(subparsers)`` function; :data:`VERBS` is the
one list of them. Global options (``--quiet``, ``--json``, ``--debug``, ``--trust-code``) come
before the verb.
"""

from __future__ import annotations

import argparse
import sys
import traceback
import warnings

from ..errors import GpsCasadiError
from . import build, evaluate, export, rollout, run, solve
from .console import err, print_error, print_warning
from .flags import Parser

VERBS = (build, solve, run, rollout, evaluate, export)


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="gps-casadi", description=(__doc__ or "").splitlines()[0])
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--json", action="store_true", help="machine-readable output where supported")
    p.add_argument("--debug", action="store_true", help="show the traceback of an unexpected error")
    p.add_argument(
        "--trust-code",
        action="store_true",
        dest="trust_code",
        help="allow a run directory's model to run its Python module (it is code, not data)",
    )
    sub = p.add_subparsers(dest="verb", required=True)
    for verb in VERBS:
        verb.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    warnings.showwarning = print_warning
    try:
        return int(args.fn(args) or 0)
    except GpsCasadiError as exc:
        print_error(str(exc))
        return exc.exit_code
    except KeyboardInterrupt:
        err.print("[yellow]interrupted[/]")
        return 130
    except Exception as exc:  # noqa: BLE001 - the last resort: one line, never a traceback by default
        return _unexpected(exc, args.debug)


def _unexpected(exc: BaseException, debug: bool) -> int:
    """An exception no check anticipated: one line naming it (exit 1); the traceback with --debug."""
    if debug:
        traceback.print_exception(exc, file=sys.stderr)
    first = (str(exc).strip().splitlines() or [""])[0][:300]
    print_error(
        f"unexpected {type(exc).__name__}: {first}"
        + ("" if debug else " (a bug in gps-casadi or a case it does not check; --debug shows the traceback)")
    )
    return 1


if __name__ == "__main__":
    sys.exit(main())
