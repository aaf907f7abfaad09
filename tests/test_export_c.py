"""``gps-casadi export-c``: the exported C builds strictly and reproduces the Python initializer.

The reference is the CLI's ``rollout RUN_DIR --integrator rk4`` (PolicyInitializer: torch
network, the deployed InputProjection, compiled RK4 map). On the rocket (ball, cone, shell) and
the rover (boxes) the projection is the closed form of ``gps_casadi.learning.projection_forms``,
exact and computed in the C's operations, so the C rollout equals it to 1e-9 in X and U (issue 13).
"""

from __future__ import annotations

import ctypes
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from gps_casadi.cli.main import main
from gps_casadi.export import export_c
from gps_casadi.formats.rundir import load_run_problem, write_run_spec
from gps_casadi.formats.trajectories import load_trajectories
from gps_casadi.learning.deploy import PolicyInitializer, final_times, rollout
from gps_casadi.learning.network import Policy, TimeHead, save_policy
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.subproblem import Subproblem
from gps_casadi.scp.workspace import compile_problem
from gps_casadi.spec.problem import load_problem
from gps_casadi.spec.states import write_states_csv

REPO = Path(__file__).resolve().parents[1]
STRICT = ["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
DP = ctypes.POINTER(ctypes.c_double)

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")


# ---------------------------------------------------------------------------------------------
# fixtures: a short run of the quick problem, its export, compiled
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def run_dir(tiny_run) -> Path:
    """The session's run of tests/data/rocket_tiny.yaml (conftest.py; read only here)."""
    return tiny_run


def _build(out: Path, prefix: str) -> tuple[Path, ctypes.CDLL]:
    """Compile with the exact strict command (once, -fPIC), link the example and a shared library."""
    for src in (f"{prefix}.c", f"{prefix}_casadi.c", "example.c"):
        r = subprocess.run(STRICT + ["-O2", "-fPIC", "-c", src], cwd=out, capture_output=True, text=True, check=False)
        assert r.returncode == 0 and not r.stderr, r.stderr
    objs = [f"{prefix}.o", f"{prefix}_casadi.o"]
    subprocess.run(["cc", "-o", "example", "example.o"] + objs + ["-lm"], cwd=out, check=True)
    subprocess.run(["cc", "-shared", "-o", f"lib{prefix}.so"] + objs + ["-lm"], cwd=out, check=True)
    return out / "example", ctypes.CDLL(str(out / f"lib{prefix}.so"))


@pytest.fixture(scope="module")
def exported(run_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("export_c") / "c"
    assert main(["export-c", str(run_dir), "--out", str(out), "--name", "rkt"]) == 0
    exe, lib = _build(out, "rkt")
    return out, exe, lib


@pytest.fixture(scope="module")
def problem(run_dir):
    return load_run_problem(run_dir)


def _c_rollouts(
    exe: Path, X0: np.ndarray, K: int, nx: int, nu: int = 3
) -> tuple[list[int], np.ndarray, np.ndarray, np.ndarray]:
    """Run the example program on the rows of X0: (status codes, X, U, t_f) (NaN where it failed)."""
    text = "\n".join(" ".join(repr(float(v)) for v in x) for x in X0) + "\n"
    lines = subprocess.run([str(exe)], input=text, capture_output=True, text=True, check=True).stdout.splitlines()
    codes, Xs, Us, T, i = [], [], [], [], 0
    for _ in X0:
        codes.append(int(lines[i].split()[1]))
        i += 1
        if codes[-1] == 0:
            word, t_f = lines[i].split()
            assert word == "t_f"
            T.append(float(t_f))
            rows = np.array([[float(t) for t in lines[i + 1 + k].split()] for k in range(K)])
            i += 1 + K
        else:
            T.append(np.nan)
            rows = np.full((K, nx + nu), np.nan)
        Xs.append(rows[:, :nx])
        Us.append(rows[:, nx:])
    return codes, np.array(Xs), np.array(Us), np.array(T)


def _states(problem, n: int = 20) -> np.ndarray:
    rng = np.random.default_rng(0)
    base = np.concatenate([s.states for s in problem.sets.values()])
    X0 = base[rng.integers(0, len(base), n)].copy()
    X0[:, 1:7] += rng.normal(0.0, 0.1, (n, 6))
    return X0


# ---------------------------------------------------------------------------------------------
# tests
# ---------------------------------------------------------------------------------------------


def test_export_writes_a_documented_strict_c99_package(exported, run_dir, problem):
    out, _exe, _lib = exported
    for f in ("rkt.h", "rkt.c", "rkt_casadi.c", "rkt_casadi.h", "example.c", "Makefile", "CMakeLists.txt"):
        assert (out / f).is_file(), f
    header = (out / "rkt.h").read_text()
    import hashlib

    manifest = json.loads((run_dir / "manifest.json").read_text())
    copies = [run_dir / e["file"] for e in manifest["sources"]]
    assert len(copies) == 2  # the problem and the model
    for path in [run_dir / "policy.pt", *copies]:
        assert hashlib.sha256(path.read_bytes()).hexdigest() in header
    assert "#define rkt_NX 14" in header and "#define rkt_NU 3" in header and f"#define rkt_K {problem.K}" in header
    assert "qw" in header and "[U_M*U_L/U_T^2]" in header and "#define rkt_PROJECTION 1" in header
    assert "#define rkt_FREE_TF 0" in header and "int rkt_initial_guess_tf(" in header
    code = (out / "rkt.c").read_text() + (out / "rkt_casadi.c").read_text()
    assert "malloc" not in code and "free(" not in code
    # the weights are the exact doubles
    policy = Policy.from_file(torch.load(run_dir / "policy.pt", weights_only=True))
    w = policy.net[0].weight.detach().numpy()
    assert format(float(w[0, 0]), ".17g") in code and float(format(float(w[0, 0]), ".17g")) == w[0, 0]
    # the Makefile builds with the same strict flags
    r = subprocess.run(["make", "-s", "example"], cwd=out, capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    if shutil.which("cmake"):
        for cmd in (["cmake", "-S", ".", "-B", "build"], ["cmake", "--build", "build"]):
            r = subprocess.run(cmd, cwd=out, capture_output=True, text=True, check=False)
            assert r.returncode == 0, r.stdout + r.stderr
        assert (out / "build" / "example").is_file()


def test_c_rollout_equals_python_rk4_rollout(exported, run_dir, problem, tmp_path):
    _out, exe, lib = exported
    X0 = _states(problem)
    codes, Xc, Uc, Tc = _c_rollouts(exe, X0, problem.K, problem.model.nx)
    assert codes == [0] * len(X0)
    assert np.all(Tc == problem.t_f)  # a fixed final time: the example prints rkt_T_F
    init = PolicyInitializer.from_run(problem, run_dir)
    assert init.projection.closed_form
    # the CLI's rollout (deployed projection in closed form): 1e-9
    csv = tmp_path / "x0.csv"
    write_states_csv(csv, problem.model, X0)
    assert (
        main(["rollout", str(run_dir), "--states", str(csv), "--integrator", "rk4", "--out", str(tmp_path / "r.npz")])
        == 0
    )
    r = load_trajectories(tmp_path / "r.npz", problem)
    dX, dU = np.abs(Xc - r["X"]).max(), np.abs(Uc - r["U"]).max()
    print(f"C vs rollout --integrator rk4 on {len(X0)} states: max |dX| {dX:.1e}, max |dU| {dU:.1e}")
    assert dX < 1e-9 and dU < 1e-9
    Xp, _Up = rollout(init.policy, problem, init.disc, X0, init.projection)
    np.testing.assert_array_equal(r["X"], Xp)  # the CLI's rk4 is PolicyInitializer's map
    # node by node, along the CLI's own trajectories: the network agrees to 1e-12, and the C
    # projection is Python's to round-off (the same operations), feasible to 1e-12
    u = np.zeros(3)
    v = np.zeros(3)
    worst = 0.0
    for i in range(len(X0)):
        for k in range(problem.K):
            x = np.ascontiguousarray(r["X"][i, k])
            lib.rkt_network(x.ctypes.data_as(DP), v.ctypes.data_as(DP))
            np.testing.assert_allclose(v, init.policy(x[None])[0], rtol=0, atol=1e-12)
            lib.rkt_project_input(k, v.ctypes.data_as(DP), u.ctypes.data_as(DP))
            worst = max(worst, float(np.abs(u - init.projection(k, v[None])[0]).max()))
            assert init.projection.residual(k, u)[0] <= 1e-12
    print(f"C vs Python projection of the C network's outputs: max |du| {worst:.1e}")
    assert worst <= 1e-15


def test_ptr_from_the_c_guess_converges_as_from_the_python_guess(exported, problem, run_dir):
    _out, exe, _lib = exported
    X0 = problem.sets["test"].states[:2]
    _codes, Xc, Uc, _ = _c_rollouts(exe, X0, problem.K, problem.model.nx)
    init = PolicyInitializer.from_run(problem, run_dir)
    Xe, Ue = rollout(init.policy, problem, init.disc, X0, init.projection)  # the CLI's rk4 rollout
    ws = compile_problem(problem)
    disc, sub = ws.disc, ws.sub
    settings = problem.ptr
    rng = np.random.default_rng(2)
    for i, x0 in enumerate(X0):
        a = solve_ptr(problem, disc, sub, x0, Xc[i], Uc[i], settings)
        b = solve_ptr(problem, disc, sub, x0, Xe[i], Ue[i], settings)
        assert a.converged and b.converged and a.iterations == b.iterations
        # PTR's own floor: the final iterate moved by a 1e-12 perturbation of the guess
        Xn = Xe[i] + 1e-12 * rng.standard_normal(Xe[i].shape)
        Xn[0] = x0
        c = solve_ptr(problem, disc, sub, x0, Xn, Ue[i], settings)
        floor = max(np.abs(c.X - b.X).max(), np.abs(c.U - b.U).max(), 1e-9)
        print(
            f"state {i}: {a.iterations} iterations; C vs Python guess {np.abs(a.X - b.X).max():.1e} (X), "
            f"{np.abs(a.U - b.U).max():.1e} (U); 1e-12 perturbation {floor:.1e}"
        )
        assert np.abs(a.X - b.X).max() <= 10 * floor and np.abs(a.U - b.U).max() <= 10 * floor


def test_general_projection_path_equals_the_closed_form_on_the_rocket(exported, run_dir, tmp_path, problem):
    """The C interior-point QP (+ polish) and the closed form: the same projection to ~1e-12."""
    _out, _exe, closed = exported
    res = export_c(run_dir, tmp_path / "gen", "gen", force_general=True)
    assert res.projection.mode == 2
    _gexe, general = _build(tmp_path / "gen", "gen")
    tau = float(np.tan(problem.model.params["delta_max"]))
    rng = np.random.default_rng(5)
    u1, u2, worst, n = np.zeros(3), np.zeros(3), 0.0, 0
    for _ in range(1000):
        v = rng.normal(0.0, 3.0, 3) + [0.0, 0.0, 2.0]
        if tau * np.hypot(v[0], v[1]) <= -v[2]:
            continue  # the polar cone, where the two paths differ by design (docs/export-c.md)
        closed.rkt_project_input(0, v.ctypes.data_as(DP), u1.ctypes.data_as(DP))
        general.gen_project_input(0, v.ctypes.data_as(DP), u2.ctypes.data_as(DP))
        worst = max(worst, float(np.abs(u1 - u2).max()))
        n += 1
    assert n > 800 and worst < 1e-10, worst


def test_non_finite_x0_is_an_error_code(exported, problem):
    _out, exe, lib = exported
    X = np.zeros((problem.K, problem.model.nx))
    U = np.zeros((problem.K, problem.model.nu))
    x0 = problem.sets["test"].states[0].copy()
    assert lib.rkt_initial_guess(x0.ctypes.data_as(DP), X.ctypes.data_as(DP), U.ctypes.data_as(DP)) == 0
    for bad in (np.nan, np.inf, -np.inf):
        x = x0.copy()
        x[3] = bad
        assert lib.rkt_initial_guess(x.ctypes.data_as(DP), X.ctypes.data_as(DP), U.ctypes.data_as(DP)) == 1
    codes, _, _, _ = _c_rollouts(
        exe, np.array([x0, np.where(np.arange(len(x0)) == 2, np.nan, x0)]), problem.K, problem.model.nx
    )
    assert codes == [0, 1]


def test_policy_of_other_dimensions_is_refused(run_dir, tmp_path, capsys):
    bad = tmp_path / "bad"
    shutil.copytree(run_dir, bad, ignore=shutil.ignore_patterns("checkpoints"))
    save_policy(Policy(13, 3, [4]), bad / "policy.pt")
    assert main(["export-c", str(bad), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "13 states" in err and "nx = 14" in err
    assert not (tmp_path / "c").exists()


def test_exports_of_one_run_from_two_directories_are_byte_identical(run_dir, tmp_path, monkeypatch):
    """The run copied to two places of other names and depths, each exported from its own
    working directory into its own output folder: every file written is the same bytes, and none
    names a directory of this machine."""
    runs = [tmp_path / "a" / "run", tmp_path / "b" / "deeper" / "copy_of_run"]
    outputs = []
    for i, run in enumerate(runs):
        shutil.copytree(run_dir, run, ignore=shutil.ignore_patterns("checkpoints"))
        monkeypatch.chdir(run.parent)
        out = tmp_path / f"out{i}" / "c"
        assert main(["export-c", str(run), "--out", str(out), "--name", "rkt"]) == 0
        outputs.append({f.name: f.read_bytes() for f in sorted(out.iterdir())})
    assert set(outputs[0]) == {
        "rkt.h",
        "rkt.c",
        "rkt_casadi.c",
        "rkt_casadi.h",
        "example.c",
        "Makefile",
        "CMakeLists.txt",
    }
    assert outputs[0] == outputs[1], [n for n in outputs[0] if outputs[0][n] != outputs[1].get(n)]
    places = [str(p).encode() for p in (tmp_path, REPO, run_dir, Path.home()) if len(p.parts) > 2]
    for name, data in outputs[0].items():
        assert not [p for p in places if p in data], f"{name} names a directory of this machine"


# ---------------------------------------------------------------------------------------------
# other vehicles: a Python-module model, general linear/SOC rows, no input constraint
# ---------------------------------------------------------------------------------------------

MODULE = """
import casadi as ca

def dynamics(t, x, u, p):
    return {"p": x["v"], "v": u["a"] - p["drag"] * x["v"]}

def constraints(symbols):
    a = symbols["a"]
    return {CONSTRAINTS}
"""
ROCKETLIKE = """{
        "accel_max": {"kind": "soc", "norm": a, "bound": symbols["a_max"]},
        "accel_min": {"kind": "nonconvex", "expr": symbols["a_min"] - ca.norm_2(a)},
    }"""
GENERAL = """{
        "box_x": {"kind": "linear", "expr": a[0] - 1.2},
        "diag": {"kind": "linear", "expr": -a[0] - a[1] - 1.5},
        "offset_ball": {"kind": "soc", "norm": a - ca.DM([0.3, -0.2]), "bound": 1.6},
        "accel_min": {"kind": "nonconvex", "expr": symbols["a_min"] - ca.norm_2(a)},
    }"""
MODEL = """
name: pointmass
parameters:
  drag: {value: 0.1, unit: 1/s}
  a_max: {value: 2.0, unit: m/s^2}
  a_min: {value: 0.2, unit: m/s^2}
states:
  p: {size: 2, names: [px, py], unit: m}
  v: {size: 2, names: [vx, vy], unit: m/s}
inputs:
  a: {size: 2, names: [ax, ay], unit: m/s^2}
python: pointmass.py
"""
PROBLEM = """
model: pointmass.yaml
horizon: {t_f: 4.0, K: 21, substeps: 3}
boundary:
  final: {px: 0.0, py: 0.0, vx: 0.0, vy: 0.0}
cost:
  running: "0.1 * (vx + vy)"
ptr:
  guess_input: "[0.5, 0.5]"
gps:
  network: {hidden: [16, 16], activation: tanh, project_inputs: true}
initial_states:
  train:
    base: {px: 0.0, py: 0.0, vx: 0.0, vy: 0.0}
    grid: {px: [1.0, 2.0], py: [-1.0]}
"""


def _pointmass_run(tmp_path: Path, constraints: str) -> Path:
    """A run directory of the point mass (Python-module model) with an untrained, scaled policy."""
    (tmp_path / "pointmass.py").write_text(MODULE.replace("{CONSTRAINTS}", constraints))
    (tmp_path / "pointmass.yaml").write_text(MODEL)
    (tmp_path / "problem.yaml").write_text(PROBLEM)
    run = tmp_path / "run"
    run.mkdir()
    write_run_spec(run, load_problem(tmp_path / "problem.yaml"))
    torch.manual_seed(0)
    pol = Policy(4, 2, [16, 16], "tanh")
    rng = np.random.default_rng(0)
    pol.set_normalization(rng.normal(0, 1, (50, 4)), rng.normal(0, 1.5, (50, 2)))
    save_policy(pol, run / "policy.pt")
    return run


@pytest.mark.parametrize("constraints, mode", [(ROCKETLIKE, 1), (GENERAL, 2), ("{}", 0)])
def test_python_module_models_export_and_match(tmp_path, constraints, mode):
    run = _pointmass_run(tmp_path, constraints)
    out = tmp_path / "c"
    res = export_c(run, out, "pm", trust_code=True)  # our own test module
    assert res.projection.mode == mode
    assert "python module" in (out / "pm.h").read_text()
    exe, lib = _build(out, "pm")
    p = load_problem(tmp_path / "problem.yaml")
    init = PolicyInitializer.from_run(p, run)
    rng = np.random.default_rng(1)
    X0 = rng.normal(0, 1.5, (20, 4))
    codes, Xc, Uc, _ = _c_rollouts(exe, X0, p.K, 4, 2)
    assert codes == [0] * 20
    Xp, Up = rollout(init.policy, p, init.disc, X0, init.projection)
    # mode 1: the same closed form in the same operations; mode 2: both interior-point answers
    # (C, Clarabel) polished on the KKT system of their active rows, so both are round-off accurate
    tol = {0: 1e-12, 1: 1e-12, 2: 1e-9}[mode]
    print(f"mode {mode}: max |dX| {np.abs(Xc - Xp).max():.1e}, max |dU| {np.abs(Uc - Up).max():.1e}")
    assert np.abs(Xc - Xp).max() < tol and np.abs(Uc - Up).max() < tol
    if mode == 2:
        # the C interior-point QP against Clarabel, both polished, on raw outputs, node by node
        proj = init.projection
        V = rng.normal(0, 2.5, (300, 2))
        u = np.zeros(2)
        worst = 0.0
        for v in V:
            v = np.ascontiguousarray(v)
            lib.pm_project_input(3, v.ctypes.data_as(DP), u.ctypes.data_as(DP))
            up = proj(3, v[None])[0]
            worst = max(worst, float(np.abs(u - up).max()))
            assert proj.residual(3, u)[0] <= 1e-12
            assert proj.residual(3, up)[0] <= 1e-12
        print(f"C interior-point QP vs Clarabel (both polished) on 300 raw outputs: max |du| {worst:.1e}")
        assert worst < 1e-9


def test_stateless_check_rejects_mutable_globals_and_heap_calls():
    from gps_casadi.errors import CompileError
    from gps_casadi.export.c_initializer import check_stateless

    for bad in ("static int counter = 0;", "int calls;", "static double w[3];", "  x = malloc(8);"):
        with pytest.raises(CompileError):
            check_stateless(bad, "t.c")
    check_stateless(
        "static const casadi_int casadi_s0[3] = {1, 2, 3};\n"
        "casadi_real casadi_sq(casadi_real x) { return x*x;}\n  int i;\n",
        "t.c",
    )


# ---------------------------------------------------------------------------------------------
# a free final time: the rover (time dilation, the policy's time head)
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def rover_run(tmp_path_factory) -> Path:
    """tests/data/rover_tiny.yaml (the quick rover, t_f ∈ [2, 30] free; 2 GPS iterations): ~10 s."""
    d = tmp_path_factory.mktemp("rover_run")
    tiny = REPO / "tests" / "data" / "rover_tiny.yaml"
    assert main(["--quiet", "run", str(tiny), "--out", str(d / "run"), "--workers", "1"]) == 0
    return d / "run"


@pytest.fixture(scope="module")
def rover_exported(rover_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("rover_c") / "c"
    assert main(["export-c", str(rover_run), "--out", str(out), "--name", "rov"]) == 0
    exe, lib = _build(out, "rov")
    lib.rov_final_time.restype = ctypes.c_double
    lib.rov_final_time.argtypes = [DP]
    return out, exe, lib


def _rover_states(problem, n: int = 20) -> np.ndarray:
    rng = np.random.default_rng(3)
    base = np.concatenate([s.states for s in problem.sets.values()])
    X0 = base[rng.integers(0, len(base), n)].copy()
    X0[:, 1:] += rng.normal(0.0, 0.3, (n, 3))  # py, theta, v
    return X0


def test_free_final_time_export_documents_the_time_head(rover_exported, rover_run):
    out, _exe, _lib = rover_exported
    header = (out / "rov.h").read_text()
    assert "#define rov_FREE_TF 1" in header and "#define rov_T_F_MIN 2.0" in header
    assert "#define rov_T_F_MAX 30.0" in header and "#define rov_DTAU 0.050000000000000003" in header
    assert "double rov_final_time(" in header and "int rov_initial_guess_tf(" in header
    assert "int rov_x_next(double tau0, double t_f," in header and "double S[rov_NX]" in header
    assert "rov_DT " not in header and "rov_T_F " not in header  # no fixed-horizon constants
    # the acceleration and turn-rate bounds are boxes: the closed form, a clip
    assert "#define rov_PROJECTION 1" in header
    assert "closed form over [acc_bound, turn_bound]: u clipped to the node's box" in header
    # the time head's data are the exact doubles
    head = Policy.from_file(torch.load(rover_run / "policy.pt", weights_only=True)).time_head
    code = (out / "rov.c").read_text()
    for v in np.concatenate([head.mean, head.std, head.coef]):
        assert format(float(v), ".17g") in code or float(v) == int(v)
    r = subprocess.run(["make", "-s", "example"], cwd=out, capture_output=True, text=True, check=False)
    assert r.returncode == 0 and not r.stderr, r.stderr


def test_free_final_time_c_rollout_equals_python_rk4_rollout(rover_exported, rover_run, tmp_path):
    _out, exe, lib = rover_exported
    problem = load_run_problem(rover_run)
    X0 = _rover_states(problem)
    codes, Xc, Uc, Tc = _c_rollouts(exe, X0, problem.K, problem.model.nx, problem.model.nu)
    assert codes == [0] * len(X0)
    csv = tmp_path / "x0.csv"
    write_states_csv(csv, problem.model, X0)
    out = tmp_path / "r.npz"
    assert main(["rollout", str(rover_run), "--states", str(csv), "--integrator", "rk4", "--out", str(out)]) == 0
    r = load_trajectories(out, problem)
    dX, dU, dT = np.abs(Xc - r["X"]).max(), np.abs(Uc - r["U"]).max(), np.abs(Tc - r["t_f"]).max()
    print(
        f"rover, C vs rollout --integrator rk4 on {len(X0)} states: max |dX| {dX:.1e}, |dU| {dU:.1e}, |dt_f| {dT:.1e}"
    )
    assert dX < 1e-9 and dU < 1e-9 and dT < 1e-9
    # the time head alone, also where the clip binds: the state column the head leans on most,
    # pushed far out on both sides (the trained head is nearly flat, so "far" is many σ)
    init = PolicyInitializer.from_run(problem, rover_run)
    free = problem.free_t_f
    head = init.policy.time_head
    j = int(np.argmax(np.abs(head.coef[1:])))
    assert head.coef[1 + j] != 0.0
    far = X0[:4].copy()
    far[:, j] = head.mean[j] + head.std[j] * np.array([-1e9, -1e5, 1e5, 1e9])
    probe = np.vstack([X0, far])
    want = final_times(init.policy, problem, probe)
    got = np.array([lib.rov_final_time(np.ascontiguousarray(x).ctypes.data_as(DP)) for x in probe])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert {free.min, free.max} <= set(got.tolist())  # both bounds were reached


def test_rover_box_projection_is_bitwise_python_and_equals_the_general_c_path(rover_exported, rover_run, tmp_path):
    """The clip in C is project_closed_form's, bit for bit, at every node, in and out of the box;
    the general C path (interior-point QP and polish, --general-projection) finds the same points."""
    _out, _exe, lib = rover_exported
    problem = load_run_problem(rover_run)
    proj = PolicyInitializer.from_run(problem, rover_run).projection
    assert proj.closed_form
    res = export_c(rover_run, tmp_path / "gen", "gen", force_general=True)
    assert res.projection.mode == 2
    _gexe, general = _build(tmp_path / "gen", "gen")
    V = np.random.default_rng(4).normal(0.0, 1.5, (600, 2))
    u, ug, worst, n_out = np.zeros(2), np.zeros(2), 0.0, 0
    for i, v in enumerate(V):
        v = np.ascontiguousarray(v)
        k = i % problem.K
        lib.rov_project_input(k, v.ctypes.data_as(DP), u.ctypes.data_as(DP))
        np.testing.assert_array_equal(u.view(np.uint64), proj(k, v[None])[0].view(np.uint64))
        general.gen_project_input(k, v.ctypes.data_as(DP), ug.ctypes.data_as(DP))
        worst = max(worst, float(np.abs(u - ug).max()))
        n_out += bool(proj.residual(k, v[None])[0] > 1e-9)
    print(f"rover: {n_out} of {len(V)} raw outputs outside the box; |clip - general C path| max {worst:.1e}")
    assert n_out > 300 and len(V) - n_out > 100 and worst < 1e-12


def test_free_final_time_discretizer_entry_points_match_python(rover_exported, rover_run):
    """rov_x_next and rov_discretize (x_next, A, B and S = ∂F/∂t_f) against the compiled free-t_f
    discretizer that PTR linearizes with, along a C rollout."""
    _out, _exe, lib = rover_exported
    problem = load_run_problem(rover_run)
    nx, nu, K = problem.model.nx, problem.model.nu, problem.K
    init = PolicyInitializer.from_run(problem, rover_run)
    x0 = _rover_states(problem, 1)[0]
    X, U, t_f = np.zeros((K, nx)), np.zeros((K, nu)), ctypes.c_double(0.0)
    assert (
        lib.rov_initial_guess_tf(x0.ctypes.data_as(DP), X.ctypes.data_as(DP), U.ctypes.data_as(DP), ctypes.byref(t_f))
        == 0
    )
    d = init.disc.discretize(X, U, t_f.value)
    xn, A, B, S = np.zeros(nx), np.zeros((nx, nx)), np.zeros((nx, nu)), np.zeros(nx)
    for k in range(K - 1):
        x, u = np.ascontiguousarray(X[k]), np.ascontiguousarray(U[k])
        tau = ctypes.c_double(k / (K - 1))
        assert lib.rov_x_next(tau, t_f, x.ctypes.data_as(DP), u.ctypes.data_as(DP), xn.ctypes.data_as(DP)) == 0
        np.testing.assert_array_equal(xn, X[k + 1])  # the rollout's own step
        np.testing.assert_allclose(xn, init.disc.step(k, x, u, t_f.value), rtol=0, atol=1e-14)
        ptrs = [a.ctypes.data_as(DP) for a in (x, u, xn, A, B, S)]
        assert lib.rov_discretize(tau, t_f, *ptrs) == 0
        for c, py in ((xn, d.x_next[k]), (A, d.A[k]), (B, d.B[k]), (S, d.S[k])):
            np.testing.assert_allclose(c, py, rtol=0, atol=1e-13)
    assert np.abs(d.S).max() > 0.01  # S is not trivially zero


def test_ptr_from_the_c_free_time_guess_converges_as_from_the_python_guess(rover_exported, rover_run):
    _out, exe, _lib = rover_exported
    problem = load_run_problem(rover_run)
    X0 = problem.sets["test"].states[:2]
    _codes, Xc, Uc, Tc = _c_rollouts(exe, X0, problem.K, problem.model.nx, problem.model.nu)
    init = PolicyInitializer.from_run(problem, rover_run)
    Xe, Ue = rollout(init.policy, problem, init.disc, X0, init.projection)  # the CLI's rk4 rollout
    sub = Subproblem(problem, init.disc.sym)
    settings = problem.ptr
    rng = np.random.default_rng(2)
    for i, x0 in enumerate(X0):
        te = init.guess_t_f(x0)
        a = solve_ptr(problem, init.disc, sub, x0, Xc[i], Uc[i], settings, t_f=Tc[i])
        b = solve_ptr(problem, init.disc, sub, x0, Xe[i], Ue[i], settings, t_f=te)
        assert a.converged and b.converged and a.iterations == b.iterations
        Xn = Xe[i] + 1e-12 * rng.standard_normal(Xe[i].shape)
        Xn[0] = x0
        c = solve_ptr(problem, init.disc, sub, x0, Xn, Ue[i], settings, t_f=te + 1e-12)
        floor = max(np.abs(c.X - b.X).max(), np.abs(c.U - b.U).max(), abs(c.t_f - b.t_f), 1e-9)
        dX, dU, dT = np.abs(a.X - b.X).max(), np.abs(a.U - b.U).max(), abs(a.t_f - b.t_f)
        print(
            f"rover state {i}: {a.iterations} iterations, t_f {a.t_f:.6f}; C vs Python guess {dX:.1e} (X), "
            f"{dU:.1e} (U), {dT:.1e} (t_f); 1e-12 perturbation {floor:.1e}"
        )
        assert max(dX, dU, dT) <= 10 * floor


def test_free_final_time_non_finite_x0_is_an_error_code(rover_exported, rover_run):
    _out, _exe, lib = rover_exported
    problem = load_run_problem(rover_run)
    K, nx, nu = problem.K, problem.model.nx, problem.model.nu
    X, U, t_f = np.zeros((K, nx)), np.zeros((K, nu)), ctypes.c_double(-1.0)
    x = problem.sets["test"].states[0].copy()
    x[2] = np.nan
    assert (
        lib.rov_initial_guess_tf(x.ctypes.data_as(DP), X.ctypes.data_as(DP), U.ctypes.data_as(DP), ctypes.byref(t_f))
        == 1
    )
    assert t_f.value == -1.0  # untouched on a non-finite x0
    assert lib.rov_initial_guess(x.ctypes.data_as(DP), X.ctypes.data_as(DP), U.ctypes.data_as(DP)) == 1
    assert np.isnan(lib.rov_final_time(x.ctypes.data_as(DP)))


@pytest.mark.parametrize(
    "head, words",
    [
        (None, "has no time head"),
        (TimeHead(np.zeros(3), np.ones(3), np.zeros(4)), "the problem's nx = 4 needs (4,), (4,), (5,)"),
    ],
)
def test_free_final_time_without_a_fitting_time_head_is_refused(rover_run, tmp_path, capsys, head, words):
    bad = tmp_path / "bad"
    shutil.copytree(rover_run, bad, ignore=shutil.ignore_patterns("checkpoints", "evaluation"))
    policy = Policy.from_file(torch.load(rover_run / "policy.pt", weights_only=True))
    policy.time_head = head
    save_policy(policy, bad / "policy.pt")
    assert main(["export-c", str(bad), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err, err
    assert not (tmp_path / "c").exists()
