"""Reading a user's file, and writing results: every decoding and OS error becomes one
``file: message`` line, every read is bounded in size and kind.

All text the package reads from a user's tree goes through :func:`read_text`, so a missing file,
a directory, a FIFO or device (``/dev/zero``), a file larger than its limit, a permission
problem, bytes that are not UTF-8, a NUL byte in the path or a byte-order mark all end the same
way: an :class:`~gps_casadi.errors.InputError` (exit 2). Binary inputs (``.pt``) are read by
:func:`read_bytes` and handed to the library from memory; ``.npz`` members are checked by
:func:`read_npz` from the zip directory and each array's header before one byte of data is
loaded. The limits (:data:`LIMITS`) are raised by an environment variable or the matching global
flag (``gps-casadi --max-text-bytes N ...``).

Output paths are probed before the work (:func:`check_output_file`, :func:`check_output_dir`),
never equal to or inside an input (:func:`check_not_inputs`), and :func:`fallback_path` names
where results go if the final write still fails.
"""

from __future__ import annotations

import os
import stat
import tempfile
import zipfile
from collections.abc import Collection, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from ..errors import InputError


@dataclass(frozen=True)
class Limit:
    """A bound on what one input may hold; ``env`` (and the global flag ``--<flag>``) raises it."""

    env: str
    flag: str
    default: int
    what: str


LIMITS = {
    # the bundled files are <= 11 kB; a 5 MB model took a cache-hit `build` 146 s and 1.5 GB
    "spec": Limit("GPS_CASADI_MAX_SPEC_BYTES", "--max-spec-bytes", 262_144, "bytes in a model, problem or module file"),
    # a state CSV of 10,000 rocket states is 2.8 MB; a 10^6-row one took 24 s and 1.2 GB
    "text": Limit("GPS_CASADI_MAX_TEXT_BYTES", "--max-text-bytes", 64_000_000, "bytes in a CSV or JSON file"),
    # a run's datasets.npz and policies are a few MB; one npz member may not exceed this either
    "binary": Limit("GPS_CASADI_MAX_BINARY_BYTES", "--max-binary-bytes", 1_000_000_000, "bytes in an .npz or .pt file"),
    # 10,000 states took `solve` 356 s and 5.6 GB; a problem's own sets are bounded by the schema
    "states": Limit("GPS_CASADI_MAX_STATES", "--max-states", 10_000, "states in a state CSV"),
}

TEXT_SUFFIXES = (".csv", ".json", ".jsonl", ".txt")


def limit(name: str) -> int:
    """The bound ``name`` of :data:`LIMITS`: its environment variable when set, else the default."""
    lim = LIMITS[name]
    raw = os.environ.get(lim.env)
    if raw is None or not raw.strip():
        return lim.default
    try:
        value = int(float(raw))
    except ValueError:
        value = 0
    if value < 1:
        raise InputError(f"{lim.env}={raw!r}: must be a positive integer ({lim.what})")
    return value


def over_limit(name: str, got: int) -> str:
    """The words of a refused size: what the limit is and how to raise it."""
    lim = LIMITS[name]
    return f"{got:,} {lim.what} exceed the limit of {limit(name):,} (raise it with {lim.flag} or {lim.env})"


class ReadError(InputError):
    """A file that cannot be read or decoded: ``file: reason`` (``reason`` kept for callers that
    name the file differently)."""

    def __init__(self, path: str | Path, reason: str):
        self.reason = reason
        shown = str(path).replace("\0", "\\0")  # a NUL byte would end the line on a terminal
        super().__init__(f"{shown}: {reason}")


_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def _kind_of(mode: int) -> str:
    return next((word for test, word in _KINDS if test(mode)), "not a regular file")


