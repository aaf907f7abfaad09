"""Reading a user's file: every decoding and OS error becomes one ``file: message`` line.

All text the package reads from a user's tree goes through :func:`read_text`, so a missing file,
a directory, a permission problem, bytes that are not UTF-8, a NUL byte in the path or a
byte-order mark all end the same way: an :class:`~gps_casadi.errors.InputError` (exit 2).
"""
from __future__ import annotations

from pathlib import Path

from ..errors import InputError


def read_text(path: str | Path) -> str:
    """The UTF-8 text of ``path`` (a leading byte-order mark dropped)."""
    try:
        data = Path(path).read_bytes()
    except (OSError, ValueError) as exc:  # ValueError: a NUL byte in the path
        reason = getattr(exc, "strerror", None) or str(exc)
        raise InputError(f"{path}: cannot read file: {reason}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text (byte {exc.start}: {data[exc.start:exc.start + 1]!r})") from None
    return text.removeprefix("\ufeff")
