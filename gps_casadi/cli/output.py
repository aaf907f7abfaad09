"""Results written at the end of a verb: probed before the work, saved to a fall-back path if
the final write still fails (a disk filled up, a folder removed while solving), so the work is
never lost and the summary is still printed."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ..util.files import fallback_path
from .console import warn_line


def write_with_fallback(path: Path, write: Callable[[Path], object]) -> tuple[Path, bool]:
    """``write(path)``; on an OS error ``write(fallback)`` with a warning. Returns the path
    written and whether it is the requested one."""
    try:
        write(path)
        return path, True
    except OSError as exc:
        alt = fallback_path(path)
        write(alt)
        warn_line(f"cannot write {path} ({exc.strerror or exc}); the results were written to {alt} instead")
        return alt, False
