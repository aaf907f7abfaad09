#!/usr/bin/env python
"""Benchmark the RK4-ZOH discretizer: compiled C vs CasADi VM vs the variational equations.

All three are measured in one run on the same K-node reference trajectory (a straight-line guess
from a training state) and printed as one ``rich`` table next to the targets:

(a) compiled C   ``Discretizer.discretize(X, U)`` from ``load_discretizer(model, t_f, K, substeps)``;
(b) CasADi VM    the same from ``load_discretizer(..., compiled=False)``;
(c) variational  the paper authors' way: for each of the K - 1 intervals integrate
                 ``[x, Phi_A, Phi_B]`` with ``Phi_A' = f_x Phi_A``, ``Phi_B' = f_x Phi_B + f_u``
                 by ``scipy.integrate.solve_ivp`` (RK45), f, f_x, f_u evaluated by a CasADi
                 Function.

(b) and (c) are checked against (a) (max abs difference of x_next, A, B). Build times: a cold
build into a fresh temporary cache, and the warm load (a second ``load_discretizer`` with the
same cache), with a breakdown of where the warm time goes.

Timings use ``time.perf_counter`` around each call, after warm-up calls; reported is the median.

    python tools/bench_discretize.py [--problem problems/rocket.yaml] [--repeats 200] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from common import ATOL, RTOL, recording_console, variational_discretize, variational_function, write_record
from rich.table import Table

from gps_casadi.dynamics import codegen
from gps_casadi.dynamics.discretize import BufferedFunction, Discretizer, build_symbolic, load_discretizer
from gps_casadi.spec.problem import Problem, load_problem

REPO = Path(__file__).resolve().parents[1]

# Targets: results key -> (comparison, bound, unit shown)
TARGETS = {
    "compiled_ms": ("<=", 0.2, "ms"),
    "vm_over_compiled": (">=", 10.0, "x"),
    "cold_s": ("<=", 5.0, "s"),
    "warm_s": ("<=", 0.05, "s"),
}
# Sanity bounds for the agreement checks (not targets of the brief; RK4 with 5 substeps is
# ~1e-10 from a tight RK45 solution, the VM evaluates the same expression graph as the C code).
AGREE = {"vm": 1e-12, "scipy": 1e-7}


# ---------------------------------------------------------------------------------------------
# Setup
# ---------------------------------------------------------------------------------------------


def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--problem", type=Path, default=REPO / "problems" / "rocket.yaml")
    ap.add_argument("--repeats", type=int, default=200, help="timed calls for (a) and (b)")
    ap.add_argument("--scipy-repeats", type=int, default=5, help="timed calls for (c), which is slow")
    ap.add_argument("--state", type=int, default=-1, help="index of the training state (default: last)")
    ap.add_argument("--json", type=Path, default=None, metavar="OUT", help="also write the results as JSON")
    return ap.parse_args()


def reference_trajectory(problem: Problem, index: int) -> tuple[np.ndarray, np.ndarray]:
    """Straight-line reference: states interpolated from a training x0 to the final target.

    Free final components (NaN in the target, the mass) stay at their initial value; the
    quaternion is renormalized at every node; thrust is ``[0, 0, m_k |g|]`` (hover, body z).
    """
    model = problem.model
    states = problem.sets["train"] if "train" in problem.sets else next(iter(problem.sets.values()))
    x0 = states.states[index]
    xf = problem.final_state_target()
    xf = np.where(np.isnan(xf), x0, xf)
    s = np.linspace(0.0, 1.0, problem.K)[:, None]
    X = (1 - s) * x0 + s * xf
    qs = model.quaternion_slice
    if qs is not None:
        X[:, qs] /= np.linalg.norm(X[:, qs], axis=1, keepdims=True)
    g = float(np.linalg.norm(model.params["g_I"]))
    m = X[:, model.state_index("m")]
    U = np.zeros((problem.K, model.nu))
    U[:, 2] = m * g
    return X, U


def median_time(fn: Callable[[], object], repeats: int, warmup: int = 3) -> float:
    """Median wall time of ``fn()`` in seconds over ``repeats`` calls, after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def interleaved_median_times(fns: dict[str, Callable[[], object]], repeats: int, warmup: int = 20) -> dict[str, float]:
    """Median wall times (s) of several callables timed in alternation, one call of each per round.

    Alternating makes slow drifts of the machine (frequency, neighbours) hit all of them alike,
    which keeps their ratio honest.
    """
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(ts) for name, ts in times.items()}


