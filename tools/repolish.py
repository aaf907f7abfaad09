"""Polish a GPS run's kept network again, with other fit settings, into a new directory; score it.

The run directory is only read: its problem, data sets, the checkpoint ``iter_<i>.pt`` of the
kept iteration and that iteration's samples are copied into ``--out`` (a new folder), the fit's
settings there replaced by the options given, and the polish of ``gps-casadi run``
(``GPSRun.polish``, gps.train.polish_steps Adam steps on the iteration's samples from its
network and optimizer, the learning rate from lr to polish_lr_final) run. With ``--hidden`` the
network is a new one of that width fitted from scratch instead (``--scratch-steps`` steps, the
normalization from the samples), to compare widths at an equal number of steps.
``--merge DIR ...`` fits nothing: it scores the mean of those directories' policies (the merge of
gps.ensemble, e.g. the polishes of one run at other ``--seed`` values).
``--polish-weights sensitivity`` weights the rows by node, ``applied`` leaves out the last node
(gps.train.polish_weights, decision record 0056). ``--polish-loss projected`` fits the deployed
policy, the network through the input projection, to the labels (``both``: that and the raw network; gps.train.polish_loss, decision record 0046). ``--project-labels`` projects the samples' labels onto the input-only constraints first
(gps.project_labels). Scored as ``evaluate`` scores (gps_casadi.evaluation): solve_ivp rollouts of
the deployed and the raw network from the validation and test states, the deployed test
rollouts' gap to the optimum the original run's evaluation found (its metrics.json; with
``--optimal-stop`` the new policy's own optimal-stop PTR replaces the old policy's there, as a
run's evaluation would), and PTR (paper stop, the default pair) from the deployed policy on the
test states.

    python tools/repolish.py /tmp/rk/full3 --iteration 6 --out /tmp/rp/p60 --polish-steps 60000
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from common import recording_console, write_record

from gps_casadi.errors import GpsCasadiError
from gps_casadi.evaluation import sweep as S
from gps_casadi.evaluation.run import initial_guesses, load_run, table2_metrics
from gps_casadi.formats.rundir import load_run_problem
from gps_casadi.learning.ensemble import merge_policies
from gps_casadi.learning.gps import GPSRun, projected_labels
from gps_casadi.learning.network import Policy, Trainer, load_policy, problem_fit_plan, save_policy
from gps_casadi.util.files import read_npz
from gps_casadi.util.parallel import make_executor


def copy_run(run_dir: Path, out: Path, iteration: int, every_samples: bool = False) -> None:
    """What the polish reads: the problem's copies, data sets, manifest, the kept checkpoint and
    the samples of that iteration (0-based index iteration − 1; ``every_samples``: of every
    iteration up to it, gps.train.samples_from: all)."""
    (out / "checkpoints").mkdir(parents=True)
    for name in ("manifest.json", "config.yaml", "datasets.npz"):
        shutil.copy2(run_dir / name, out / name)
    shutil.copytree(run_dir / "spec", out / "spec")
    first = 0 if every_samples else iteration - 1
    samples = [f"samples_{i:03d}.npz" for i in range(first, iteration)]
    names = [f"iter_{iteration:03d}.pt", f"iter_{iteration:03d}.pt.sha256", *samples]
    for name in names:
        shutil.copy2(run_dir / "checkpoints" / name, out / "checkpoints" / name)


def project_samples(run: GPSRun, path: Path) -> float:
    """gps.project_labels on a samples file in place; returns the share of labels it moved."""
    f = read_npz(path, ("X", "U"), "samples file", ("X", "U"))
    U = projected_labels(run.p, run.loop.ref.digest, f["U"])
    moved = float(np.mean(np.abs(U - f["U"]).max(axis=-1) > 1e-12))
    np.savez(path, X=f["X"], U=U)
    return moved


def scratch_fit(run: GPSRun, hidden: list[int], it: int, steps: int) -> dict:
    """A new network of width ``hidden`` fitted from scratch on iteration ``it``'s samples (0-based)."""
    p, g = run.p, run.g
    torch.manual_seed(g.seed)
    run.policy = Policy(p.model.nx, p.model.nu, hidden, g.network.activation)
    run.trainer = Trainer(run.policy, g.train.lr, problem_fit_plan(p, run.ex))
    xs, us = run._training_data(it)
    run.policy.set_normalization(xs, us)
    t0 = time.perf_counter()
    fr = run.trainer.fit(xs, us, steps, g.train.batch, g.train.lr, g.train.polish_lr_final, seed=g.seed * 1000 + 999)
    return {"hidden": hidden, "steps": steps, "train_loss": fr.loss_last, "seconds": time.perf_counter() - t0}


