"""Reading a user's file, and writing results: every decoding and OS error becomes one
``file: message`` line.

All text the package reads from a user's tree goes through :func:`read_text`, so a missing file,
a directory, a permission problem, bytes that are not UTF-8, a NUL byte in the path or a
byte-order mark all end the same way: an :class:`~gps_casadi.errors.InputError` (exit 2).
Output paths are probed before the work (:func:`check_output_file`, :func:`check_output_dir`),
and :func:`fallback_path` names where results go if the final write still fails.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from ..errors import InputError


class ReadError(InputError):
    """A file that cannot be read or decoded: ``file: reason`` (``reason`` kept for callers that
    name the file differently)."""

    def __init__(self, path: str | Path, reason: str):
        self.reason = reason
        shown = str(path).replace("\0", "\\0")  # a NUL byte would end the line on a terminal
        super().__init__(f"{shown}: {reason}")


def read_text(path: str | Path) -> str:
    """The UTF-8 text of ``path`` (a leading byte-order mark dropped)."""
    try:
        data = Path(path).read_bytes()
    except (OSError, ValueError) as exc:  # ValueError: a NUL byte in the path
        raise ReadError(path, f"cannot read file: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ReadError(path, f"not UTF-8 text (byte {exc.start}: {data[exc.start : exc.start + 1]!r})") from None
    return text.removeprefix("\ufeff")


def _nearest_existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists (what a write would have to create in)."""
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _probe_folder(folder: Path, flag: str, target: Path) -> None:
    """A temporary file can be created (and removed) in ``folder``: the one test of writability
    that also holds for root, read-only mounts and full quotas' metadata."""
    if not folder.is_dir():
        raise InputError(f"{flag} {target}: {folder} is not a directory")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".gps-casadi-probe-", dir=folder)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise InputError(f"{flag} {target}: cannot write in {folder}: {exc.strerror or exc}") from None


def check_output_file(path: str | Path, flag: str = "--out") -> Path:
    """Refuse, before any work, an output file that could not be written: a directory, a path
    with a NUL byte, a folder without write permission (exit 2 from the CLI)."""
    if "\0" in str(path):
        raise InputError(f"{flag}: the path contains a NUL byte")
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{flag} {path}: is a directory; expected a file name")
    _probe_folder(_nearest_existing(path.parent), flag, path)
    return path


def check_output_dir(path: str | Path, flag: str = "--out") -> Path:
    """Refuse, before any work, an output folder that could not be created or written."""
    if "\0" in str(path):
        raise InputError(f"{flag}: the path contains a NUL byte")
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{flag} {path}: exists and is not a directory")
    _probe_folder(_nearest_existing(path), flag, path)
    return path


def fallback_path(path: str | Path) -> Path:
    """Where results go when writing ``path`` failed after the work: a fresh name in the
    temporary folder with the same suffix (never overwriting anything)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f"gps-casadi-{path.stem}-", suffix=path.suffix)
    os.close(fd)
    return Path(tmp)
