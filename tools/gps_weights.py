"""GPS policy against the imitation baseline and straight-line on the quick vehicles (decision
records 0034 and 0036 in docs/decisions/; docs/results/2026-12-23/gps-weights.md, gps-recipe.md).

For each problem file: an overlay (the file's own settings, GPS run for ``--iterations``
iterations, Table 3 at the default weight pair only) is run with ``gps-casadi run`` in one
process; then from the run directory: the references' t_f per GPS iteration (checkpoints), the
validation cost per iteration (log.jsonl), and from the evaluation: PTR from each initializer on
the test states (paper rule at the default pair: converged share, mean iterations; optimal stop:
mean iterations), and the deployed rollouts' hits and gaps when the evaluation reports them.

    python tools/gps_weights.py --out /tmp/m problems/rover_mintime_quick.yaml ... [--set gps.w_trp=100]
    python tools/gps_weights.py --out /tmp/m --iterations 2 --variant "paper:gps.start=straight-line;gps.mode=paper" \
        --variant new: problems/rover_mintime_quick.yaml problems/dubins_quick.yaml
    python tools/gps_weights.py --first-step problems/rover_mintime_quick.yaml

``--variant NAME:KEY=VALUE;...``: every problem once per variant (its overrides after ``--set``),
the runs in ``run_<problem>_<NAME>``, and a side-by-side markdown table (``table.md``). A suite
file (tools/bench_suite.py) holds only a test set: its overlay draws 48 training and 8 validation
states from the test set's box and takes the quick files' gps section (:data:`QUICK_GPS`) under
the file's own gps keys, if it has any (record 0053).

``--seed S`` (repeatable): every problem and variant once per seed of the learning's draws (the
training and validation states, gps.seed; the test states stay). ``--limit N`` (repeatable): Table
3 again at ptr.max_iterations N, the evaluation only (``per_state.txt``: iterations per test state).

    python tools/gps_weights.py --out /tmp/m --test-count 10 --seed 0 --seed 1 --limit 100 problems/cartpole_quick.yaml

``--first-step``: the first GPS iteration's penalized SCP step from straight-line (its t_f target
the guess) on the first training state, at w_trp 1, 10, 100, 1000, raw and scaled: the t_f it
takes and the time term's weight.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
import yaml

from gps_casadi.cli.main import main
from gps_casadi.util.yamlio import merge_patch


def _put(data: dict, key: str, value) -> None:
    *path, last = key.split(".")
    for k in path:
        data = data.setdefault(k, {})
    if value is None:
        data.pop(last, None)
    else:
        data[last] = value


# A suite file (problems/<vehicle>_quick.yaml of tools/bench_suite.py) holds PTR's test set only:
# GPS there runs at the quick files' size (rover_mintime_quick.yaml's gps section), its training
# and validation states drawn from the test set's box (other seeds) and σ 5 % of the box's
# half-widths. Record 0045: 48 training and 8 validation states and a [64, 64] network (were 6, 2
# and [32, 32]): on 6 states a swing-up's or the planar quadrotor's policy is fitted on 30
# trajectories of a 4-D box, and the best iteration was chosen on 2 validation rollouts. No polish
# key: the schema's `gps.train.polish_steps: auto` polishes 2 × 1000 steps after the kept iteration
# (record 0048; `--variant "nopolish:gps.train.polish_steps=0"` is the recipe before it).
QUICK_GPS = {
    "samples": 4,
    "network": {"hidden": [64, 64], "activation": "relu", "project_inputs": True},
    "train": {"batch": 256, "lr": 1.0e-3, "lr_final": 1.0e-4, "steps": 1000},
    "imitation": {"samples": 20, "steps": 2000, "check_every": 200},
}
SUITE_TRAIN, SUITE_VALIDATION = 48, 8


def complete_suite_file(data: dict) -> None:
    """Training and validation sets and a quick gps section for a file that has only ``test``.
    A suite file's own gps keys (a lever measured for its vehicle, e.g. the double integrator's
    ``on_policy: 0``, record 0053) stay on top of :data:`QUICK_GPS`."""
    sets = data["initial_states"]
    test = sets["test"]
    box = test.get("uniform")
    suite = "train" not in sets
    if suite:
        if box is None:
            raise SystemExit("a file without a training set needs a `uniform` test set to draw one from")
        sets["train"] = {
            "base": copy.deepcopy(test["base"]),
            "uniform": copy.deepcopy(box),
            "count": SUITE_TRAIN,
            "seed": 1000,
        }
        sets["validation"] = {
            "base": copy.deepcopy(test["base"]),
            "uniform": copy.deepcopy(box),
            "count": SUITE_VALIDATION,
            "seed": 1001,
        }
    if suite or "gps" not in data:
        gps = copy.deepcopy(QUICK_GPS)  # the overrides then change this file's copy only
        if box is not None:
            gps["sigma"] = {k: 0.05 * (hi - lo) / 2 for k, (lo, hi) in box.items()}
        data["gps"] = merge_patch(gps, data.get("gps") or {})
    data.setdefault("execution", {"workers": 1})


def reseed(data: dict, seed: int) -> None:
    """Seed ``seed`` s of the learning's draws: the uniform draws of the training and validation
    sets move from their seed q to q + 2s (a suite file's 1000 and 1001, :func:`complete_suite_file`),
    ``gps.seed`` (torch, the samples, the imitation baseline) from g to g + s (the schema's 0: s).
    The test set keeps its seed, so every seed is scored on the same states; s = 0 changes nothing."""
    if seed == 0:
        return
    for name in ("train", "validation"):
        spec = data["initial_states"].get(name, {})
        if "uniform" in spec:
            spec["seed"] = int(spec.get("seed", 0)) + 2 * seed
    gps = data.setdefault("gps", {})
    gps["seed"] = int(gps.get("seed", 0)) + seed


def overlay(
    problem: Path,
    out: Path,
    iterations: int,
    test_count: int,
    sets: list[str],
    unsets: list[str],
    tag: str = "",
    seed: int = 0,
) -> Path:
    """The problem with GPS at ``iterations`` iterations, ``test_count`` uniform test states, a
    one-pair Table 3 and the ``--set KEY=VALUE`` / ``--unset KEY`` overrides, beside its model;
    the learning's draws at ``seed`` (:func:`reseed`)."""
    data = yaml.safe_load(problem.read_text())
    complete_suite_file(data)
    data["initial_states"]["test"]["count"] = test_count
    data["gps"]["max_iterations"] = iterations  # before the overrides: a variant may set its own
    data["gps"]["min_iterations"] = iterations
    for kv in sets:
        key, value = kv.split("=", 1)
        _put(data, key, yaml.safe_load(value))
    for key in unsets:
        _put(data, key, None)
    reseed(data, seed)
    data["model"] = str((problem.parent / data["model"]).resolve())
    ptr = data.get("ptr", {})
    data["evaluation"] = {"w_nu": [float(ptr.get("w_nu", 1e4))], "w_tr": [float(ptr.get("w_tr", 1.0))]}
    path = out / f"{problem.stem}{tag}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def reference_times(run: Path) -> list[list[float]]:
    """min / mean / max of the references' t_f after each GPS iteration (free final time)."""
    rows = []
    for ck in sorted((run / "checkpoints").glob("iter_*.pt")):
        obj = torch.load(ck, weights_only=True)
        if "T" in obj:
            T = obj["T"].numpy()
            rows.append([float(T.min()), float(T.mean()), float(T.max())])
    return rows


def ptr_figures(t3: dict) -> dict[str, dict]:
    """Per initializer, from an evaluation's Table 3 at its default pair: converged at the paper
    rule within the limit, mean iterations to it (over the converged), the optimal stop's
    converged share and mean iterations, the iterations per test state (``None``: not converged)."""
    out = {}
    for name, r in t3["per_initializer"].items():
        d = r["default"]
        o = t3["optimality"][name]
        out[name] = {
            "converged": f"{d['n_success']}/{d['n']}",
            "paper_iterations": d["mean"],
            "optimal_converged": f"{o['n_converged']}/{o['n']}",
            "optimal_iterations": o["iterations_mean"],
            "per_state": [
                int(it) if ok else None for it, ok in zip(r["default_iterations"], r["default_converged"], strict=True)
            ],
        }
    return out


def table3_at_limit(run: Path, limit: int) -> dict[str, dict]:
    """Table 3 (ptr's pair and the optimal stop) of a finished run again with ``ptr.max_iterations``
    = ``limit``, the evaluation's limit only: the policies, the data sets and the test states are the
    run's, so the figures differ from the run's own only where a PTR run needs more iterations than
    the run's limit (PTR's iterates do not depend on the limit). :func:`ptr_figures` of it."""
    from gps_casadi.evaluation.run import load_run, table3_metrics
    from gps_casadi.util.parallel import make_executor

    problem, sets, policies = load_run(run)
    problem = problem.with_settings(ptr=replace(problem.ptr, max_iterations=limit))
    ex = make_executor(1, None)
    try:
        t3, _ = table3_metrics(problem, sets["test"], policies, ex)
    finally:
        ex.close()
    return ptr_figures(t3)


def summarize(run: Path) -> dict:
    ev = json.loads((run / "evaluation" / "metrics.json").read_text())
    t3 = ev["table3"]
    out: dict = {"val_cost": [], "t_f": reference_times(run)}
    with np.load(run / "datasets.npz") as f:
        if "train_ptr_T" in f.files:  # the straight-line PTR solutions' t_f (paper rule) on the training states
            T = f["train_ptr_T"]
            out["t_f_ptr"] = [float(T.min()), float(T.mean()), float(T.max())]
    out["selection"] = []
    for line in (run / "log.jsonl").read_text().splitlines():
        lg = json.loads(line)
        out["val_cost"].append(lg["val_cost"])
        out["selection"].append(lg.get("selection", float("nan")))
    out["kept"] = torch.load(run / "policy.pt", weights_only=True).get("selected_iteration")
    out["limit"] = t3.get("max_iterations")
    out["ptr"] = ptr_figures(t3)
    out["rollouts"] = t3.get("rollout_optimality", {})
    out["test_violation"] = {
        p: ev["table2"]["test"][p]["deployed"]["max_violation"]["mean"] for p in ev["table2"]["test"]
    }
    out["test_t_f"] = {p: ev["table2"]["test"][p]["deployed"].get("t_f", {}).get("mean") for p in ev["table2"]["test"]}
    return out


def first_step(problem_file: Path) -> None:
    """The first penalized step's t_f from straight-line against w_trp, raw and scaled."""
    from gps_casadi.learning.gps import _gps_scaling, policy_penalty
    from gps_casadi.scp.initial import interpolation
    from gps_casadi.scp.linearization import linearize
    from gps_casadi.scp.workspace import compile_problem
    from gps_casadi.spec.problem import load_problem

    p = load_problem(problem_file)
    if p.free_t_f is None:
        print(f"{problem_file}: a fixed final time, no t_f to follow")
        return
    ctx = compile_problem(p, p.ptr)
    x0 = p.sets[p.gps.train_set].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    print(f"{problem_file}: first training state, straight-line, t_f guess {p.t_f:g}")
    for w in (1.0, 10.0, 100.0, 1000.0):
        for scaled in (False, True):
            sc = _gps_scaling(p, ctx.sub.scaling) if scaled else None
            d, _ = linearize(ctx.disc, X, U, p.t_f)
            pen = policy_penalty(w, X, U, p.t_f, sc)
            ctx.sub.write(x0, d, pen, w_nu=p.ptr.w_nu, fresh=True)
            s = ctx.sub.solve()
            print(
                f"  w_trp {w:6g} {'scaled' if scaled else 'raw   '}: w_t {pen.w_t:8.3g}, t_f {s.t_f:.3f}, "
                f"max |u - u_target| {float(np.abs(s.U - U).max()):.3f} ({s.status})"
            )


def parse_variant(text: str) -> tuple[str, list[str]]:
    """``NAME:KEY=VALUE;KEY=VALUE`` (or ``NAME:`` for the file as it is) -> (name, overrides)."""
    name, _, rest = text.partition(":")
    return name, [kv for kv in rest.split(";") if kv]


def side_by_side(results: dict) -> str:
    """A markdown table: per problem, variant (and seed) and evaluation limit, PTR from each
    initializer (converged, mean iterations to the paper rule / to the optimum), the rollouts
    meeting the final conditions, the references' mean t_f per GPS iteration."""
    lines = [
        "| problem | variant | limit | GPS | imitation | straight-line | meet final: GPS / imitation | refs' t_f per it. |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, per in results.items():
        for var, r in per.items():
            hits = " / ".join(
                f"{r['rollouts'][pol]['n_hit']}/{r['rollouts'][pol]['n']}" if pol in r["rollouts"] else "—"
                for pol in ("gps", "imitation")
            )
            t_f = " ".join(f"{t[1]:.2f}" for t in r["t_f"]) or "fixed"
            if r.get("t_f_ptr"):
                t_f += f" (PTR {r['t_f_ptr'][1]:.2f})"
            by_limit = [(r.get("limit"), r["ptr"]), *sorted((int(k), v) for k, v in r.get("ptr_at", {}).items())]
            for limit, ptr in by_limit:
                cells = []
                for init in ("gps", "imitation", "straight-line"):
                    c = ptr.get(init)
                    cells.append(
                        "—"
                        if c is None
                        else f"{c['converged']}, {c['paper_iterations']:.2f} / {c['optimal_iterations']:.1f}"
                    )
                lines.append(f"| {name} | {var} | {limit} | {' | '.join(cells)} | {hits} | {t_f} |")
    return "\n".join(lines)


def per_state(results: dict) -> str:
    """Per problem, variant and limit: PTR's iterations to the paper rule on each test state from
    each initializer (``-``: not converged within the limit)."""
    lines = []
    for name, per in results.items():
        for var, r in per.items():
            by_limit = [(r.get("limit"), r["ptr"]), *sorted((int(k), v) for k, v in r.get("ptr_at", {}).items())]
            for limit, ptr in by_limit:
                for init, c in ptr.items():
                    its = " ".join(f"{i:3d}" if i is not None else "  -" for i in c.get("per_state", []))
                    lines.append(f"{name:24s} {var:12s} {limit!s:>4s} {init:14s} {its}")
    return "\n".join(lines)


def cli() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("problems", nargs="+", type=Path)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--first-step", action="store_true", help="only the first penalized step (see above)")
    ap.add_argument("--iterations", type=int, default=8)  # the quick files' (record 0039)
    ap.add_argument("--test-count", type=int, default=20)
    ap.add_argument(
        "--seed",
        action="append",
        type=int,
        dest="seeds",
        metavar="S",
        help="seed of the training and validation draws and of gps.seed (reseed); repeat for several: every "
        "problem and variant once per seed (default 0 only)",
    )
    ap.add_argument(
        "--limit",
        action="append",
        type=int,
        default=[],
        dest="limits",
        metavar="N",
        help="also Table 3 with ptr.max_iterations N (the evaluation only: training keeps the file's limit)",
    )
    ap.add_argument("--set", action="append", default=[], dest="sets", metavar="KEY=VALUE")
    ap.add_argument("--unset", action="append", default=[], dest="unsets", metavar="KEY")
    ap.add_argument(
        "--variant",
        action="append",
        default=[],
        dest="variants",
        metavar="NAME:KEY=VALUE;...",
        help="run every problem once per variant, its overrides on top of --set (NAME: alone: as --set has it)",
    )
    args = ap.parse_args()
    if args.first_step:
        for problem in args.problems:
            first_step(problem)
        return
    if args.out is None:
        ap.error("--out is required (the run directories and summary.json)")
    args.out.mkdir(parents=True, exist_ok=True)
    variants = [parse_variant(v) for v in args.variants] or [("as-is", [])]
    seeds = args.seeds or [0]
    results: dict[str, dict] = {}
    for problem in args.problems:
        for seed in seeds:
            for var, extra in variants:
                label = var if len(seeds) == 1 else f"{var} s{seed}"
                tag = ("" if len(variants) == 1 else f"_{var}") + ("" if len(seeds) == 1 else f"_s{seed}")
                path = overlay(
                    problem, args.out, args.iterations, args.test_count, args.sets + extra, args.unsets, tag, seed
                )
                run = args.out / f"run_{problem.stem}{tag}"
                t0 = time.perf_counter()
                if main(["--quiet", "run", str(path), "--out", str(run), "--workers", "1"]) != 0:
                    raise SystemExit(f"{path}: gps-casadi run failed")
                r = {"seconds": time.perf_counter() - t0, **summarize(run)}
                r["ptr_at"] = {n: table3_at_limit(run, n) for n in args.limits if n != r["limit"]}
                results.setdefault(problem.stem, {})[label] = r
                print(json.dumps({problem.stem: {label: r}}, default=float), flush=True)
                (args.out / "summary.json").write_text(json.dumps(results, indent=2, default=float))
    for name, per in results.items():
        for var, r in per.items():
            print(f"\n{name} [{var}] ({r['seconds']:.0f} s): val cost {' '.join(f'{v:.4g}' for v in r['val_cost'])}")
            for init, c in r["ptr"].items():
                print(
                    f"  {init:14s} paper {c['converged']} {c['paper_iterations']:.2f} it; "
                    f"optimal {c['optimal_converged']} {c['optimal_iterations']:.1f} it"
                )
    (args.out / "per_state.txt").write_text(per_state(results) + "\n")
    table = side_by_side(results)
    (args.out / "table.md").write_text(table + "\n")
    print("\n" + table)


if __name__ == "__main__":
    cli()
