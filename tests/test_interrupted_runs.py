"""Issue 14: a `run` killed at any moment (SIGKILL: no cleanup runs) and resumed ends bit for bit
where an uninterrupted run ends; a damaged last checkpoint falls back to the previous one.

The run is a tiny copy of the quick problem (2 training states, 1 validation and 1 test state,
2 samples, 30 Adam steps, exactly 3 GPS iterations), run by ``python -m gps_casadi.cli`` in a
subprocess with one worker. Kill moments are drawn (seeded) over the run's stages, each a marker
file plus a random delay: 2 in the default suite, 10 more under ``-m slow``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
QUICK_TEXT = (REPO / "tests" / "data" / "rocket_tiny.yaml").read_text()


def tiny_problem_text() -> str:
    """The tiny test problem made tinier; each replaced fragment must occur exactly once."""
    text = QUICK_TEXT
    for old, new in [
        ("model: ../../models/rocket6dof.yaml", f"model: {REPO / 'models' / 'rocket6dof.yaml'}"),
        ("      rz: [2.0, 3.0]\n      roll_deg: [-15.0, 15.0]\n  validation:", "      rz: [2.5]\n  validation:"),
        ("      rx: [2.25, 2.75]\n      rz: [2.5]\n      pitch_deg: [-10.0, 10.0]", "      rx: [2.5]\n      rz: [2.5]"),
        ("    count: 4\n", "    count: 1\n"),
        ("  samples: 5 ", "  samples: 2 "),
        ("steps: 300,", "steps: 30,"),
        ("  baseline: imitation", "  baseline: none"),
        ("  max_iterations: 2\n  min_iterations: 2", "  max_iterations: 3\n  min_iterations: 3"),
    ]:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    return text


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "gps_casadi.cli", "--quiet", *args]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}


def _run(problem: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        _cli("run", str(problem), "--out", str(out), "--workers", "1", *extra),
        capture_output=True,
        text=True,
        env=_env(),
        timeout=300,
    )


def _without_timings(obj):
    """Metrics and logs with the wall-clock fields removed (everything else must match bitwise)."""
    if isinstance(obj, dict):
        return {k: _without_timings(v) for k, v in obj.items() if not (k.startswith("t_") or k.startswith("seconds"))}
    if isinstance(obj, list):
        return [_without_timings(v) for v in obj]
    return obj


def _outcome(run_dir: Path) -> tuple[dict[str, np.ndarray], str, list]:
    """(policy tensors, metrics JSON without timings, log lines without timings) of a finished run."""
    data = torch.load(run_dir / "policy.pt", weights_only=True)
    tensors = {k: v.numpy().copy() for k, v in data["state_dict"].items()}
    metrics = json.dumps(_without_timings(json.loads((run_dir / "metrics.json").read_text())), sort_keys=True)
    log = [_without_timings(json.loads(line)) for line in (run_dir / "log.jsonl").read_text().splitlines()]
    return tensors, metrics, log


def _assert_same(a: Path, b: Path) -> None:
    ta, ma, la = _outcome(a)
    tb, mb, lb = _outcome(b)
    assert ta.keys() == tb.keys()
    for k in ta:
        np.testing.assert_array_equal(ta[k], tb[k], err_msg=k)  # bitwise: equal floats, NaN = NaN
    assert ma == mb
    assert la == lb


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, Path]:
    """(problem, uninterrupted run directory)."""
    folder = tmp_path_factory.mktemp("tiny")
    problem = folder / "tiny.yaml"
    problem.write_text(tiny_problem_text())
    proc = _run(problem, folder / "ref")
    assert proc.returncode == 0, proc.stderr
    return problem, folder / "ref"


# Moments of a run, by the file that marks them: the run directory claimed, the data sets
# solved, each checkpoint, the policy written (then the evaluation runs for seconds). A kill
# point is one of them plus a uniform delay: anchored to progress rather than to the clock, so
# the points spread over the run's stages whatever the machine's load.
STAGES = (
    "manifest.json",
    "datasets.npz",
    "checkpoints/iter_001.pt",
    "checkpoints/iter_002.pt",
    "checkpoints/iter_003.pt",
    "policy.pt",
)
MAX_DELAY_S = 0.25


def kill_points(n: int, seed: int) -> list[tuple[str, float]]:
    """``n`` (stage, delay) pairs, each stage drawn uniformly, each delay in [0, MAX_DELAY_S)."""
    rng = np.random.default_rng(seed)
    return [(STAGES[int(rng.integers(len(STAGES)))], float(rng.uniform(0.0, MAX_DELAY_S))) for _ in range(n)]


def _kill_and_resume(problem: Path, out: Path, stage: str, delay: float) -> str:
    """Start a run, SIGKILL it ``delay`` s after ``stage`` appears, resume it; returns what the
    kill interrupted."""
    proc = subprocess.Popen(
        _cli("run", str(problem), "--out", str(out), "--workers", "1"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=_env(),
    )
    try:
        while not (out / stage).exists() and proc.poll() is None:
            time.sleep(0.005)
        time.sleep(delay)
        if proc.poll() is not None:
            killed = f"finished before the kill ({stage} + {delay:.2f} s)"
        else:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            ckpts = len(list((out / "checkpoints").glob("iter_*.pt"))) if out.is_dir() else 0
            killed = f"killed {delay:.2f} s after {stage} ({ckpts} checkpoints)"
    finally:
        proc.kill()
        proc.wait()
    resumed = _run(problem, out, "--resume")
    assert resumed.returncode == 0, f"{killed}: {resumed.stderr}"
    return killed


def _check_kills(reference, tmp_path: Path, n: int, seed: int) -> list[str]:
    problem, ref = reference
    seen = []
    for i, (stage, delay) in enumerate(kill_points(n, seed)):
        out = tmp_path / f"cut{i}"
        seen.append(_kill_and_resume(problem, out, stage, delay))
        _assert_same(ref, out)
    return seen


def test_kill_at_random_moments_then_resume_is_bitwise_identical(reference, tmp_path):
    seen = _check_kills(reference, tmp_path, 2, seed=14)
    assert all(s.startswith("killed") for s in seen), seen


@pytest.mark.slow
def test_kill_at_ten_random_moments_then_resume_is_bitwise_identical(reference, tmp_path):
    seen = _check_kills(reference, tmp_path, 10, seed=1014)
    assert sum(s.startswith("killed") for s in seen) >= 9, seen


def test_a_damaged_last_checkpoint_falls_back_to_the_previous_one(reference, tmp_path):
    problem, ref = reference
    out = tmp_path / "damaged"
    first = _run(problem, out, "--stop-after", "2")
    assert first.returncode == 0, first.stderr
    last = out / "checkpoints" / "iter_002.pt"
    data = bytearray(last.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte: torch may well load it, the sha256 does not match
    last.write_bytes(bytes(data))
    resumed = _run(problem, out, "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert "iter_002.pt is damaged" in resumed.stderr and "falling back to an earlier checkpoint" in resumed.stderr
    _assert_same(ref, out)
