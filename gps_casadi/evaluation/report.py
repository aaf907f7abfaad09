"""Files of ``gps-casadi evaluate``: ``table2.csv``, ``table3.csv``, ``report.md`` and PNG figures.

Figures (matplotlib, Agg backend, so no display is needed):

- ``trajectories_3d.png``: the paper's Figure 1 — the position group's 3-D paths from the test
  starts for GPS, imitation and the optimum (PTR to the optimal stop), two views;
- ``iterations.png``: PTR iteration histograms per initializer (best pair, default pair);
- ``violations.png``: every violation entry c_k over time along the test rollouts;
- ``learning.png``: GPS learning curves by iteration from ``RUN_DIR/log.jsonl``.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..formats.rundir import RunDir
from ..util.files import read_text
from . import paper
from .metrics import STATISTICS, columns, violation_history

POLICY_COLORS = {"gps": "tab:blue", "imitation": "tab:orange", "straight-line": "tab:green", "optimum": "black"}


def _paper2(problem, set_name: str, policy: str, key: str) -> float:
    if not paper.applies_to(problem.model.name):
        return float("nan")
    return paper.TABLE2.get(set_name, {}).get(policy, {}).get(key, float("nan"))


def table2_rows(problem, result: dict) -> list[dict]:
    """One row per (set, policy, variant, metric): the distribution and the paper's mean."""
    rows = []
    for set_name, pols in result.get("table2", {}).items():
        for pol, variants in pols.items():
            for var, mets in variants.items():
                for c in columns(problem):
                    d = mets[c.key]
                    rows.append(
                        {
                            "set": set_name,
                            "policy": pol,
                            "variant": var,
                            "metric": c.key,
                            "unit": c.unit,
                            **{s: d[s] for s in STATISTICS},
                            "paper_mean": _paper2(problem, set_name, pol, c.key) if var == "deployed" else float("nan"),
                        }
                    )
    return rows


def table3_rows(problem, result: dict) -> list[dict]:
    """One row per (initializer, selection): counts, iterations, confirmed fraction, the paper's numbers."""
    rows: list[dict] = []
    t3 = result.get("table3")
    if not t3:
        return rows
    for init, r in t3["per_initializer"].items():
        pp = paper.TABLE3.get(init, {}) if paper.applies_to(problem.model.name) else {}
        opt = t3["optimality"][init]
        for sel in ("best", "default"):
            s = r[sel]
            rows.append(
                {
                    "initializer": init,
                    "selection": sel,
                    "n": s["n"],
                    "n_success": s["n_success"],
                    "success_rate": s["success_rate"],
                    "mean": s["mean"],
                    "median": s["median"],
                    "std": s["std"],
                    "confirmed_fraction": r[f"confirmed_{sel}"],
                    "optimal_iterations_mean": opt["iterations_mean"],
                    "optimal_seconds_mean": opt["seconds_mean"],
                    "gap_mean": opt["gap_mean"],
                    "paper_success_rate": pp.get("success_rate", float("nan")) if sel == "best" else float("nan"),
                    "paper_mean": pp.get("mean", float("nan")) if sel == "best" else float("nan"),
                    "paper_median": pp.get("median", float("nan")) if sel == "best" else float("nan"),
                    "paper_std": pp.get("std", float("nan")) if sel == "best" else float("nan"),
                }
            )
    return rows


def _write_csv(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as fh:
        if not rows:
            return
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _fmt(v: float, digits: int = 4) -> str:
    return "–" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{digits}f}"


