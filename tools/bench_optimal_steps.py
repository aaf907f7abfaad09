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
iterations) and the optimal stop (mean iterations, mean cost). Variants of one problem run one
after the other in the same process, so their ratios share the machine's load.

A suite file (tools/bench_suite.py: only a test set) is completed as tools/gps_weights.py does
(training and validation sets from the test box, the quick gps section).

    python tools/bench_optimal_steps.py --out /tmp/steps --iterations 4 --workers 1 2 \\
        --variant fixed:gps.optimal_steps=10 --variant auto:gps.optimal_steps=auto \\
        problems/rover_mintime_quick.yaml problems/quadrotor_quick.yaml
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import yaml
from common import recording_console, write_record
from gps_weights import complete_suite_file

from gps_casadi.evaluation.run import initial_guesses
from gps_casadi.learning.gps import GPSRun
from gps_casadi.learning.network import load_policy
from gps_casadi.scp.batch import solve_batch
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
    """The problem at ``iterations`` GPS iterations and ``test_count`` test states: an overlay
    (``extends:``) of the file, or for a suite file a completed copy beside nothing (its model
    path made absolute)."""
    data = yaml.safe_load(problem.read_text())
    gps = {"max_iterations": iterations, "min_iterations": iterations, "baseline": "none"}
    if "extends" in data or "train" in data.get("initial_states", {}):
        doc: dict = {"extends": str(problem.resolve()), "gps": gps}
        if test_count:
            doc["initial_states"] = {"test": {"count": test_count}}
    else:
        complete_suite_file(data)
        data["model"] = str((problem.parent / data["model"]).resolve())
        data["initial_states"]["test"]["count"] = test_count or data["initial_states"]["test"]["count"]
        data["gps"].update(gps)
        doc = data
    path = out / f"{problem.stem}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def variant_file(base: Path, name: str, overrides: dict) -> Path:
    path = base.with_name(f"{base.stem}_{name}.yaml")
    path.write_text(yaml.safe_dump({"extends": str(base), **overrides}, sort_keys=False))
    return path


def train(problem: Problem, run: Path, workers: int) -> list[dict]:
    """GPS alone into ``run`` with ``workers`` processes; its iteration logs."""
    ex = make_executor(workers)
    try:
        st = GPSRun(problem, run, ex, say=lambda _: None).run()
    finally:
        ex.close()
    return st.logs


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


def weights(policy: Path) -> list[np.ndarray]:
    return [v.detach().numpy() for v in load_policy(policy)[0].state_dict().values()]


def same_bits(a: Path, b: Path) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(weights(a), weights(b), strict=True))


def phase_table(console, rows: list[tuple[str, str, int, list[dict]]]) -> None:
    """One row per (problem, variant, workers): seconds per iteration by phase, the mean steps."""
    say(
        console,
        "| problem | variant | workers | updates [s/it] | fit [s/it] | validation [s/it] | GPS [s] | "
        "optimal steps per trajectory, by iteration |",
    )
    say(console, "|---|---|---|---|---|---|---|---|")
    for prob, var, w, logs in rows:
        up = np.mean([lg["t_update"] for lg in logs])
        fit = np.mean([lg["t_train"] for lg in logs])
        val = np.mean([lg["t_validate"] for lg in logs])
        total = sum(lg["t_update"] + lg["t_train"] + lg["t_validate"] for lg in logs)
        steps = ", ".join("–" if lg.get("optimal_steps") is None else f"{lg['optimal_steps']:.2f}" for lg in logs)
        say(console, f"| {prob} | {var} | {w} | {up:.2f} | {fit:.2f} | {val:.3f} | {total:.1f} | {steps} |")


def ratio_table(console, rows: list[tuple[str, str, int, list[dict]]], reference: str) -> None:
    """The updates' and the iteration's time of each variant over ``reference``'s, per workers."""
    by = {(p, v, w): logs for p, v, w, logs in rows}
    say(console, f"\n| problem | variant | workers | updates / {reference}'s | iteration / {reference}'s |")
    say(console, "|---|---|---|---|---|")
    for (prob, var, w), logs in by.items():
        ref = by.get((prob, reference, w))
        if ref is None or var == reference:
            continue
        up = sum(lg["t_update"] for lg in logs) / sum(lg["t_update"] for lg in ref)
        it = sum(lg["t_update"] + lg["t_train"] + lg["t_validate"] for lg in logs) / sum(
            lg["t_update"] + lg["t_train"] + lg["t_validate"] for lg in ref
        )
        say(console, f"| {prob} | {var} | {w} | {up:.3f} | {it:.3f} |")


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
    ap.add_argument("--test", type=int, default=0, help="test states (0: the file's)")
    ap.add_argument("--variant", action="append", required=True, help="NAME:KEY=VALUE;... (YAML values)")
    ap.add_argument("--name", default="", help="write docs/results/<today>/<name>.md")
    args = ap.parse_args()
    variants = [parse_variant(v) for v in args.variant]
    console = recording_console()
    rows: list[tuple[str, str, int, list[dict]]] = []
    quality: dict = {}
    logs_of: dict = {}
    final_keys: dict = {}
    for problem in args.problems:
        folder = args.out / problem.stem
        folder.mkdir(parents=True, exist_ok=True)
        base = base_file(problem, folder, args.iterations, args.test)
        for name, overrides in variants:
            p = load_problem(variant_file(base, name, overrides))
            policies = []
            for w in args.workers:
                run = folder / f"run_{name}_w{w}"
                logs = train(p, run, w)
                rows.append((problem.stem, name, w, logs))
                policies.append(run / "policy.pt")
                say(console, f"{problem.stem} {name} workers {w}: " + json.dumps([lg["t_update"] for lg in logs]))
            if not all(same_bits(policies[0], q) for q in policies[1:]):
                say(console, f"{problem.stem} {name}: the policies differ between worker counts")
            quality[(problem.stem, name)] = ptr_quality(p, policies[-1], args.workers[-1])
            logs_of[(problem.stem, name)] = rows[-1][3]
            final_keys[problem.stem] = sorted(k for k in rows[-1][3][-1]["val_metrics"] if k.startswith("final_"))
    say(
        console,
    )
    phase_table(console, rows)
    ratio_table(console, rows, variants[0][0])
    quality_table(console, quality, logs_of, final_keys)
    if args.name:
        write_record(console, args.name)


if __name__ == "__main__":
    cli()
