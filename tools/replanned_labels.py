"""Would labels re-planned from the policy's own states land it closer?  A fine-tune on them.

    python tools/replanned_labels.py RUN_DIR [--from 10,15,20] [--teachers optimum,track:10]
                                     [--repeat 1,4] [--steps 20000] [--lr 1e-4] [--workers 0]
                                     [--record NAME]

Decision record 0062 found the pad reachable from the deployed policy's states up to the last
T_max burn, the remaining horizon's optimum landing at ≤ 4e-5 from there while the samples' law
(the LQR teacher every label follows) lands at 0.0027–0.0029: a teacher that re-plans from the
policy's state would be the better one. This asks it of a finished run without another run:

1. The deployed policy is flown from every training state through PTR's RK4 map. From its state
   x_k at each hand-over node k (``--from``) the remaining horizon
   (:func:`gps_casadi.spec.problem.tail_problem`, nodes k..K−1, the problem's
   ``gps.reference_parameters``, those the references are solved with) is re-planned by a
   teacher of ``--teachers``:

   - ``optimum``: PTR (the problem's settings) to the tail's own optimum, from the reference's tail;
   - ``track:W``: the reference's tail tracked through the nonlinear dynamics, the bounds and the
     final conditions, min J + W σ_J (‖S_x⁻¹(x − x̂)‖² + ‖S_u⁻¹(u − û)‖²) over the tail, SCP
     steps re-linearized at each solution (at most 10; converged when the scaled states move by
     < 1e-5 and ν < 1e-7): the samples' LQR law made exact, so its labels should agree with the
     LQR samples' where neither meets a bound.

   A converged re-plan's states and inputs at its applied nodes are labels (x*_j, u*_j), node
   k + j; a state that breaks a state bound (the subproblem refuses it) has none.
2. From the deployed network, ``--steps`` Adam steps (``--lr`` → ``gps.train.polish_lr_final``,
   the polish's loss, batch and seed, float32, one thread) fit the kept iteration's samples (the
   rows the polish fitted) alone (``control``) and with the re-planned rows repeated each of
   ``--repeat`` times; each network's test rollouts (the deployed projection, RK4 map) against
   the deployed policy's. A lower training loss with re-planned rows than without says they
   agree with the samples; the landing says whether they help.

Writes docs/results/<date>/<NAME>.md with the command, commit and environment.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from common import record_if_asked, recording_console
from rich.table import Table

from gps_casadi.dynamics.metrics import final_errors, rollout_metrics
from gps_casadi.errors import GpsCasadiError, SubproblemError
from gps_casadi.evaluation.run import load_run
from gps_casadi.formats.rundir import RunDir, read_datasets, read_manifest
from gps_casadi.learning.deploy import deployed_projection, rollout
from gps_casadi.learning.gps import read_sample_rows, samples_file
from gps_casadi.learning.network import FitPlan, Policy, Trainer, load_policy
from gps_casadi.learning.projection_torch import polish_loss
from gps_casadi.learning.teacher import checkpoint_teacher
from gps_casadi.scp.linearization import linearize
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.solver import GOOD_STATUS
from gps_casadi.scp.subproblem import Penalty
from gps_casadi.scp.workspace import ProblemRef, compile_problem, problem_discretizer, workspace_of
from gps_casadi.spec.problem import Problem, reference_problem, tail_problem
from gps_casadi.util.parallel import make_executor

TRACK_STEPS = 10  # SCP steps of a tracking re-plan at most
TRACK_MOVE = 1e-5  # converged: max |S_x⁻¹ Δx| between two steps below this ...
TRACK_NU = 1e-7  # ... and max |ν| below this


@dataclass(frozen=True)
class Replan:
    """One re-plan as it travels to a worker: the tail from node k of training state i."""

    ref: ProblemRef  # the problem the references are solved with (gps.reference_parameters)
    teacher: str  # "optimum" or "track:W"
    k: int
    x0: np.ndarray  # the policy's state at node k
    X: np.ndarray  # the reference's tail (K − k, nx), the start and the tracked trajectory
    U: np.ndarray


def parse_teacher(text: str) -> str:
    if text == "optimum":
        return text
    if text.startswith("track:"):
        try:
            if float(text[6:]) > 0:
                return text
        except ValueError:
            pass
    raise SystemExit(f"--teachers: expected optimum or track:W with W > 0, got {text!r}")


def track(tail: Problem, ws, x0: np.ndarray, Xr: np.ndarray, Ur: np.ndarray, w: float):
    """(converged, steps, X, U) of min J + w σ_J (‖S_x⁻¹(x − x̂)‖² + ‖S_u⁻¹(u − û)‖²) subject to
    the tail's constraints, from x0, by SCP steps re-linearized at each solution."""
    X, U = Xr.copy(), Ur.copy()
    X[0] = x0
    sub = ws.sub
    pen = Penalty.trust_region(w, Xr, Ur, None, scaling=sub.scaling)
    for step in range(1, TRACK_STEPS + 1):
        d, _ = linearize(ws.disc, X, U, None)
        sub.write(x0, d, pen, w_nu=tail.ptr.w_nu, fresh=step == 1)
        sol = sub.solve()
        if sol.status not in GOOD_STATUS:
            return False, step, X, U
        moved = float(np.max(np.abs((sol.X - X) / sub.scaling.x)))
        X, U = sol.X, sol.U
        if moved < TRACK_MOVE and float(np.abs(sol.vc).max()) < TRACK_NU:
            return True, step, X, U
    return False, TRACK_STEPS, X, U


