"""Run directories that hold what they were made from: copies, hashes and the environment.

``run`` copies every file the problem was read from (the problem, its model, a Python model
module, state-set CSVs) into ``RUN_DIR/spec/`` and records in ``RUN_DIR/manifest.json`` their
keys, names and sha256, the package version, the environment, the sha256 of the resolved
settings, the definition of the data sets and (once computed) of ``datasets.npz``, and the
run's identity (problem, seed, K, network) that ``--resume`` must match, and the sha256 of every
policy the run writes (:func:`record_policy`). ``rollout``, ``evaluate`` and ``export-c`` load the
problem from those copies (:func:`load_run_problem`), so editing or deleting the user's files
afterwards changes nothing about the run; ``solve --init RUN_DIR`` reads only the run's policy. A
copy or a policy whose hash no longer matches is refused (:func:`check_policy_bytes`).

Layout (docs/formats.md): ``manifest.json``, ``spec/``, ``config.yaml`` (the resolved settings,
for reading), ``datasets.npz``, ``checkpoints/``, ``policy.pt``, ``log.jsonl``, ``metrics.json``;
:class:`RunDir` names each of them once. A directory is claimed by the process that writes it
(:func:`lock_run_dir`), holds no symbolic links (:func:`refuse_links`), and its data sets are
read against the sha256 the manifest records (:func:`read_datasets`).
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import platform
import posixpath
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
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
from ..util.files import open_regular, read_npz, read_text

MANIFEST = "manifest.json"
LOCK = "run.lock"
METRICS = "metrics.json"
POLICIES = "policies"  # the manifest's {file relative to the run directory: sha256} of the policies

# the arrays of datasets.npz (docs/formats.md); `definition` is the sha256 it was computed from
DATASET_ARRAYS = frozenset(
    {
        "train_all",
        "train_converged",
        "train",
        "train_ptr_X",
        "train_ptr_U",
        "train_ptr_T",
        "train_ptr_iterations",
        "validation",
        "test",
        "definition",
    }
)


@dataclass(frozen=True)
class RunDir:
    """Every path of a run directory, named once (docs/formats.md). An ensemble member's
    directory (``members/m<j>/``) is a RunDir too: its checkpoints, log, policy and polish."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def manifest(self) -> Path:
        return self.root / MANIFEST

    @property
    def lock(self) -> Path:
        """The lock file of the process writing the run (its pid inside, for the message)."""
        return self.root / LOCK

    @property
    def spec(self) -> Path:
        """The copies of the problem's files (names recorded in the manifest)."""
        return self.root / "spec"

    @property
    def config(self) -> Path:
        return self.root / "config.yaml"

    @property
    def datasets(self) -> Path:
        return self.root / "datasets.npz"

    @property
    def checkpoints(self) -> Path:
        return self.root / "checkpoints"

    def checkpoint(self, iteration: int) -> Path:
        """The checkpoint after GPS iteration ``iteration`` (1-based)."""
        return self.checkpoints / f"iter_{iteration:03d}.pt"

    def checkpoint_files(self) -> list[Path]:
        """The checkpoints present, oldest first."""
        return sorted(self.checkpoints.glob("iter_*.pt"))

    def samples(self, index: int) -> Path:
        """The samples of GPS iteration ``index`` (0-based)."""
        return self.checkpoints / f"samples_{index:03d}.npz"

    @property
    def policy(self) -> Path:
        return self.root / "policy.pt"

    @property
    def polish(self) -> Path:
        return self.root / "polish.json"

    @property
    def imitation(self) -> Path:
        return self.root / "imitation.pt"

    @property
    def imitation_log(self) -> Path:
        return self.root / "imitation_log.jsonl"

    @property
    def log(self) -> Path:
        return self.root / "log.jsonl"

    @property
    def metrics(self) -> Path:
        return self.root / METRICS

    @property
    def evaluation(self) -> Path:
        """The default output folder of ``evaluate``."""
        return self.root / "evaluation"

    @property
    def members(self) -> Path:
        return self.root / "members"

    def member(self, j: int) -> RunDir:
        """Ensemble member j's directory."""
        return RunDir(self.members / f"m{j}")

    def member_dirs(self) -> list[RunDir]:
        return [RunDir(p) for p in sorted(self.members.glob("m*")) if p.is_dir()]

    def has_checkpoints(self) -> bool:
        """Checkpoints of the run itself or of an ensemble member."""
        return bool(self.checkpoint_files()) or any(m.checkpoint_files() for m in self.member_dirs())

    def is_run_directory(self) -> bool:
        """A folder gps-casadi made: its manifest, or the lock file a claim writes first (a run
        killed before the manifest was written)."""
        return self.manifest.is_file() or self.lock.is_file()

    def inputs(self) -> tuple[Path, ...]:
        """What the verbs that read a run read from it (``evaluate`` may write none of them)."""
        return (
            self.manifest,
            self.spec,
            self.config,
            self.datasets,
            self.checkpoints,
            self.policy,
            self.imitation,
            self.log,
            self.metrics,
            self.members,
        )

    def append_log(self, line: str) -> None:
        """Append one line to ``log.jsonl``, never through a symbolic link (``O_NOFOLLOW``)."""
        append_text(self.log, line)


