"""The environment that decides the bits of a result: library versions, compiler, CPU, platform.

The golden files (tests/golden/environment.json, gps_environment.json) record it, and their
tests compare bitwise only when today's equals the recorded one; the dated result records of
tools/ print it beside their figures. torch's version is read from its installed metadata,
not by importing it (torch stays inside gps_casadi.learning; its ``__version__`` is the same
string, e.g. ``2.13.0+cpu``).
"""

from __future__ import annotations

import importlib.metadata
import platform
import subprocess
from pathlib import Path


def _compiler() -> str:
    """The first line of ``cc --version`` (``none`` without a C compiler)."""
    try:
        out = subprocess.run(["cc", "--version"], capture_output=True, text=True, check=False).stdout
    except OSError:
        return "none"
    lines = out.splitlines()
    return lines[0] if lines else "none"


def _cpu() -> str:
    """The CPU's model name from /proc/cpuinfo (``unknown`` where there is none)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def library_environment(torch: bool = False) -> dict[str, str]:
    """``{python, numpy, scipy, casadi, clarabel, compiler, cpu, machine, system}`` and, with
    ``torch`` and torch installed, ``torch``: what a rounding difference can come from."""
    import casadi
    import clarabel
    import numpy
    import scipy

    # casadi declares no __version__ to the type checker (it is set at import)
    env = {
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "casadi": casadi.__version__,  # type: ignore[attr-defined]
        "clarabel": clarabel.__version__,
        "compiler": _compiler(),
        "cpu": _cpu(),
        "machine": platform.machine(),
        "system": platform.system(),
    }
    if torch:
        try:
            env["torch"] = importlib.metadata.version("torch")
        except importlib.metadata.PackageNotFoundError:
            pass
    return env
