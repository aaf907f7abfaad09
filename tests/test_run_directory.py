"""What `run` and `evaluate` may write: a folder that is not a run directory, a directory locked
by another writer, a symbolic link inside a run directory, an output equal to or inside an input,
an unwritable or damaged input are each refused in one line (exit 2) before any work, and a hash
of the folders involved before and after shows that nothing changed."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gps_casadi.cli.main import main
from gps_casadi.errors import InputError
from gps_casadi.formats.rundir import RunDir, append_text, lock_run_dir, sha256_file, write_run_spec
from gps_casadi.spec.problem import load_problem
from gps_casadi.spec.states import write_states_csv

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "tests" / "data" / "rocket_tiny.yaml"


def tree(folder: Path) -> dict[str, str]:
    """Every entry under ``folder``, links not followed: a file's sha256, a link's target, 'dir'."""
    out: dict[str, str] = {}
    for top, dirs, files in os.walk(folder):
        for name in dirs + files:
            path = Path(top) / name
            rel = str(path.relative_to(folder))
            if path.is_symlink():
                out[rel] = "link " + os.readlink(path)
            elif path.is_dir():
                out[rel] = "dir"
            else:
                out[rel] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def error_line(capsys) -> str:
    """The command's one line on stderr (exactly one, and an error)."""
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    return lines[0]


def run_cli(*args: str) -> int:
    return main(["--quiet", *args])


@pytest.fixture(scope="module")
def tiny_problem():
    return load_problem(TINY)


@pytest.fixture
def claimed(tmp_path, tiny_problem) -> RunDir:
    """A run directory as a claim leaves it (copies and manifest, nothing solved yet)."""
    run = RunDir(tmp_path / "run")
    write_run_spec(run.root, tiny_problem)
    return run


@pytest.fixture
def received(tiny_run, tmp_path) -> RunDir:
    """A copy of the session's finished tiny run (the shared one is read-only)."""
    return RunDir(shutil.copytree(tiny_run, tmp_path / "received", symlinks=True))


# -- run --------------------------------------------------------------------------------------------


def test_run_refuses_a_folder_that_is_not_a_run_directory(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "config.yaml").write_text("my own settings\n")
    (mine / "metrics.json").write_text('{"mine": 1}\n')
    before = tree(tmp_path)
    assert run_cli("run", str(TINY), "--out", str(mine), "--workers", "1") == 2
    line = error_line(capsys)
    assert str(mine) in line and "is not a run directory" in line
    assert tree(tmp_path) == before


def test_a_second_writer_is_refused_naming_the_pid(claimed, tmp_path, capsys):
    import fcntl

    with open(claimed.lock, "w") as fh:  # this process holds the run, as a running `run` would
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        fcntl.flock(fh, fcntl.LOCK_EX)
        before = tree(tmp_path)
        t0 = time.perf_counter()
        assert run_cli("run", str(TINY), "--out", str(claimed.root), "--workers", "1") == 2
        assert time.perf_counter() - t0 < 10
        line = error_line(capsys)
        assert f"in use by process {os.getpid()}" in line and str(claimed.root) in line
        assert tree(tmp_path) == before


def test_a_lock_left_by_a_dead_process_does_not_block(tmp_path):
    run = RunDir(tmp_path / "run")
    code = (
        "import os, signal, sys\n"
        "from gps_casadi.formats.rundir import RunDir, lock_run_dir\n"
        "with lock_run_dir(RunDir(sys.argv[1])):\n"
        "    os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code, str(run.root)], timeout=60)
    assert proc.returncode == -9
    dead = run.lock.read_text().strip()
    assert dead.isdigit() and int(dead) != os.getpid()
    before = tree(tmp_path)
    with lock_run_dir(run):
        assert run.lock.read_text() == f"{os.getpid()}\n"
    assert set(tree(tmp_path)) == set(before)  # the same entries; only the lock's pid changed


def test_run_refuses_a_symlink_inside_the_run_directory(claimed, tmp_path, capsys):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "log.txt").write_text("not gps-casadi's\n")
    claimed.log.symlink_to(outside / "log.txt")
    before = tree(tmp_path)
    assert run_cli("run", str(TINY), "--out", str(claimed.root), "--workers", "1") == 2
    line = error_line(capsys)
    assert f"{claimed.log}: is a symbolic link" in line
    assert tree(tmp_path) == before


