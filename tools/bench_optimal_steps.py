"""The optimal mode's plain PTR steps: a fixed count against ``gps.optimal_steps: auto`` (decision
record 0038 in docs/decisions/), timed by phase at several worker counts, with the quality.

For each problem file and each variant (``NAME:KEY=VALUE;...`` overrides, e.g.
``fixed:gps.optimal_steps=10`` and ``auto:gps.optimal_steps=auto``), GPS alone (``GPSRun``, no
imitation baseline, no evaluation) runs ``--iterations`` iterations once per ``--workers`` count;
every iteration's trajectory updates (the penalized step, the optimal steps and the samples),
fit and validation seconds come from its log, with the mean optimal steps a trajectory took and
the validation metrics. Then from each variant's policy (the last worker count's; the runs of
one variant must train the same bits at every worker count, which is checked), PTR on the test
states from the deployed rollout: the paper rule at ptr's weights (converged share, mean
iterations) and the optimal stop (mean iterations, mean cost). The variants of one problem
alternate in the same process, ``--repeats`` times, and the phases are medians over the repeats,
so their ratios share the machine's load; beside the wall ratios, the runs' CPU seconds (this
process and its reaped workers, whose start-up counts too) and the subproblem solves per
trajectory and iteration (1 + the mean optimal steps), the work the exit saves whatever the load.

``--trace N``: the first iteration's plain steps on N training states from their straight-line
PTR solutions, step by step (:func:`step_trace`), against the measure ``auto`` stops at.

The problem needs its training and validation sets (a suite file with only a test set does not
train: tools/gps_weights.py completes one).

    python tools/bench_optimal_steps.py --out /tmp/steps --iterations 4 --workers 1 2 --repeats 2 \\
        --variant fixed:gps.optimal_steps=10 --variant auto:gps.optimal_steps=auto \\
        problems/rover_mintime_quick.yaml problems/quadrotor_quick.yaml
    python tools/bench_optimal_steps.py --out /tmp/trace --trace 3 problems/rocket_precise_deep.yaml
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import shutil
from pathlib import Path

import numpy as np
import yaml
from common import recording_console, write_record

from gps_casadi.evaluation.run import initial_guesses
from gps_casadi.learning.gps import (
    GPSItem,
    GPSRun,
    _update_task,
    lqr_weights,
    problem_scaling,
    sigma_vectors,
)
from gps_casadi.learning.network import load_policy
from gps_casadi.scp.batch import solve_batch
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.subproblem import Subproblem
from gps_casadi.scp.workspace import ProblemRef, problem_discretizer
from gps_casadi.spec.problem import Problem, load_problem
from gps_casadi.util.parallel import make_executor


def say(console, text: str = "") -> None:
    """Print a line as it is (``[s/it]`` is not rich markup)."""
    console.print(text, markup=False)


def parse_variant(text: str) -> tuple[str, dict]:
    """``NAME:KEY=VALUE;KEY=VALUE`` → (NAME, nested overrides); values are YAML."""
    name, _, rest = text.partition(":")
    out: dict = {}
    for kv in filter(None, rest.split(";")):
        key, value = kv.split("=", 1)
        node = out
        *path, last = key.split(".")
        for k in path:
            node = node.setdefault(k, {})
        node[last] = yaml.safe_load(value)
    return name, out


def base_file(problem: Path, out: Path, iterations: int, test_count: int) -> Path:
    """The problem at ``iterations`` GPS iterations, GPS alone (no imitation baseline) and
    ``test_count`` test states (0: the file's): an overlay (``extends:``) of the file."""
    doc: dict = {
        "extends": str(problem.resolve()),
        "gps": {"max_iterations": iterations, "min_iterations": iterations, "baseline": "none"},
    }
    if test_count:
        doc["initial_states"] = {"test": {"count": test_count}}
    path = out / f"{problem.stem}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def variant_file(base: Path, name: str, overrides: dict) -> Path:
    path = base.with_name(f"{base.stem}_{name}.yaml")
    path.write_text(yaml.safe_dump({"extends": str(base), **overrides}, sort_keys=False))
    return path


@dataclasses.dataclass
class Run:
    """One GPS run: its problem and variant, workers, repeat, iteration logs and CPU seconds."""

    problem: str
    variant: str
    workers: int
    repeat: int
    logs: list[dict]
    cpu: float  # this process's and its (reaped) workers' user + system time


def train(problem: Problem, run: Path, workers: int) -> tuple[list[dict], float]:
    """GPS alone into ``run`` with ``workers`` processes; its iteration logs and CPU seconds
    (the pool is shut down before the children's times are read, so they are counted)."""
    shutil.rmtree(run, ignore_errors=True)
    before = _cpu()
    ex = make_executor(workers)
    try:
        st = GPSRun(problem, run, ex, say=lambda _: None).run()
    finally:
        ex.close()
    return st.logs, _cpu() - before


def _cpu() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def ptr_quality(problem: Problem, policy: Path, workers: int) -> dict:
    """PTR on the test states from the policy's deployed rollout: the paper rule at ptr's weights
    and the optimal stop."""
    X0 = problem.sets["test"].states
    guesses, T = initial_guesses(problem, X0, {"gps": policy})
    ex = make_executor(workers)
    try:
        paper = solve_batch(problem, X0, guesses["gps"], problem.ptr.with_overrides(stop="paper"), ex, t_f=T["gps"])
        opt = solve_batch(problem, X0, guesses["gps"], problem.ptr.with_overrides(stop="optimal"), ex, t_f=T["gps"])
    finally:
        ex.close()
    return {
        "converged": float(paper.converged.mean()),
        "paper_iterations": float(paper.iterations.mean()),
        "optimal_converged": float(opt.converged.mean()),
        "optimal_iterations": float(opt.iterations.mean()),
        "optimal_cost": float(opt.cost.mean()),
    }


def step_trace(problem: Problem, states: int, cap: int) -> list[dict]:
    """GPS's first iteration on the first ``states`` training states, from their straight-line
    PTR solutions (``gps.start: solutions``) with the policy's target at ū: the iterate after n
    plain steps is the update with the fixed count n (every update is seeded and starts a fresh
    solver), so step j's move is iterate j − 1 → j. Per step: Σ‖S⁻¹Δ‖² (PTR's scaled step), the
    same against iterate j − 2 (a 2-cycle shows as a small value here and a large one there),
    |ΔJ| / |J| and the scaled nonlinear defect of iterate j."""
    p = problem
    disc, _ = problem_discretizer(p)
    sc = problem_scaling(p)
    sig, sig_e = sigma_vectors(p)
    out = []
    for i, x0 in enumerate(p.sets[p.gps.train_set].states[:states]):
        X, U = interpolation(p, "straight-line").guess(x0)
        r = solve_ptr(p, disc, Subproblem(p, disc.sym), x0, X, U, p.ptr.with_overrides(stop="paper"))
        item = GPSItem(
            problem=ProblemRef.of(p),
            ptr=p.ptr,
            index=i,
            x0=x0,
            t_f=r.t_f,
            t_target=r.t_f,
            X=r.X,
            U=r.U,
            U_target=r.U,
            w_trp=p.gps.w_trp,
            w_nu=p.ptr.w_nu,
            lqr=lqr_weights(p),
            sigma=sig,
            sigma_euler=sig_e,
            S=1,
            seed=p.gps.seed,
            iteration=0,
            optimal_steps=0,
            optimal_w_tr=p.gps.optimal_w_tr,
            X_policy=None,
            project_labels=False,
        )
        its = [_update_task(dataclasses.replace(item, optimal_steps=n)) for n in range(cap + 1)]

        def dist(a: int, b: int, its: list[dict] = its) -> float:
            d = sc.step(its[a]["X"] - its[b]["X"], its[a]["U"] - its[b]["U"])
            if its[a]["t_f"] is not None:
                d += sc.time_step(its[a]["t_f"] - its[b]["t_f"])
            return d

        J = [p.cost(r_["X"], r_["U"], r_["t_f"]) for r_ in its]
        for j in range(1, cap + 1):
            Xj, Uj, tj = its[j]["X"], its[j]["U"], its[j]["t_f"]
            out.append(
                {
                    "state": i,
                    "step": j,
                    "dtr": dist(j, j - 1),
                    "dtr_2": dist(j, j - 2) if j >= 2 else float("nan"),
                    "rel_dJ": abs(J[j] - J[j - 1]) / abs(J[j]) if J[j] else abs(J[j] - J[j - 1]),
                    "defect": sc.defect(Xj[1:] - disc.step_all(Xj, Uj, tj)),
                }
            )
    return out


def trace_table(console, name: str, problem: Problem, trace: list[dict]) -> None:
    """Medians over the traced states per step, with the tolerances ``auto`` compares them with."""
    ptr = problem.ptr
    say(
        console,
        f"\n{name}: the first iteration's plain steps (median over {len({t['state'] for t in trace})} training "
        f"states); auto stops after a step with Σ‖Δ‖² ≤ {ptr.eps_tr:g}, |ΔJ|/|J| ≤ {ptr.optimal.rel_cost_tol:g}, "
        f"defect ≤ {ptr.optimal.defect_tol:g}",
    )
    say(console, "| step | Σ‖Δ‖² from j−1 | Σ‖Δ‖² from j−2 | \\|ΔJ\\|/\\|J\\| | defect | states settled |")
    say(console, "|---|---|---|---|---|---|")
    for j in sorted({t["step"] for t in trace}):
        rows = [t for t in trace if t["step"] == j]

        def med(key: str, rows: list[dict] = rows) -> float:
            return float(np.median([t[key] for t in rows]))

        settled = sum(
            t["dtr"] <= ptr.eps_tr and t["rel_dJ"] <= ptr.optimal.rel_cost_tol and t["defect"] <= ptr.optimal.defect_tol
            for t in rows
        )
        say(
            console,
            f"| {j} | {med('dtr'):.2e} | {med('dtr_2'):.2e} | {med('rel_dJ'):.2e} | {med('defect'):.1e} | "
            f"{settled}/{len(rows)} |",
        )


def weights(policy: Path) -> list[np.ndarray]:
    return [v.detach().numpy() for v in load_policy(policy)[0].state_dict().values()]


def same_bits(a: Path, b: Path) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(weights(a), weights(b), strict=True))