def open_regular(path: str | Path, kind: str = "binary") -> BinaryIO:
    """``path`` opened for reading if it is a regular file within the ``kind`` limit.

    Opened non-blocking and checked with ``fstat`` on the open descriptor (no race between the
    check and the read): a FIFO without a writer, a device such as ``/dev/zero`` or a directory is
    refused at once instead of blocking or reading forever."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOCTTY", 0))
    except (OSError, ValueError) as exc:  # ValueError: a NUL byte in the path
        raise ReadError(path, f"cannot read file: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ReadError(path, f"cannot read file: is {_kind_of(st.st_mode)}, not a regular file")
        if st.st_size > limit(kind):
            raise ReadError(path, over_limit(kind, st.st_size))
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_bytes(path: str | Path, kind: str = "binary") -> bytes:
    """The bytes of a regular file of at most ``limit(kind)`` bytes (a file that grows while it is
    read is cut at the limit and refused)."""
    cap = limit(kind)
    with open_regular(path, kind) as fh:
        try:
            data = fh.read(cap + 1)
        except OSError as exc:
            raise ReadError(path, f"cannot read file: {exc.strerror or exc}") from None
    if len(data) > cap:
        raise ReadError(path, over_limit(kind, len(data)))
    return data


def text_kind(path: str | Path) -> str:
    """The limit a text file is read under: ``text`` for data (CSV, JSON), ``spec`` for the rest."""
    return "text" if Path(path).suffix.lower() in TEXT_SUFFIXES else "spec"


def read_text(path: str | Path, kind: str | None = None) -> str:
    """The UTF-8 text of ``path`` (a leading byte-order mark dropped), a regular file within the
    limit of ``kind`` (default :func:`text_kind`)."""
    data = read_bytes(path, kind or text_kind(path))
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ReadError(path, f"not UTF-8 text (byte {exc.start}: {data[exc.start : exc.start + 1]!r})") from None
    return text.removeprefix("\ufeff")


def read_npz(
    path: str | Path, known: Collection[str], what: str = ".npz file", numeric: Collection[str] = ()
) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` whose members are all in ``known``, checked before loading.

    From the zip directory: every member is ``<name>.npy`` with a known name and an uncompressed
    size within the binary limit; from each member's ``.npy`` header: no object dtype (no
    pickles), a real number dtype (bool, integer, float) for the names in ``numeric``, and a
    shape whose bytes fit the member (so a header claiming 10^12 elements allocates nothing).
    Only then is any array read."""
    cap = limit("binary")
    with open_regular(path, "binary") as fh:
        try:
            zf = zipfile.ZipFile(fh)
        except (zipfile.BadZipFile, OSError, ValueError) as exc:
            raise InputError(f"{path}: not a readable {what} ({type(exc).__name__}: {exc})") from None
        with zf:
            infos = zf.infolist()
            names = [i.filename.removesuffix(".npy") for i in infos]
            unknown = [i.filename for i in infos if not i.filename.endswith(".npy") or i.filename[:-4] not in known]
            if unknown:
                raise InputError(
                    f"{path}: unexpected member(s) {', '.join(unknown[:5])} in a {what}; "
                    f"its arrays are {', '.join(sorted(known))}"
                )
            if len(set(names)) != len(names):
                raise InputError(f"{path}: duplicate members in a {what}")
            total = sum(i.file_size for i in infos)
            if total > cap:
                raise InputError(f"{path}: its members hold {over_limit('binary', total)}")
            return {
                name: _read_member(path, zf, info, name, name in numeric)
                for name, info in zip(names, infos, strict=True)
            }


def _read_member(path: str | Path, zf: zipfile.ZipFile, info: zipfile.ZipInfo, name: str, numeric: bool) -> np.ndarray:
    """One ``.npy`` member, its header checked against the member's size before the data is read."""
    fmt = np.lib.format
    try:
        with zf.open(info) as member:
            version = fmt.read_magic(member)
            if version not in ((1, 0), (2, 0)):
                raise InputError(f"{path}: array {name!r} has .npy format version {version}; expected 1.0 or 2.0")
            header = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
            shape, fortran, dtype = header(member)
            if dtype.hasobject:
                raise InputError(f"{path}: array {name!r} holds Python objects (pickles are not read)")
            if numeric and dtype.kind not in "biuf":
                raise InputError(f"{path}: array {name!r} must hold real numbers, got dtype {dtype}")
            need = int(np.prod(shape, dtype=object)) * dtype.itemsize
            if need > info.file_size:
                raise InputError(
                    f"{path}: array {name!r} claims shape {shape} ({need:,} bytes) in a member of {info.file_size:,}"
                )
            count = int(np.prod(shape, dtype=object))
            data = member.read(need)
    except InputError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, NotImplementedError) as exc:
        raise InputError(f"{path}: array {name!r} cannot be read ({type(exc).__name__}: {exc})") from None
    if len(data) != need:
        raise InputError(f"{path}: array {name!r} is truncated ({len(data):,} of {need:,} bytes)")
    arr = np.frombuffer(data, dtype=dtype, count=count).copy() if count else np.zeros(0, dtype=dtype)
    return arr.reshape(shape[::-1]).transpose() if fortran else arr.reshape(shape)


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


def _real(path: str | Path) -> Path:
    """The path with every symlink resolved (the file a write would really replace)."""
    return Path(os.path.realpath(Path(path).absolute()))


def check_not_inputs(outputs: Iterable[str | Path], inputs: Iterable[str | Path], flag: str = "--out") -> None:
    """Refuse an output that is an input or lies inside an input folder (a run directory): a
    command never replaces what it reads. Paths are
    compared after resolving symlinks, so a link to an input is that input."""
    ins = [(Path(i), _real(i)) for i in inputs]
    for out in outputs:
        o = _real(out)
        for given, real in ins:
            if o == real:
                raise InputError(f"{flag} {out}: is the input {given}; write the results to another file")
            if real in o.parents:
                raise InputError(f"{flag} {out}: lies inside the input {given}; write the results elsewhere")


def fallback_path(path: str | Path) -> Path:
    """Where results go when writing ``path`` failed after the work: a fresh name in the
    temporary folder with the same suffix (never overwriting anything)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f"gps-casadi-{path.stem}-", suffix=path.suffix)
    os.close(fd)
    return Path(tmp)
