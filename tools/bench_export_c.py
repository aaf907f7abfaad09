"""Benchmark of ``export-c``: one ``initial_guess`` call in C against the Python rollout.

    python tools/bench_export_c.py [RUN_DIR | --problem FILE] [--states N] [--repeat R] [--out FILE]

Without RUN_DIR, ``--problem`` (default tests/data/rocket_tiny.yaml, 2 GPS iterations; e.g.
tests/data/rover_tiny.yaml for a free final time) is trained into a temporary directory first.
The export is compiled with ``cc -std=c99 -O2 -fPIC -shared`` and called through ctypes (the
~1 µs ctypes call overhead is included); the Python side is ``PolicyInitializer.guess`` (torch
network, deployed projection, compiled CasADi RK4 step; with a free final time the time head
and the dilated step, as the C call) on the same states. Prints both per call and their ratio,
the generated code size, and writes docs/results/<date>/export-c.md (export-c-<model>.md for a
model other than the rocket) with the command, the environment and the git commit.
"""

from __future__ import annotations

import argparse
import ctypes
import datetime
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from common import REPO, RESULTS, TINY, environment

from gps_casadi.cli.main import main as cli
from gps_casadi.export import export_c
from gps_casadi.formats.rundir import load_run_problem
from gps_casadi.learning.deploy import PolicyInitializer


def _first_line(cmd: list[str]) -> str:
    try:
        return subprocess.run(cmd, capture_output=True, text=True, check=False).stdout.splitlines()[0].strip()
    except (OSError, IndexError):
        return "unknown"


def _rel(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(REPO))
    except ValueError:
        return str(path)