def _phases(runs: list[Run]) -> dict[str, float]:
    """Seconds per iteration by phase and the run's CPU seconds, each the median over repeats."""

    def per_it(key: str) -> float:
        return float(np.median([np.mean([lg[key] for lg in r.logs]) for r in runs]))

    steps = [lg.get("optimal_steps") for lg in runs[0].logs]
    return {
        "updates": per_it("t_update"),
        "fit": per_it("t_train"),
        "validation": per_it("t_validate"),
        "cpu": float(np.median([r.cpu for r in runs])),
        "solves": 1.0 + float(np.mean([0.0 if x is None else x for x in steps])),
    }


def _grouped(runs: list[Run]) -> dict[tuple[str, str, int], list[Run]]:
    out: dict[tuple[str, str, int], list[Run]] = {}
    for r in runs:
        out.setdefault((r.problem, r.variant, r.workers), []).append(r)
    return out


def phase_table(console, runs: list[Run]) -> None:
    """One row per (problem, variant, workers): seconds per iteration by phase (medians over the
    repeats), the run's CPU seconds, and the mean optimal steps per trajectory by iteration."""
    say(
        console,
        "| problem | variant | workers | repeats | updates [s/it] | fit [s/it] | validation [s/it] | CPU [s] | "
        "optimal steps per trajectory, by iteration |",
    )
    say(console, "|---|---|---|---|---|---|---|---|---|")
    for (prob, var, w), group in _grouped(runs).items():
        ph = _phases(group)
        steps = ", ".join(
            "–" if lg.get("optimal_steps") is None else f"{lg['optimal_steps']:.2f}" for lg in group[0].logs
        )
        say(
            console,
            f"| {prob} | {var} | {w} | {len(group)} | {ph['updates']:.3f} | {ph['fit']:.3f} | "
            f"{ph['validation']:.4f} | {ph['cpu']:.1f} | {steps} |",
        )


