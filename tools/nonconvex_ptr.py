"""PTR from straight-line on the point mass (or any small problem), every test state, paper and
optimal stop: iterations, cost, defects and the between-node incursion, per state.

Variants of the problem are written to a temporary folder: ``--length-scale L`` multiplies every
parameter, final condition and initial-state value by L (valid for a model whose quantities are
all lengths per power of time, like tests/data/point2d.yaml: positions ×100 is the same problem
in centimetres), ``--continuous`` sets ``continuous: true`` on every non-convex constraint,
``--weights default`` removes w_tr, w_ν and the stop tolerances ε_ν, ε_tr from the problem's
``ptr`` section (what a new user gets from the schema; ``file``: as the file says).

The states are the set's base state (the centre of its box; ``--no-base`` leaves it out) and
every state of each ``--sets`` set the problem has. Several problems, weights and (scaling,
trust region) pairs (``--configs none/fixed auto/adaptive``) make one per-state table each and a
summary: converged count, iterations mean / max (over converged states), mean final cost, the
largest solve_ivp node defect (DOP853 at 1e-12, gps_casadi.dynamics.verify.node_defects) of the
converged iterates, and of the optimal stop's last iterate (converged or not) its RK4 and
solve_ivp defects. A free final time is solved from the problem's guess.

    python tools/nonconvex_ptr.py --scaling none auto
    python tools/nonconvex_ptr.py --length-scale 100 --scaling none auto
    python tools/nonconvex_ptr.py --continuous --incursion
    python tools/nonconvex_ptr.py --continuous --stall-tol 1e-12
    python tools/nonconvex_ptr.py --problem problems/lander_quick.yaml problems/quadrotor_quick.yaml \
        problems/rover_mintime_quick.yaml tests/data/point2d_problem.yaml --sets test validation \
        --weights default file --configs none/fixed auto/adaptive --json out.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
from results import recording_console, write_record
from rich.table import Table

from gps_casadi.dynamics.discretize import Discretizer, load_discretizer
from gps_casadi.dynamics.verify import node_defects
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.ptr import PTRResult, solve_ptr
from gps_casadi.scp.subproblem import Subproblem
from gps_casadi.spec.problem import Problem, load_problem

REPO = Path(__file__).resolve().parents[1]


def _scaled(v: object, L: float) -> object:
    """Every number in a nested YAML value times L."""
    if isinstance(v, bool):
        return v
    if isinstance(v, (int, float)):
        return v * L
    if isinstance(v, list):
        return [_scaled(x, L) for x in v]
    if isinstance(v, dict):
        return {k: (_scaled(x, L) if k not in ("count", "seed") else x) for k, x in v.items()}
    return v


DEFAULT_WEIGHTS = ("w_tr", "w_nu", "eps_nu", "eps_tr")  # what --weights default removes


def variant(problem_file: Path, length_scale: float, continuous: bool, out: Path, drop: tuple[str, ...] = ()) -> Path:
    """The problem (and its model) written to ``out`` with the variant's changes; ``drop``: keys
    of the ``ptr`` section removed (their schema defaults apply)."""
    prob = yaml.safe_load(problem_file.read_text())
    if drop and isinstance(prob.get("ptr"), dict):
        prob["ptr"] = {k: v for k, v in prob["ptr"].items() if k not in drop}
    model = yaml.safe_load((problem_file.parent / prob["model"]).read_text())
    if length_scale != 1.0:
        model["parameters"] = {
            k: {**v, "value": _scaled(v["value"], length_scale)} for k, v in model["parameters"].items()
        }
        prob["boundary"]["final"] = _scaled(prob["boundary"]["final"], length_scale)
        for s in prob.get("initial_states", {}).values():
            for key in ("base", "uniform", "grid"):
                if key in s:
                    s[key] = _scaled(s[key], length_scale)
    if continuous:
        for c in model["constraints"].values():
            if c.get("kind") == "nonconvex":
                c["continuous"] = True
    (out / "model.yaml").write_text(yaml.safe_dump(model, sort_keys=False))
    prob["model"] = "model.yaml"
    (out / "problem.yaml").write_text(yaml.safe_dump(prob, sort_keys=False))
    return out / "problem.yaml"


def incursion(problem: Problem, X: np.ndarray, U: np.ndarray) -> float:
    """max over the horizon of every non-convex constraint g(x(t), u_k), by DOP853 at 1e-12 from
    every node with its input held, read off its dense output at 400 points per interval."""
    import casadi as ca

    from gps_casadi.dynamics.verify import between_nodes

    nc = [c for c in problem.model.constraints if c.kind == "nonconvex" and "(between" not in c.name]
    g = ca.Function("g", [problem.model.x, problem.model.u], [ca.vertcat(*[c.expr for c in nc])])
    worst = -np.inf
    for k, xs in enumerate(between_nodes(problem, X, U, 400)):
        worst = max(worst, float(np.max(np.array(g.map(400)(xs, np.tile(U[k][:, None], 400))))))
    return worst


COLUMNS = (
    "state",
    "paper it",
    "optimal it",
    "paper J",
    "optimal J",
    "max defect",
    "max defect/S",
    "paper ivp defect",
    "optimal ivp defect",
    "paper incursion",
    "optimal incursion",
    "paper ms / it",
    "optimal ms / it",
)


def states_of(p: Problem, sets: list[str], base: bool) -> list[tuple[str, np.ndarray]]:
    """(label, x0): the first set's base state (``base``), then every state of each set present."""
    present = [s for s in sets if s in p.sets]
    out = [("base", _base(p, present[0]))] if base and present else []
    for s in present:
        out += [(f"{s} {i}", x) for i, x in enumerate(p.sets[s].states)]
    return out