_TAILS: dict[tuple[str, int], Problem] = {}  # a worker's tail problems: built once, not per item


def replan(item: Replan) -> tuple[bool, int, np.ndarray, np.ndarray]:
    """A worker's re-plan: (converged, iterations, X, U) of the tail from ``item.x0``."""
    key = (item.ref.digest, item.k)
    if key not in _TAILS:
        _TAILS[key] = tail_problem(workspace_of(item.ref).problem, item.k)
    tail = _TAILS[key]
    ws = compile_problem(tail, tail.ptr)
    try:
        if item.teacher == "optimum":
            r = solve_ptr(tail, ws.disc, ws.sub, item.x0, item.X.copy(), item.U.copy(), tail.ptr)
            return bool(r.converged), int(r.iterations), r.X, r.U
        return track(tail, ws, item.x0, item.X, item.U, float(item.teacher[6:]))
    except SubproblemError:  # the policy's state breaks a state bound: no tail from it
        return False, 0, item.X, item.U


def kept_iteration(extra: dict) -> int:
    """The GPS iteration whose network policy.pt holds (and the polish fitted), 1-based."""
    if "selected_iteration" not in extra and "iterations" not in extra:
        raise SystemExit("policy.pt: no GPS iteration recorded (a policy written by `gps-casadi run`)")
    return int(extra.get("selected_iteration", extra.get("iterations")))


