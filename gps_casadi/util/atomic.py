"""Atomic file writes: write to a temporary name in the same folder, then rename into place,
so a killed process leaves either the old file or the new one, never half of one."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np


def atomic_write(path: str | Path, write: Callable[[str], None], suffix: str = "") -> Path:
    """Call ``write(tmp_name)``, then rename the temporary file to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}-", suffix=suffix)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def atomic_npz(path: str | Path, **arrays: np.ndarray) -> Path:
    """``numpy.savez`` written atomically (the temporary name keeps the .npz suffix)."""

    def write(tmp: str) -> None:
        np.savez(tmp, **arrays)  # type: ignore[arg-type]  # numpy's stub types **kwds as bool

    return atomic_write(path, write, suffix=".npz")


def atomic_text(path: str | Path, text: str) -> Path:
    """A text file written atomically (UTF-8)."""

    def write(tmp: str) -> None:
        Path(tmp).write_text(text, encoding="utf-8")

    return atomic_write(path, write)
