"""The running cost with a free final time: PTR's solutions against the true optimum.

    python tools/freetime_cost.py

1. Double integrator, rest at 0 to rest at 1, min ∫ a² dt + λ t_f, free t_f ∈ [0.5, 10] (guess
   4), K = 21: PTR (optimal stop) against the discretized problem's optimum (least-norm ZOH
   inputs at every t_f, minimized over t_f by scipy; RK4 is exact on this model), the problem
   with Δt frozen at the guess (the earlier design) and the continuous optimum
   t_f* = (36/λ)^¼.
2. ``problems/rover_mintime_quick.yaml``: PTR (paper stop, straight-line) from its training
   states, t_f and iterations.

Every cost is the true one, J = terminal + (t_f / (K − 1)) Σ_k ℓ(x_k, u_k), computed here from
the iterates (not by ``Problem.cost``), so the script measures any version of the engine alike.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
from scipy.optimize import minimize_scalar

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from gps_casadi.dynamics.discretize import load_discretizer  # noqa: E402
from gps_casadi.scp.initial import interpolation  # noqa: E402
from gps_casadi.scp.ptr import solve_ptr  # noqa: E402
from gps_casadi.scp.subproblem import Subproblem  # noqa: E402
from gps_casadi.spec.problem import load_problem  # noqa: E402

DATA = REPO / "tests" / "data"
MODEL = (DATA / "dint.yaml").read_text()
PROBLEM = (DATA / "dint_problem.yaml").read_text().replace("terminal: 1.0 * t_f", "terminal: LAMBDA * t_f")


def energy(T: float, K: int) -> float:
    """min Δt Σ u_k² to go from rest at 0 to rest at 1 in time T (exact ZOH, least norm)."""
    N = K - 1
    dt = T / N
    Phi, G = np.array([[1.0, dt], [0.0, 1.0]]), np.array([0.5 * dt * dt, dt])
    M = np.stack([np.linalg.matrix_power(Phi, N - 1 - k) @ G for k in range(N)], axis=1)
    u = np.linalg.lstsq(M, np.array([1.0, 0.0]), rcond=None)[0]
    return float(dt * u @ u)


def double_integrator(lam: float, work: Path) -> None:
    (work / "dint.yaml").write_text(MODEL)
    f = work / "problem.yaml"
    f.write_text(PROBLEM.replace("LAMBDA", str(lam)))
    p = load_problem(f)
    disc, _ = load_discretizer(p.model, p.t_f, p.K, p.substeps, free_time=True)
    x0 = p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    r = solve_ptr(p, disc, Subproblem(p, disc.sym), x0, X, U, p.ptr)
    K, T_g = p.K, p.t_f

    def true(T: float, E: float) -> float:
        return E + lam * T

    J_ptr = lam * r.t_f + r.t_f / (K - 1) * float(np.sum(r.U[:-1] ** 2))
    opt = minimize_scalar(lambda T: true(T, energy(T, K)), bounds=(0.5, 10), method="bounded", options={"xatol": 1e-12})
    # Δt frozen at the guess: Δt_g Σu² = (T_g / T) E(T)
    frozen = minimize_scalar(
        lambda T: (T_g / T) * energy(T, K) + lam * T, bounds=(0.5, 10), method="bounded", options={"xatol": 1e-12}
    )
    T_c = (36.0 / lam) ** 0.25
    print(
        f"| {lam:g} | {r.converged} ({r.iterations}) | {r.t_f:.6f} | {J_ptr:.9f} | {opt.x:.6f} | {opt.fun:.9f} | "
        f"{abs(J_ptr - opt.fun) / opt.fun:.1e} | {frozen.x:.6f} | {true(frozen.x, energy(frozen.x, K)):.6f} | "
        f"{T_c:.6f} | {12 / T_c**3 + lam * T_c:.6f} |"
    )


def rover() -> None:
    p = load_problem(REPO / "problems" / "rover_mintime_quick.yaml")
    disc, _ = load_discretizer(p.model, p.t_f, p.K, p.substeps, free_time=True)
    init = interpolation(p, "straight-line")
    for x0 in p.sets["train"].states:
        X, U = init.guess(x0)
        r = solve_ptr(p, disc, Subproblem(p, disc.sym), x0, X, U, p.ptr)
        J = r.t_f + 0.05 * r.t_f / (p.K - 1) * float(np.sum(r.U[:-1] ** 2))  # t_f + 0.05 ∫‖u‖² dt
        print(f"| {x0[1]:+.1f} | {x0[2]:+.1f} | {r.converged} | {r.iterations} | {r.t_f:.5f} | {J:.6f} |")


def main() -> int:
    print("| λ | PTR converged (iterations) | PTR t_f | PTR J | optimum t_f | optimum J | rel. gap |")
    print("| frozen-Δt t_f | its true J | continuous t_f* | J* |")
    with tempfile.TemporaryDirectory() as tmp:
        for lam in (1.0, 4.0):
            double_integrator(lam, Path(tmp))
    print()
    print("| py | theta | converged | iterations | t_f | true J |")
    rover()
    return 0


if __name__ == "__main__":
    sys.exit(main())