def optimal_costs(run_dir: Path) -> dict:
    """The optimal-stop PTR results of the run's own evaluation (its test states)."""
    m = json.loads((run_dir / "evaluation" / "metrics.json").read_text())
    return m["table3"]["optimal"]


def optimal_stop(problem, X0: np.ndarray, guesses: list, optimal: dict, ex) -> tuple[dict, dict]:
    """The evaluation's optimal-stop PTR from the new policy's guesses (Table 3+): ``optimal``
    with its gps entry replaced, as the run's own evaluation would have it, and the policy's
    figures: the stop's iterations and the first iterate at the optimum, against the lowest
    optimum of any initializer (straight-line's and imitation's from the original run)."""
    new, results = S.optimal_runs(problem, X0, {"gps": guesses}, ex)
    merged = {**optimal, "gps": new["gps"]}
    best, st = S.best_optimum(merged), problem.ptr.with_overrides(stop="optimal")
    reached = [
        S.reached_iteration(r, float(b), problem.settings.evaluation.gap_tol, st.eps_nu, st.optimal.defect_tol)
        for r, b in zip(results["gps"].records, best, strict=True)
    ]
    merged["gps"]["reached"] = reached
    ok = np.array(new["gps"]["converged"], bool)
    r = np.array(reached)
    summary = {
        "converged": int(ok.sum()),
        "iterations_mean": float(np.mean(np.array(new["gps"]["iterations"])[ok])),
        "reached_mean": float(r[r > 0].mean()) if np.any(r > 0) else float("nan"),
        "n_reached": int(np.sum(r > 0)),
    }
    return merged, summary


def score(out: Path, optimal: dict, ex, with_optimal_stop: bool = False) -> dict:
    """Table 2's figures of the deployed and raw network, the deployed test rollouts' gap, PTR;
    with ``with_optimal_stop`` the optimal-stop PTR from the policy first (:func:`optimal_stop`),
    whose optimum the gap is then measured against."""
    problem, sets, policies = load_run(out)
    t2, _, costs = table2_metrics(problem, sets, {"gps": policies["gps"]}, ex)
    ev = problem.settings.evaluation
    c, hit, missed = costs[("test", "gps")]
    guesses, _ = initial_guesses(problem, sets["test"], {"gps": policies["gps"]})
    opt_summary = None
    if with_optimal_stop:
        optimal, opt_summary = optimal_stop(problem, sets["test"], guesses["gps"], optimal, ex)
    gaps = S.rollout_gaps({"gps": c}, {"gps": hit}, optimal, ev.gap_tol, ev.final_tol, {"gps": missed})["gps"]
    default = (float(problem.ptr.w_nu), float(problem.ptr.w_tr))
    sw = S.run_sweep(problem, sets["test"], guesses["gps"], [default], ex)
    ptr = S.iteration_stats(sw.iterations[:, 0], sw.converged[:, 0])
    ptr["confirmed"] = S.confirmed_fraction(sw.iterations[:, 0], sw.converged[:, 0])
    return {"table2": t2, "rollout_gap": gaps, "ptr": ptr, "optimal_stop": opt_summary}


