"""Attitude conventions pinned against scipy.spatial.transform, numeric vs symbolic helpers, and
the state-set CSV reader."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from gps_casadi.errors import InputError
from gps_casadi.spec import expr
from gps_casadi.spec.states import read_states_csv, write_states_csv
from gps_casadi.util import attitude

RNG_SEED = 12345


def _from_quat(q: np.ndarray) -> Rotation:
    """scipy Rotation of a scalar-first quaternion (older scipy has no ``scalar_first``)."""
    q = np.asarray(q, dtype=float)
    try:
        return Rotation.from_quat(q, scalar_first=True)
    except TypeError:
        return Rotation.from_quat(q[..., [1, 2, 3, 0]])


def _as_quat(r: Rotation) -> np.ndarray:
    try:
        return r.as_quat(scalar_first=True)
    except TypeError:
        return r.as_quat()[..., [3, 0, 1, 2]]


def _random_quats(n: int, rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _same_up_to_sign(a: np.ndarray, b: np.ndarray, atol: float = 1e-12) -> None:
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    sign = np.sign(np.sum(a * b, axis=-1, keepdims=True))
    np.testing.assert_allclose(a, sign * b, rtol=0, atol=atol)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(RNG_SEED)


# ---------------------------------------------------------------------------------------------
# Numeric conventions vs scipy
# ---------------------------------------------------------------------------------------------


def test_dcm_matches_scipy(rng) -> None:
    for q in _random_quats(20, rng):
        np.testing.assert_allclose(attitude.dcm(q), _from_quat(q).as_matrix(), rtol=0, atol=1e-14)


def test_dcm_takes_body_to_inertial(rng) -> None:
    # a yaw of +90 deg takes the body x axis to the inertial y axis
    q = attitude.euler_to_quat(0.0, 0.0, np.pi / 2)
    np.testing.assert_allclose(attitude.dcm(q) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    for q in _random_quats(5, rng):
        C = attitude.dcm(q)
        np.testing.assert_allclose(C @ C.T, np.eye(3), atol=1e-14)
        assert np.linalg.det(C) == pytest.approx(1.0, abs=1e-14)


def test_euler_to_quat_matches_scipy(rng) -> None:
    for _ in range(20):
        roll, yaw = rng.uniform(-np.pi, np.pi, size=2)
        pitch = rng.uniform(-np.pi / 2, np.pi / 2)
        q = attitude.euler_to_quat(roll, pitch, yaw)
        ref = _as_quat(Rotation.from_euler("ZYX", [yaw, pitch, roll]))
        _same_up_to_sign(q, ref)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15)


def test_euler_is_Rz_Ry_Rx() -> None:
    roll, pitch, yaw = 0.3, -0.2, 1.1

    def Rx(a):
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    def Ry(a):
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    def Rz(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    C = attitude.dcm(attitude.euler_to_quat(roll, pitch, yaw))
    np.testing.assert_allclose(C, Rz(yaw) @ Ry(pitch) @ Rx(roll), atol=1e-15)


def test_euler_to_quat_broadcasts(rng) -> None:
    ang = rng.uniform(-1, 1, size=(7, 3))
    Q = attitude.euler_to_quat(ang[:, 0], ang[:, 1], ang[:, 2])
    assert Q.shape == (7, 4)
    for a, q in zip(ang, Q, strict=False):
        np.testing.assert_allclose(q, attitude.euler_to_quat(*a), atol=0)


def test_quat_to_euler_round_trip(rng) -> None:
    ang = np.column_stack(
        [
            rng.uniform(-np.pi * 0.99, np.pi * 0.99, 50),
            rng.uniform(-np.pi / 2 * 0.99, np.pi / 2 * 0.99, 50),
            rng.uniform(-np.pi * 0.99, np.pi * 0.99, 50),
        ]
    )
    q = attitude.euler_to_quat(ang[:, 0], ang[:, 1], ang[:, 2])
    np.testing.assert_allclose(attitude.quat_to_euler(q), ang, atol=1e-10)
    # -q is the same attitude; an unnormalized quaternion is normalized first
    np.testing.assert_allclose(attitude.quat_to_euler(-3.0 * q), ang, atol=1e-10)
    # and against scipy's intrinsic ZYX decomposition (yaw, pitch, roll)
    for qi, a in zip(q[:10], ang[:10], strict=False):
        np.testing.assert_allclose(_from_quat(qi).as_euler("ZYX")[::-1], a, atol=1e-10)


def test_quat_multiply_matches_scipy(rng) -> None:
    P, Q = _random_quats(10, rng), _random_quats(10, rng)
    for p, q in zip(P, Q, strict=False):
        ref = _as_quat(_from_quat(p) * _from_quat(q))
        _same_up_to_sign(attitude.quat_multiply(p, q), ref)
        # Hamilton convention: dcm(p ⊗ q) = dcm(p) dcm(q)
        np.testing.assert_allclose(
            attitude.dcm(attitude.quat_multiply(p, q)), attitude.dcm(p) @ attitude.dcm(q), atol=1e-14
        )
    # vectorized over a leading axis
    np.testing.assert_allclose(
        attitude.quat_multiply(P, Q),
        np.array([attitude.quat_multiply(p, q) for p, q in zip(P, Q, strict=False)]),
        atol=0,
    )


# ---------------------------------------------------------------------------------------------
# Symbolic helpers (CasADi) agree with the numeric ones
# ---------------------------------------------------------------------------------------------


def test_symbolic_dcm_matches_numeric(rng) -> None:
    q = ca.SX.sym("q", 4)
    f = ca.Function("dcm", [q], [expr.dcm(q)])
    for qv in _random_quats(10, rng):
        np.testing.assert_allclose(np.array(f(qv)), attitude.dcm(qv), rtol=0, atol=1e-15)


def test_symbolic_omega_is_right_multiplication_by_pure_quaternion(rng) -> None:
    q, w = ca.SX.sym("q", 4), ca.SX.sym("w", 3)
    qdot = ca.Function("qdot", [q, w], [0.5 * ca.mtimes(expr.omega_matrix(w), q)])
    Om = ca.Function("Om", [w], [expr.omega_matrix(w)])
    for qv in _random_quats(10, rng):
        wv = rng.normal(size=3)
        ref = 0.5 * attitude.quat_multiply(qv, np.concatenate([[0.0], wv]))
        np.testing.assert_allclose(np.array(qdot(qv, wv)).ravel(), ref, rtol=0, atol=1e-15)
        omega = np.array(Om(wv))
        np.testing.assert_allclose(omega, -omega.T, atol=0)  # skew-symmetric: |q| is conserved


def test_omega_gives_body_rates(rng) -> None:
    # d/dt dcm(q) = dcm(q) [w×] for q̇ = ½ Ω(w) q: w is the body-frame angular velocity
    q, w = ca.SX.sym("q", 4), ca.SX.sym("w", 3)
    C = expr.dcm(q)
    qdot = 0.5 * ca.mtimes(expr.omega_matrix(w), q)
    Cdot = ca.reshape(ca.jtimes(ca.vec(C), q, qdot), 3, 3)
    f = ca.Function("f", [q, w], [Cdot, ca.mtimes(C, expr.skew(w))])
    for qv in _random_quats(5, rng):
        a, b = f(qv, rng.normal(size=3))
        np.testing.assert_allclose(np.array(a), np.array(b), atol=1e-14)


def test_symbolic_skew_and_cross(rng) -> None:
    a, b = ca.SX.sym("a", 3), ca.SX.sym("b", 3)
    f = ca.Function("f", [a, b], [ca.mtimes(expr.skew(a), b), expr.cross(a, b)])
    av, bv = rng.normal(size=3), rng.normal(size=3)
    s, c = f(av, bv)
    np.testing.assert_allclose(np.array(s).ravel(), np.cross(av, bv), atol=1e-15)
    np.testing.assert_allclose(np.array(c).ravel(), np.cross(av, bv), atol=1e-15)


def test_model_attitude_dynamics_use_the_same_convention(quick_problem, rng) -> None:
    m = quick_problem.model
    f = m.f_function()
    qs, ws = m.quaternion_slice, m.group("w").slice
    x = np.zeros(m.nx)
    x[0] = 2.0
    x[qs] = _random_quats(1, rng)[0]
    x[ws] = rng.normal(scale=0.1, size=3)
    xdot = np.array(f(0.0, x, [0.0, 0.0, 3.0])).ravel()
    np.testing.assert_allclose(
        xdot[qs], 0.5 * attitude.quat_multiply(x[qs], np.concatenate([[0.0], x[ws]])), atol=1e-15
    )
    # thrust along body z rotates to dcm(q) e_z in the inertial frame
    vdot = xdot[m.group("v").slice]
    np.testing.assert_allclose(vdot, attitude.dcm(x[qs]) @ [0.0, 0.0, 3.0] / 2.0 + [0.0, 0.0, -1.0], atol=1e-15)


# ---------------------------------------------------------------------------------------------
# slerp
# ---------------------------------------------------------------------------------------------


def test_slerp_endpoints_norm_and_scipy_midpoint(rng) -> None:
    for _ in range(10):
        q0, q1 = _random_quats(2, rng)
        if q0 @ q1 < 0:
            q1 = -q1  # keep the plain endpoint comparison meaningful
        s = np.linspace(0.0, 1.0, 11)
        Q = attitude.slerp(q0, q1, s)
        assert Q.shape == (11, 4)
        np.testing.assert_allclose(Q[0], q0, atol=1e-14)
        np.testing.assert_allclose(Q[-1], q1, atol=1e-14)
        np.testing.assert_allclose(np.linalg.norm(Q, axis=1), 1.0, atol=1e-14)
        ref = Slerp([0.0, 1.0], _from_quat(np.stack([q0, q1])))([0.5, 0.25])
        _same_up_to_sign(attitude.slerp(q0, q1, np.array([0.5, 0.25])), _as_quat(ref), atol=1e-12)
        # constant angular speed: equal steps in s are equal angles
        ang = [2 * np.arccos(min(1.0, abs(Q[i] @ Q[i + 1]))) for i in range(10)]
        np.testing.assert_allclose(ang, ang[0], atol=1e-10)


def test_slerp_takes_short_arc_and_handles_nearby_quaternions(rng) -> None:
    q0, q1 = _random_quats(2, rng)
    a = attitude.slerp(q0, q1, np.array([0.3, 0.7]))
    b = attitude.slerp(q0, -q1, np.array([0.3, 0.7]))
    np.testing.assert_allclose(a * np.sign(a @ q0)[:, None], b * np.sign(b @ q0)[:, None], atol=1e-14)
    ref = Slerp([0.0, 1.0], _from_quat(np.stack([q0, -q1])))([0.3, 0.7])
    _same_up_to_sign(b, _as_quat(ref), atol=1e-12)
    # identical endpoints (the linear branch) and unnormalized inputs
    out = attitude.slerp(2.0 * q0, q0, np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(out, np.tile(q0, (3, 1)), atol=1e-15)


# ---------------------------------------------------------------------------------------------
# The state-set CSV reader
# ---------------------------------------------------------------------------------------------

NON_Q = ["m", "rx", "ry", "rz", "vx", "vy", "vz", "wx", "wy", "wz"]


def _write(path: Path, header: list[str], rows: list[list]) -> Path:
    lines = [",".join(header)] + [",".join(str(v) for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_csv_with_euler_columns(tmp_path: Path, quick_problem, rng) -> None:
    m = quick_problem.model
    header = NON_Q[:4] + ["yaw_deg", "roll_deg"] + NON_Q[4:] + ["pitch_deg"]  # any order
    rows, want = [], []
    for _ in range(4):
        vals = dict(zip(NON_Q, rng.uniform(-1, 1, len(NON_Q)), strict=False))
        ang = {"roll_deg": rng.uniform(-30, 30), "pitch_deg": rng.uniform(-30, 30), "yaw_deg": rng.uniform(-180, 180)}
        rows.append([repr(float({**vals, **ang}[h])) for h in header])
        x = np.array([vals.get(n, 0.0) for n in m.state_names])
        x[m.quaternion_slice] = attitude.euler_to_quat(*np.deg2rad([ang["roll_deg"], ang["pitch_deg"], ang["yaw_deg"]]))
        want.append(x)
    X = read_states_csv(_write(tmp_path / "s.csv", header, rows), m)
    np.testing.assert_allclose(X, np.array(want), rtol=0, atol=1e-15)
    # the quaternion agrees with scipy's intrinsic ZYX as well
    for r, x in zip(rows, X, strict=False):
        d = dict(zip(header, map(float, r), strict=False))
        ref = _as_quat(Rotation.from_euler("ZYX", [d["yaw_deg"], d["pitch_deg"], d["roll_deg"]], degrees=True))
        _same_up_to_sign(x[m.quaternion_slice], ref)


def test_csv_with_quaternion_columns(tmp_path: Path, quick_problem, rng) -> None:
    m = quick_problem.model
    names = m.state_names
    X0 = rng.uniform(-1, 1, (3, m.nx))
    X0[:, m.quaternion_slice] = _random_quats(3, rng)
    order = list(rng.permutation(m.nx))
    header = [names[i] for i in order]
    path = _write(tmp_path / "q.csv", header, [[repr(float(x[i])) for i in order] for x in X0])
    X = read_states_csv(path, m)
    np.testing.assert_array_equal(X, X0)


def test_csv_write_read_round_trip(tmp_path: Path, quick_problem, rng) -> None:
    m = quick_problem.model
    X0 = rng.uniform(-1, 1, (5, m.nx))
    X0[:, m.quaternion_slice] = attitude.euler_to_quat(*rng.uniform(-0.5, 0.5, (3, 5)))
    for euler in (False, True):
        path = tmp_path / f"rt_{euler}.csv"
        write_states_csv(path, m, X0, euler=euler)
        X = read_states_csv(path, m)
        np.testing.assert_allclose(X, X0, rtol=0, atol=0 if not euler else 1e-14)


def test_csv_blank_lines_are_skipped(tmp_path: Path, quick_problem) -> None:
    m = quick_problem.model
    row = ["2.0"] + ["0"] * 6 + ["1", "0", "0", "0"] + ["0"] * 3
    path = tmp_path / "b.csv"
    path.write_text(",".join(m.state_names) + "\n\n" + ",".join(row) + "\n\n")
    assert read_states_csv(path, m).shape == (1, m.nx)


def test_csv_unknown_column(tmp_path: Path, quick_problem) -> None:
    m = quick_problem.model
    path = _write(tmp_path / "u.csv", m.state_names + ["speed"], [["0"] * (m.nx + 1)])
    with pytest.raises(InputError) as info:
        read_states_csv(path, m)
    msg = str(info.value)
    assert msg.startswith(f"{path}:1: unknown column(s) speed")
    assert "expected the state names m, rx" in msg and "roll_deg, pitch_deg, yaw_deg may replace" in msg


def test_csv_missing_column(tmp_path: Path, quick_problem) -> None:
    m = quick_problem.model
    header = [n for n in m.state_names if n not in ("vy", "wz")]
    path = _write(tmp_path / "m.csv", header, [["0"] * len(header)])
    with pytest.raises(InputError, match=r"m\.csv:1: missing column\(s\) vy, wz$"):
        read_states_csv(path, m)


def test_csv_missing_column_with_euler(tmp_path: Path, quick_problem) -> None:
    m = quick_problem.model
    # no m, and the quaternion replaced by roll only: pitch and yaw are missing too (issue 14:
    # they used to default to 0 while every other column is required)
    header = NON_Q[1:] + ["roll_deg"]
    path = _write(tmp_path / "e.csv", header, [["0"] * len(header)])
    with pytest.raises(InputError, match=r"e\.csv:1: missing column\(s\) m, pitch_deg, yaw_deg$"):
        read_states_csv(path, m)


def test_csv_not_a_number_cites_line(tmp_path: Path, quick_problem) -> None:
    m = quick_problem.model
    good = ["2.0"] + ["0"] * 6 + ["1", "0", "0", "0"] + ["0"] * 3
    bad = list(good)
    bad[5] = "abc"
    path = _write(tmp_path / "n.csv", m.state_names, [good, good, bad, good])
    with pytest.raises(InputError) as info:
        read_states_csv(path, m)
    assert str(info.value) == f"{path}:4: not a number: 'abc'"


@pytest.mark.parametrize(
    "text, line, fragment",
    [
        ("", 1, "empty file"),
        ("HEADER\n1,2\n", 2, "expected 14 values, got 2"),
        ("HEADER\n2,0,0,0,0,0,0,1,0,0,0,0,0,nan\n", 2, "non-finite value"),
        ("HEADER\n2,0,0,0,0,0,0,1,0,0,1,0,0,0\n", 2, "quaternion norm must be 1, got 1.41421"),
        ("HEADER,roll_deg\n2,0,0,0,0,0,0,1,0,0,0,0,0,0,0\n", 1, "either the quaternion columns or roll/pitch/yaw"),
        ("m,m,rx\n", 1, "duplicate column names"),
    ],
)
def test_csv_other_errors(tmp_path: Path, quick_problem, text: str, line: int, fragment: str) -> None:
    m = quick_problem.model
    path = tmp_path / "o.csv"
    path.write_text(text.replace("HEADER", ",".join(m.state_names)))
    with pytest.raises(InputError) as info:
        read_states_csv(path, m)
    assert str(info.value).startswith(f"{path}:{line}: ") and fragment in str(info.value)


def test_csv_no_rows_and_missing_file(tmp_path: Path, quick_problem) -> None:
    m = quick_problem.model
    path = tmp_path / "h.csv"
    path.write_text(",".join(m.state_names) + "\n")
    with pytest.raises(InputError, match="no states after the header"):
        read_states_csv(path, m)
    with pytest.raises(InputError, match="cannot read file"):
        read_states_csv(tmp_path / "absent.csv", m)


def test_csv_quaternion_norm_line_after_blank_lines(tmp_path: Path, quick_problem) -> None:
    m = quick_problem.model
    good = ["2.0"] + ["0"] * 6 + ["1", "0", "0", "0"] + ["0"] * 3
    bad = ["2.0"] + ["0"] * 6 + ["1", "0", "0", "1"] + ["0"] * 3
    path = tmp_path / "qn.csv"
    path.write_text(",".join(m.state_names) + "\n\n" + ",".join(good) + "\n\n" + ",".join(bad) + "\n")
    with pytest.raises(InputError) as info:
        read_states_csv(path, m)
    assert str(info.value).startswith(f"{path}:5: quaternion norm")


def test_problem_csv_set(tmp_path: Path, repo: Path) -> None:
    """A problem can name a CSV set; a bad CSV becomes a SpecError citing the problem line."""
    from gps_casadi.errors import SpecError
    from gps_casadi.spec.problem import load_problem

    text = (repo / "problems" / "rocket.yaml").read_text()  # one file (rocket_quick.yaml extends it)
    text = text.replace("model: ../models/rocket6dof.yaml", f"model: {repo / 'models' / 'rocket6dof.yaml'}")
    text = text.replace("initial_states:\n", "initial_states:\n  from_csv: {csv: states.csv}\n", 1)
    (tmp_path / "p.yaml").write_text(text)
    header = NON_Q + ["roll_deg", "pitch_deg", "yaw_deg"]
    _write(tmp_path / "states.csv", header, [[2, 1, 0, 2, 0, 0, -1, 0, 0, 0, 10, 0, 0]])
    p = load_problem(tmp_path / "p.yaml")
    X = p.sets["from_csv"].states
    assert X.shape == (1, 14)
    np.testing.assert_allclose(X[0, p.model.quaternion_slice], attitude.euler_to_quat(np.deg2rad(10), 0, 0))
    _write(tmp_path / "states.csv", header, [[2, 1, 0, 2, 0, 0, -1, 0, 0, 0, "ten", 0, 0]])
    with pytest.raises(SpecError) as info:
        load_problem(tmp_path / "p.yaml")
    line = next(i + 1 for i, s in enumerate(text.splitlines()) if "from_csv:" in s)
    msg = str(info.value)
    assert f"{tmp_path / 'p.yaml'}:{line}: initial_states.from_csv.csv" in msg
    assert f"{tmp_path / 'states.csv'}:2: not a number: 'ten'" in msg
