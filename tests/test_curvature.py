"""``ptr.curvature: lagrangian`` (gps_casadi/scp/curvature.py, decision record 0059): the nodes'
Lagrangian blocks against finite differences of the discretizer's exact Jacobians, their PSD
projection, the term's assembly into Clarabel's (P, q), PTR's result with it, and the refusal
with a free final time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gps_casadi.errors import SpecError
from gps_casadi.scp.curvature import Curvature, psd_part
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.linearization import linearize
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.subproblem import Penalty
from gps_casadi.scp.workspace import compile_problem, lagrangian_hessian
from gps_casadi.spec.problem import load_problem

REPO = Path(__file__).resolve().parents[1]
BICYCLE = REPO / "problems" / "bicycle_quick.yaml"  # non-convex keep-out rows, a fixed t_f


def _reference(problem, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A straight-line guess with a random wobble: a reference where every term is exercised."""
    X, U = interpolation(problem, "straight-line").guess(problem.sets["test"].states[0])
    rng = np.random.default_rng(seed)
    return X + 0.05 * rng.standard_normal(X.shape), U + 0.05 * rng.standard_normal(U.shape) + 0.1


def test_blocks_are_the_second_derivatives_of_the_dynamics_and_rows() -> None:
    """H_k = −∇²(y_kᵀF_k) + ∇²(μ_kᵀs): its columns against central differences of the exact
    first derivatives, −(A_kᵀy, B_kᵀy) + (C_kᵀμ, D_kᵀμ), perturbing one component at every node."""
    p = load_problem(BICYCLE)
    ws = compile_problem(p, p.ptr.with_overrides(curvature="lagrangian"))
    hess = lagrangian_hessian(p)
    X, U = _reference(p)
    K, nx, nu = p.K, p.model.nx, p.model.nu
    rng = np.random.default_rng(1)
    y = rng.standard_normal((K - 1, nx))
    mu = rng.random((K, hess.ns))
    assert hess.ns > 0

    def gradient(Xp: np.ndarray, Up: np.ndarray) -> np.ndarray:
        d = ws.disc.discretize(Xp, Up)
        A, B, C, D = d.A, d.B, d.C, d.D
        g = np.zeros((K, nx + nu))
        g[:-1, :nx] -= np.einsum("kij,ki->kj", A, y)
        g[:-1, nx:] -= np.einsum("kij,ki->kj", B, y)
        g[:, :nx] += np.einsum("kij,ki->kj", C, mu)
        g[:, nx:] += np.einsum("kij,ki->kj", D, mu)
        return g

    H = hess.blocks(X, U, y, mu)
    h = 1e-5
    for j in range(nx + nu):
        Xp, Up, Xm, Um = X.copy(), U.copy(), X.copy(), U.copy()
        if j < nx:
            Xp[:, j] += h
            Xm[:, j] -= h
        else:
            Up[:, j - nx] += h
            Um[:, j - nx] -= h
        column = (gradient(Xp, Up) - gradient(Xm, Um)) / (2 * h)
        np.testing.assert_allclose(H[:, :, j], column, atol=1e-6 * (1 + np.abs(H).max()))
    assert np.allclose(H, np.transpose(H, (0, 2, 1)))


def test_psd_part_is_the_projection_in_the_scaled_coordinates() -> None:
    rng = np.random.default_rng(2)
    M = rng.standard_normal((6, 6))
    H = M + M.T
    s = rng.random(6) + 0.1
    Hp = psd_part(H, s)
    St = s[:, None] * Hp * s[None, :]
    assert np.linalg.eigvalsh(St).min() > -1e-12  # PSD
    lam, V = np.linalg.eigh(s[:, None] * H * s[None, :])
    np.testing.assert_allclose(St, (V * np.maximum(lam, 0)) @ V.T, atol=1e-12)  # the nearest PSD, scaled
    G = M @ M.T
    np.testing.assert_allclose(psd_part(G, s), G, atol=1e-10)  # a PSD block is kept as it is


