"""Table 3 of the paper: PTR iterations from each initializer over a grid of (w_ν, w_tr).

For every initial state and every pair (w_ν, w_tr) of the problem's ``evaluation:`` section, PTR
runs from the initializer's guess with the paper's stop and ``ptr.max_iterations`` (the paper's 50,
the schema's default; a problem may set another) as the limit; a run *succeeds* when the paper's
rule holds within that limit (the report states the limit used). Per state the best pair is
the successful one with the fewest iterations; the state succeeds when any pair does. Over the
successful states: the success rate, mean, median and standard deviation (population, ddof 0) of
those iterations — the paper's Table 3 — and the same for the default pair (``ptr.w_nu``,
``ptr.w_tr``) alone.

"Iterations" are ``PTRResult.iterations``: the number of subproblems solved, the last being the
one whose solution met the rule. One iteration therefore means the first subproblem confirmed the
guess: its solution moved by at most ε_tr with ν below ε_ν (:func:`confirmed_fraction`).

Beyond the paper, :func:`optimal_runs` solves with ``stop = "optimal"`` at the default pair:
iterations and solver wall time to the optimum, and the gap J_paper − J_opt between the
paper-rule solution and the best optimum any initializer reached for that state (for the rocket
J = −m(t_f), so the gap is the final mass the paper's rule leaves on the table).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from ..scp.batch import BatchResult, solve_batch
from ..spec.settings import PTRSettings

Guesses = list[tuple[np.ndarray, np.ndarray]]


@dataclass
class SweepResult:
    weights: list[tuple[float, float]]  # (w_nu, w_tr) per column
    iterations: np.ndarray  # (n, W) iterations of each run
    converged: np.ndarray  # (n, W) bool: the paper's rule held within the limit
    cost: np.ndarray  # (n, W) J of the final iterate
    seconds: np.ndarray  # (n, W) solver wall time (discretize + write + solve)
    limit: np.ndarray  # (n, W) each run's iteration limit (0: not run, a bounded sweep's best was 1)

    def column(self, w_nu: float, w_tr: float) -> int | None:
        return column_of(self.weights, (w_nu, w_tr))


def column_of(weights: list[tuple[float, float]], pair: tuple[float, float]) -> int | None:
    """The index of ``pair`` (w_ν, w_tr) in ``weights`` (to rounding), or None."""
    for j, (a, b) in enumerate(weights):
        if np.isclose(a, pair[0]) and np.isclose(b, pair[1]):
            return j
    return None


def weight_grid(problem) -> list[tuple[float, float]]:
    """All (w_ν, w_tr) pairs of ``evaluation:`` (w_ν outer), the paper's 3 × 6 = 18."""
    ev = problem.settings.evaluation
    return [(float(a), float(b)) for a in ev.w_nu for b in ev.w_tr]


def _solver_seconds(records: list[dict]) -> float:
    return float(sum(r["t_discretize"] + r["t_write"] + r["t_solve"] for r in records))


def run_sweep(
    problem,
    states: np.ndarray,
    guesses: Guesses,
    weights: list[tuple[float, float]],
    executor,
    progress: Callable[[int], None] | None = None,
    settings: PTRSettings | None = None,
    first: int | None = None,
    bounded: bool = False,
    t_f: np.ndarray | None = None,
) -> SweepResult:
    """PTR (paper stop) from the same guesses at every weight pair; one batch per pair (with a
    free final time from the guesses' ``t_f``, default the problem's guess).

    ``bounded``: column ``first`` (the default pair) runs to the full limit, and every later pair
    runs each state only while it can still beat that state's best so far, with the limit
    min(max_iterations, best − 1); a state whose best is 1 is not run again. PTR does the same
    iterations whatever its limit (the limit only cuts a run short), so a converged run is the
    full sweep's run and an unconverged one could not have been the best: :func:`best_of`, the
    first column and hence Table 3 equal the full sweep's exactly, while the other columns record
    censored runs (``limit`` holds each run's limit, 0 for a run left out)."""
    base = settings or problem.ptr.with_overrides(stop="paper")
    n, W = len(states), len(weights)
    its, ok = np.zeros((n, W), int), np.zeros((n, W), bool)
    cost, secs = np.full((n, W), np.nan), np.zeros((n, W))
    limit = np.full((n, W), base.max_iterations, int)
    order = list(range(W)) if first is None else [first] + [j for j in range(W) if j != first]
    best = np.full(n, base.max_iterations + 1)
    for j in order:
        w_nu, w_tr = weights[j]
        pair = replace(base, w_nu=w_nu, w_tr=w_tr, stop="paper")
        lim = np.minimum(best - 1, base.max_iterations) if bounded else limit[:, j]
        run = np.flatnonzero(lim >= 1)
        limit[:, j] = np.where(lim >= 1, lim, 0)
        if progress is not None and len(run) < n:
            progress(n - len(run))  # states left out count as done
        if len(run):
            res = solve_batch(
                problem,
                states[run],
                [guesses[i] for i in run],
                pair,
                executor,
                progress=progress,
                t_f=None if t_f is None else np.asarray(t_f)[run],
                limits=lim[run],
            )
            its[run, j], ok[run, j], cost[run, j] = res.iterations, res.converged, res.cost
            secs[run, j] = [_solver_seconds(r) for r in res.records]
        best = np.where(ok[:, j], np.minimum(best, its[:, j]), best)
    return SweepResult(list(weights), its, ok, cost, secs, limit)


