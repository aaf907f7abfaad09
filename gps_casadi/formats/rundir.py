"""Run directories that hold what they were made from: copies, hashes and the environment.

``run`` copies every file the problem was read from (the problem, its model, a Python model
module, state-set CSVs) into ``RUN_DIR/spec/`` and records in ``RUN_DIR/manifest.json`` their
keys, names and sha256, the package version and the environment. Everything that later reads
the run — ``rollout``, ``solve --init RUN_DIR``, ``evaluate``, ``export-c`` — loads the problem
from those copies (:func:`load_run_problem`), so editing or deleting the user's files afterwards
changes nothing about the run. A copy whose hash no longer matches is refused.

Layout (docs/formats.md): ``manifest.json``, ``spec/``, ``config.yaml`` (the resolved settings,
for reading), ``datasets.npz``, ``checkpoints/``, ``policy.pt``, ``log.jsonl``, ``metrics.json``.
"""
from __future__ import annotations

import hashlib
import json
import platform
import posixpath
from pathlib import Path
from typing import Any

import yaml

from .. import __version__
from ..errors import InputError
from ..spec.problem import Problem, load_problem
from ..spec.settings import as_plain
from ..spec.sources import SourceFile, Sources
from ..util.atomic import atomic_text

MANIFEST = "manifest.json"
FORMAT = "gps-casadi run directory v2"


def environment() -> dict[str, str]:
    """Versions of what decides the numbers (recorded, not enforced)."""
    import casadi
    import clarabel
    import numpy
    import scipy

    return {"python": platform.python_version(), "platform": platform.platform(), "numpy": numpy.__version__,
            "scipy": scipy.__version__, "casadi": casadi.__version__, "clarabel": clarabel.__version__}


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _copy_name(i: int, key: str) -> str:
    return f"spec/{i:02d}_{posixpath.basename(key)}"


def write_run_spec(run_dir: Path, problem: Problem, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Copy the problem's files into ``run_dir/spec/`` and write the manifest and config.yaml."""
    src = problem.sources
    entries = []
    for i, key in enumerate(sorted(src.files, key=lambda k: (k != src.root, k))):
        f = src.files[key]
        name = _copy_name(i, key)
        atomic_text(run_dir / name, f.text)
        entries.append({"key": key, "name": f.name, "file": name, "sha256": f.sha256})
    manifest = {"format": FORMAT, "gps_casadi": __version__, "root": src.root, "sources": entries,
                "digest": src.digest(), "environment": environment(), **(extra or {})}
    atomic_text(run_dir / MANIFEST, json.dumps(manifest, indent=2) + "\n")
    config = {"problem": problem.file, "model": problem.model.file, "settings": as_plain(problem.settings)}
    atomic_text(run_dir / "config.yaml", yaml.safe_dump(config, sort_keys=False))
    return manifest


def read_manifest(run_dir: Path) -> dict[str, Any]:
    """The manifest of a run directory; a clear error for anything that is not one."""
    path = run_dir / MANIFEST
    if not path.is_file():
        hint = (" (made by an older gps-casadi, before run directories held their own copies; run it again)"
                if (run_dir / "config.yaml").is_file() else "; create one with `gps-casadi run`")
        raise InputError(f"{run_dir}: not a run directory (no {MANIFEST}){hint}")
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: damaged manifest ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        got = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise InputError(f"{path}: format must be {FORMAT!r}, got {got!r}")
    return manifest


def run_sources(run_dir: Path, manifest: dict[str, Any] | None = None) -> Sources:
    """The problem's files as copied into the run, each checked against its recorded sha256."""
    manifest = manifest or read_manifest(run_dir)
    files: dict[str, SourceFile] = {}
    try:
        for e in manifest["sources"]:
            path = run_dir / e["file"]
            try:
                text = path.read_bytes().decode("utf-8")
            except (OSError, UnicodeDecodeError) as exc:
                raise InputError(f"{path}: cannot read the run's copy of {e['name']} ({exc})") from None
            f = SourceFile(str(path), text)
            if f.sha256 != e["sha256"]:
                raise InputError(f"{path}: sha256 {f.sha256[:12]}… does not match the manifest's "
                                 f"{e['sha256'][:12]}…: the run's copy of {e['name']} was changed")
            files[e["key"]] = f
        return Sources(manifest["root"], files, None)
    except (KeyError, TypeError) as exc:
        raise InputError(f"{run_dir / MANIFEST}: damaged manifest (missing {exc})") from None


def load_run_problem(run_dir: str | Path) -> Problem:
    """The problem a run was made from, from the run's own copies."""
    return load_problem(run_sources(Path(run_dir)))


def check_same_problem(run_dir: Path, problem: Problem) -> None:
    """``--resume`` continues a run only with the problem it was started with."""
    manifest = read_manifest(run_dir)
    if manifest.get("digest") != problem.sources.digest():
        changed = [e["name"] for e in manifest.get("sources", [])
                   if problem.sources.files.get(e["key"]) is None
                   or problem.sources.files[e["key"]].sha256 != e["sha256"]]
        raise InputError(f"{run_dir}: was made from other problem files than {problem.file} "
                         f"(differs: {', '.join(changed) or 'the set of files'}); "
                         "use --out for a new run directory")