def test_term_is_assembled_about_the_reference() -> None:
    """The objective with the term minus the one without is ½ΔᵀH⁺Δ at any z: checked on
    Clarabel's own (P, q) and the constant, at random points."""
    p = load_problem(BICYCLE)
    s = p.ptr.with_overrides(curvature="lagrangian")
    ws = compile_problem(p, s)
    sub = ws.sub
    X, U = _reference(p)
    x0 = p.sets["test"].states[0]
    d, _ = linearize(ws.disc, X, U, None)
    pen = Penalty.trust_region(1.0, X, U, scaling=sub.scaling)
    rng = np.random.default_rng(3)
    pat = sub.lay.curvature
    assert pat is not None
    blocks = []
    for loc in pat.local:
        M = rng.standard_normal((loc.size, loc.size))
        blocks.append(M @ M.T)
    curv = Curvature(tuple(blocks), X, U)

    def objective(z: np.ndarray) -> float:
        P = sub.P.toarray()
        P = np.triu(P) + np.triu(P, 1).T
        return 0.5 * z @ P @ z + sub.q @ z + sub._penalty_const

    sub.write(x0, d, pen, fresh=True)
    z = rng.standard_normal((4, sub.lay.var.n_var))
    without = [objective(zi) for zi in z]
    sub.write(x0, d, pen, fresh=True, curvature=curv)
    var = sub.lay.var
    for zi, w in zip(z, without, strict=True):
        Xz, Uz = X.copy(), zi[var.u_index]
        free = var.x_index >= 0
        Xz[free] = zi[var.x_index[free]]
        assert objective(zi) - w == pytest.approx(curv.value(Xz, Uz, pat.local), rel=1e-9)
    assert sub.curvature_value(X, U) == 0.0  # the term and its gradient vanish at the reference
    sub.write(x0, d, pen, fresh=True)  # and a write without it clears P's blocks
    assert [objective(zi) for zi in z] == pytest.approx(without, rel=1e-12)


def test_ptr_reaches_the_same_optimum_with_the_term() -> None:
    """The bicycle around its keep-out rows from straight-line with the optimal stop: converged
    with and without the term, to the same cost (the converged iterates are the subproblem's fixed
    points either way)."""
    p = load_problem(BICYCLE)
    costs = {}
    for curv in ("none", "lagrangian"):
        s = p.ptr.with_overrides(stop="optimal", curvature=curv)
        ws = compile_problem(p, s)
        x0 = p.sets["test"].states[0]
        X, U = interpolation(p, "straight-line").guess(x0)
        r = solve_ptr(ws.problem, ws.disc, ws.sub, x0, X, U, s)
        assert r.converged, curv
        D = r.X[1:] - ws.disc.step_all(r.X, r.U)
        assert ws.sub.scaling.defect(D) <= p.ptr.optimal.defect_tol
        costs[curv] = p.cost(r.X, r.U)
    assert costs["lagrangian"] == pytest.approx(costs["none"], rel=1e-6)


def test_refused_with_a_free_final_time(tmp_path: Path) -> None:
    f = tmp_path / "mintime.yaml"
    f.write_text(f"extends: {REPO / 'problems' / 'rover_mintime_quick.yaml'}\nptr: {{curvature: lagrangian}}\n")
    with pytest.raises(SpecError, match=r"ptr\.curvature.*expected none with horizon\.t_f free, got lagrangian"):
        load_problem(f)


def test_none_leaves_the_layout_as_it_was() -> None:
    p = load_problem(BICYCLE)
    plain = compile_problem(p).sub
    with_room = compile_problem(p, p.ptr.with_overrides(curvature="lagrangian")).sub
    assert plain.lay.curvature is None and with_room.lay.curvature is not None
    assert with_room.P.nnz > plain.P.nnz
    assert np.array_equal(plain.lay.A.indices, with_room.lay.A.indices)
