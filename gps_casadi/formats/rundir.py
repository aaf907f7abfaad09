"""Run directories that hold what they were made from: copies, hashes and the environment.

``run`` copies every file the problem was read from (the problem, its model, a Python model
module, state-set CSVs) into ``RUN_DIR/spec/`` and records in ``RUN_DIR/manifest.json`` their
keys, names and sha256, the package version, the environment, the sha256 of the resolved
settings, the definition of the data sets and (once computed) of ``datasets.npz``, and the
run's identity (problem, seed, K, network) that ``--resume`` must match. Everything that later reads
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

import numpy as np
import yaml

from .. import __version__
from ..errors import InputError
from ..spec.problem import Problem, load_problem
from ..spec.settings import as_plain
from ..spec.sources import SourceFile, Sources
from ..util.atomic import atomic_text
from ..util.files import read_text

MANIFEST = "manifest.json"


def run_sets(problem: Problem) -> tuple[str, str, str]:
    """The initial-state sets `run` needs: GPS's training set (``gps.train_set``), validation, test."""
    return (problem.gps.train_set, "validation", "test")


FORMAT = "gps-casadi run directory v2"


def environment() -> dict[str, str]:
    """Versions of what decides the numbers (recorded, not enforced)."""
    import casadi
    import clarabel
    import numpy
    import scipy

    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "casadi": casadi.__version__,  # type: ignore[attr-defined]  # casadi's stubs omit __version__
        "clarabel": clarabel.__version__,
    }


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _copy_name(i: int, key: str) -> str:
    return f"spec/{i:02d}_{posixpath.basename(key)}"