def best_of(sw: SweepResult) -> tuple[np.ndarray, np.ndarray]:
    """Per state: fewest iterations over the successful pairs, and whether any pair succeeded."""
    masked = np.where(sw.converged, sw.iterations, np.iinfo(int).max)
    success = np.asarray(sw.converged.any(axis=1))  # an array (numpy's stub also allows a scalar)
    return np.where(success, masked.min(axis=1), -1), success


def iteration_stats(iterations: np.ndarray, success: np.ndarray) -> dict[str, float]:
    """Table 3's rows: success rate (and counts), mean / median / std of the successful iterations."""
    its = np.asarray(iterations)[np.asarray(success, bool)].astype(float)
    n = int(np.asarray(success).size)
    stats = {"n": n, "n_success": int(its.size), "success_rate": its.size / n if n else float("nan")}
    if its.size:
        stats.update(mean=float(its.mean()), median=float(np.median(its)), std=float(its.std()))
    else:
        stats.update(mean=float("nan"), median=float("nan"), std=float("nan"))
    return stats


def confirmed_fraction(iterations: np.ndarray, success: np.ndarray) -> float:
    """Fraction of all states whose guess the first subproblem already confirmed (1 iteration)."""
    s = np.asarray(success, bool)
    return float(np.mean(s & (np.asarray(iterations) == 1))) if s.size else float("nan")


def table3(
    sweeps: dict[str, SweepResult], default: tuple[float, float], default_runs: dict[str, SweepResult] | None = None
) -> dict[str, dict]:
    """Per initializer: best-of-grid and default-pair statistics and confirmed fractions.

    ``default_runs`` holds one-column sweeps at the default pair for initializers whose grid does
    not contain it (it is taken from the grid otherwise)."""
    out: dict[str, dict] = {}
    for name, sw in sweeps.items():
        best, success = best_of(sw)
        j = sw.column(*default)
        d = sw if j is not None else (default_runs or {})[name]
        j = j if j is not None else 0
        d_its, d_ok = d.iterations[:, j], d.converged[:, j]
        out[name] = {
            "best": iteration_stats(best, success),
            "default": iteration_stats(d_its, d_ok),
            "confirmed_best": confirmed_fraction(best, success),
            "confirmed_default": confirmed_fraction(d_its, d_ok),
            "best_iterations": best.tolist(),
            "default_iterations": d_its.tolist(),
            "default_converged": d_ok.tolist(),
            "default_cost": d.cost[:, j].tolist(),
            "default_seconds": d.seconds[:, j].tolist(),
        }
    return out


def optimal_batch(
    problem,
    states: np.ndarray,
    guesses: Guesses,
    executor,
    progress: Callable[[int], None] | None = None,
    t_f: np.ndarray | None = None,
) -> BatchResult:
    """PTR with the optimal stop at the default pair from one initializer's guesses."""
    settings = problem.ptr.with_overrides(stop="optimal")
    return solve_batch(problem, states, guesses, settings, executor, progress=progress, t_f=t_f)


def optimal_summary(problem, results: dict[str, BatchResult]) -> dict[str, dict]:
    """The optimal-stop runs of every initializer as JSON: per state converged, iterations (to
    the optimal stop and to the paper rule), cost, solver seconds and ``reached``, the first
    iterate at the best optimum any initializer found for that state."""
    settings = problem.ptr.with_overrides(stop="optimal")
    out: dict[str, dict] = {}
    for name, res in results.items():
        out[name] = {
            "converged": res.converged.tolist(),
            "iterations": res.iterations.tolist(),
            "paper_iterations": res.paper_iterations.tolist(),
            "cost": res.cost.tolist(),
            "seconds": [_solver_seconds(r) for r in res.records],
        }
    # the first iterate at the optimum, against the best optimum of any initializer (known now)
    best, tol = best_optimum(out), problem.settings.evaluation.gap_tol
    for name, res in results.items():
        out[name]["reached"] = [
            reached_iteration(r, float(b), tol, settings.eps_nu, settings.optimal.defect_tol)
            for r, b in zip(res.records, best, strict=True)
        ]
        out[name]["reached_gap_tol"] = tol
    return out


