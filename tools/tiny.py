"""A small trained run for the benchmarks: ``tests/data/rocket_tiny.yaml`` through ``run``.

``tiny_run(folder)`` trains the tiny problem (the quick rocket problem with 2 GPS iterations of
300 Adam steps, about 10 s) into ``folder/run`` and returns the run directory; ``problem=`` another
tiny problem (tests/data/rover_tiny.yaml). The tests use the same files, so a benchmark and a
test see the same policy.
"""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "tests" / "data" / "rocket_tiny.yaml"


def tiny_run(folder: Path, workers: int = 1, problem: Path = TINY) -> Path:
    """Train ``problem`` (default ``tests/data/rocket_tiny.yaml``) into ``folder/run`` (the run directory)."""
    from gps_casadi.cli.main import main

    run = Path(folder) / "run"
    if main(["--quiet", "run", str(problem), "--out", str(run), "--workers", str(workers)]) != 0:
        raise SystemExit(f"gps-casadi run {problem} failed")
    return run
