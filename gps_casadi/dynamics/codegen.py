"""C code generation, compilation and a content-hash cache for CasADi functions.

``compile_functions`` runs the stages symbolic → C → compile → load. The cache key hashes the
serialized CasADi functions, the compiler (path and ``--version``), the flags and the versions of
casadi and gps-casadi; the hash names both the cache folder and the library, so a rebuilt library
never collides with one already loaded. A build goes to a temporary folder that is renamed into
place only when it is complete, so a killed build leaves nothing half-made. Without a C compiler
the caller gets a warning and CasADi's virtual machine (or, with ``allow_vm=False``, an error).

An entry is checked before ``dlopen``: ``meta.json`` records the library's size and sha256, and a
library that does not match (truncated by a full disk, overwritten, any garbage) is never loaded
(a truncated one would kill the process with SIGBUS); the entry is removed and rebuilt, with a
warning. A cache directory that cannot be written falls back to a temporary one, with a warning
naming ``GPS_CASADI_CACHE``.
"""

from __future__ import annotations

import atexit
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from .. import __version__
from ..errors import CompileError, InputError
from ..util.files import open_regular, read_text

DEFAULT_FLAGS = ("-O2", "-fPIC", "-shared")


def cache_root() -> Path:
    """``$GPS_CASADI_CACHE``, else ``$XDG_CACHE_HOME/gps-casadi``, else ``~/.cache/gps-casadi``."""
    env = os.environ.get("GPS_CASADI_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "gps-casadi"


def find_compiler() -> str | None:
    """The C compiler: ``$CC`` if set, else the first of cc, gcc, clang on PATH."""
    env = os.environ.get("CC")
    if env:
        return shutil.which(env)
    for cand in ("cc", "gcc", "clang"):
        path = shutil.which(cand)
        if path:
            return path
    return None


def compiler_identity(cc: str) -> str:
    """Which compiler, cheaply: its resolved path, size and modification time.

    An upgrade of the compiler changes the binary and so the cache key; no subprocess is
    started, which keeps a warm load in milliseconds.
    """
    real = os.path.realpath(cc)
    st = os.stat(real)
    return f"{real}:{st.st_size}:{int(st.st_mtime)}"


@dataclass
class BuildResult:
    functions: dict[str, ca.Function]
    kind: str  # "compiled" or "vm"
    cache_dir: Path | None
    library: Path | None
    hit: bool
    seconds: float
    key: str


def content_hash(functions: dict[str, ca.Function], cc_id: str, flags: tuple[str, ...]) -> str:
    h = hashlib.sha256()
    for name in sorted(functions):
        h.update(name.encode())
        h.update(functions[name].serialize().encode())
    h.update(cc_id.encode())
    h.update(" ".join(flags).encode())
    casadi_version = ca.__version__  # type: ignore[attr-defined]  # casadi's stubs omit __version__
    h.update(f"casadi={casadi_version} gps_casadi={__version__}".encode())
    return h.hexdigest()


def _generate(functions: dict[str, ca.Function], folder: Path, cname: str) -> Path:
    gen = ca.CodeGenerator(f"{cname}.c", {"with_header": False, "casadi_real": "double"})
    for fn in functions.values():
        gen.add(fn)
    gen.generate(str(folder) + os.sep)
    return folder / f"{cname}.c"


def _compile(cc: str, source: Path, library: Path, flags: tuple[str, ...]) -> None:
    cmd = [cc, *flags, str(source), "-o", str(library), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    if proc.returncode != 0:
        raise CompileError(
            f"compiling {source.name} failed (exit {proc.returncode}):\n  {' '.join(cmd)}\n{proc.stderr.strip()[:4000]}"
        )


def _remove_stale_builds(root: Path, stem: str, age_s: float = 3600.0) -> None:
    """Temporary folders of builds killed more than an hour ago (a live build is younger)."""
    now = time.time()
    for d in root.glob(f".{stem}-*"):
        try:
            if d.is_dir() and now - d.stat().st_mtime > age_s:
                shutil.rmtree(d, ignore_errors=True)
        except OSError:
            pass


def _load(library: Path, names: list[str]) -> dict[str, ca.Function]:
    return {n: ca.external(n, str(library)) for n in names}


def file_digest(path: Path) -> tuple[int, str]:
    """(size, sha256) of a file."""
    h = hashlib.sha256()
    size = 0
    with open_regular(path, "binary") as fh:  # a FIFO or device in the cache refused, not read forever
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
            size += len(block)
    return size, h.hexdigest()


def entry_problem(folder: Path, library: Path, key: str) -> str | None:
    """Why the cache entry ``folder`` must not be loaded, or None when it is intact: its
    meta.json names this key and the library has the recorded size and sha256."""
    try:
        meta = json.loads(read_text(folder / "meta.json", "text"))  # bounded: a regular file within the limit
        size, digest = file_digest(library)
    except (OSError, InputError, json.JSONDecodeError) as exc:
        return f"unreadable entry ({type(exc).__name__}: {exc})"
    if not isinstance(meta, dict) or meta.get("key") != key:
        return "meta.json does not describe this entry"
    if "library_sha256" not in meta:
        return "made before entries recorded their library's size and sha256"
    if meta.get("library_size") != size:
        return f"library has {size} bytes, meta.json records {meta.get('library_size')}"
    if meta.get("library_sha256") != digest:
        return "library sha256 does not match meta.json"
    return None


def _discard(folder: Path) -> None:
    """Remove a damaged entry: renamed aside first (atomic), so a concurrent process sees the
    entry either whole or absent, then deleted."""
    aside = folder.with_name(f".{folder.name}-damaged-{os.getpid()}")
    try:
        os.rename(folder, aside)
    except OSError:
        return  # another process already moved it
    shutil.rmtree(aside, ignore_errors=True)


_FALLBACK_ROOT: Path | None = None


def writable_root(root: Path) -> Path:
    """``root`` if a build can be written there, else one temporary folder for this process
    (warned about once, naming GPS_CASADI_CACHE)."""
    global _FALLBACK_ROOT
    try:
        root.mkdir(parents=True, exist_ok=True)
        probe = tempfile.mkdtemp(prefix=".probe-", dir=root)
        os.rmdir(probe)
        return root
    except OSError as exc:
        if _FALLBACK_ROOT is None:
            _FALLBACK_ROOT = Path(tempfile.mkdtemp(prefix="gps-casadi-cache-"))
            # nobody else can find it again: it goes with the process
            atexit.register(shutil.rmtree, _FALLBACK_ROOT, ignore_errors=True)
            warnings.warn(
                f"gps-casadi: cache {root} is not writable ({exc.strerror or exc}); building in "
                f"{_FALLBACK_ROOT} for this process; set GPS_CASADI_CACHE to a writable folder",
                RuntimeWarning,
                stacklevel=3,
            )
        return _FALLBACK_ROOT


def _load_checked(folder: Path, library: Path, names: list[str], key: str) -> dict[str, ca.Function] | None:
    """The functions of an intact entry; a damaged one is discarded with a warning (None)."""
    why = entry_problem(folder, library, key)
    if why is None:
        try:
            return _load(library, names)
        except RuntimeError as exc:  # intact bytes that still do not load (an ABI change)
            why = f"dlopen failed ({str(exc).strip().splitlines()[0][:200]})"
    warnings.warn(f"gps-casadi: damaged cache entry {folder}: {why}; rebuilding it", RuntimeWarning, stacklevel=3)
    _discard(folder)
    return None


def compile_functions(
    functions: dict[str, ca.Function],
    stem: str = "gpsdisc",
    flags: tuple[str, ...] = DEFAULT_FLAGS,
    cache: Path | None = None,
    allow_vm: bool = True,
    key_tag: str = "",
    build: Callable[[], dict[str, ca.Function]] | None = None,
) -> BuildResult:
    """Compile ``functions`` into one shared library (cached) and load them with casadi.external.

    With ``build``, the cache key is computed from ``functions`` (plus ``key_tag``) and the
    functions actually compiled on a miss, or returned for the VM, are ``build()``'s: the same
    names and values, made more expensively.
    """
    t0 = time.perf_counter()
    cc = find_compiler()
    if cc is None:
        if not allow_vm:
            raise CompileError("no C compiler found (set $CC or install cc/gcc/clang)")
        warnings.warn(
            "gps-casadi: no C compiler found (set $CC or install gcc); using CasADi's virtual "
            "machine, which is about 10x slower",
            RuntimeWarning,
            stacklevel=2,
        )
        return BuildResult(dict(build() if build else functions), "vm", None, None, False, time.perf_counter() - t0, "")
    key = content_hash(functions, compiler_identity(cc) + key_tag, flags)
    short = key[:16]
    root = Path(cache) if cache is not None else cache_root()
    folder = root / f"{stem}-{short}"
    library = folder / f"lib{stem}_{short}.so"
    names = list(functions)
    if folder.is_dir():
        hit = _load_checked(folder, library, names, key)
        if hit is not None:
            return BuildResult(hit, "compiled", folder, library, True, time.perf_counter() - t0, key)
    writable = writable_root(root)
    if writable != root:
        folder, library = writable / folder.name, writable / folder.name / library.name
        hit = _load_checked(folder, library, names, key) if folder.is_dir() else None
        if hit is not None:
            return BuildResult(hit, "compiled", folder, library, True, time.perf_counter() - t0, key)
        root = writable
    _remove_stale_builds(root, stem)
    tmp = Path(tempfile.mkdtemp(prefix=f".{stem}-{short}-", dir=root))
    try:
        source = _generate(build() if build else functions, tmp, f"{stem}_{short}")
        _compile(cc, source, tmp / library.name, flags)
        size, digest = file_digest(tmp / library.name)
        meta = {
            "key": key,
            "functions": names,
            "compiler": cc,
            "flags": list(flags),
            "casadi": ca.__version__,  # type: ignore[attr-defined]  # casadi's stubs omit __version__
            "gps_casadi": __version__,
            "library_size": size,
            "library_sha256": digest,
        }
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2))
        try:
            os.rename(tmp, folder)  # atomic: the folder appears complete or not at all
        except OSError:
            if not library.is_file():  # lost a race to nothing: a real error
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return BuildResult(_load(library, names), "compiled", folder, library, False, time.perf_counter() - t0, key)
