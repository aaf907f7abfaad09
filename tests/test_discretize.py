"""The RK4-ZOH discretizer: compiled == VM, exact Jacobians (vs finite differences), the affine
term z, accuracy against a tight ODE solve, the content-hash cache (hits, keys, killed builds),
the no-compiler fallback, the standalone C output and the ``build`` verb."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from gps_casadi.cli.main import main as cli_main
from gps_casadi.dynamics import codegen
from gps_casadi.dynamics.discretize import build_symbolic, load_discretizer
from gps_casadi.spec.model import load_model
from gps_casadi.util.attitude import euler_to_quat

REPO = Path(__file__).resolve().parents[1]
MODEL_PATH = REPO / "models" / "rocket6dof.yaml"
OUTPUT_NAMES = ("x_next", "A_nz", "B_nz", "z", "s", "C_nz", "D_nz", "r")


# ---------------------------------------------------------------------------------------------
# Random reference trajectories near the training box
# ---------------------------------------------------------------------------------------------


def random_states(
    rng: np.random.Generator,
    n: int,
    *,
    w_max: float = 0.1,
    vz: tuple[float, float] | None = None,
    euler_deg: float = 15.0,
) -> np.ndarray:
    """(n, 14): m in [1.5, 2], r in [0, 3]^3, v in [-1, 1]^3, small-angle unit q, |w_i| <= w_max."""
    X = np.empty((n, 14))
    X[:, 0] = rng.uniform(1.5, 2.0, n)
    X[:, 1:4] = rng.uniform(0.0, 3.0, (n, 3))
    X[:, 4:7] = rng.uniform(-1.0, 1.0, (n, 3))
    if vz is not None:
        X[:, 6] = rng.uniform(*vz, n)
    ang = np.deg2rad(rng.uniform(-euler_deg, euler_deg, (n, 3)))
    X[:, 7:11] = euler_to_quat(ang[:, 0], ang[:, 1], ang[:, 2])
    X[:, 11:14] = rng.uniform(-w_max, w_max, (n, 3))
    return X


def random_thrusts(
    rng: np.random.Generator, n: int, mag: tuple[float, float] = (1.5, 6.0), gimbal_deg: float = 20.0
) -> np.ndarray:
    """(n, 3) body-frame thrusts with |T| in ``mag`` within ``gimbal_deg`` of the body z axis."""
    T = rng.uniform(*mag, n)
    tilt = np.deg2rad(gimbal_deg) * np.sqrt(rng.uniform(0, 1, n))
    az = rng.uniform(0, 2 * np.pi, n)
    return T[:, None] * np.column_stack([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])


def random_trajectory(rng: np.random.Generator, K: int) -> tuple[np.ndarray, np.ndarray]:
    return random_states(rng, K), random_thrusts(rng, K)


def outputs(d) -> dict[str, np.ndarray]:
    return {n: getattr(d, n) for n in OUTPUT_NAMES}


@pytest.fixture(scope="module")
def trajectories(quick_problem) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(20240601)
    return [random_trajectory(rng, quick_problem.K) for _ in range(5)]


# ---------------------------------------------------------------------------------------------
# Compiled vs VM, shapes and patterns
# ---------------------------------------------------------------------------------------------


def test_compiled_is_compiled(compiled_disc, cache_dir: Path) -> None:
    disc, res = compiled_disc
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler")
    assert disc.kind == res.kind == "compiled"
    assert res.library is not None and res.library.is_file()
    assert res.cache_dir.parent == cache_dir  # GPS_CASADI_CACHE is honoured


def test_compiled_matches_vm(compiled_disc, vm_disc, trajectories) -> None:
    cd, vd = compiled_disc[0], vm_disc[0]
    assert vd.kind == "vm"
    for X, U in trajectories:
        a, b = outputs(cd.discretize(X, U)), outputs(vd.discretize(X, U))
        for name in OUTPUT_NAMES:
            assert a[name].shape == b[name].shape, name
            np.testing.assert_allclose(a[name], b[name], rtol=1e-12, atol=1e-14, err_msg=name)
        np.testing.assert_allclose(cd.step_all(X, U), vd.step_all(X, U), rtol=1e-12, atol=1e-14)
        for k in (0, 7, cd.K - 2):
            np.testing.assert_allclose(cd.step(k, X[k], U[k]), vd.step(k, X[k], U[k]), rtol=1e-12, atol=1e-14)


def test_shapes_and_patterns(compiled_disc, quick_problem, trajectories) -> None:
    disc = compiled_disc[0]
    m, K = quick_problem.model, quick_problem.K
    X, U = trajectories[0]
    d = disc.discretize(X, U)
    ns = sum(c.rows for c in m.constraints if c.kind == "nonconvex")
    assert d.x_next.shape == d.z.shape == (K - 1, m.nx)
    assert d.A.shape == (K - 1, m.nx, m.nx) and d.B.shape == (K - 1, m.nx, m.nu)
    assert d.s.shape == d.r.shape == (K, ns)
    assert d.C.shape == (K, ns, m.nx) and d.D.shape == (K, ns, m.nu)
    assert disc.dt == pytest.approx(quick_problem.t_f / (K - 1))
    # the dense A keeps exactly the structural nonzeros; the mass row of A is e_0 (m depends on m only)
    assert d.A_nz.shape == (K - 1, d.A_pattern.nnz) and d.A_pattern.nnz < m.nx * m.nx
    np.testing.assert_array_equal(d.A[:, 0, :], np.tile(np.eye(m.nx)[0], (K - 1, 1)))
    # defects of the reference: x_{k+1} - F(x_k, u_k)
    np.testing.assert_array_equal(d.defects(X), X[1:] - d.x_next)
    np.testing.assert_allclose(disc.step_all(X, U), d.x_next, rtol=1e-13, atol=1e-15)


def test_nonconvex_linearization(compiled_disc, quick_problem, trajectories) -> None:
    disc = compiled_disc[0]
    t_min = float(quick_problem.model.params["T_min"])
    for X, U in trajectories:
        d = disc.discretize(X, U)
        nrm = np.linalg.norm(U, axis=1)
        np.testing.assert_allclose(d.s[:, 0], t_min - nrm, rtol=1e-14, atol=1e-14)  # thrust_min: T_min - |T|
        np.testing.assert_allclose(d.D[:, 0, :], -U / nrm[:, None], rtol=1e-13, atol=1e-15)
        np.testing.assert_array_equal(d.C, 0.0)
        lin = np.einsum("kij,kj->ki", d.C, X) + np.einsum("kij,kj->ki", d.D, U)
        np.testing.assert_allclose(d.r, d.s - lin, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Exact Jacobians and the affine term
# ---------------------------------------------------------------------------------------------


def test_jacobians_match_central_differences(compiled_disc, trajectories) -> None:
    """A = dF/dx, B = dF/du against central differences of F with step h = 1e-6.

    Central differences have truncation error h^2/6 |F'''| ~ 1e-12 (F and its derivatives are
    O(1) over one interval) and roundoff ~ eps |F| / h ~ 2e-16 * 3 / 1e-6 ~ 1e-9, so entries of
    order 1 agree to ~1e-9; atol = 1e-7 leaves two orders of margin while still catching any
    wrong entry (a sign, a missing term, a wrong substep chain is off by >> 1e-4).
    """
    disc = compiled_disc[0]
    h = 1e-6
    X, U = trajectories[1]
    d = disc.discretize(X, U)
    A, B = d.A, d.B
    nx, nu = X.shape[1], U.shape[1]
    for k in (0, 11, disc.K - 2):
        x, u = X[k], U[k]
        np.testing.assert_allclose(disc.step(k, x, u), d.x_next[k], rtol=1e-13, atol=1e-15)
        fd_A = np.empty((nx, nx))
        for j in range(nx):
            e = np.zeros(nx)
            e[j] = h
            fd_A[:, j] = (disc.step(k, x + e, u) - disc.step(k, x - e, u)) / (2 * h)
        fd_B = np.empty((nx, nu))
        for j in range(nu):
            e = np.zeros(nu)
            e[j] = h
            fd_B[:, j] = (disc.step(k, x, u + e) - disc.step(k, x, u - e)) / (2 * h)
        np.testing.assert_allclose(A[k], fd_A, rtol=0, atol=1e-7, err_msg=f"A[{k}]")
        np.testing.assert_allclose(B[k], fd_B, rtol=0, atol=1e-7, err_msg=f"B[{k}]")
        # the check is not vacuous: the Jacobians are far from trivial
        assert np.abs(A[k] - np.eye(nx)).max() > 1e-2 and np.abs(B[k]).max() > 1e-2


def test_z_is_the_affine_remainder(compiled_disc, trajectories) -> None:
    disc = compiled_disc[0]
    for X, U in trajectories:
        d = disc.discretize(X, U)
        Xk, Uk = X[:-1], U[:-1]
        z = d.x_next - np.einsum("kij,kj->ki", d.A, Xk) - np.einsum("kij,kj->ki", d.B, Uk)
        np.testing.assert_allclose(d.z, z, rtol=1e-12, atol=1e-12)
        # so the linearization reproduces F exactly at the reference
        lin = np.einsum("kij,kj->ki", d.A, Xk) + np.einsum("kij,kj->ki", d.B, Uk) + d.z
        np.testing.assert_allclose(lin, d.x_next, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# RK4 accuracy against a tight ODE solve under zero-order hold
# ---------------------------------------------------------------------------------------------


def _zoh_solve(f, t0: float, dt: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """x(t0 + dt) of xdot = f(t, x, u) with u held constant (DOP853, rtol = atol = 1e-12)."""
    sol = solve_ivp(
        lambda t, y: np.asarray(f(t, y, u)).ravel(), (t0, t0 + dt), x, method="DOP853", rtol=1e-12, atol=1e-12
    )
    assert sol.success
    return sol.y[:, -1]


def _realistic(rng: np.random.Generator, n: int, gimbal_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Flight-like states: |w| <= 0.05 rad/U_T, vx, vy in +-0.1, vz in -1 +- 0.5, roll/pitch/yaw
    within 15 deg; thrusts 1.5..4 within ``gimbal_deg`` of the body axis."""
    X = random_states(rng, n, w_max=0.05 / np.sqrt(3), vz=(-1.5, -0.5))
    X[:, 4:6] = rng.uniform(-0.1, 0.1, (n, 2))
    U = random_thrusts(rng, n, mag=(1.5, 4.0), gimbal_deg=gimbal_deg)
    assert np.all(np.linalg.norm(X[:, 11:14], axis=1) <= 0.05)
    return X, U


def _corner_state() -> tuple[np.ndarray, np.ndarray]:
    """The hardest corner of the realistic box: light, fast, full 10 deg gimbal at |T| = 4."""
    x = np.array([1.5, 2.5, 0.0, 2.5, 0.1, 0.0, -1.5, 1.0, 0.0, 0.0, 0.0, 0.0, 0.05, 0.0])
    g = np.deg2rad(10.0)
    return x, 4.0 * np.array([np.sin(g), 0.0, np.cos(g)])


def test_rk4_matches_solve_ivp(compiled_disc, quick_problem) -> None:
    """RK4 with the problem's substeps over one interval of 1/6 U_T is within 1e-9 of DOP853 at
    flight-like states with up to 10 deg gimbal, including the hardest corner of that box."""
    disc = compiled_disc[0]
    p = quick_problem
    f = p.model.f_function()
    X, U = _realistic(np.random.default_rng(7), 8, gimbal_deg=10.0)
    xc, uc = _corner_state()
    X, U = np.vstack([X, xc]), np.vstack([U, uc])
    nodes = [0, 3, 10, 17, 21, 25, 28, p.K - 2, 0]
    errs = [
        np.abs(disc.step(k, x, u) - _zoh_solve(f, k * disc.dt, disc.dt, x, u)).max()
        for k, x, u in zip(nodes, X, U, strict=False)
    ]
    assert max(errs) <= 1e-9, f"substeps = {p.substeps}: errors {errs}"
    assert min(errs) > 1e-14  # the comparison is not trivially exact


def test_rk4_error_is_fourth_order_truncation(compiled_disc, quick_problem) -> None:
    """The remaining gap is RK4's own O(h^4) truncation (not a modeling error): halving h
    divides it by ~16. With 5 substeps the 10 deg-gimbal corner is beyond 1e-9 (~3e-9); the
    problem's substeps bring it within."""
    p = quick_problem
    f = p.model.f_function()
    dt = compiled_disc[0].dt
    xc, uc = _corner_state()
    ref = _zoh_solve(f, 0.0, dt, xc, uc)
    # the reference itself is converged far below the differences measured here
    tight = solve_ivp(
        lambda t, y: np.asarray(f(t, y, uc)).ravel(), (0.0, dt), xc, method="DOP853", rtol=1e-13, atol=1e-13
    ).y[:, -1]
    assert np.abs(tight - ref).max() < 1e-12

    def err(M: int) -> float:
        step1 = build_symbolic(p.model, p.t_f, p.K, M).functions["step1"]
        return float(np.abs(np.asarray(step1(0.0, xc, uc)).ravel() - ref).max())

    e5, e10 = err(5), err(10)
    assert e5 > 1e-9
    assert 12.0 < e5 / e10 < 20.0, (e5, e10)  # fourth order: 2^4 = 16
    assert err(p.substeps) <= 1e-9


# ---------------------------------------------------------------------------------------------
# The cache
# ---------------------------------------------------------------------------------------------


def test_second_load_is_a_cache_hit(compiled_disc, quick_problem, trajectories, cache_dir: Path) -> None:
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler")
    first = compiled_disc[1]
    p = quick_problem
    disc, res = load_discretizer(p.model, p.t_f, p.K, p.substeps)
    assert res.hit is True and res.kind == "compiled"
    assert res.key == first.key and res.library == first.library
    short = res.key[:16]
    assert len(res.key) == 64 and short in res.library.name and short in res.cache_dir.name
    assert res.library.parent == res.cache_dir and res.cache_dir.parent == cache_dir
    import json

    meta = json.loads((res.cache_dir / "meta.json").read_text())
    assert meta["key"] == res.key and set(meta["functions"]) == {"trajectory", "step", "step1"}
    X, U = trajectories[2]
    a, b = outputs(disc.discretize(X, U)), outputs(compiled_disc[0].discretize(X, U))
    for n in OUTPUT_NAMES:
        np.testing.assert_array_equal(a[n], b[n])
    assert not list(cache_dir.glob(".gpsdisc-*")), "temporary build folders were left behind"


def _key(model, t_f: float, K: int, substeps: int) -> str:
    cc = codegen.find_compiler()
    # load_discretizer keys on the plain (no CSE) functions, tagged, and compiles the CSE'd ones
    return codegen.content_hash(
        build_symbolic(model, t_f, K, substeps, cse=False).functions,
        codegen.compiler_identity(cc) + "cse=1",
        codegen.DEFAULT_FLAGS,
    )


def test_cache_key_follows_the_content(compiled_disc, quick_problem) -> None:
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler")
    p = quick_problem
    base = compiled_disc[1].key
    assert _key(p.model, p.t_f, p.K, p.substeps) == base  # the recipe is the one compile_functions uses
    # parameters that enter the dynamics or the non-convex constraints change the key ...
    keys = {base}
    for ov in ({"T_min": 1.4}, {"alpha_mdot": 0.02}, {"J_B": [0.2, 0.186, 0.00372]}):
        keys.add(_key(load_model(MODEL_PATH, ov), p.t_f, p.K, p.substeps))
    # ... and so do the horizon and the number of substeps
    keys.add(_key(p.model, p.t_f, p.K, p.substeps + 1))
    keys.add(_key(p.model, p.t_f * 1.1, p.K, p.substeps))
    keys.add(_key(p.model, p.t_f, p.K + 1, p.substeps))
    assert len(keys) == 7
    # The key is a *content* hash: T_max enters only the convex (SOC) constraints, never a
    # discretizer function, so it must not force a rebuild of an identical library.
    assert _key(load_model(MODEL_PATH, {"T_max": 5.0}), p.t_f, p.K, p.substeps) == base


def test_changed_parameter_builds_a_separate_entry(tmp_path: Path, quick_problem) -> None:
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler")
    p = quick_problem
    m2 = load_model(MODEL_PATH, {"T_min": 1.4})
    _, r1 = load_discretizer(m2, p.t_f, p.K, p.substeps, cache=tmp_path)
    assert not r1.hit and r1.cache_dir.parent == tmp_path
    d2, r2 = load_discretizer(m2, p.t_f, p.K, p.substeps, cache=tmp_path)
    assert r2.hit and r2.key == r1.key
    assert sorted(x.name for x in tmp_path.iterdir()) == [r1.cache_dir.name]
    U = random_thrusts(np.random.default_rng(1), p.K)
    X = random_states(np.random.default_rng(2), p.K)
    np.testing.assert_allclose(d2.discretize(X, U).s[:, 0], 1.4 - np.linalg.norm(U, axis=1), atol=1e-14)


class _Killed(Exception):
    pass


@pytest.mark.parametrize("exc", [_Killed("compiler killed"), KeyboardInterrupt()], ids=["error", "interrupt"])
def test_failed_build_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, quick_problem, exc) -> None:
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler")
    root = tmp_path / "cache"
    monkeypatch.setenv("GPS_CASADI_CACHE", str(root))
    seen: list[Path] = []

    def dying_compile(cc, source, library, flags):
        seen.append(source)
        assert source.is_file() and source.parent.name.startswith(".gpsdisc-")
        library.write_bytes(b"half a library")  # a partial output that must not survive
        raise exc

    monkeypatch.setattr(codegen, "_compile", dying_compile)
    p = quick_problem
    with pytest.raises(type(exc)):
        load_discretizer(p.model, p.t_f, p.K, p.substeps)
    assert seen, "the build did not reach the compiler"
    assert root.is_dir()
    assert not list(root.glob("gpsdisc-*")), "a final cache folder exists after a failed build"
    assert not list(root.glob(".gpsdisc-*")), "a temporary build folder was left behind"
    assert list(root.iterdir()) == []


def test_hard_killed_build_is_not_a_cache_entry(tmp_path: Path, quick_problem_path: Path) -> None:
    """SIGKILL during compilation (no cleanup can run): no final folder appears, and the next
    build compiles afresh instead of loading a half-made library."""
    if codegen.find_compiler() is None or not hasattr(signal, "SIGKILL"):
        pytest.skip("no C compiler or no SIGKILL")
    root = tmp_path / "cache"
    script = textwrap.dedent(f"""
        import os, signal
        import gps_casadi.dynamics.codegen as cg
        from gps_casadi.dynamics.discretize import load_discretizer
        from gps_casadi.spec.problem import load_problem
        def die(cc, source, library, flags):
            library.write_bytes(b"half")
            os.kill(os.getpid(), signal.SIGKILL)
        cg._compile = die
        p = load_problem({str(quick_problem_path)!r})
        load_discretizer(p.model, p.t_f, p.K, p.substeps)
    """)
    env = {**os.environ, "GPS_CASADI_CACHE": str(root)}
    proc = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120, check=False
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert not list(root.glob("gpsdisc-*"))
    # (the temporary `.gpsdisc-*` folder of the killed build does remain: nothing removes stale
    # temporaries; it is never loaded, which is what matters here)
    from gps_casadi.spec.problem import load_problem

    p = load_problem(quick_problem_path)
    _, res = load_discretizer(p.model, p.t_f, p.K, p.substeps, cache=root)
    assert not res.hit and res.library.is_file() and res.library.stat().st_size > 1000


# ---------------------------------------------------------------------------------------------
# No compiler: a warning and the VM
# ---------------------------------------------------------------------------------------------


def test_no_compiler_falls_back_to_vm(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, quick_problem, compiled_disc, trajectories
) -> None:
    monkeypatch.setenv("GPS_CASADI_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(codegen, "find_compiler", lambda: None)
    p = quick_problem
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        disc, res = load_discretizer(p.model, p.t_f, p.K, p.substeps)
    assert res.kind == "vm" and disc.kind == "vm"
    assert res.library is None and res.cache_dir is None and res.hit is False
    assert not (tmp_path / "cache").exists()
    X, U = trajectories[3]
    a, b = outputs(disc.discretize(X, U)), outputs(compiled_disc[0].discretize(X, U))
    for n in OUTPUT_NAMES:
        np.testing.assert_allclose(a[n], b[n], rtol=1e-12, atol=1e-14, err_msg=n)
    with pytest.raises(codegen.CompileError, match="no C compiler"):
        codegen.compile_functions(disc.functions, allow_vm=False)


# ---------------------------------------------------------------------------------------------
# Standalone C
# ---------------------------------------------------------------------------------------------


def _run_demo(exe: Path, x: np.ndarray, u: np.ndarray, nx: int, nu: int):
    line = " ".join(repr(float(v)) for v in np.concatenate([x, u])) + "\n"
    proc = subprocess.run([str(exe)], input=line, capture_output=True, text=True, timeout=30, check=False)
    assert proc.returncode == 0, proc.stderr
    vals = np.array([float(t) for t in proc.stdout.split()])
    assert vals.size == nx + nx * nx + nx * nu
    return vals[:nx], vals[nx : nx + nx * nx].reshape(nx, nx), vals[nx + nx * nx :].reshape(nx, nu)


def test_standalone_codegen_builds_and_matches(
    tmp_path: Path, quick_problem_path: Path, quick_problem, compiled_disc, capsys: pytest.CaptureFixture
) -> None:
    cc = shutil.which("cc")
    if cc is None:
        pytest.skip("no cc on PATH")
    out = tmp_path / "c"
    assert cli_main(["codegen", str(quick_problem_path), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "wrote 4 files" in printed and "make -C" in printed
    for name in ("gps_discretizer.c", "gps_discretizer.h", "demo.c", "Makefile"):
        assert (out / name).is_file(), name
    made = tmp_path / "c_make"
    shutil.copytree(out, made)

    # The generated C is one unrolled kernel (~0.7 MB) that takes ~15 s at -O2 but ~1.5 s at -O0.
    # The plain cc command builds the -O2 demo; the Makefile (its rule, the link with -lm) is
    # exercised with CFLAGS=-O0 (a command-line override of its `CFLAGS ?= -O2`) to keep the suite
    # fast. Both run concurrently.
    builds = [
        subprocess.Popen(
            [cc, "-O2", "-o", "demo", "demo.c", "gps_discretizer.c", "-lm"],
            cwd=out,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
    ]
    if shutil.which("make") is not None:
        builds.append(
            subprocess.Popen(
                ["make", "-C", str(made), "CFLAGS=-O0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
            )
        )
    try:
        logs = [b.communicate(timeout=300)[0] for b in builds]
    finally:
        for b in builds:
            if b.poll() is None:
                b.kill()
                b.wait()
    for b, log in zip(builds, logs, strict=False):
        assert b.returncode == 0, f"{b.args}: {log}"
    assert (out / "demo").is_file()
    if len(builds) == 2:
        assert (made / "demo").is_file()

    m, K = quick_problem.model, quick_problem.K
    disc = compiled_disc[0]
    rng = np.random.default_rng(99)
    for _ in range(3):
        X, U = random_trajectory(rng, K)
        d = disc.discretize(X, U)
        for exe in [out / "demo"] + ([made / "demo"] if (made / "demo").is_file() else []):
            xn, A, B = _run_demo(exe, X[0], U[0], m.nx, m.nu)
            np.testing.assert_allclose(xn, d.x_next[0], rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(A, d.A[0], rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(B, d.B[0], rtol=1e-12, atol=1e-14)

    bad = subprocess.run([str(out / "demo")], input="1 2 3\n", capture_output=True, text=True, timeout=30, check=False)
    assert bad.returncode == 2 and "expected 17 numbers" in bad.stderr


# ---------------------------------------------------------------------------------------------
# The build verb
# ---------------------------------------------------------------------------------------------


def test_cli_build_reports_cache_hit(quick_problem_path: Path, quick_problem, capsys: pytest.CaptureFixture) -> None:
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler")
    assert cli_main(["build", str(quick_problem_path)]) == 0
    capsys.readouterr()
    assert cli_main(["build", str(quick_problem_path)]) == 0
    out = capsys.readouterr().out
    p = quick_problem
    assert f"rocket6dof K={p.K} substeps={p.substeps}: cache hit" in out
    assert "cache entry:" in out and "library:" in out


def test_cli_build_json(quick_problem_path: Path, capsys: pytest.CaptureFixture, cache_dir: Path) -> None:
    import json

    if codegen.find_compiler() is None:
        pytest.skip("no C compiler")
    assert cli_main(["--json", "build", str(quick_problem_path)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["kind"] == "compiled" and info["hit"] is True
    assert Path(info["library"]).parent == Path(info["cache_dir"]) and Path(info["cache_dir"]).parent == cache_dir
    assert info["key"][:16] in Path(info["library"]).name