def _sha256_json(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def settings_sha256(problem: Problem) -> str:
    """sha256 of the resolved settings (every default filled in), as config.yaml shows them."""
    return _sha256_json(as_plain(problem.settings))


def datasets_definition(problem: Problem) -> str:
    """sha256 of what ``datasets.npz`` is computed from: the model, the horizon, the final
    conditions, the cost, the PTR settings and the states of the training, validation and test
    sets. Equal definitions give equal data sets, so a stored datasets.npz is reused exactly when
    this matches (a changed cost or final condition changes the PTR solutions stored in it)."""
    h = hashlib.sha256()
    h.update(problem.model.source_text.encode() + b"\0" + problem.model.extra_hash.encode() + b"\0")
    h.update(
        json.dumps(
            {
                "horizon": as_plain(problem.settings.horizon),
                "ptr": as_plain(problem.ptr),
                "parameters": {k: v.tolist() for k, v in sorted(problem.model.params.items())},
                "boundary": problem.raw.get("boundary"),
                "cost": problem.raw.get("cost"),
            },
            sort_keys=True,
            default=str,
        ).encode()
    )
    for name in run_sets(problem):
        states = problem.sets[name].states if name in problem.sets else np.zeros((0, 0))
        h.update(name.encode() + repr(states.shape).encode() + np.ascontiguousarray(states, dtype=float).tobytes())
    return h.hexdigest()


def identity(problem: Problem) -> dict[str, Any]:
    """What a run is, in the words a user recognizes: shown when ``--resume`` does not match."""
    g = problem.gps
    return {
        "problem": problem.file,
        "digest": problem.sources.digest()[:12],
        "seed": g.seed,
        "K": problem.K,
        "network": f"{list(g.network.hidden)} {g.network.activation}",
    }


def write_run_spec(run_dir: Path, problem: Problem, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Copy the problem's files into ``run_dir/spec/`` and write the manifest and config.yaml.

    The files are every one the problem was read from, the bases of an ``extends:`` chain
    included; the manifest's ``chain`` lists the chain's keys from the problem file to its last
    base (one key without ``extends:``), each of them among ``sources``.

    Callers check first (:func:`check_resumable`): this is the step that makes the directory
    claim the problem, so nothing may be refused after it."""
    src = problem.sources
    entries = []
    for i, key in enumerate(sorted(src.files, key=lambda k: (k != src.root, k))):
        f = src.files[key]
        name = _copy_name(i, key)
        atomic_text(run_dir / name, f.text)
        entries.append({"key": key, "name": f.name, "file": name, "sha256": f.sha256})
    manifest = {
        "format": FORMAT,
        "gps_casadi": __version__,
        "root": src.root,
        "chain": list(problem.chain),
        "sources": entries,
        "digest": src.digest(),
        "settings_sha256": settings_sha256(problem),
        "datasets_definition": datasets_definition(problem),
        "identity": identity(problem),
        "environment": environment(),
        **(extra or {}),
    }
    atomic_text(run_dir / MANIFEST, json.dumps(manifest, indent=2) + "\n")
    config = {"problem": problem.file, "model": problem.model.file, "settings": as_plain(problem.settings)}
    atomic_text(run_dir / "config.yaml", yaml.safe_dump(config, sort_keys=False))
    return manifest


def read_manifest(run_dir: Path) -> dict[str, Any]:
    """The manifest of a run directory; a clear error for anything that is not one."""
    path = run_dir / MANIFEST
    if not path.is_file():
        hint = (
            " (made by an older gps-casadi, before run directories held their own copies; run it again)"
            if (run_dir / "config.yaml").is_file()
            else "; create one with `gps-casadi run`"
        )
        raise InputError(f"{run_dir}: not a run directory (no {MANIFEST}){hint}")
    try:
        manifest = json.loads(read_text(path))
    except json.JSONDecodeError as exc:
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
            f = SourceFile(str(path), read_text(path))
            if f.sha256 != e["sha256"]:
                raise InputError(
                    f"{path}: sha256 {f.sha256[:12]}… does not match the manifest's "
                    f"{e['sha256'][:12]}…: the run's copy of {e['name']} was changed"
                )
            files[e["key"]] = f
        return Sources(manifest["root"], files, None)
    except (KeyError, TypeError) as exc:
        raise InputError(f"{run_dir / MANIFEST}: damaged manifest (missing {exc})") from None


def record_datasets(run_dir: Path, path: Path) -> None:
    """Add the sha256 of the data sets file to the manifest (after it was written)."""
    manifest = read_manifest(run_dir)
    manifest["datasets_sha256"] = sha256_file(path)
    atomic_text(run_dir / MANIFEST, json.dumps(manifest, indent=2) + "\n")


def load_run_problem(run_dir: str | Path, trust_code: bool = False) -> Problem:
    """The problem a run was made from, from the run's own copies; a model module in them runs
    only with ``trust_code`` (a received run directory is data, not code)."""
    return load_problem(run_sources(Path(run_dir)), allow_python=trust_code)


def check_resumable(run_dir: Path, problem: Problem) -> None:
    """``--resume`` continues a run only with the problem it was started with: the same files
    (so the same seed, K, network, ...) and the same resolved settings. A mismatch names both."""
    manifest = read_manifest(run_dir)
    same_files = manifest.get("digest") == problem.sources.digest()
    same_settings = manifest.get("settings_sha256", settings_sha256(problem)) == settings_sha256(problem)
    if same_files and same_settings:
        return
    old, new = manifest.get("identity") or {}, identity(problem)
    differs = [f"{k} {old.get(k)!r} -> {v!r}" for k, v in new.items() if k != "problem" and old.get(k) != v]
    changed = [
        e["name"]
        for e in manifest.get("sources", [])
        if problem.sources.files.get(e.get("key")) is None or problem.sources.files[e["key"]].sha256 != e.get("sha256")
    ]
    if changed:
        differs.append("files " + ", ".join(changed))
    raise InputError(
        f"{run_dir}: was made from {old.get('problem', 'other problem files')}, not {problem.file} "
        f"(differs: {'; '.join(differs) or 'the settings'}); "
        "--resume continues a run only with its own problem; use --out for a new run directory"
    )


def checksum_path(path: Path) -> Path:
    """The sidecar holding a file's sha256 (``iter_003.pt`` -> ``iter_003.pt.sha256``)."""
    return path.with_name(path.name + ".sha256")


def write_checksum(path: Path) -> None:
    """Record the sha256 of ``path`` beside it (written after the file itself, atomically)."""
    atomic_text(checksum_path(path), f"{sha256_file(path)}  {path.name}\n")


def checksum_problem(path: Path) -> str | None:
    """Why ``path`` is not intact (no or another recorded sha256), or None when it matches."""
    try:
        recorded = checksum_path(path).read_text(encoding="utf-8").split()[0]
        actual = sha256_file(path)
    except (OSError, UnicodeDecodeError, IndexError) as exc:
        return f"no readable checksum ({type(exc).__name__})"
    return None if recorded == actual else f"sha256 {actual[:12]}… differs from the recorded {recorded[:12]}…"