def bench(run: Path, n_states: int, repeat: int) -> dict:
    problem = load_run_problem(run)
    out = Path(tempfile.mkdtemp(prefix="bench_export_c_"))
    res = export_c(run, out, "bench")
    subprocess.run(
        ["cc", "-std=c99", "-O2", "-fPIC", "-shared", "-o", "libbench.so", "bench.c", "bench_casadi.c", "-lm"],
        cwd=out,
        check=True,
    )
    lib = ctypes.CDLL(str(out / "libbench.so"))
    dp = ctypes.POINTER(ctypes.c_double)
    K, nx, nu = problem.K, problem.model.nx, problem.model.nu
    rng = np.random.default_rng(0)
    base = np.concatenate([s.states for s in problem.sets.values()])
    X0 = base[rng.integers(0, len(base), n_states)].copy()
    X = np.zeros((K, nx))
    U = np.zeros((K, nu))
    keep = [np.ascontiguousarray(x) for x in X0]  # the buffers must outlive the pointers
    ptrs = [x.ctypes.data_as(dp) for x in keep]
    Xp, Up = X.ctypes.data_as(dp), U.ctypes.data_as(dp)
    c_best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for p in ptrs:
            if lib.bench_initial_guess(p, Xp, Up) != 0:
                raise RuntimeError("initial_guess failed")
        c_best = min(c_best, (time.perf_counter() - t0) / len(ptrs))
    init = PolicyInitializer.from_run(problem, run)
    init.guess(X0[0])  # warm
    py_best = np.inf
    for _ in range(max(1, repeat // 10)):
        t0 = time.perf_counter()
        for x0 in X0:
            init.guess(x0)
        py_best = min(py_best, (time.perf_counter() - t0) / len(X0))
    if problem.free_t_f is not None:  # the C call predicts t_f too: check it is Python's
        t_c = ctypes.c_double(0.0)
        x = np.ascontiguousarray(X0[0])
        if lib.bench_initial_guess_tf(x.ctypes.data_as(dp), Xp, Up, ctypes.byref(t_c)) != 0:
            raise RuntimeError("initial_guess_tf failed")
        if abs(t_c.value - init.guess_t_f(X0[0])) > 1e-9 or np.abs(X - init.guess(X0[0])[0]).max() > 1e-9:
            raise RuntimeError("the C guess differs from Python's")
    files = [out / n for n in ("bench.c", "bench.h", "bench_casadi.c", "bench_casadi.h")]
    size = {f.name: (f.stat().st_size, len(f.read_text().splitlines())) for f in files}
    lib_size = (out / "libbench.so").stat().st_size
    return {
        "c_us": c_best * 1e6,
        "py_us": py_best * 1e6,
        "size": size,
        "lib_bytes": lib_size,
        "projection": res.projection.description,
        "model": problem.model.name,
        "horizon": (
            f"fixed t_f = {problem.t_f:g}"
            if problem.free_t_f is None
            else f"free t_f ∈ [{problem.free_t_f.min:g}, {problem.free_t_f.max:g}] (time head and dilated step in "
            "the call)"
        ),
        "K": K,
        "nx": nx,
        "nu": nu,
        "states": n_states,
        "repeat": repeat,
        "run": str(run),
    }


def report(r: dict) -> str:
    commit = _first_line(["git", "-C", str(REPO), "rev-parse", "HEAD"])
    dirty = subprocess.run(
        ["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
        capture_output=True,
        text=True,
        check=False,
    ).stdout.strip()
    env = environment()
    command = " ".join(["python", *sys.argv])
    rows = "\n".join(f"| {n} | {b:,} | {lines:,} |" for n, (b, lines) in r["size"].items())
    total_b = sum(b for b, _ in r["size"].values())
    total_l = sum(lines for _, lines in r["size"].values())
    return f"""# export-c benchmark, {r["model"]}, {datetime.date.today().isoformat()}

`{command}` — one `initial_guess` call of the {r["model"]} (K = {r["K"]}, nx = {r["nx"]}, nu = {r["nu"]},
{r["horizon"]}; {r["source"]}) over {r["states"]} states, best of {r["repeat"]} passes (C)
and {max(1, r["repeat"] // 10)} (Python).

| | per call | ratio |
|---|---:|---:|
| C (`-O2`, through ctypes) | {r["c_us"]:.1f} µs | 1 |
| Python `PolicyInitializer.guess` | {r["py_us"]:.1f} µs | {r["py_us"] / r["c_us"]:.0f}x |

Projection in the export: {r["projection"]}.

Generated code:

| file | bytes | lines |
|---|---:|---:|
{rows}
| total | {total_b:,} | {total_l:,} |

Shared library (`-O2`): {r["lib_bytes"]:,} bytes.

Environment: CPU {env["cpu"]} ({platform.machine()}, 2 cores shared with other jobs); compiler
{env["compiler"]}; Python {env["python"]}, numpy {env["numpy"]},
torch {env.get("torch", "none")}, casadi {env["casadi"]}, clarabel {env["clarabel"]};
git commit {commit}{" (with uncommitted changes)" if dirty else ""}.
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", nargs="?", type=Path)
    ap.add_argument("--problem", type=Path, default=TINY, help="trained first when no RUN_DIR is given")
    ap.add_argument("--states", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=50)
    ap.add_argument("--out", type=Path, help="default docs/results/<date>/export-c[-<model>].md")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        run = args.run_dir
        if run is None:
            run = Path(tmp) / "run"
            if cli(["--quiet", "run", str(args.problem), "--out", str(run), "--workers", "1"]) != 0:
                raise SystemExit(f"gps-casadi run {args.problem} failed")
        r = bench(run, args.states, args.repeat)
        r["source"] = f"run directory `{args.run_dir}`" if args.run_dir else f"a fresh `run` of `{_rel(args.problem)}`"
    if args.out is None:
        name = "export-c" if r["model"] == "rocket6dof" else f"export-c-{r['model']}"
        args.out = RESULTS / datetime.date.today().isoformat() / f"{name}.md"
    print(
        f"initial_guess: C {r['c_us']:.1f} us/call, Python {r['py_us']:.1f} us/call, ratio {r['py_us'] / r['c_us']:.0f}x"
    )
    for n, (b, lines) in r["size"].items():
        print(f"  {n}: {b} bytes, {lines} lines")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(report(r))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
