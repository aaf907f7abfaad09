"""Typed errors of gps-casadi.

Every error a user can cause carries where it came from (``file:line``), the key, and what was
expected versus what was found, so the CLI can print one line without a traceback.
"""

from __future__ import annotations

from dataclasses import dataclass


class GpsCasadiError(Exception):
    """Base class: everything the CLI reports without a traceback."""

    exit_code = 1


@dataclass
class SpecIssue:
    """One problem found while validating a spec file."""

    file: str
    line: int | None
    key: str
    message: str

    def __str__(self) -> str:
        where = f"{self.file}:{self.line}" if self.line is not None else self.file
        return f"{where}: {self.key}: {self.message}" if self.key else f"{where}: {self.message}"


class SpecError(GpsCasadiError):
    """A model or problem spec is malformed. Holds every issue found in one validation pass."""

    exit_code = 2

    def __init__(self, issues: list[SpecIssue] | SpecIssue):
        self.issues = issues if isinstance(issues, list) else [issues]
        super().__init__("\n".join(str(i) for i in self.issues))


class CompileError(GpsCasadiError):
    """Code generation or the C compiler failed."""

    exit_code = 3


class SubproblemError(GpsCasadiError):
    """A convex subproblem could not be built or solved (non-finite data, wrong shapes, ...)."""

    exit_code = 4


class InputError(GpsCasadiError):
    """A data file given on the command line (CSV, NPZ, run directory) is malformed."""

    exit_code = 2


class RunError(GpsCasadiError):
    """A run cannot go on with what it computed (for example no training state converged)."""

    exit_code = 1