def test_appending_to_a_log_never_writes_through_a_link(tmp_path):
    outside = tmp_path / "outside.txt"
    outside.write_text("theirs\n")
    run = RunDir(tmp_path / "run")
    run.root.mkdir()
    run.log.symlink_to(outside)
    with pytest.raises(InputError, match="is a symbolic link"):
        run.append_log('{"iteration": 1}\n')
    assert outside.read_text() == "theirs\n"
    append_text(tmp_path / "plain.jsonl", "a\n")
    append_text(tmp_path / "plain.jsonl", "b\n")
    assert (tmp_path / "plain.jsonl").read_text() == "a\nb\n"


# -- evaluate ---------------------------------------------------------------------------------------


def test_evaluate_refuses_a_link_in_the_evaluation_folder(received, tmp_path, capsys):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "notes.md").write_text("the user's notes\n")
    report = received.evaluation / "report.md"
    report.unlink()
    report.symlink_to(outside / "notes.md")
    before = tree(tmp_path)
    assert run_cli("evaluate", str(received.root), "--tables", "2", "--workers", "1") == 2
    assert f"{report}: is a symbolic link" in error_line(capsys)
    assert tree(tmp_path) == before


def test_evaluate_refuses_an_evaluation_folder_that_is_a_link(received, tmp_path, capsys):
    outside = tmp_path / "elsewhere"
    shutil.move(received.evaluation, outside)
    received.evaluation.symlink_to(outside)
    before = tree(tmp_path)
    assert run_cli("evaluate", str(received.root), "--tables", "2", "--workers", "1") == 2
    assert f"{received.evaluation}: is a symbolic link" in error_line(capsys)
    assert tree(tmp_path) == before


def test_evaluate_refuses_an_output_equal_to_or_inside_an_input(received, tmp_path, tiny_problem, capsys):
    states = tmp_path / "states.csv"
    write_states_csv(states, tiny_problem.model, tiny_problem.sets["test"].states[:1])
    before = tree(tmp_path)
    cases = [
        ([str(received.root), "--out", str(received.root)], "is the run directory"),
        ([str(received.root), "--out", str(received.root) + "/./"], "is the run directory"),
        ([str(received.root), "--out", str(received.spec)], f"is {received.spec}, an input"),
        ([str(received.root), "--out", str(received.checkpoints / "new")], f"inside {received.checkpoints}"),
        ([str(received.root), "--states", str(states), "--out", str(states)], "exists and is not a directory"),
    ]
    for args, words in cases:
        assert run_cli("evaluate", *args, "--tables", "2", "--workers", "1") == 2, args
        assert words in error_line(capsys), args
    assert tree(tmp_path) == before


def test_evaluate_probes_its_output_before_any_work(received, tmp_path, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    before = tree(tmp_path)
    for out, words in ((a_file, "exists and is not a directory"), (a_file / "sub", "is not a directory")):
        t0 = time.perf_counter()
        assert run_cli("evaluate", str(received.root), "--out", str(out), "--workers", "1") == 2
        assert time.perf_counter() - t0 < 5  # refused before the problem is even loaded
        assert words in error_line(capsys)
    assert tree(tmp_path) == before


def _record_datasets_hash(run: RunDir) -> None:
    manifest = json.loads(run.manifest.read_text())
    manifest["datasets_sha256"] = sha256_file(run.datasets)
    run.manifest.write_text(json.dumps(manifest, indent=2) + "\n")


def test_evaluate_names_a_damaged_datasets_file(received, tmp_path, capsys):
    data = received.datasets.read_bytes()
    received.datasets.write_bytes(data[: len(data) // 2])  # cut: not a zip file any more
    _record_datasets_hash(received)  # as if recorded so: the load itself must fail in one line
    before = tree(tmp_path)
    assert run_cli("evaluate", str(received.root), "--tables", "2", "--workers", "1") == 2
    line = error_line(capsys)
    assert f"{received.datasets}: not a readable data sets file (BadZipFile" in line
    assert tree(tmp_path) == before


def test_evaluate_checks_the_datasets_hash_of_the_manifest(received, tmp_path, capsys):
    with np.load(received.datasets) as f:
        arrays = {k: f[k] for k in f.files}
    arrays["test"] = arrays["test"] + 0.5  # other test states than the run recorded
    np.savez(received.datasets, **arrays)
    before = tree(tmp_path)
    assert run_cli("evaluate", str(received.root), "--tables", "2", "--workers", "1") == 2
    line = error_line(capsys)
    assert f"{received.datasets}: sha256" in line and "differs from the manifest's" in line
    assert tree(tmp_path) == before