def landing_on(problem: Problem, policy: Policy, disc, projection, states: np.ndarray) -> dict[str, float]:
    X, U = rollout(policy, problem, disc, states, projection)
    out = rollout_metrics(problem, X, U, None)
    out["median_r"] = float(np.median(final_errors(problem, X)["r"]))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a finished GPS run directory (fixed final time)")
    ap.add_argument("--from", dest="nodes", default="10,15,20", help="hand-over nodes k")
    ap.add_argument("--teachers", default="optimum,track:10", help="optimum and/or track:W, comma-separated")
    ap.add_argument("--repeat", default="1,4", help="times the re-planned rows are repeated, comma-separated")
    ap.add_argument("--steps", type=int, default=20000, help="Adam steps of each fine-tune")
    ap.add_argument("--lr", type=float, default=1e-4, help="the fine-tunes' first learning rate")
    ap.add_argument("--workers", type=int, default=0, help="processes for the re-plans (0: all cores)")
    ap.add_argument("--record", help="write docs/results/<date>/NAME.md")
    args = ap.parse_args()
    teachers = [parse_teacher(t) for t in args.teachers.split(",")]
    repeats = [int(r) for r in args.repeat.split(",")]
    nodes = [int(k) for k in args.nodes.split(",")]
    console = recording_console()
    try:
        problem, sets, policies = load_run(args.run)
        for k in nodes:
            tail_problem(problem, k)  # refuses a free t_f and a node outside 0..K−2 before any work
        deployed, extra = load_policy(policies["gps"], problem.model.nx, problem.model.nu)
        kept = kept_iteration(extra)
        _, _, Xr, Ur = checkpoint_teacher(problem, args.run, kept)
        X0 = read_datasets(RunDir(args.run), read_manifest(args.run), ("train",))["train"]
    except GpsCasadiError as exc:
        print(exc, file=sys.stderr)
        return exc.exit_code
    p, g = problem, problem.gps
    disc, _ = problem_discretizer(p)
    projection = deployed_projection(p)
    Xp, _ = rollout(deployed, p, disc, X0, projection)
    ref = ProblemRef.of(reference_problem(p))
    samples = samples_file(p, RunDir(args.run).samples(kept - 1), kept - 1)  # the rows the polish fitted
    xs, us, _ = read_sample_rows([samples])
    console.print(
        f"{args.run}: the deployed policy from {len(X0)} training states; re-planned at nodes {nodes} "
        f"with {dict(g.reference_parameters) or 'the model bounds'}; iteration {kept}'s {len(xs)} sample rows; "
        f"fine-tunes of {args.steps} steps, lr {args.lr:g} -> {g.train.polish_lr_final:g}"
    )
    plans = Table(title="re-plans from the policy's states")
    for c in ["teacher", "k", "converged", "iterations", "s"]:
        plans.add_column(c, justify="right")
    rows: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    ex = make_executor(args.workers)
    try:
        for teacher in teachers:
            tx, tu = [], []
            for k in nodes:
                t0 = time.perf_counter()
                items = [Replan(ref, teacher, k, Xp[i, k], Xr[i, k:], Ur[i, k:]) for i in range(len(X0))]
                res = ex.map(replan, items)
                ok = [r for r in res if r[0]]
                plans.add_row(
                    teacher,
                    str(k),
                    f"{len(ok)}/{len(res)}",
                    f"{np.mean([r[1] for r in res]):.2f}",
                    f"{time.perf_counter() - t0:.1f}",
                )
                for _, _, X, U in ok:
                    tx.append(X[:-1])  # the applied nodes k..K−2 (the last input is never applied)
                    tu.append(U[:-1])
            rows[teacher] = (np.concatenate(tx), np.concatenate(tu))
    finally:
        ex.close()
    console.print(plans)
    fits = Table(title="fine-tunes from the deployed network: test rollouts (RK4 map, deployed projection)")
    columns = ["labels", "rows", "s", "train loss", "cost", "max_violation", "final_r", "median r"]
    columns += ["final_v", "final_q_euler_deg", "final_w_deg"]
    for c in columns:
        fits.add_column(c, justify="right")

    def add(name: str, n_rows: int | str, seconds: str, loss: str, m: dict[str, float]) -> None:
        fits.add_row(
            name,
            str(n_rows),
            seconds,
            loss,
            f"{m['cost']:.5f}",
            f"{m['max_violation']:.4f}",
            f"{m['final_r']:.5f}",
            f"{m['median_r']:.5f}",
            *(f"{m[k]:.5f}" for k in ("final_v", "final_q_euler_deg", "final_w_deg")),
        )

    add("deployed", "–", "–", "–", landing_on(p, deployed, disc, projection, sets["test"]))
    variants = [("control", 0, None)] + [(f"{t} × {r}", r, t) for t in teachers for r in repeats]
    for name, rep, teacher in variants:
        policy = load_policy(policies["gps"], p.model.nx, p.model.nu)[0]
        extra_x, extra_u = rows[teacher] if teacher else (xs[:0], us[:0])
        x = np.concatenate([xs] + [extra_x] * rep)
        u = np.concatenate([us] + [extra_u] * rep)
        trainer = Trainer(policy, args.lr, FitPlan("float32", "cpu", 1))
        fr = trainer.fit(
            x, u, args.steps, g.train.batch, args.lr, g.train.polish_lr_final, g.seed * 1000 + 999, polish_loss(p)
        )
        add(
            name,
            len(x),
            f"{fr.seconds:.0f}",
            f"{fr.loss_last:.3e}",
            landing_on(p, policy, disc, projection, sets["test"]),
        )
    console.print(fits)
    record_if_asked(console, args.record)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