def append_text(path: Path, text: str) -> None:
    """Append ``text`` to ``path`` (created if absent); a symbolic link there is refused."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise InputError(f"{path}: is a symbolic link; a run writes only inside its run directory") from None
        raise
    with os.fdopen(fd, "a", encoding="utf-8") as fh:
        fh.write(text)


def refuse_links(folder: Path, why: str, root_too: bool = True) -> None:
    """Refuse a symbolic link anywhere under ``folder`` (with ``root_too``, the folder itself):
    writing through one would change a file outside what the command owns. ``why`` ends the
    message."""
    folder = Path(folder)
    if root_too and folder.is_symlink():
        raise InputError(f"{folder}: is a symbolic link ({os.readlink(folder)}); {why}")
    if not folder.is_dir():
        return
    for top, dirs, files in os.walk(folder):
        for name in sorted(dirs + files):
            path = Path(top) / name
            if path.is_symlink():
                raise InputError(f"{path}: is a symbolic link ({os.readlink(path)}); {why}")


def check_run_target(run: RunDir, flag: str = "--out") -> None:
    """``run --out`` takes a new or empty folder or a run directory: anything else (a user's
    folder of other files) is refused rather than having its config.yaml and metrics.json replaced."""
    root = run.root
    if root.is_dir() and not run.is_run_directory() and any(root.iterdir()):
        raise InputError(
            f"{flag} {root}: exists, holds other files and is not a run directory (no {MANIFEST}); "
            "choose a new or empty folder"
        )


def _lock_holder(path: Path) -> str:
    """The pid written in a lock file (its first 64 bytes; "?" for anything unreadable)."""
    try:
        with open_regular(path, "text") as fh:
            return fh.read(64).decode("utf-8", errors="replace").strip() or "?"
    except (OSError, InputError):
        return "?"


@contextmanager
def lock_run_dir(run: RunDir) -> Iterator[None]:
    """Hold the run directory for this process: an exclusive ``flock`` on ``run.lock``, whose
    text is the holder's pid. A second writer is refused naming that pid; a lock left by a dead
    process does not block (the kernel releases a dead process's locks). Creates the folder."""
    run.root.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(run.lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise InputError(f"{run.lock}: is a symbolic link; a run writes only inside its run directory") from None
        raise InputError(f"{run.lock}: cannot create the lock file: {exc.strerror or exc}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise InputError(
                f"{run.root}: in use by process {_lock_holder(run.lock)} (lock {run.lock}); "
                "wait for it to finish or choose another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield
    finally:
        os.close(fd)  # releases the lock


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
    """sha256 of a regular file within the binary limit (a FIFO or device refused at once)."""
    h = hashlib.sha256()
    with open_regular(path, "binary") as fh:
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
    path = RunDir(run_dir).manifest
    if not path.is_file():
        hint = (
            " (made by an older gps-casadi, before run directories held their own copies; run it again)"
            if RunDir(run_dir).config.is_file()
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
    atomic_text(RunDir(run_dir).manifest, json.dumps(manifest, indent=2) + "\n")


def stage_inputs(
    run: RunDir, manifest: dict[str, Any], policy_hash: Callable[[Path], str] = sha256_file
) -> dict[str, str | None]:
    """What the solve_ivp check, the metrics and the evaluation are computed from: the problem
    (digest and resolved settings, from the manifest), the sha256 of the data sets and
    ``policy_hash`` of the policies (None for a file that is absent)."""
    return {
        "digest": manifest.get("digest"),
        "settings_sha256": manifest.get("settings_sha256"),
        "datasets": sha256_file(run.datasets) if run.datasets.is_file() else None,
        "policy": policy_hash(run.policy) if run.policy.is_file() else None,
        "imitation": policy_hash(run.imitation) if run.imitation.is_file() else None,
    }


def folder_sha256(paths: list[Path]) -> dict[str, str | None]:
    """{name: sha256} of the given files (None for one that is absent)."""
    return {p.name: sha256_file(p) if p.is_file() else None for p in paths}


def owning_run(path: Path) -> tuple[RunDir, str] | None:
    """The run directory a policy file lies in and its key in the manifest's ``policies``:
    ``RUN/<file>`` or an ensemble member's ``RUN/members/m<j>/<file>``; None outside a run
    directory (a folder without a manifest)."""
    path = Path(path)
    folder = path.parent
    if (folder / MANIFEST).is_file():
        return RunDir(folder), path.name
    if folder.parent.name == "members" and (folder.parent.parent / MANIFEST).is_file():
        return RunDir(folder.parent.parent), f"members/{folder.name}/{path.name}"
    return None


def _recorded_policies(run: RunDir, manifest: dict[str, Any]) -> dict[str, str]:
    recorded = manifest.get(POLICIES, {})
    if not isinstance(recorded, dict) or not all(isinstance(v, str) for v in recorded.values()):
        raise InputError(f"{run.manifest}: damaged manifest ({POLICIES} must map file names to sha256)")
    return recorded


def record_policy(path: Path, sha256: str) -> None:
    """Note ``sha256`` (of the bytes about to be renamed to ``path``) in the manifest of the run
    directory ``path`` lies in; nothing outside a run directory. Called before the rename: a
    process killed between the two leaves a record without its file, which the resumed run (GPS
    saves its policy again, the baseline is trained again without imitation.pt) writes anew."""
    owner = owning_run(path)
    if owner is None:
        return
    run, key = owner
    manifest = read_manifest(run.root)
    manifest[POLICIES] = {**_recorded_policies(run, manifest), key: sha256}
    atomic_text(run.manifest, json.dumps(manifest, indent=2) + "\n")


def check_policy_bytes(path: Path, data: bytes) -> None:
    """Refuse a policy file whose bytes are not those its run directory's manifest records
    (one line: the file, the recorded and the actual sha256). A run directory made before
    policies were recorded has no entry: one warning per file, and the file is checked for its
    shapes and finite values only. Outside a run directory nothing records a policy."""
    owner = owning_run(path)
    if owner is None:
        return
    run, key = owner
    recorded = _recorded_policies(run, read_manifest(run.root)).get(key)
    got = hashlib.sha256(data).hexdigest()
    if recorded is None:
        warnings.warn(
            f"{path}: {run.manifest} records no sha256 for {key} (a run made before gps-casadi recorded "
            "its policies); only its shapes and values are checked",
            RuntimeWarning,
            stacklevel=3,
        )
    elif recorded != got:
        raise InputError(
            f"{path}: expected sha256 {recorded[:16]}… (recorded in {run.manifest}), got {got[:16]}…: "
            "not the policy the run wrote"
        )


def record_stage(run_dir: Path, stage: str, record: dict[str, Any]) -> None:
    """Add a finished stage's record (its inputs' and outputs' sha256) to the manifest's ``stages``."""
    manifest = read_manifest(run_dir)
    stages = manifest.get("stages")
    manifest["stages"] = {**(stages if isinstance(stages, dict) else {}), stage: record}
    atomic_text(RunDir(run_dir).manifest, json.dumps(manifest, indent=2) + "\n")


def datasets_problem(run: RunDir, manifest: dict[str, Any]) -> str | None:
    """Why ``datasets.npz`` is not the file the manifest recorded (its sha256 differs), or None
    (it matches, or no sha256 was recorded yet: a run killed between the two writes)."""
    recorded = manifest.get("datasets_sha256")
    if not isinstance(recorded, str) or not run.datasets.is_file():
        return None
    actual = sha256_file(run.datasets)
    if actual == recorded:
        return None
    return f"sha256 {actual[:12]}… differs from the manifest's {recorded[:12]}…: the run's data sets were changed"


def read_datasets(run: RunDir, manifest: dict[str, Any], names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The arrays ``names`` of the run's ``datasets.npz`` (those present; nothing when the file
    is absent), checked against the manifest's sha256; a damaged file is one line naming it."""
    path = run.datasets
    if not path.exists():
        return {}
    if not path.is_file():
        raise InputError(f"{path}: not a regular file")
    why = datasets_problem(run, manifest)
    if why is not None:
        raise InputError(f"{path}: {why}")
    data = read_npz(path, DATASET_ARRAYS, "data sets file", DATASET_ARRAYS - {"definition"})
    return {k: data[k] for k in names if k in data}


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
        recorded = read_text(checksum_path(path), "spec").split()[0]
        actual = sha256_file(path)
    except (OSError, InputError, IndexError) as exc:
        return f"no readable checksum ({type(exc).__name__})"
    return None if recorded == actual else f"sha256 {actual[:12]}… differs from the recorded {recorded[:12]}…"