def optimal_runs(
    problem,
    states: np.ndarray,
    guesses: dict[str, Guesses],
    executor,
    progress: Callable[[str, int], Callable[[int], None]] | None = None,
    t_f: dict[str, np.ndarray | None] | None = None,
) -> tuple[dict[str, dict], dict[str, BatchResult]]:
    """PTR with the optimal stop at the default pair from every initializer's guesses (and their
    final times ``t_f`` by initializer, with a free one): a JSON-able summary and the batch
    results (trajectories) per initializer."""
    results: dict[str, BatchResult] = {}
    for name, g in guesses.items():
        adv = progress(f"Table 3+: PTR to the optimum from {name}", len(states)) if progress else None
        results[name] = optimal_batch(problem, states, g, executor, adv, (t_f or {}).get(name))
    return optimal_summary(problem, results), results


@dataclass
class InitializerRows:
    """Table 3's PTR runs from one initializer on one set of states: the (w_ν, w_tr) sweep, the
    default pair's own run when the grid lacks it, and the runs to the optimum (stop: optimal).
    Each state's runs depend on its own guess only, so one initializer's rows may be computed
    apart from the others' (on another worker) and be the same numbers."""

    sweep: SweepResult
    default: SweepResult | None
    optimal: BatchResult


def initializer_rows(
    problem,
    states: np.ndarray,
    name: str,
    guesses: Guesses,
    executor,
    progress: Callable[[str, int], Callable[[int], None]] | None = None,
    t_f: np.ndarray | None = None,
) -> InitializerRows:
    """PTR from ``name``'s guesses (and predicted final times ``t_f``) at every pair of the
    problem's weight grid, the default pair, and to the optimum."""
    weights = weight_grid(problem)
    default = (float(problem.ptr.w_nu), float(problem.ptr.w_tr))
    adv = (
        progress(f"Table 3: PTR from {name}, {len(weights)} weight pairs", len(states) * len(weights))
        if progress
        else None
    )
    sweep = run_sweep(
        problem,
        states,
        guesses,
        weights,
        executor,
        adv,
        first=column_of(weights, default),
        bounded=problem.settings.evaluation.sweep == "bounded",
        t_f=t_f,
    )
    own = (
        None
        if sweep.column(*default) is not None
        else run_sweep(problem, states, guesses, [default], executor, t_f=t_f)
    )
    adv = progress(f"Table 3+: PTR to the optimum from {name}", len(states)) if progress else None
    return InitializerRows(sweep, own, optimal_batch(problem, states, guesses, executor, adv, t_f))


def reached_iteration(records: list[dict], J_opt: float, gap_tol: float, eps_nu: float, defect_tol: float) -> int:
    """The first PTR iteration (1-based, as ``PTRResult.iterations`` counts) whose iterate is at
    the optimum J_opt: its step accepted (the adaptive trust region's ratio test; a rejected
    step's iterate is not the run's), Σ‖ν‖₁ ≤ ε_ν and Σ buffers ≤ ε_ν, the scaled nonlinear defect
    max_k ‖S_x⁻¹ (x_{k+1} − F(x_k, u_k))‖∞ ≤ ``defect_tol`` (the optimal stop's own tests) and

        J_i − J_opt ≤ gap_tol                (``evaluation.gap_tol``)

    −1 when no iterate is (or J_opt is not finite). Why beside the optimal stop's count: that
    stop ends only after ``ptr.optimal.patience`` iterations without improvement, so it counts
    at least 1 + patience iterations even from the optimum itself; this counts when the run got
    there (decision record 0044)."""
    if not np.isfinite(J_opt):
        return -1
    for i, r in enumerate(records, start=1):
        feasible = r["vc"] <= eps_nu and r.get("vb", 0.0) <= eps_nu
        defect = r.get("max_defect_scaled", float("nan"))
        if r.get("accepted", True) and feasible and defect <= defect_tol and r["cost"] - J_opt <= gap_tol:
            return int(r.get("iteration", i))
    return -1


def best_optimum(optimal: dict[str, dict]) -> np.ndarray:
    """Per state, the lowest cost any initializer's optimal-stop PTR converged to (inf where none did)."""
    J_opt = np.array([optimal[n]["cost"] for n in optimal], float)
    ok_opt = np.array([optimal[n]["converged"] for n in optimal], bool)
    return np.where(ok_opt, J_opt, np.inf).min(axis=0)


