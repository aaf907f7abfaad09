"""The files a problem is read from, as contents: the problem YAML, its model, a Python model
module, state-set CSVs.

A problem is loaded from a :class:`Sources`, never from paths scattered through the loader. On
disk (:meth:`Sources.from_disk`) files are read on first use and kept; afterwards the same object
holds every file the problem needed, so it can be pickled to a worker on another machine or
copied into a run directory (:meth:`Sources.frozen`), and loading it again gives the same problem
bit for bit, whatever the working directory and whatever happened to the user's files since.

Keys are POSIX paths relative to the problem file's folder (``rocket_quick.yaml``, the
``rocket.yaml`` it extends, ``../models/rocket6dof.yaml``): a reference inside a file is joined
to that file's key (:meth:`Sources.join`), so every file of an ``extends:`` chain is here too;
each file also carries the name used in messages (the path as the user gave it, or the copy in
a run directory).
"""

from __future__ import annotations

import hashlib
import os
import posixpath
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import SpecError, SpecIssue
from ..util.files import ReadError, read_text


@dataclass(frozen=True)
class SourceFile:
    """One file's text and the name it goes by in messages."""

    name: str
    text: str

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()


@dataclass
class Sources:
    """Files by key; ``base`` (a folder) lets missing keys be read from disk on first use."""

    root: str  # the problem file's key
    files: dict[str, SourceFile] = field(default_factory=dict)
    base: Path | None = None  # None: contents only (a worker, a run directory)

    @classmethod
    def from_disk(cls, path: str | Path) -> Sources:
        """Sources rooted at the problem file ``path`` (read lazily, relative to its folder)."""
        path = Path(path)
        src = cls(path.name, {}, path.parent)
        src._names[path.name] = str(path)
        return src

    def __post_init__(self) -> None:
        self._names: dict[str, str] = {}

    @staticmethod
    def join(from_key: str, ref: str) -> str:
        """The key of ``ref`` as written in the file ``from_key`` (relative to its folder)."""
        return posixpath.normpath(posixpath.join(posixpath.dirname(from_key), str(ref).replace("\\", "/")))

    def display_name(self, key: str) -> str:
        """How the file ``key`` is named in messages."""
        if key in self.files:
            return self.files[key].name
        if key in self._names:
            return self._names[key]
        return os.path.normpath(str(self.base / key)) if self.base is not None else key

    def exists(self, key: str) -> bool:
        if key in self.files:
            return True
        try:  # is_file raises ValueError on a NUL byte in the path: such a file does not exist
            return self.base is not None and (self.base / key).is_file()
        except (OSError, ValueError):
            return False

    def read(self, key: str) -> SourceFile:
        """The file ``key``; a file that cannot be read or decoded is a SpecError naming it."""
        if key in self.files:
            return self.files[key]
        name = self.display_name(key)
        if self.base is None:
            raise SpecError(SpecIssue(name, None, "", "not among the files this problem was loaded with"))
        try:
            text = read_text(self.base / key)  # the one reader: OS and decoding errors, a BOM
        except ReadError as exc:  # named as the user knows the file, not by the joined path
            raise SpecError(SpecIssue(name, None, "", exc.reason)) from None
        self.files[key] = SourceFile(name, text)
        return self.files[key]

    def frozen(self) -> Sources:
        """The files read so far, without the disk behind them (what a worker or a run keeps)."""
        return Sources(self.root, dict(self.files), None)

    def digest(self) -> str:
        """sha256 over every (key, text): equal digests load equal problems."""
        h = hashlib.sha256()
        for key in sorted(self.files):
            h.update(key.encode() + b"\0" + self.files[key].text.encode() + b"\0")
        return h.hexdigest()