def ratio_table(console, runs: list[Run], reference: str) -> None:
    """Each variant over ``reference`` at the same workers: the updates' and the iteration's wall
    time (medians), the run's CPU time, and the subproblem solves per trajectory and iteration
    (1 penalized + the mean optimal steps), the work the exit saves whatever the load."""
    groups = _grouped(runs)
    say(
        console,
        f"\n| problem | variant | workers | updates / {reference}'s | iteration / {reference}'s | "
        f"CPU / {reference}'s | solves / {reference}'s |",
    )
    say(console, "|---|---|---|---|---|---|---|")
    for (prob, var, w), group in groups.items():
        ref = groups.get((prob, reference, w))
        if ref is None or var == reference:
            continue
        a, b = _phases(group), _phases(ref)
        iteration = (a["updates"] + a["fit"] + a["validation"]) / (b["updates"] + b["fit"] + b["validation"])
        say(
            console,
            f"| {prob} | {var} | {w} | {a['updates'] / b['updates']:.3f} | {iteration:.3f} | "
            f"{a['cpu'] / b['cpu']:.3f} | {a['solves'] / b['solves']:.3f} |",
        )


def worker_table(console, runs: list[Run]) -> None:
    """Per variant: each phase's wall time at the first worker count over the others'."""
    groups = _grouped(runs)
    counts = sorted({r.workers for r in runs})
    if len(counts) < 2:
        return
    say(console, f"\n| problem | variant | workers | updates: {counts[0]} / n | fit: {counts[0]} / n |")
    say(console, "|---|---|---|---|---|")
    for (prob, var, w), group in groups.items():
        if w == counts[0]:
            continue
        a, b = _phases(groups[(prob, var, counts[0])]), _phases(group)
        say(console, f"| {prob} | {var} | {w} | {a['updates'] / b['updates']:.3f} | {a['fit'] / b['fit']:.3f} |")