def optimality_gaps(table: dict[str, dict], optimal: dict[str, dict]) -> dict[str, dict[str, float]]:
    """Per initializer: iterations / solver seconds to the optimum (mean, median over converged
    runs) and the gap J_paper − min_init J_opt of its default-pair paper-rule solution (mean, max);
    with :func:`optimal_runs`' ``reached``, the iterations to the first iterate at the optimum
    (:func:`reached_iteration`; mean, median over the runs that reached it)."""
    best_opt = best_optimum(optimal)
    out: dict[str, dict[str, float]] = {}
    for n in optimal:
        ok = np.array(optimal[n]["converged"], bool)
        its = np.array(optimal[n]["iterations"], float)[ok]
        sec = np.array(optimal[n]["seconds"], float)[ok]
        ok_p = np.array(table[n]["default_converged"], bool) & np.isfinite(best_opt)
        gap = (np.array(table[n]["default_cost"], float) - best_opt)[ok_p]
        reached = np.array(optimal[n].get("reached", []), int)
        at = reached[reached > 0].astype(float)
        out[n] = {
            "n_converged": int(ok.sum()),
            "n": int(ok.size),
            "iterations_mean": float(its.mean()) if its.size else float("nan"),
            "iterations_median": float(np.median(its)) if its.size else float("nan"),
            "seconds_mean": float(sec.mean()) if sec.size else float("nan"),
            "seconds_median": float(np.median(sec)) if sec.size else float("nan"),
            "gap_mean": float(gap.mean()) if gap.size else float("nan"),
            "gap_max": float(gap.max()) if gap.size else float("nan"),
        }
        if "reached" in optimal[n]:  # (absent in metrics.json written before record 0044)
            out[n] |= {
                "n_reached": int(at.size),
                "reached_mean": float(at.mean()) if at.size else float("nan"),
                "reached_median": float(np.median(at)) if at.size else float("nan"),
                "reached_gap_tol": float(optimal[n]["reached_gap_tol"]),
            }
    return out


def rollout_gaps(
    costs: dict[str, np.ndarray],
    hits: dict[str, np.ndarray],
    optimal: dict[str, dict],
    tol: float,
    final_tol: float,
    missed: dict[str, tuple[list[str], np.ndarray]] | None = None,
) -> dict:
    """Per policy: its deployed rollouts against the best optimum any initializer's PTR reached
    from the same state, over the states that have one (``n``).

    A rollout that misses the final conditions (``hits`` False: :func:`.metrics.meets_final`)
    is a *miss* and has no gap: it may end cheaper than the optimum by not getting there (a
    cart-pole that never swings up spends less), which is no success. Over the hits, the gap
    J(rollout) − min_init J_opt (mean, median, max); ``within_tol`` is the share of all ``n``
    states whose rollout hits and ends within ``tol`` of the optimum (a miss counts against
    it), ``n_within`` their count, ``n_hit`` and ``n_miss`` the two counts, ``final_tol`` the
    tolerance of a hit. For the rocket J = −m_f, so the gap is the final mass the rollout leaves
    short of the optimum's. With ``missed`` (per policy the fixed final components' names and the
    (n_states, n_fixed) misses of :func:`.metrics.final_misses`), ``misses_by_component`` counts,
    over the same ``n`` states, the rollouts that miss each component (those that miss any), so
    that a report says which final condition a policy misses."""
    best = best_optimum(optimal)
    have = np.isfinite(best)
    out: dict = {}
    for pol, J in costs.items():
        hit = np.asarray(hits[pol], bool)[have]
        gap = (np.asarray(J, float) - best)[have]
        g = gap[hit]
        n = int(gap.size)
        n_within = int(np.sum(g <= tol))
        out[pol] = {
            "n": n,
            "n_hit": int(hit.sum()),
            "n_miss": int(n - hit.sum()),
            "final_tol": final_tol,
            "gap_mean": float(g.mean()) if g.size else float("nan"),
            "gap_median": float(np.median(g)) if g.size else float("nan"),
            "gap_max": float(g.max()) if g.size else float("nan"),
            "tol": tol,
            "n_within": n_within,
            "within_tol": n_within / n if n else float("nan"),
        }
        if missed is not None and pol in missed:
            names, m = missed[pol]
            counts = np.asarray(m, bool)[have].sum(axis=0)
            out[pol]["misses_by_component"] = {nm: int(c) for nm, c in zip(names, counts, strict=True) if c}
    return out
