"""Measure the example vehicles and write ``docs/results/<date>/vehicles.md``.

    python tools/vehicles.py [--out docs/results/<date>/vehicles.md]

For each quick problem (``problems/{lander,quadrotor,rover_mintime}_quick.yaml``): ``run`` (the
problem's tiny GPS), then ``solve`` of its test set from straight-line and from the trained
policy (``--init RUN_DIR``), all through the CLI with one worker. The table reports PTR
iterations (mean, per state), the mean cost, the free final times and the largest solve_ivp node
defect of the converged solutions (DOP853 at 1e-12), and the policy rollouts' metrics.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import tempfile
import time
from pathlib import Path

from gps_casadi.cli.main import main
from gps_casadi.dynamics.verify import node_defects
from gps_casadi.formats.trajectories import load_trajectories
from gps_casadi.spec.problem import load_problem

REPO = Path(__file__).resolve().parents[1]

VEHICLES = {
    "lander_quick": "3-DoF lander, minimum fuel (terminal −m), fixed t_f",
    "quadrotor_quick": "quadrotor among 2 keep-out cylinders (table), ∫‖a + g‖² dt",
    "rover_mintime_quick": "rover, minimum time t_f + 0.05 ∫‖u‖² dt, free t_f ∈ [2, 30]",
}


def measure(name: str, work: Path) -> dict:
    f = REPO / "problems" / f"{name}.yaml"
    p = load_problem(f)
    run = work / f"run_{name}"
    t0 = time.perf_counter()
    assert main(["--quiet", "run", str(f), "--out", str(run), "--workers", "1"]) == 0
    out = {
        "seconds_run": time.perf_counter() - t0,
        "metrics": json.loads((run / "metrics.json").read_text())["test_ivp"],
    }
    for label, init in (("straight-line", "straight-line"), ("policy", str(run))):
        npz = work / f"{name}_{label}.npz"
        assert (
            main(["--quiet", "solve", str(f), "--set", "test", "--workers", "1", "--init", init, "--out", str(npz)])
            == 0
        )
        d = load_trajectories(npz, p)
        T = d.get("t_f")
        defect = max(
            node_defects(p, d["X"][i], d["U"][i], t_f=None if T is None else float(T[i])).max()
            for i in range(len(d["X"]))
            if d["converged"][i]
        )
        out[label] = {
            "converged": int(d["converged"].sum()),
            "n": len(d["X"]),
            "iterations": d["iterations"].tolist(),
            "mean": float(d["iterations"].mean()),
            "cost": float(d["cost"].mean()),
            "t_f": None if T is None else T.tolist(),
            "defect": float(defect),
        }
    return out


def render(results: dict) -> str:
    today = datetime.date.today().isoformat()
    lines = [
        f"# Example vehicles, {today}",
        "",
        "Made by `python tools/vehicles.py` (one worker, the machine's 2 shared cores). Each quick",
        "problem: `run` (tiny GPS: 2 iterations, 4 training states, a 32×32 network), then",
        "`solve --set test` (4 states, paper stop) from straight-line and from the policy.",
        "",
        "| problem | what | init | converged | PTR iterations (per state) | mean | cost mean | t_f | max solve_ivp defect |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        for label in ("straight-line", "policy"):
            s = r[label]
            tf = "fixed" if s["t_f"] is None else ", ".join(f"{t:.3f}" for t in s["t_f"])
            lines.append(
                f"| {name} | {VEHICLES[name]} | {label} | {s['converged']}/{s['n']} | "
                f"{s['iterations']} | {s['mean']:.2f} | {s['cost']:.5f} | {tf} | {s['defect']:.1e} |"
            )
    lines += [
        "",
        "Policy rollouts on the test states (solve_ivp, DOP853; the deployed policy with its input",
        "projection), after the 2 GPS iterations of `run`:",
        "",
        "| problem | run [s] | rollout cost | max violation | final errors |",
        "|---|---|---|---|---|",
    ]
    for name, r in results.items():
        m = r["metrics"]
        fin = ", ".join(f"{k[6:]} {v:.3f}" for k, v in m.items() if k.startswith("final_"))
        extra = f" (t_f {m['t_f']:.3f})" if "t_f" in m else ""
        lines.append(f"| {name} | {r['seconds_run']:.1f} | {m['cost']:.4f}{extra} | {m['max_violation']:.4f} | {fin} |")
    lines += [
        "",
        "A tiny GPS gives a rough policy: its rollouts miss the target by the final errors above, so",
        "their costs are not comparable with the PTR solutions'. As a PTR start it is judged by the",
        "first table.",
    ]
    for name, r in results.items():
        sl, po = r["straight-line"]["cost"], r["policy"]["cost"]
        if po > sl + 1e-4 * max(1.0, abs(sl)):
            lines.append(
                f"From the policy, {name}'s paper stop ends at a higher mean cost ({po:.5f} against "
                f"{sl:.5f}): the paper's rule stops PTR earlier; `--stop optimal` runs on to the optimum."
            )
    return "\n".join(lines) + "\n"


def main_cli() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--out", type=Path, default=REPO / "docs" / "results" / datetime.date.today().isoformat() / "vehicles.md"
    )
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        results = {name: measure(name, Path(tmp)) for name in VEHICLES}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(render(results))
    (args.out.with_suffix(".json")).write_text(json.dumps(results, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main_cli())
