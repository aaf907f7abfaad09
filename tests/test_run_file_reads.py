"""What a command reads from a run directory is the run's own and bounded: a policy's bytes are
checked against the sha256 the manifest recorded when the run wrote them; checkpoints, samples,
data sets, the learning log and the compile cache's meta.json are read by the bounded readers (a
FIFO, /dev/zero or an oversized file refused at once).

Each command-level case asserts the exit code, the one line, a wall-clock bound and that nothing
in the folder changed (hashed before and after); docs/reliability.md lists the guarantees.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
from test_bounded_commands import QUICK, _copy_run, _states_csv, fake_run, refused, tree_state  # noqa: F401

from gps_casadi.cli.main import main
from gps_casadi.errors import InputError

# -- policies: the sha256 of the bytes written, checked where they are read ---------------------


def _manifest(run: Path) -> dict:
    return json.loads((run / "manifest.json").read_text())


def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def _foreign_policy(path: Path, problem) -> None:
    """Another (valid, finite) policy written over ``path`` without the run recording it."""
    import torch

    from gps_casadi.learning.network import Policy

    torch.manual_seed(1)
    torch.save(Policy(problem.model.nx, problem.model.nu, [8, 8]).to_file(), path)


def test_a_run_records_the_sha256_of_every_policy_it_writes(tiny_run):
    """`run` records policy.pt's and the baseline's imitation.pt's bytes as written: the files on
    disk are those bytes."""
    recorded = _manifest(tiny_run)["policies"]
    assert recorded == {name: _sha256(tiny_run / name) for name in ("policy.pt", "imitation.pt")}


def test_save_policy_records_in_the_run_directory_it_writes_into(fake_run, tmp_path):  # noqa: F811 - the fixture
    """policy.pt, imitation.pt and an ensemble member's policy each get their entry; a policy
    written outside a run directory records nothing (and writes nothing else)."""
    from gps_casadi.learning.network import Policy, save_policy

    run = _copy_run(fake_run[0], tmp_path / "run")
    pol = Policy(14, 3, [4])
    save_policy(pol, run / "imitation.pt")
    save_policy(pol, run / "members" / "m1" / "policy.pt")
    recorded = _manifest(run)["policies"]
    assert recorded == {
        "policy.pt": _sha256(run / "policy.pt"),
        "imitation.pt": _sha256(run / "imitation.pt"),
        "members/m1/policy.pt": _sha256(run / "members" / "m1" / "policy.pt"),
    }
    alone = tmp_path / "alone"
    alone.mkdir()
    save_policy(pol, alone / "policy.pt")
    assert sorted(p.name for p in alone.iterdir()) == ["policy.pt"]


def _policy_reader_argv(verb: str, run: Path, tmp_path: Path, csv: Path) -> list[str]:
    return {
        "rollout": ["rollout", str(run), "--states", str(csv), "--out", str(tmp_path / "r.npz")],
        "evaluate": ["evaluate", str(run), "--tables", "2", "--workers", "1", "--out", str(tmp_path / "ev")],
        "export-c": ["export-c", str(run), "--out", str(tmp_path / "c")],
        "solve": ["solve", str(QUICK), "--states", str(csv), "--init", str(run), "--out", str(tmp_path / "s.npz")],
    }[verb]


@pytest.mark.parametrize("verb", ["rollout", "evaluate", "export-c", "solve"])
def test_a_policy_the_run_did_not_write_is_refused_by_its_recorded_hash(fake_run, tmp_path, capsys, verb):  # noqa: F811 - the fixture
    """Before: a replaced policy.pt was checked for its shapes and finite values only."""
    run = _copy_run(fake_run[0], tmp_path / "run")
    expected = _manifest(run)["policies"]["policy.pt"]
    _foreign_policy(run / "policy.pt", fake_run[1])
    got = _sha256(run / "policy.pt")
    csv = _states_csv(tmp_path / "s.csv", fake_run[1], fake_run[1].sets["test"].states[:1])
    line = refused(_policy_reader_argv(verb, run, tmp_path, csv), tmp_path, capsys, 30)
    assert f"{run / 'policy.pt'}: expected sha256 {expected[:16]}… (recorded in {run / 'manifest.json'})" in line
    assert f"got {got[:16]}…: not the policy the run wrote" in line


def test_a_run_made_before_policies_were_recorded_warns_once_and_reads(fake_run, tmp_path, capsys):  # noqa: F811 - the fixture
    """An older run directory (no `policies` in its manifest): one warning, then the rollout."""
    run = _copy_run(fake_run[0], tmp_path / "run")
    manifest = _manifest(run)
    del manifest["policies"]
    (run / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    csv = _states_csv(tmp_path / "s.csv", fake_run[1], fake_run[1].sets["test"].states[:1])
    before = tree_state(run)
    assert main(["--quiet", "rollout", str(run), "--states", str(csv), "--out", str(tmp_path / "r.npz")]) == 0
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("warning: "), lines
    assert "records no sha256 for policy.pt" in lines[0] and "only its shapes and values are checked" in lines[0]
    assert tree_state(run) == before


def test_a_damaged_policies_record_is_one_line(fake_run, tmp_path, capsys):  # noqa: F811 - the fixture
    run = _copy_run(fake_run[0], tmp_path / "run")
    manifest = _manifest(run)
    manifest["policies"] = ["policy.pt"]
    (run / "manifest.json").write_text(json.dumps(manifest) + "\n")
    csv = _states_csv(tmp_path / "s.csv", fake_run[1], fake_run[1].sets["test"].states[:1])
    line = refused(_policy_reader_argv("rollout", run, tmp_path, csv), tmp_path, capsys, 30)
    assert "manifest.json: damaged manifest (policies must map file names to sha256)" in line


# -- the run's other files, through the bounded readers -----------------------------------------


def _special(path: Path, kind: str) -> None:
    """``path`` made a FIFO, or a link to /dev/zero (a device that never ends)."""
    if path.exists():
        path.unlink()
    if kind == "fifo":
        os.mkfifo(path)
    else:
        path.symlink_to("/dev/zero")


@pytest.mark.parametrize("kind", ["fifo", "dev-zero"])
def test_checkpoints_samples_and_logs_are_read_bounded(quick_problem, tmp_path, kind):
    """A checkpoint that is a FIFO or /dev/zero is skipped with a warning at once (resume falls
    back to an earlier one); a samples file so is refused in one line; the report skips a learning
    log that is not a regular file."""
    from gps_casadi.evaluation.report import _learning_logs
    from gps_casadi.learning.gps import GPSRun
    from gps_casadi.util.parallel import SerialExecutor

    said: list[str] = []
    run = GPSRun(quick_problem, tmp_path, SerialExecutor(), say=said.append)
    _special(run.run_dir.checkpoint(1), kind)
    _special(run.run_dir.samples(0), kind)
    _special(run.run_dir.log, kind)
    t0 = time.perf_counter()
    assert run.load_latest() is None
    assert len(said) == 1 and said[0].startswith(f"warning: {run.run_dir.checkpoint(1)}"), said
    with pytest.raises(InputError, match=r"samples_000\.npz: cannot read file: is a (FIFO|character device)"):
        run._training_data(0)
    assert _learning_logs(tmp_path) == []
    assert time.perf_counter() - t0 < 5


def test_the_report_reads_the_learning_log_bounded_and_names_a_damaged_line(tmp_path, monkeypatch):
    from gps_casadi.evaluation.report import _learning_logs

    log = tmp_path / "log.jsonl"
    log.write_text('{"iteration": 1}\n\n{"iteration": 2\n')
    with pytest.raises(InputError, match=r"log\.jsonl:3: not a JSON line"):
        _learning_logs(tmp_path)
    log.write_text('{"iteration": 1}\n' * 2000)  # 34 kB
    monkeypatch.setenv("GPS_CASADI_MAX_TEXT_BYTES", "10000")
    t0 = time.perf_counter()
    with pytest.raises(
        InputError, match=r"34,000 bytes in a CSV or JSON file exceed the limit of 10,000 .*--max-text-bytes"
    ):
        _learning_logs(tmp_path)
    assert time.perf_counter() - t0 < 1
    monkeypatch.delenv("GPS_CASADI_MAX_TEXT_BYTES")
    assert _learning_logs(tmp_path)[0][1][-1] == {"iteration": 1}


def test_evaluate_reads_the_data_sets_member_by_member(fake_run, tmp_path, capsys):  # noqa: F811 - the fixture
    """datasets.npz goes through the .npz reader: an unknown member is refused before loading."""
    from gps_casadi.formats.rundir import record_datasets

    run = _copy_run(fake_run[0], tmp_path / "run")
    states = fake_run[1].sets["test"].states[:1]
    np.savez(run / "datasets.npz", validation=states, test=states, junk=np.zeros(3))
    record_datasets(run, run / "datasets.npz")
    line = refused(
        ["evaluate", str(run), "--tables", "2", "--workers", "1", "--out", str(tmp_path / "ev")], tmp_path, capsys, 30
    )
    assert f"{run / 'datasets.npz'}: unexpected member(s) junk.npy in a data sets file" in line


@pytest.mark.parametrize("target", ["meta", "library"])
@pytest.mark.parametrize("kind", ["fifo", "dev-zero"])
def test_a_cache_entry_that_is_not_regular_files_is_damaged_at_once(tmp_path, target, kind):
    """The cache's meta.json and library are read bounded: a FIFO or /dev/zero makes the entry
    damaged (rebuilt with a warning by the caller) instead of blocking or reading forever."""
    from gps_casadi.dynamics.codegen import entry_problem

    folder = tmp_path / "entry"
    folder.mkdir()
    library = folder / "lib.so"
    library.write_bytes(b"\x7fELF")
    (folder / "meta.json").write_text(json.dumps({"key": "k"}))
    _special(folder / "meta.json" if target == "meta" else library, kind)
    t0 = time.perf_counter()
    why = entry_problem(folder, library, "k")
    assert why is not None and why.startswith("unreadable entry (ReadError") and "not a regular file" in why
    assert time.perf_counter() - t0 < 1