def quality_table(console, quality: dict, logs: dict, final_keys: dict) -> None:
    say(
        console,
        "\n| problem | variant | validation by iteration (cost; final errors) | PTR paper rule: converged, "
        "mean iterations | optimal stop: mean iterations, mean J |",
    )
    say(console, "|---|---|---|---|---|")
    for (prob, var), q in quality.items():
        per_it = "; ".join(
            f"{lg['val_metrics']['cost']:.5g}" + "".join(f" {lg['val_metrics'][k]:.4f}" for k in final_keys[prob])
            for lg in logs[(prob, var)]
        )
        say(
            console,
            f"| {prob} | {var} | {per_it} | {q['converged']:.0%}, {q['paper_iterations']:.2f} | "
            f"{q['optimal_iterations']:.2f}, {q['optimal_cost']:.6g} |",
        )


def cli() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("problems", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True, help="folder of the overlays and the runs")
    ap.add_argument("--iterations", type=int, default=4)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=1, help="runs of every (variant, workers), alternating")
    ap.add_argument("--test", type=int, default=0, help="test states (0: the file's)")
    ap.add_argument(
        "--variant", action="append", default=[], help="NAME:KEY=VALUE;... (YAML values); none: --trace only"
    )
    ap.add_argument("--name", default="", help="write docs/results/<today>/<name>.md")
    ap.add_argument(
        "--trace", type=int, default=0, help="also trace the first iteration's plain steps on this many training states"
    )
    ap.add_argument("--trace-steps", type=int, default=10, help="... this many steps (fixed counts 0..n)")
    args = ap.parse_args()
    variants = [parse_variant(v) for v in args.variant]
    console = recording_console()
    runs: list[Run] = []
    quality: dict = {}
    logs_of: dict = {}
    final_keys: dict = {}
    traces: dict = {}
    for problem in args.problems:
        folder = args.out / problem.stem
        folder.mkdir(parents=True, exist_ok=True)
        base = base_file(problem, folder, args.iterations, args.test)
        if args.trace:  # with the base file's own gps.optimal_w_tr and PTR tolerances
            bp = load_problem(base)
            traces[problem.stem] = (bp, step_trace(bp, args.trace, args.trace_steps))
        problems = {name: load_problem(variant_file(base, name, overrides)) for name, overrides in variants}
        policies: dict[str, list[Path]] = {name: [] for name in problems}
        for rep in range(args.repeats):  # the variants alternate, so that they share the load
            for w in args.workers:
                for name, p in problems.items():
                    run = folder / f"run_{name}_w{w}"
                    logs, cpu = train(p, run, w)
                    runs.append(Run(problem.stem, name, w, rep, logs, cpu))
                    kept = folder / f"policy_{name}_w{w}_r{rep}.pt"
                    shutil.copy(run / "policy.pt", kept)
                    policies[name].append(kept)
                    say(
                        console,
                        f"{problem.stem} {name} workers {w} repeat {rep}: updates "
                        + json.dumps([round(lg["t_update"], 3) for lg in logs]),
                    )
        for name, p in problems.items():
            if not all(same_bits(policies[name][0], q) for q in policies[name][1:]):
                say(console, f"{problem.stem} {name}: the policies differ between runs")
            quality[(problem.stem, name)] = ptr_quality(p, policies[name][-1], args.workers[-1])
            logs_of[(problem.stem, name)] = next(r.logs for r in reversed(runs) if r.variant == name)
            final_keys[problem.stem] = sorted(
                k for k in logs_of[(problem.stem, name)][-1]["val_metrics"] if k.startswith("final_")
            )
    if runs:
        say(console)
        phase_table(console, runs)
        ratio_table(console, runs, variants[0][0])
        worker_table(console, runs)
        quality_table(console, quality, logs_of, final_keys)
    for name, (p, trace) in traces.items():
        trace_table(console, name, p, trace)
    if args.name:
        write_record(console, args.name)


if __name__ == "__main__":
    cli()