def position_group(problem):
    """The state group drawn in 3-D: the first non-quaternion group of 3 with fixed final values."""
    xf = problem.final_state_target()
    for g in problem.model.states:
        if g.size == 3 and not g.quaternion and not np.any(np.isnan(xf[g.slice])):
            return g
    return None


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure_trajectories(path: Path, problem, kept: dict, optimum) -> bool:
    g = position_group(problem)
    if g is None or not kept:
        return False
    plt = _plt()
    fig = plt.figure(figsize=(11, 5))
    paths = [(pol, kept[k][0]) for pol in ("gps", "imitation") for k in [("test", pol)] if k in kept]
    if optimum:
        best = min(optimum, key=lambda n: np.nanmean(np.where(optimum[n].converged, optimum[n].cost, np.nan)))
        res = optimum[best]
        paths.append(("optimum", np.where(res.converged[:, None, None], res.X, np.nan)))
    for j, (elev, azim) in enumerate(((25, -60), (0, -90))):  # perspective, then the side view (x–z plane)
        ax = fig.add_subplot(1, 2, j + 1, projection="3d")
        for name, X in paths:
            for i, x in enumerate(X):
                ax.plot(
                    *x[:, g.slice].T,
                    color=POLICY_COLORS[name],
                    ls="--" if name == "optimum" else "-",
                    lw=1.0,
                    label=name if i == 0 else None,
                )
        xf = problem.final_state_target()[g.slice]
        ax.scatter(*xf, color="red", marker="x", s=40, label="target")
        ax.set_xlabel(g.names[0] + f" [{g.unit}]")
        ax.set_ylabel(g.names[1])
        ax.set_zlabel(g.names[2])
        ax.view_init(elev=elev, azim=azim)
        if j == 1:
            ax.set_yticks([])  # seen edge-on
            ax.set_ylabel("")
        if j == 0:
            ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"{g.name} from the test starts: GPS, imitation and the optimum (PTR, optimal stop)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def figure_iterations(path: Path, result: dict) -> bool:
    t3 = result.get("table3")
    if not t3:
        return False
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    per = t3["per_initializer"]
    top = max(
        [max([i for i in r["best_iterations"] + r["default_iterations"] if i > 0], default=1) for r in per.values()]
    )
    edges = np.arange(1, top + 1)
    width = 0.8 / max(len(per), 1)
    for ax, key, title in (
        (axes[0], "best_iterations", "best of the weight grid"),
        (axes[1], "default_iterations", "default (w_nu, w_tr)"),
    ):
        for j, (name, r) in enumerate(per.items()):
            its = np.array(r[key])
            ok = np.array(r["default_converged"]) if key == "default_iterations" else its > 0
            counts = np.array([(its[ok] == e).sum() for e in edges])
            # bars side by side, so initializers with the same counts stay visible
            ax.bar(
                edges - 0.4 + width * (j + 0.5),
                counts,
                width=width,
                color=POLICY_COLORS.get(name),
                label=f"{name} ({ok.sum()}/{ok.size} converged)",
            )
        ax.set_xticks(edges if top <= 20 else edges[::5])
        ax.set_title(title)
        ax.set_xlabel("PTR iterations to the paper's stop")
        ax.legend(fontsize=8)
    axes[0].set_ylabel("test states")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def figure_violations(path: Path, problem, kept: dict) -> bool:
    test = {(k[1], k[2]): v for k, v in kept.items() if len(k) == 3 and k[0] == "test"}
    if not test or not problem.model.violations:
        return False
    plt = _plt()
    names = [v.name for v in problem.model.violations]
    ncol = min(4, len(names))
    nrow = -(-len(names) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.5 * nrow), squeeze=False, sharex=True)
    t = problem.times
    peak: dict[str, float] = {}
    for (pol, var), (X, U) in test.items():
        _, H = violation_history(problem, X, U)
        for j, name in enumerate(names):
            ax = axes[j // ncol][j % ncol]
            for i in range(len(X)):
                ax.plot(
                    t,
                    H[i, :, j],
                    color=POLICY_COLORS.get(pol),
                    lw=0.9,
                    alpha=0.75,
                    ls="-" if var == "deployed" else "--",
                    label=f"{pol} ({var})" if i == 0 else None,
                )
            peak[name] = max(peak.get(name, 0.0), float(np.nanmax(H[:, :, j])))
    for j, name in enumerate(names):
        ax = axes[j // ncol][j % ncol]
        ax.set_title(f"{name} (max {peak[name]:.2g})", fontsize=9)
        ax.set_ylim(bottom=0.0, top=max(peak[name] * 1.1, 1e-3))
    for j in range(len(names), nrow * ncol):
        axes[j // ncol][j % ncol].axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("t")
    axes[0][0].set_ylabel("c_k (normalized)")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(
        "violation entries c_k along the test rollouts (solve_ivp): deployed policies (solid, with the "
        "input projection) and the networks alone (dashed)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def _learning_logs(run_dir: Path) -> list[tuple[str, list[dict]]]:
    """(label, rows) of the run's log.jsonl, or of every ensemble member's (members/m<j>/log.jsonl)."""
    rd = RunDir(run_dir)
    logs = [("", rd.log)]
    if not rd.log.is_file():
        members = sorted((m for m in rd.member_dirs() if m.root.name[1:].isdigit()), key=lambda m: int(m.root.name[1:]))
        logs = [(f"member {i + 1} ", m.log) for i, m in enumerate(members) if m.log.is_file()]
    out = []
    for label, log in logs:
        if log.is_file():
            rows = _jsonl_rows(log)
            if rows:
                out.append((label, rows))
    return out


def _jsonl_rows(path: Path) -> list[dict]:
    """The objects of a ``.jsonl`` file, read by the bounded reader (a FIFO, a device or a file
    beyond the text limit refused at once); a line that is not a JSON object is one error naming
    the file and line."""
    rows = []
    for i, line in enumerate(read_text(path, "text").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}:{i}: not a JSON line ({exc.msg})") from None
        if not isinstance(row, dict):
            raise InputError(f"{path}:{i}: expected a JSON object, got {type(row).__name__}")
        rows.append(row)
    return rows


def figure_learning(path: Path, run_dir: Path) -> bool:
    logs = _learning_logs(run_dir)
    if not logs:
        return False
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for label, rows in logs:
        it = [r["iteration"] for r in rows]
        axes[0].plot(it, [r["val_cost"] for r in rows], "o-", label=label.strip() or None)
        keys = [k for k in rows[-1]["val_metrics"] if k.startswith("final_") or k == "max_violation"]
        for k in keys:
            axes[1].plot(it, [r["val_metrics"].get(k, np.nan) for r in rows], "o-", label=label + k)
        axes[2].semilogy(it, [r["train_loss"] for r in rows], "o-")
    axes[0].set_title("validation cost J (RK4 rollouts)")
    if len(logs) > 1:
        axes[0].legend(fontsize=7)
    axes[1].set_yscale("symlog", linthresh=1e-3)  # log above 1e-3, linear to an exact 0 (no violation)
    axes[1].set_title("validation errors (means; symlog, linear below 1e-3)")
    axes[1].legend(fontsize=7)
    axes[2].set_title("training loss (normalized MSE, last steps)")
    for ax in axes:
        ax.set_xlabel("GPS iteration")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def markdown(problem, result: dict, figures: list[str]) -> str:
    """report.md: both tables beside the paper's numbers, the beyond-the-paper columns, the figures."""
    lines = [
        f"# Evaluation of {result['run_dir']}",
        "",
        f"Problem `{result['problem']}` (model `{result['model']}`); states: "
        + ", ".join(f"{k} {v}" for k, v in result["sets"].items())
        + ". The paper's columns are its "
        "published means at full size (36 validation, 100 test states; Tables 2 and 3).",
        "",
    ]
    cols = columns(problem)
    for set_name, pols in result.get("table2", {}).items():
        lines += [
            f"## Table 2, {set_name} (solve_ivp rollouts, ZOH inputs)",
            "",
            "| metric | unit | "
            + " | ".join(f"{p} {v} mean" for p in pols for v in pols[p])
            + " | paper GPS | paper imitation |",
            "|---|---|" + "---|" * (sum(len(v) for v in pols.values()) + 2),
        ]
        for c in cols:
            vals = [_fmt(pols[p][v][c.key]["mean"]) for p in pols for v in pols[p]]
            lines.append(
                f"| {c.label} | {c.unit} | "
                + " | ".join(vals)
                + " | "
                + f"{_fmt(_paper2(problem, set_name, 'gps', c.key))} | "
                f"{_fmt(_paper2(problem, set_name, 'imitation', c.key))} |"
            )
        lines += [
            "",
            "Distributions of the deployed policies (median / 95th percentile / max):",
            "",
            "| metric | " + " | ".join(pols) + " |",
            "|---|" + "---|" * len(pols),
        ]
        for c in cols:
            lines.append(
                f"| {c.label} | "
                + " | ".join(
                    " / ".join(_fmt(pols[p]["deployed"][c.key][s]) for s in ("median", "p95", "max")) for p in pols
                )
                + " |"
            )
        lines.append("")
    t3 = result.get("table3")
    if t3:
        limit = t3.get("max_iterations", problem.ptr.max_iterations)
        lines += [
            (
                f"## Table 3 (PTR on the test states; best of {len(t3['weights'])} (w_nu, w_tr) pairs and the "
                f"default pair {tuple(t3['default'])}; success = the paper's stop within {limit} iterations)"
            ),
            "",
            "| initializer | selection | success | mean | median | std | confirmed at iteration 1 | paper |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in table3_rows(problem, result):
            pp = (
                f"{r['paper_success_rate']:.0%}, {r['paper_mean']:.2f} / {r['paper_median']:.0f} / {r['paper_std']:.2f}"
                if np.isfinite(r["paper_mean"])
                else "–"
            )
            lines.append(
                f"| {r['initializer']} | {r['selection']} | {r['n_success']}/{r['n']} | {_fmt(r['mean'], 2)} | "
                f"{_fmt(r['median'], 1)} | {_fmt(r['std'], 2)} | {r['confirmed_fraction']:.0%} | {pp} |"
            )
        if paper.applies_to(problem.model.name) and limit != paper.TABLE3_LIMIT:
            lines += ["", f"(The paper's column counts a success within {paper.TABLE3_LIMIT} iterations.)"]
        opt_limit = t3.get("optimal_max_iterations", problem.ptr.optimal.max_iterations)
        lines += [
            "",
            (
                f"Beyond the paper: PTR to the optimum (optimal stop, default pair, at most {opt_limit} iterations) "
                "and the cost gap J_paper − J_opt of the paper-rule solution to the best optimum of any initializer:"
            ),
            "",
        ]
        lines += optimality_lines(t3["optimality"])
        ro = t3.get("rollout_optimality")
        if ro:
            lines += rollout_lines(ro, t3.get("final_tolerances", {}))
    if figures:
        lines += ["## Figures", ""] + [f"![{f}]({f})" for f in figures] + [""]
    return "\n".join(lines)


def optimality_lines(optimality: dict[str, dict]) -> list[str]:
    """The optimal stop's table: per initializer its iterations to the stop and, when the
    evaluation measured it (:func:`.sweep.reached_iteration`), to the first iterate at the
    optimum, which the stop's patience iterations follow."""
    first = next(iter(optimality.values()), {})
    reached = "reached_mean" in first
    head = "| initializer | converged | iterations mean / median |"
    if reached:
        head += f" at the optimum (first feasible iterate within {first['reached_gap_tol']:g}), mean / median |"
    head += " solver time mean / median [ms] | gap mean / max |"
    lines = [head, "|---|---|---|" + ("---|" if reached else "") + "---|---|"]
    for name, o in optimality.items():
        at = (
            f" {_fmt(o['reached_mean'], 1)} / {_fmt(o['reached_median'], 1)} ({o['n_reached']}/{o['n']}) |"
            if reached
            else ""
        )
        lines.append(
            f"| {name} | {o['n_converged']}/{o['n']} | {_fmt(o['iterations_mean'], 1)} / "
            f"{_fmt(o['iterations_median'], 1)} |{at} {_fmt(o['seconds_mean'] * 1e3, 1)} / "
            f"{_fmt(o['seconds_median'] * 1e3, 1)} | {o['gap_mean']:.2e} / {o['gap_max']:.2e} |"
        )
    lines.append("")
    return lines


def rollout_lines(ro: dict, tolerances: dict[str, float]) -> list[str]:
    """The deployed rollouts against the optimum: hits and misses of the final conditions first,
    then the gap over the hits and the share of all states within ``gap_tol`` of the optimum."""
    first = next(iter(ro.values()))
    tol, final_tol = first["tol"], first["final_tol"]
    per_group = ", ".join(f"{g} {t:.3g}" for g, t in tolerances.items())
    lines = [
        (
            "The deployed policies' own rollouts (Table 2's solve_ivp rollouts) against the same best optimum. "
            f"A rollout meets the final conditions when every fixed final component ends within {final_tol:g} of "
            "its state's magnitude S_x"
            + (f" (so within {per_group}, in the groups' units)" if per_group else "")
            + "; the others are misses (in brackets: how many miss each component), and a miss has no gap "
            "(it may end cheaper than the optimum by not "
            f"getting there). Within {tol:g}: the rollout meets the final conditions and J_rollout − J_opt ≤ "
            f"{tol:g}, as a share of all states."
        ),
        "",
        f"| policy | states | meet the final conditions | misses | gap of those meeting them, mean / median / max "
        f"| within {tol:g} of the optimum |",
        "|---|---|---|---|---|---|",
    ]
    for name, g in ro.items():
        gaps = (
            f"{g['gap_mean']:.2e} / {g['gap_median']:.2e} / {g['gap_max']:.2e}" if g["n_hit"] else "– (none meets them)"
        )
        by = g.get("misses_by_component") or {}
        which = f" ({', '.join(f'{c} {k}' for c, k in by.items())})" if by else ""
        lines.append(
            f"| {name} | {g['n']} | {g['n_hit']}/{g['n']} | {g['n_miss']}{which} | {gaps} | "
            f"{g['n_within']}/{g['n']} ({g['within_tol']:.0%}) |"
        )
    lines.append("")
    return lines


def write_all(out_dir: Path, problem, result: dict, kept: dict, optimum, run_dir: Path) -> list[str]:
    """Every file but metrics.json; returns the figure names."""
    out_dir = Path(out_dir)
    _write_csv(out_dir / "table2.csv", table2_rows(problem, result))
    _write_csv(out_dir / "table3.csv", table3_rows(problem, result))
    figures = []
    for name, make in (
        ("trajectories_3d.png", lambda p: figure_trajectories(p, problem, kept, optimum)),
        ("iterations.png", lambda p: figure_iterations(p, result)),
        ("violations.png", lambda p: figure_violations(p, problem, kept)),
        ("learning.png", lambda p: figure_learning(p, run_dir)),
    ):
        if make(out_dir / name):
            figures.append(name)
    result["figures"] = figures
    (out_dir / "report.md").write_text(markdown(problem, result, figures))
    return figures