def timed(fn: Callable[[], object]) -> tuple[object, float]:
    """``fn()`` and its wall time in seconds."""
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


# ---------------------------------------------------------------------------------------------
# (c) the variational equations with scipy
# ---------------------------------------------------------------------------------------------


# variational_function and variational_discretize: tools/common.py (bench_ptr.py uses them too)


# ---------------------------------------------------------------------------------------------
# Measurements
# ---------------------------------------------------------------------------------------------


def max_diffs(ref, other) -> dict[str, float]:
    """Max abs differences of (x_next, A, B) between two (x_next, A, B) triples."""
    return {name: float(np.max(np.abs(a - b))) for name, a, b in zip(("x_next", "A", "B"), ref, other, strict=False)}


def bench_evaluation(
    problem: Problem, X: np.ndarray, U: np.ndarray, cache: Path, repeats: int, scipy_repeats: int
) -> dict:
    """(a), (b), (c): median time per trajectory and agreement with (a)."""
    model, t_f, K, M = problem.model, problem.t_f, problem.K, problem.substeps
    comp, _ = load_discretizer(model, t_f, K, M, cache=cache)
    vm, _ = load_discretizer(model, t_f, K, M, compiled=False)
    assert comp.kind == "compiled", "no C compiler: the compiled path fell back to the VM"
    fvar = variational_function(model)

    def triple(d):
        return d.x_next, d.A, d.B

    kernel = BufferedFunction(comp.functions["trajectory"])  # the C call alone, no Python wrapping
    kernel(X, U)
    ab = interleaved_median_times(
        {"compiled": lambda: comp.discretize(X, U), "vm": lambda: vm.discretize(X, U), "kernel": kernel.trigger},
        repeats,
    )
    out = {
        "compiled_ms": 1e3 * ab["compiled"],
        "kernel_ms": 1e3 * ab["kernel"],
        "vm_ms": 1e3 * ab["vm"],
        "scipy_ms": 1e3
        * median_time(lambda: variational_discretize(fvar, model.nx, model.nu, comp.dt, X, U), scipy_repeats, warmup=1),
    }
    ref = triple(comp.discretize(X, U))
    out["diff_vm"] = max_diffs(ref, triple(vm.discretize(X, U)))
    *sc, out["scipy_nfev"] = variational_discretize(fvar, model.nx, model.nu, comp.dt, X, U)
    out["diff_scipy"] = max_diffs(ref, sc)
    out["vm_over_compiled"] = out["vm_ms"] / out["compiled_ms"]
    out["scipy_over_compiled"] = out["scipy_ms"] / out["compiled_ms"]
    return out


def bench_build(problem: Problem, cache: Path, warm_repeats: int = 5) -> dict:
    """Cold build into the empty ``cache`` and the warm load from it (median of ``warm_repeats``)."""
    model, t_f, K, M = problem.model, problem.t_f, problem.K, problem.substeps
    (_, res), cold = timed(lambda: load_discretizer(model, t_f, K, M, cache=cache))
    assert not res.hit, f"cache {cache} was not empty"
    warm = median_time(lambda: load_discretizer(model, t_f, K, M, cache=cache), warm_repeats, warmup=1)
    return {"cold_s": cold, "cold_compile_functions_s": res.seconds, "warm_s": warm, "library": str(res.library)}