def run_state(
    p: Problem, disc: Discretizer, x0: np.ndarray, ptr_base, stall_tol: float | None, incursions: bool
) -> dict:
    """PTR from straight-line in the paper and the optimal stop: the per-state measures."""
    init = interpolation(p, "straight-line")
    res: dict[str, tuple[PTRResult, float, Subproblem]] = {}
    for stop in ("paper", "optimal"):
        ptr = ptr_base.with_overrides(stop=stop)
        if stall_tol is not None:
            ptr = dataclasses.replace(ptr, optimal=dataclasses.replace(ptr.optimal, stall_tol=stall_tol))
        sub = Subproblem(p, disc.sym, ptr)
        t0 = time.perf_counter()
        r = solve_ptr(p, disc, sub, x0, *init.guess(x0), ptr)
        res[stop] = (r, (time.perf_counter() - t0) / max(1, len(r.records)), sub)
    rp, ro = res["paper"][0], res["optimal"][0]
    D = ro.X[1:] - disc.step_all(ro.X, ro.U, ro.t_f)

    def ivp(r: PTRResult) -> float:
        return float(node_defects(p, r.X, r.U, t_f=r.t_f).max())

    return {
        "paper": {
            "converged": rp.converged,
            "status": rp.status,
            "iterations": rp.iterations,
            "cost": p.cost(rp.X, rp.U, rp.t_f),
            "t_f": rp.t_f,
            "ivp_defect": ivp(rp),
            "ms_per_iteration": 1e3 * res["paper"][1],
            "incursion": incursion(p, rp.X, rp.U) if incursions else None,
        },
        "optimal": {
            "converged": ro.converged,
            "status": ro.status,
            "iterations": ro.iterations,
            "paper_iterations": ro.paper_iterations,
            "cost": p.cost(ro.X, ro.U, ro.t_f),
            "t_f": ro.t_f,
            "defect": float(np.abs(D).max()),
            "defect_scaled": res["optimal"][2].scaling.defect(D),
            "ivp_defect": ivp(ro),
            "ms_per_iteration": 1e3 * res["optimal"][1],
            "incursion": incursion(p, ro.X, ro.U) if incursions else None,
        },
    }


def _row(label: str, m: dict) -> list[str]:
    mp, mo = m["paper"], m["optimal"]
    inc = [f"{x['incursion']:.1e}" if x["incursion"] is not None else "-" for x in (mp, mo)]
    return [
        label,
        f"{mp['iterations']}" if mp["converged"] else f"✗ {mp['status']} ({mp['iterations']})",
        f"{mo['iterations']} ({mo['paper_iterations']})"
        if mo["converged"]
        else f"✗ {mo['status']} ({mo['iterations']})",
        f"{mp['cost']:.6g}",
        f"{mo['cost']:.6g}",
        f"{mo['defect']:.1e}",
        f"{mo['defect_scaled']:.1e}",
        f"{mp['ivp_defect']:.1e}",
        f"{mo['ivp_defect']:.1e}",
        *inc,
        f"{mp['ms_per_iteration']:.1f}",
        f"{mo['ms_per_iteration']:.1f}",
    ]


