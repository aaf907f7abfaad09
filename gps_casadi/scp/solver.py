"""Clarabel's settings: the one place where they are chosen (the subproblem and the input
projection both take theirs from here)."""

from __future__ import annotations

from typing import Any

import clarabel

SOLVE_SECONDS = 60.0
"""Wall-clock limit of one Clarabel solve (``time_limit``; ``ptr.clarabel.time_limit`` raises it).
A rocket subproblem takes ~7 ms and the largest layout the settings allow (K = 2000) seconds, so
a solve that reaches it is stuck, not slow: it ends with status ``MaxTime``, which PTR reports as
a failed subproblem instead of hanging. The limit is only read between interior-point
iterations, so a solve that finishes within it is bit for bit the solve without it."""


def clarabel_settings(verbose: bool = False, **overrides: Any) -> clarabel.DefaultSettings:
    """Clarabel's defaults with presolve and zero-dropping off, one thread, a wall-clock limit
    (:data:`SOLVE_SECONDS`), and ``overrides``.

    Presolve and zero-dropping are off: the pattern must stay fixed for in-place updates, and
    an entry of A_k that happens to be zero at one reference is structural at the next.
    """
    s = clarabel.DefaultSettings()
    s.verbose = verbose
    s.presolve_enable = False
    s.input_sparse_dropzeros = False
    s.max_threads = 1
    s.time_limit = SOLVE_SECONDS
    for k, v in overrides.items():
        setattr(s, k, v)
    return s


GOOD_STATUS = ("Solved", "AlmostSolved")
"""Clarabel statuses whose answer PTR accepts."""
