"""What the tools share: dated result records, the tiny trained run, the authors' discretizer.

The one module the scripts in tools/ import besides the package (``python tools/NAME.py`` puts
tools/ first on the module path, so ``from common import ...`` needs no path edit):

    console = recording_console()          # a rich Console that keeps what it prints
    ...
    write_record(console, "ptr-iteration-benchmark")   # docs/results/<today>/<name>.md

A record holds the exact command line, the git commit (and whether the tree was dirty), the
library versions, compiler, CPU and core count, and the tool's output as printed. Figures in
the README link to these files. ``tiny_run(folder)`` trains ``tests/data/rocket_tiny.yaml`` (the
policy the tests use); ``variational_discretize`` is the solve_ivp discretizer of the authors'
approach that bench_discretize.py and bench_ptr.py compare against.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
from rich.console import Console
from scipy.integrate import solve_ivp

from gps_casadi.spec.model import Model
from gps_casadi.util.environment import library_environment
from gps_casadi.util.files import read_npz

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "docs" / "results"
TINY = REPO / "tests" / "data" / "rocket_tiny.yaml"
# solve_ivp tolerances of the variational equations (the authors' discretization)
RTOL = ATOL = 1e-10


def recording_console(width: int = 200) -> Console:
    """A console that prints as usual and records the text for :func:`write_record`."""
    return Console(record=True, width=None if sys.stdout.isatty() else width)


def _git(*args: str) -> str:
    r = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=False)
    return r.stdout.strip()


def commit() -> str:
    """The short git commit, marked when the tree has uncommitted changes."""
    head = _git("rev-parse", "--short", "HEAD") or "unknown"
    return head + (" (with uncommitted changes)" if _git("status", "--porcelain", "--untracked-files=no") else "")


def environment() -> dict[str, str]:
    """Versions and machine facts that decide timings and numbers: the libraries, compiler and
    CPU (gps_casadi.util.environment), the core count and platform, torch when installed."""
    libs = library_environment(torch=True)
    env = {k: libs[k] for k in ("python", "numpy", "scipy", "casadi", "clarabel", "compiler", "cpu")}
    env |= {"cores": str(os.cpu_count()), "platform": platform.platform()}
    if "torch" in libs:
        env["torch"] = libs["torch"]
    return env


def fresh_record_path(folder: Path, name: str) -> Path:
    """``folder/<name>.md``, or ``<name>-2.md``, ``-3``, … when taken: a second run of a tool on the
    same day must not write over the record that a decision already cites."""
    path, n = folder / f"{name}.md", 2
    while path.exists():
        path, n = folder / f"{name}-{n}.md", n + 1
    return path


def write_record(console: Console, name: str, note: str = "") -> Path:
    """Write ``docs/results/<YYYY-MM-DD>/<name>.md`` from what ``console`` printed."""
    today = _dt.date.today().isoformat()
    env = environment()
    lines = [
        f"# {name} ({today})",
        "",
        f"- command: `python {' '.join(sys.argv)}`",
        f"- commit: {commit()}",
        *[f"- {k}: {v}" for k, v in env.items()],
    ]
    if note:
        lines += ["", note]
    lines += ["", "```", console.export_text(clear=False).rstrip(), "```", ""]
    path = fresh_record_path(RESULTS / today, name)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    console.print(f"wrote {path.relative_to(REPO)}")
    return path


def record_if_asked(console: Console, name: str | None) -> None:
    """:func:`write_record` when the tool was given ``--record NAME`` (``name`` None: nothing)."""
    if name:
        write_record(console, name)


def last_samples(run: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, u, k) rows of a GPS run's last samples file, every node (k the node index)."""
    files = sorted((run / "checkpoints").glob("samples_*.npz"))
    if not files:
        raise SystemExit(f"{run}: no checkpoints/samples_*.npz (a GPS run directory)")
    f = read_npz(files[-1], ("X", "U"), "samples file", ("X", "U"))
    M, K = f["X"].shape[:2]
    return f["X"].reshape(-1, f["X"].shape[-1]), f["U"].reshape(-1, f["U"].shape[-1]), np.tile(np.arange(K), M)


def tiny_run(folder: Path, workers: int = 1, problem: Path = TINY) -> Path:
    """Train ``problem`` (default ``tests/data/rocket_tiny.yaml``: the quick rocket problem with 2
    GPS iterations of 300 Adam steps, about 10 s) into ``folder/run`` and return the run directory;
    the tests train the same file, so a benchmark and a test see the same policy."""
    from gps_casadi.cli.main import main

    run = Path(folder) / "run"
    if main(["--quiet", "run", str(problem), "--out", str(run), "--workers", str(workers)]) != 0:
        raise SystemExit(f"gps-casadi run {problem} failed")
    return run


def variational_function(model: Model) -> ca.Function:
    """``(t, x, u) -> (f, f_x, f_u)`` as one CasADi Function (dense Jacobians)."""
    f = model.f
    return ca.Function(
        "fvar",
        [model.t, model.x, model.u],
        [f, ca.densify(ca.jacobian(f, model.x)), ca.densify(ca.jacobian(f, model.u))],
    )


def variational_discretize(
    fvar: ca.Function, nx: int, nu: int, dt: float, X: np.ndarray, U: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """x_next, A, B of every interval by solve_ivp (RK45) on the augmented state
    [x, Φ_A, Φ_B], Φ_A' = f_x Φ_A, Φ_B' = f_x Φ_B + f_u (the authors' discretization).

    Also returns the number of right-hand-side evaluations over the trajectory.
    """

    def rhs(t: float, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        x = y[:nx]
        PA = y[nx : nx + nx * nx].reshape(nx, nx)
        PB = y[nx + nx * nx :].reshape(nx, nu)
        f, fx, fu = (r.full() for r in fvar(t, x, u))
        return np.concatenate([f.ravel(), (fx @ PA).ravel(), (fx @ PB + fu).ravel()])

    K = X.shape[0]
    xn, A, B = np.zeros((K - 1, nx)), np.zeros((K - 1, nx, nx)), np.zeros((K - 1, nx, nu))
    nfev = 0
    for k in range(K - 1):
        y0 = np.concatenate([X[k], np.eye(nx).ravel(), np.zeros(nx * nu)])
        sol = solve_ivp(rhs, (k * dt, (k + 1) * dt), y0, method="RK45", rtol=RTOL, atol=ATOL, args=(U[k],))
        y = sol.y[:, -1]
        nfev += sol.nfev
        xn[k] = y[:nx]
        A[k] = y[nx : nx + nx * nx].reshape(nx, nx)
        B[k] = y[nx + nx * nx :].reshape(nx, nu)
    return xn, A, B, nfev