SCRATCH_STEPS = 40000  # the fit from scratch of --hidden when --scratch-steps is not given


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--iteration", type=int, required=True, help="the kept iteration (1-based)")
    ap.add_argument("--out", type=Path, required=True, help="a new folder")
    ap.add_argument("--polish-steps", type=int)
    ap.add_argument("--lr-final", type=float, help="gps.train.polish_lr_final")
    ap.add_argument("--batch", type=int)
    ap.add_argument("--seed", type=int, help="gps.seed: the polish's batches are drawn with seed 1000 gps.seed + 999")
    ap.add_argument("--samples-from", choices=("latest", "all"), help="gps.train.samples_from")
    ap.add_argument("--project-labels", action="store_true")
    ap.add_argument("--polish-loss", choices=("raw", "projected", "both"), help="gps.train.polish_loss")
    ap.add_argument("--polish-weights", choices=("uniform", "sensitivity", "applied"), help="gps.train.polish_weights")
    ap.add_argument("--hidden", help="a new network of these widths, e.g. 192,192,192, fitted from scratch")
    ap.add_argument("--scratch-steps", type=int, help=f"with --hidden: its fit's steps (default {SCRATCH_STEPS})")
    ap.add_argument(
        "--optimal-stop",
        action="store_true",
        help="also PTR to the optimum from the new policy (its optimum joins the gap's reference)",
    )
    ap.add_argument(
        "--merge",
        type=Path,
        nargs="+",
        help="no fit: score the mean of these directories' policy.pt (gps.ensemble's merge), e.g. two polishes",
    )
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--record", help="write docs/results/<today>/<RECORD>.md")
    args = ap.parse_args(argv)
    console = recording_console()
    try:
        if args.out.exists():
            raise GpsCasadiError(f"--out {args.out}: exists; give a new folder")
        if args.hidden and args.polish_weights not in (None, "uniform"):
            raise GpsCasadiError(
                f"--hidden fits every node alike; --polish-weights {args.polish_weights} would be unused"
            )
        if args.hidden and args.polish_loss not in (None, "raw"):
            # the fit from scratch (scratch_fit) fits the raw network only
            raise GpsCasadiError(f"--hidden fits the raw loss; --polish-loss {args.polish_loss} would be unused")
        if args.scratch_steps is not None and not args.hidden:
            raise GpsCasadiError(
                "--scratch-steps sets the fit from scratch of --hidden; without it, it would be unused"
            )
        fit_options = {
            "--hidden": args.hidden,
            "--scratch-steps": args.scratch_steps,
            "--polish-steps": args.polish_steps,
            "--polish-loss": args.polish_loss,
            "--polish-weights": args.polish_weights,
            "--seed": args.seed,
            "--samples-from": args.samples_from,
            "--lr-final": args.lr_final,
            "--batch": args.batch,
            "--project-labels": args.project_labels or None,
        }
        unused = [flag for flag, value in fit_options.items() if value is not None]
        if args.merge and unused:
            raise GpsCasadiError(f"--merge fits nothing; {', '.join(unused)} would be unused")
        if args.polish_steps is not None and args.polish_steps < 1:
            raise GpsCasadiError(f"--polish-steps: must be >= 1, got {args.polish_steps}")
        copy_run(args.run_dir, args.out, args.iteration, args.samples_from == "all")
        problem = load_run_problem(args.out)
        tr = problem.gps.train
        tr = replace(
            tr,
            polish_steps=tr.polish_steps if args.polish_steps is None else args.polish_steps,
            polish_lr_final=args.lr_final or tr.polish_lr_final,
            batch=args.batch or tr.batch,
            polish_loss=args.polish_loss or tr.polish_loss,
            polish_weights=args.polish_weights or tr.polish_weights,
            samples_from=args.samples_from or tr.samples_from,
        )
        seed = problem.gps.seed if args.seed is None else args.seed
        problem = problem.with_settings(gps=replace(problem.gps, train=tr, seed=seed))
        optimal = optimal_costs(args.run_dir)
    except (GpsCasadiError, OSError) as exc:
        print(exc, file=sys.stderr)
        return 2
    ex = make_executor(args.workers)
    try:
        run = GPSRun(problem, args.out, ex, say=console.print)
        st = run.start(resume=True)
        it = args.iteration - 1
        if args.project_labels:
            moved = project_samples(run, run.run_dir.samples(it))
            console.print(f"projected labels: {moved:.1%} of the nodes' labels moved onto the input constraints")
        if args.merge:
            run.policy = merge_policies([load_policy(d / "policy.pt")[0] for d in args.merge])
            info = {"merged": [str(d) for d in args.merge]}
            console.print(f"the mean of {len(args.merge)} policies: {', '.join(info['merged'])}")
        elif args.hidden:
            info = scratch_fit(run, [int(h) for h in args.hidden.split(",")], it, args.scratch_steps or SCRATCH_STEPS)
            console.print(f"from scratch: {info}")
        else:
            info = run.polish(it)
        save_policy(run.policy, run.run_dir.policy, {"iterations": st.iteration})
        res = score(args.out, optimal, ex, args.optimal_stop)
    finally:
        ex.close()
    res["fit"] = {k: v for k, v in info.items() if not k.startswith("validation")}
    (args.out / "repolish.json").write_text(json.dumps(res, indent=2, default=str))
    d = res["table2"]
    for set_name in ("validation", "test"):
        for var in ("deployed", "network"):
            m = d[set_name]["gps"][var]
            console.print(
                f"{set_name} {var}: |dr_f| {m['final_r']['mean']:.4f}, |dv_f| {m['final_v']['mean']:.4f}, "
                f"attitude {m['final_q_euler_deg']['mean']:.3f} deg, max|c| {m['max_violation']['mean']:.4f}, "
                f"J {m['cost']['mean']:.5f}"
            )
    g, ptr = res["rollout_gap"], res["ptr"]
    console.print(
        f"test deployed: {g['n_hit']} hits (misses by component {g.get('misses_by_component', {})}), gap mean {g['gap_mean']:.2e} / max {g['gap_max']:.2e}, "
        f"{g['within_tol']:.0%} within {g['tol']:g}; PTR from the policy {ptr['mean']:.2f} iterations "
        f"({ptr['n_success']}/{ptr['n']}), {ptr['confirmed']:.0%} at the first subproblem; fit {res['fit']}"
    )
    if res["optimal_stop"]:
        console.print(f"optimal stop from the policy: {res['optimal_stop']}")
    if args.record:
        write_record(console, args.record)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
