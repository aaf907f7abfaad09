"""tools/repolish.py refuses an option its chosen path would not honour, before it reads a run."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def repolish(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(REPO / "tools" / "repolish.py"), str(tmp_path / "no_run"), "--iteration", "1"]
    return subprocess.run([*cmd, "--out", str(tmp_path / "out"), *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["--batch", "1024"], "--batch"),
        (["--project-labels"], "--project-labels"),
        (["--polish-steps", "10", "--seed", "3"], "--polish-steps, --seed"),
    ],
)
def test_merge_refuses_the_fit_options_it_would_not_use(tmp_path, args, named):
    done = repolish(tmp_path, "--merge", str(tmp_path / "a"), str(tmp_path / "b"), *args)
    assert done.returncode == 2
    assert done.stderr.strip() == f"--merge fits nothing; {named} would be unused"
    assert not (tmp_path / "out").exists()


def test_scratch_steps_without_hidden_is_refused(tmp_path):
    done = repolish(tmp_path, "--scratch-steps", "500")
    assert done.returncode == 2
    assert "--scratch-steps sets the fit from scratch of --hidden" in done.stderr