def cold_breakdown(problem: Problem, cache: Path) -> dict:
    """The cold-build stages separately (symbolic, hash, C generation, cc, load), in a fresh cache."""
    model = problem.model
    sym, t_sym = timed(lambda: build_symbolic(model, problem.t_f, problem.K, problem.substeps))
    cc = codegen.find_compiler()
    key, t_hash = timed(
        lambda: codegen.content_hash(sym.functions, codegen.compiler_identity(cc), codegen.DEFAULT_FLAGS)
    )
    cname = f"bench_{key[:16]}"
    src, t_gen = timed(lambda: codegen._generate(sym.functions, cache, cname))
    lib = cache / f"lib{cname}.so"
    _, t_cc = timed(lambda: codegen._compile(cc, src, lib, codegen.DEFAULT_FLAGS))
    _, t_load = timed(lambda: codegen._load(lib, list(sym.functions)))
    return {
        "symbolic_s": t_sym,
        "hash_s": t_hash,
        "generate_s": t_gen,
        "cc_s": t_cc,
        "load_s": t_load,
        "c_source_kb": src.stat().st_size / 1024,
    }


def warm_breakdown(problem: Problem, library: Path, repeats: int = 9) -> dict:
    """Median time of each stage of a warm ``load_discretizer`` (cache hit), in seconds."""
    model = problem.model
    args = (model, problem.t_f, problem.K, problem.substeps)
    sym = build_symbolic(*args)
    fns = sym.functions
    cc = codegen.find_compiler()
    loaded = codegen._load(library, list(fns))
    cc_id = codegen.compiler_identity(cc)
    return {
        "symbolic_s": median_time(lambda: build_symbolic(*args), repeats, warmup=1),
        "serialize_s": median_time(lambda: [f.serialize() for f in fns.values()], repeats, warmup=1),
        "compiler_id_s": median_time(lambda: codegen.compiler_identity(cc), repeats, warmup=1),
        "hash_total_s": median_time(lambda: codegen.content_hash(fns, cc_id, codegen.DEFAULT_FLAGS), repeats, warmup=1),
        "external_s": median_time(lambda: codegen._load(library, list(fns)), repeats, warmup=1),
        "discretizer_init_s": median_time(lambda: Discretizer(sym, loaded, "compiled"), repeats, warmup=1),
        "serialized_kb": sum(len(f.serialize()) for f in fns.values()) / 1024,
    }


# ---------------------------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------------------------


def verdict(key: str, value: float) -> tuple[str, str]:
    """(target text, PASS/MISS markup) for a targeted measurement."""
    op, bound, unit = TARGETS[key]
    ok = value <= bound if op == "<=" else value >= bound
    return f"{op} {bound:g} {unit}", "[green]PASS[/]" if ok else "[red]MISS[/]"


def agree_verdict(diffs: dict[str, float], tol: float) -> tuple[str, str]:
    ok = max(diffs.values()) <= tol
    return f"<= {tol:.0e} (sanity)", "[green]ok[/]" if ok else "[red]DIFF[/]"


def ms(seconds: float) -> str:
    return f"{1e3 * seconds:.1f} ms"


