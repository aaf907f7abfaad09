"""The ``gps-casadi`` command line.

Exit codes: 0 success; 1 failure of a run (for example no trajectory converged); 2 bad input
(spec, CSV, run directory); 3 code generation or compiler failure; 4 subproblem failure;
130 interrupted. Errors are printed as one message, without a traceback; an exception nothing
anticipated is a bug, reported in one line with exit 1 (``--debug`` shows its traceback).

Every verb lives in its own module with a ``register(subparsers)`` function; :data:`VERBS` is the
one list of them. Global options (``--quiet``, ``--json``, ``--debug``, ``--trust-code``, and the
input limits ``--max-spec-bytes``, ``--max-text-bytes``, ``--max-binary-bytes``, ``--max-states``
of :data:`gps_casadi.util.files.LIMITS`) come before the verb. SIGINT ends any verb with exit 130
within half a second (:class:`InterruptGuard`).
"""

from __future__ import annotations

import argparse
import errno
import os
import signal
import sys
import threading
import traceback
import warnings
from types import FrameType

from ..errors import GpsCasadiError
from ..util.files import LIMITS
from . import build, evaluate, export, rollout, run, solve
from .console import err, print_error, print_warning
from .flags import Parser, count_flag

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
    for name, lim in LIMITS.items():
        p.add_argument(
            lim.flag,
            type=count_flag(1),
            dest=f"limit_{name}",
            metavar="N",
            help=f"at most N {lim.what} (default {lim.default:,}; also {lim.env})",
        )
    sub = p.add_subparsers(dest="verb", required=True)
    for verb in VERBS:
        verb.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    warnings.showwarning = print_warning
    saved = {lim.env: os.environ.get(lim.env) for lim in LIMITS.values()}
    try:
        for name, lim in LIMITS.items():  # through the environment, so pool workers see it too
            if getattr(args, f"limit_{name}", None) is not None:
                os.environ[lim.env] = str(getattr(args, f"limit_{name}"))
        with InterruptGuard() as guard:
            return _run_verb(args, guard)
    finally:  # main() called twice in one process (the tests) must not inherit the first flags
        for env, value in saved.items():
            if value is None:
                os.environ.pop(env, None)
            else:
                os.environ[env] = value


INTERRUPT_GRACE_S = 0.5  # after SIGINT, the orderly way out (exit 130) has this long


class InterruptGuard:
    """SIGINT ends the command within :data:`INTERRUPT_GRACE_S` wherever it is.

    The handler raises KeyboardInterrupt as Python's does; but inside a CasADi call the
    exception raised by a signal handler is swallowed by the wrapper (a rollout ignored SIGINT
    for 10 minutes), so it also starts a timer that, if the process is still running when it
    fires, prints the same line and leaves with exit 130 at once (no cleanup: like SIGKILL, which
    every write already survives: temporary names, atomic renames)."""

    def __init__(self) -> None:
        self.timer: threading.Timer | None = None
        self.previous: object = None

    @property
    def interrupted(self) -> bool:
        """SIGINT arrived (whatever exception a library then made of the KeyboardInterrupt)."""
        return self.timer is not None

    def __enter__(self) -> InterruptGuard:
        if threading.current_thread() is threading.main_thread():
            self.previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.timer is not None and threading.current_thread() is threading.main_thread():
            # interrupted, and the orderly way out has run (its "interrupted" line printed, every
            # finally block done): the interpreter's own teardown (torch, CasADi) took ~1 s more
            # on a loaded machine, so the process leaves now
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(130)
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)  # type: ignore[arg-type]  # what signal() returned

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.timer is None:
            self.timer = threading.Timer(INTERRUPT_GRACE_S, _leave_interrupted)
            self.timer.daemon = True
            self.timer.start()
        raise KeyboardInterrupt


def _leave_interrupted() -> None:
    sys.stderr.write("interrupted\n")
    sys.stderr.flush()
    os._exit(130)


def _run_verb(args: argparse.Namespace, guard: InterruptGuard | None = None) -> int:
    """The verb's exit code; every error one line (see the module docstring)."""
    try:
        return int(args.fn(args) or 0)
    except KeyboardInterrupt:
        err.print("[yellow]interrupted[/]")
        return 130
    except Exception as exc:  # noqa: BLE001 - every exception ends in one line (_report)
        if guard is not None and guard.interrupted:  # CasADi turns a KeyboardInterrupt into a SystemError
            err.print("[yellow]interrupted[/]")
            return 130
        return _report(exc, args.debug)


def _report(exc: Exception, debug: bool) -> int:
    """An exception as one line and its exit code: a typed error's own message and code, an OS
    error (a disk that filled up, a folder removed under a running verb) by its file and reason,
    anything else by the last resort."""
    if isinstance(exc, GpsCasadiError):
        print_error(str(exc))
        return exc.exit_code
    if isinstance(exc, OSError):
        print_error(_os_error_line(exc))
        return 1
    return _unexpected(exc, debug)


def _os_error_line(exc: OSError) -> str:
    """One line for an OS error nothing caught earlier: the file, the reason, and for a full
    disk the words "no space" whatever library raised it."""
    where = exc.filename if exc.filename is not None else "a file"
    reason = exc.strerror or str(exc) or type(exc).__name__
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"{where}: no space left on device ({reason}); free some space and run again"
    return f"{where}: {reason}"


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