def summarize(rows: list[dict], stop: str) -> dict:
    """Converged count, iterations mean / max and mean cost over the converged states, the
    largest solve_ivp defect of the converged iterates (and, for the optimal stop, the largest
    RK4 and solve_ivp defects of the last iterates, converged or not)."""
    ms = [r[stop] for r in rows]
    ok = [m for m in ms if m["converged"]]
    its = [m["iterations"] for m in ok]
    out = {
        "converged": len(ok),
        "n": len(ms),
        "iterations_mean": float(np.mean(its)) if its else float("nan"),
        "iterations_max": int(max(its)) if its else -1,
        "cost_mean": float(np.mean([m["cost"] for m in ok])) if ok else float("nan"),
        "ivp_defect_converged": max((m["ivp_defect"] for m in ok), default=float("nan")),
        "failed": [f"{r['state']}: {r[stop]['status']}" for r in rows if not r[stop]["converged"]],
    }
    if stop == "optimal":
        out["last_defect"] = max(m["defect"] for m in ms)
        out["last_ivp_defect"] = max(m["ivp_defect"] for m in ms)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", type=Path, nargs="+", default=[REPO / "tests" / "data" / "point2d_problem.yaml"])
    ap.add_argument("--set", dest="sets", nargs="+", default=["test"])
    ap.add_argument("--sets", dest="sets", nargs="+", help="the initial-state sets (those a problem has)")
    ap.add_argument("--no-base", action="store_true", help="leave out the first set's base state")
    ap.add_argument("--scaling", nargs="+", default=["auto"])
    ap.add_argument("--trust-region", choices=("fixed", "adaptive"))
    ap.add_argument(
        "--configs", nargs="+", help="scaling/trust_region pairs, e.g. none/fixed auto/adaptive (instead of --scaling)"
    )
    ap.add_argument(
        "--weights",
        nargs="+",
        choices=("file", "default"),
        default=["file"],
        help="default: w_tr, w_nu, eps_nu, eps_tr removed from the problem (the schema's)",
    )
    ap.add_argument("--w-tr", type=float)
    ap.add_argument("--stall-tol", type=float, help="optimal.stall_tol (1e-12: the stall test effectively off)")
    ap.add_argument("--length-scale", type=float, default=1.0)
    ap.add_argument("--continuous", action="store_true")
    ap.add_argument("--incursion", action="store_true", help="measure the between-node incursion (slow)")
    ap.add_argument("--record", help="write docs/results/<today>/<name>.md")
    ap.add_argument("--json", type=Path, help="write every measure to this file")
    args = ap.parse_args()
    configs = (
        [tuple(c.split("/")) for c in args.configs] if args.configs else [(s, args.trust_region) for s in args.scaling]
    )
    con = recording_console(200)
    results: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        for n, problem_file in enumerate(args.problem):
            for weights in args.weights:
                out = Path(tmp) / f"{n}-{weights}"
                out.mkdir()
                drop = DEFAULT_WEIGHTS if weights == "default" else ()
                p = load_problem(variant(problem_file, args.length_scale, args.continuous, out, drop))
                disc, _ = load_discretizer(p.model, p.t_f, p.K, p.substeps, free_time=p.free_t_f is not None)
                for scaling, trust_region in configs:
                    ptr = p.ptr.with_overrides(scaling=scaling, trust_region=trust_region, w_tr=args.w_tr)
                    title = (
                        f"{problem_file.name} ×{args.length_scale:g}{' continuous' if args.continuous else ''}, "
                        f"{weights} weights (w_tr {ptr.w_tr:g}, w_nu {ptr.w_nu:g}, eps_nu {ptr.eps_nu:g}, "
                        f"eps_tr {ptr.eps_tr:g}), scaling {scaling}, trust region {ptr.trust_region}"
                    )
                    table = Table(title=title)
                    for c in COLUMNS:
                        table.add_column(c, justify="right")
                    rows = []
                    for label, x0 in states_of(p, args.sets, not args.no_base):
                        m = run_state(p, disc, x0, ptr, args.stall_tol, args.incursion)
                        rows.append({"state": label, **m})
                        table.add_row(*_row(label, m))
                    con.print(table)
                    results.append(
                        {
                            "problem": problem_file.name,
                            "weights": weights,
                            "scaling": scaling,
                            "trust_region": ptr.trust_region,
                            "w_tr": ptr.w_tr,
                            "w_nu": ptr.w_nu,
                            "eps_nu": ptr.eps_nu,
                            "eps_tr": ptr.eps_tr,
                            "states": rows,
                            "paper": summarize(rows, "paper"),
                            "optimal": summarize(rows, "optimal"),
                        }
                    )
    if len(results) > 1:
        con.print(summary_table(results))
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    if args.record:
        write_record(con, args.record)


def summary_table(results: list[dict]) -> Table:
    """One row per (problem, weights, scaling, trust region, stop)."""
    table = Table(title="summary (iterations and cost over the converged states; ivp = solve_ivp node defect)")
    for c in (
        "problem",
        "weights",
        "scaling / trust region",
        "stop",
        "converged",
        "it mean",
        "it max",
        "J mean",
        "max ivp defect (converged)",
        "last iterate: max defect / ivp",
        "not converged",
    ):
        table.add_column(c, justify="right")
    for r in results:
        for stop in ("paper", "optimal"):
            s = r[stop]
            table.add_row(
                r["problem"],
                f"{r['weights']} (w_tr {r['w_tr']:g})",
                f"{r['scaling']} / {r['trust_region']}",
                stop,
                f"{s['converged']}/{s['n']}",
                f"{s['iterations_mean']:.1f}",
                f"{s['iterations_max']}",
                f"{s['cost_mean']:.6g}",
                f"{s['ivp_defect_converged']:.1e}",
                f"{s['last_defect']:.1e} / {s['last_ivp_defect']:.1e}" if stop == "optimal" else "-",
                ", ".join(s["failed"]) or "-",
            )
    return table


def _base(p: Problem, set_name: str) -> np.ndarray:
    """The set's base state (the centre of its uniform box), from the problem file."""
    spec = p.raw["initial_states"][set_name]
    x = np.zeros(p.model.nx)
    for col, v in spec.get("base", {}).items():
        x[p.model.state_index(col)] = v
    return x


if __name__ == "__main__":
    main()