def render(problem: Problem, ev: dict, build: dict, cold: dict, warm: dict, args: argparse.Namespace) -> Table:
    t = Table(
        title=f"Discretizer benchmark: {Path(problem.file).name}, K={problem.K}, "
        f"substeps={problem.substeps}, nx={problem.model.nx}, nu={problem.model.nu}"
    )
    t.add_column("measurement")
    t.add_column("value", justify="right")
    t.add_column("target")
    t.add_column("")

    t.add_row(
        "(a) compiled C: discretize(X, U) per trajectory",
        f"{ev['compiled_ms']:.3f} ms",
        *verdict("compiled_ms", ev["compiled_ms"]),
    )
    t.add_row("    of which the C call (Function buffer)", f"{ev['kernel_ms']:.3f} ms", "", "")
    t.add_row("(b) CasADi VM: discretize(X, U) per trajectory", f"{ev['vm_ms']:.3f} ms", "", "")
    t.add_row(
        f"(c) variational eqs, solve_ivp RK45 rtol=atol={RTOL:g}",
        f"{ev['scipy_ms']:.1f} ms",
        f"{ev['scipy_nfev']} RHS evaluations",
        "",
    )
    t.add_row("(b)/(a)", f"{ev['vm_over_compiled']:.1f}x", *verdict("vm_over_compiled", ev["vm_over_compiled"]))
    t.add_row("(c)/(a)", f"{ev['scipy_over_compiled']:.0f}x", "", "")
    t.add_section()
    for label, key, tol in (("(b) vs (a)", "diff_vm", AGREE["vm"]), ("(c) vs (a)", "diff_scipy", AGREE["scipy"])):
        d = ev[key]
        t.add_row(
            f"{label} max|diff| x_next / A / B",
            " / ".join(f"{d[k]:.1e}" for k in ("x_next", "A", "B")),
            *agree_verdict(d, tol),
        )
    t.add_section()
    t.add_row(
        "cold build: load_discretizer, fresh cache", f"{build['cold_s']:.2f} s", *verdict("cold_s", build["cold_s"])
    )
    t.add_row(
        "  symbolic / hash+cc id / C gen / cc / load",
        " / ".join(ms(cold[k]) for k in ("symbolic_s", "hash_s", "generate_s", "cc_s", "load_s")),
        f"{cold['c_source_kb']:.0f} kB of C",
        "",
    )
    t.add_row(
        "warm load: load_discretizer, cache hit (median of 5)", ms(build["warm_s"]), *verdict("warm_s", build["warm_s"])
    )
    t.add_row("  build_symbolic", ms(warm["symbolic_s"]), "", "")
    t.add_row(
        "  content_hash (serialize + sha256)",
        ms(warm["hash_total_s"]),
        f"{warm['serialized_kb']:.0f} kB serialized",
        "",
    )
    t.add_row("    Function.serialize", ms(warm["serialize_s"]), "", "")
    t.add_row("    compiler_identity", ms(warm["compiler_id_s"]), "", "")
    t.add_row("  casadi.external (3 functions)", ms(warm["external_s"]), "", "")
    t.add_row("  Discretizer(...) buffers", ms(warm["discretizer_init_s"]), "", "")
    t.caption = (
        f"median over {args.repeats} calls for (a) and (b) (timed alternately), {args.scipy_repeats} for (c); "
        "time.perf_counter, warm-up calls first;\n(c) evaluates f, f_x, f_u with one CasADi Function; "
        "the warm-load breakdown rows are medians of 9 calls of each stage alone"
    )
    return t


def main() -> None:
    args = parse_args()
    problem = load_problem(args.problem)
    X, U = reference_trajectory(problem, args.state)
    with tempfile.TemporaryDirectory(prefix="bench-disc-") as tmp:
        root = Path(tmp)
        (root / "a").mkdir()
        (root / "b").mkdir()
        build = bench_build(problem, root / "a")
        cold = cold_breakdown(problem, root / "b")
        warm = warm_breakdown(problem, Path(build["library"]))
        ev = bench_evaluation(problem, X, U, root / "a", args.repeats, args.scipy_repeats)
    console = recording_console(120)
    console.print(render(problem, ev, build, cold, warm, args))
    write_record(console, "discretizer-benchmark")
    if args.json:
        results = {
            "problem": str(args.problem),
            "K": problem.K,
            "substeps": problem.substeps,
            "rtol": RTOL,
            "atol": ATOL,
            "evaluation": ev,
            "build": build,
            "cold_breakdown": cold,
            "warm_breakdown": warm,
            "targets": {k: list(v) for k, v in TARGETS.items()},
        }
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
