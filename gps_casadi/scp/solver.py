"""Clarabel's settings: the one place where they are chosen (the subproblem and the input
projection both take theirs from here)."""

from __future__ import annotations

from typing import Any

import clarabel


def clarabel_settings(verbose: bool = False, **overrides: Any) -> clarabel.DefaultSettings:
    """Clarabel's defaults with presolve and zero-dropping off, one thread, and ``overrides``.

    Presolve and zero-dropping are off: the pattern must stay fixed for in-place updates, and
    an entry of A_k that happens to be zero at one reference is structural at the next.
    """
    s = clarabel.DefaultSettings()
    s.verbose = verbose
    s.presolve_enable = False
    s.input_sparse_dropzeros = False
    s.max_threads = 1
    for k, v in overrides.items():
        setattr(s, k, v)
    return s


GOOD_STATUS = ("Solved", "AlmostSolved")
"""Clarabel statuses whose answer PTR accepts."""
