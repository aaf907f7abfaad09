"""Dated result files for the benchmarks: what a tool printed, the command, commit and environment.

    console = recording_console()          # a rich Console that keeps what it prints
    ...
    write_record(console, "ptr-iteration-benchmark")   # docs/results/<today>/<name>.md

A record holds the exact command line, the git commit (and whether the tree was dirty), the
library versions, compiler, CPU and core count, and the tool's output as printed. Figures in
the README link to these files.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
import sys
from pathlib import Path

from rich.console import Console

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "docs" / "results"


def recording_console(width: int = 200) -> Console:
    """A console that prints as usual and records the text for :func:`write_record`."""
    return Console(record=True, width=None if sys.stdout.isatty() else width)


def _git(*args: str) -> str:
    r = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=False)
    return r.stdout.strip()


def environment() -> dict[str, str]:
    """Versions and machine facts that decide timings and numbers."""
    import casadi
    import clarabel
    import numpy
    import scipy

    cc = subprocess.run(["cc", "--version"], capture_output=True, text=True, check=False).stdout.splitlines()
    cpu = platform.processor() or "unknown"
    try:
        cpu = next(
            line.split(":", 1)[1].strip()
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("model name")
        )
    except (OSError, StopIteration):
        pass
    env = {
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "casadi": casadi.__version__,
        "clarabel": clarabel.__version__,
        "compiler": cc[0] if cc else "none",
        "cpu": cpu,
        "cores": str(os.cpu_count()),
        "platform": platform.platform(),
    }
    try:
        import torch

        env["torch"] = torch.__version__
    except ImportError:
        pass
    return env


def write_record(console: Console, name: str, note: str = "") -> Path:
    """Write ``docs/results/<YYYY-MM-DD>/<name>.md`` from what ``console`` printed."""
    today = _dt.date.today().isoformat()
    commit = _git("rev-parse", "--short", "HEAD") or "unknown"
    dirty = " (with uncommitted changes)" if _git("status", "--porcelain", "--untracked-files=no") else ""
    env = environment()
    lines = [
        f"# {name} ({today})",
        "",
        f"- command: `python {' '.join(sys.argv)}`",
        f"- commit: {commit}{dirty}",
        *[f"- {k}: {v}" for k, v in env.items()],
    ]
    if note:
        lines += ["", note]
    lines += ["", "```", console.export_text(clear=False).rstrip(), "```", ""]
    path = RESULTS / today / f"{name}.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    console.print(f"wrote {path.relative_to(REPO)}")
    return path
