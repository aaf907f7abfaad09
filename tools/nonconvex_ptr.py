"""PTR from straight-line on the point mass (or any small problem), every test state, paper and
optimal stop: iterations, cost, defects and the between-node incursion, per state.

Variants of the problem are written to a temporary folder: ``--length-scale L`` multiplies every
parameter, final condition and initial-state value by L (valid for a model whose quantities are
all lengths per power of time, like tests/data/point2d.yaml: positions ×100 is the same problem
in centimetres), ``--continuous`` sets ``continuous: true`` on every non-convex constraint.

    python tools/nonconvex_ptr.py --scaling none auto
    python tools/nonconvex_ptr.py --length-scale 100 --scaling none auto
    python tools/nonconvex_ptr.py --continuous --incursion
    python tools/nonconvex_ptr.py --continuous --stall-tol 1e-12
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
from results import recording_console, write_record
from rich.table import Table

from gps_casadi.dynamics.discretize import load_discretizer
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.ptr import solve_ptr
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


def variant(problem_file: Path, length_scale: float, continuous: bool, out: Path) -> Path:
    """The problem (and its model) written to ``out`` with the variant's changes."""
    prob = yaml.safe_load(problem_file.read_text())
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", type=Path, default=REPO / "tests" / "data" / "point2d_problem.yaml")
    ap.add_argument("--set", default="test")
    ap.add_argument("--scaling", nargs="+", default=["auto"])
    ap.add_argument("--trust-region", choices=("fixed", "adaptive"))
    ap.add_argument("--w-tr", type=float)
    ap.add_argument("--stall-tol", type=float, help="optimal.stall_tol (1e-12: the stall test effectively off)")
    ap.add_argument("--length-scale", type=float, default=1.0)
    ap.add_argument("--continuous", action="store_true")
    ap.add_argument("--incursion", action="store_true", help="measure the between-node incursion (slow)")
    ap.add_argument("--record", help="write docs/results/<today>/<name>.md")
    args = ap.parse_args()
    con = recording_console(160)
    with tempfile.TemporaryDirectory() as tmp:
        p = load_problem(variant(args.problem, args.length_scale, args.continuous, Path(tmp)))
        disc, _ = load_discretizer(p.model, p.t_f, p.K, p.substeps)
    states = [np.array(p.sets[args.set].states[0]) * 0 + _base(p, args.set), *p.sets[args.set].states]
    init = interpolation(p, "straight-line")
    for scaling in args.scaling:
        title = (
            f"{args.problem.name} ×{args.length_scale:g}{' continuous' if args.continuous else ''}, "
            f"scaling {scaling}, trust region {args.trust_region or p.ptr.trust_region}"
        )
        table = Table(title=title)
        for c in (
            "state",
            "paper it",
            "optimal it",
            "paper J",
            "optimal J",
            "max defect",
            "max defect/S",
            "paper incursion",
            "optimal incursion",
            "paper ms / it",
            "optimal ms / it",
        ):
            table.add_column(c, justify="right")
        for i, x0 in enumerate(states):
            row = [("base" if i == 0 else str(i - 1))]
            res = {}
            for stop in ("paper", "optimal"):
                ptr = p.ptr.with_overrides(scaling=scaling, stop=stop, trust_region=args.trust_region, w_tr=args.w_tr)
                if args.stall_tol is not None:
                    ptr = dataclasses.replace(ptr, optimal=dataclasses.replace(ptr.optimal, stall_tol=args.stall_tol))
                sub = Subproblem(p, disc.sym, ptr)
                t0 = time.perf_counter()
                r = solve_ptr(p, disc, sub, x0, *init.guess(x0), ptr)
                res[stop] = (r, (time.perf_counter() - t0) / max(1, len(r.records)), sub)
            rp, ro = res["paper"][0], res["optimal"][0]
            D = ro.X[1:] - disc.step_all(ro.X, ro.U)
            row += [
                f"{rp.iterations}" if rp.converged else f"✗ {rp.status}",
                f"{ro.iterations} ({ro.paper_iterations})" if ro.converged else f"✗ {ro.status} ({ro.iterations})",
                f"{p.cost(rp.X, rp.U):.6g}",
                f"{p.cost(ro.X, ro.U):.6g}",
                f"{np.abs(D).max():.1e}",
                f"{res['optimal'][2].scaling.defect(D):.1e}",
                f"{incursion(p, rp.X, rp.U):.1e}" if args.incursion else "-",
                f"{incursion(p, ro.X, ro.U):.1e}" if args.incursion else "-",
                f"{1e3 * res['paper'][1]:.1f}",
                f"{1e3 * res['optimal'][1]:.1f}",
            ]
            table.add_row(*row)
        con.print(table)
    if args.record:
        write_record(con, args.record)


def _base(p: Problem, set_name: str) -> np.ndarray:
    """The set's base state (the centre of its uniform box), from the problem file."""
    spec = p.raw["initial_states"][set_name]
    x = np.zeros(p.model.nx)
    for col, v in spec.get("base", {}).items():
        x[p.model.state_index(col)] = v
    return x


if __name__ == "__main__":
    main()
