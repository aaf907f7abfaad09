"""Every command returns, and reads only what it can bound: absurd but finite states, a NaN
weight, a scheduler that accepts and never answers, a FIFO or /dev/zero in a run directory, an
.npz member far larger than the file, inputs beyond the size limits, SIGINT.

Each case asserts the exit code, the one-line message, a wall-clock bound, and that nothing in the
folder changed (hashed before and after). docs/reliability.md lists the guarantees.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from gps_casadi.cli.main import main
from gps_casadi.errors import InputError

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "problems" / "rocket_quick.yaml"
ROCKET = REPO / "problems" / "rocket.yaml"  # one file (no extends:): the tests that copy a problem's text


def tree_state(root: Path) -> dict[str, str]:
    """Every entry below ``root`` without following links: a regular file by its sha256, a link by
    its target, anything else by its kind (a FIFO is never opened)."""
    out: dict[str, str] = {}
    for folder, dirs, files in os.walk(root):
        for name in dirs + files:
            p = Path(folder, name)
            st = os.lstat(p)
            rel = str(p.relative_to(root))
            if stat.S_ISLNK(st.st_mode):
                out[rel] = "link:" + os.readlink(p)
            elif stat.S_ISREG(st.st_mode):
                out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
            else:
                out[rel] = "dir" if stat.S_ISDIR(st.st_mode) else "special"
    return out


def one_error_line(text: str) -> str:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), text
    return lines[0]


def refused(argv: list[str], folder: Path, capsys, seconds: float, code: int = 2) -> str:
    """Run ``gps-casadi argv`` in this process: exit ``code`` within ``seconds``, one error line,
    ``folder`` unchanged. Returns the line."""
    before = tree_state(folder)
    t0 = time.perf_counter()
    assert main(["--quiet", *argv]) == code, argv
    took = time.perf_counter() - t0
    line = one_error_line(capsys.readouterr().err)
    assert took < seconds, f"{took:.1f} s: {argv}"
    assert tree_state(folder) == before, argv
    return line


@pytest.fixture(scope="module")
def fake_run(tmp_path_factory):
    """A run directory of the quick problem with an untrained policy (8-8 hidden, thrust-sized
    output mean): everything `rollout` and `evaluate` read, in a second, without training."""
    import torch

    from gps_casadi.formats.rundir import write_run_spec
    from gps_casadi.learning.network import Policy, save_policy
    from gps_casadi.spec.problem import load_problem

    run = tmp_path_factory.mktemp("bounded") / "run"
    problem = load_problem(QUICK)
    write_run_spec(run, problem)
    torch.manual_seed(0)
    pol = Policy(problem.model.nx, problem.model.nu, [8, 8])
    pol.u_mean.copy_(torch.tensor([0.0, 0.0, 3.0]))
    save_policy(pol, run / "policy.pt")
    return run, problem


def _states_csv(path: Path, problem, X: np.ndarray) -> Path:
    from gps_casadi.spec.states import write_states_csv

    write_states_csv(path, problem.model, X)
    return path


def _copy_run(run: Path, dest: Path) -> Path:
    import shutil

    shutil.copytree(run, dest, symlinks=True)
    return dest


# -- hangs ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name, value, column", [("vx", 1e200, 5), ("rx", 1e308, 2)])
@pytest.mark.parametrize("verb", ["rollout", "evaluate"])
def test_an_absurd_finite_state_is_refused_with_file_row_and_column(
    fake_run, tmp_path, capsys, verb, name, value, column
):
    """Before: `rollout` with vx = 1e200 never returned (DOP853's step shrank without end)."""
    run, problem = fake_run
    X = problem.sets["test"].states[:2].copy()
    X[1, problem.model.state_index(name)] = value
    csv = _states_csv(tmp_path / "s.csv", problem, X)
    argv = [verb, str(run), "--states", str(csv)] + (
        ["--out", str(tmp_path / "r.npz")] if verb == "rollout" else ["--tables", "2", "--out", str(tmp_path / "ev")]
    )
    line = refused(argv, tmp_path, capsys, 30)
    assert f"s.csv:3: column {column} ({name}): {value:g} is outside the model's envelope [-1e+06, 1e+06]" in line


def test_an_envelope_declared_by_the_model_bounds_its_states(tmp_path, quick_problem):
    from gps_casadi.spec.problem import load_problem
    from gps_casadi.spec.states import read_states_csv

    model = (REPO / "models" / "rocket6dof.yaml").read_text()
    (tmp_path / "m.yaml").write_text(model + "\nenvelope:\n  m: [0.0, 10.0]\n  v: [-50, 50]\n")
    (tmp_path / "p.yaml").write_text(ROCKET.read_text().replace("../models/rocket6dof.yaml", "m.yaml"))
    p = load_problem(tmp_path / "p.yaml")
    env = p.model.state_envelope()
    assert env[0].tolist() == [0.0, 10.0] and env[4:7].tolist() == [[-50, 50]] * 3 and env[1, 1] == 1e6
    X = quick_problem.sets["test"].states[:1].copy()
    X[0, 5] = 60.0
    with pytest.raises(InputError, match=r"s\.csv:2: column 6 \(vy\): 60 is outside the model's envelope \[-50, 50\]"):
        read_states_csv(_states_csv(tmp_path / "s.csv", p, X), p.model)
    (tmp_path / "m.yaml").write_text(model + "\nenvelope:\n  v: [5, 1]\n  speed: [0, 1]\n")
    from gps_casadi.errors import SpecError

    with pytest.raises(SpecError) as info:
        load_problem(tmp_path / "p.yaml")
    assert "envelope.v: must be [lo, hi], two finite numbers with lo < hi, got [5, 1]" in str(info.value)
    assert "envelope.speed: unknown key 'speed'" in str(info.value)


def test_every_integration_is_bounded_in_steps_and_time(quick_problem):
    """The check behind the envelope: DOP853 from an absurd state, with a NaN or a huge input,
    ends in an IntegrationError at once; within the bounds it returns solve_ivp's bits."""
    from scipy.integrate import solve_ivp

    from gps_casadi.dynamics.verify import IntegrationError, ivp_rhs, ivp_step

    p = quick_problem
    x, u = p.sets["test"].states[0], np.array([0.1, 0.2, 3.0])
    t = p.times
    ref = solve_ivp(ivp_rhs(p, u), (t[3], t[4]), x, method="DOP853", rtol=1e-10, atol=1e-10).y[:, -1]
    np.testing.assert_array_equal(ivp_step(p, 3, x, u), ref)
    absurd = x.copy()
    absurd[4] = 1e200
    with np.errstate(all="ignore"):
        for state, inp in ((absurd, u), (absurd, u * 1e200), (x, u * np.nan), (x, u * 1e300)):
            t0 = time.perf_counter()
            with pytest.raises(IntegrationError, match="solve_ivp over interval 0"):
                ivp_step(p, 0, state, inp)
            assert time.perf_counter() - t0 < 1.0


def test_the_step_budget_stops_a_runaway_interval():
    """A stiff right-hand side (dx/dt = -1e9 x at rtol 1e-10) needs millions of steps: the budget
    stops it, with the number of steps in the message."""
    from gps_casadi.dynamics.verify import IntegrationError, bounded_dop853

    t0 = time.perf_counter()
    with pytest.raises(IntegrationError, match=r"reached only t = .* of 1 within 50 steps and 5 s"):
        bounded_dop853(lambda t, x: -1e9 * x, 0.0, 1.0, np.ones(2), 1e-10, 1e-10, "a test", max_steps=50)
    with pytest.raises(IntegrationError, match=r"within 2000 steps and 0.2 s"):
        bounded_dop853(lambda t, x: -1e9 * x, 0.0, 1.0, np.ones(2), 1e-10, 1e-10, "a test", max_seconds=0.2)
    assert time.perf_counter() - t0 < 3.0


def test_a_nan_weight_is_refused_when_the_policy_loads(fake_run, tmp_path, capsys):
    """Before: one NaN weight made `rollout` run 15 minutes."""
    import torch

    from gps_casadi.formats.rundir import record_policy, sha256_file

    run = _copy_run(fake_run[0], tmp_path / "run")
    data = torch.load(run / "policy.pt", weights_only=True)
    data["state_dict"]["net.2.weight"][3, 1] = float("nan")
    torch.save(data, run / "policy.pt")
    record_policy(run / "policy.pt", sha256_file(run / "policy.pt"))  # as if the run wrote it so
    csv = _states_csv(tmp_path / "s.csv", fake_run[1], fake_run[1].sets["test"].states[:1])
    line = refused(["rollout", str(run), "--states", str(csv), "--out", str(tmp_path / "r.npz")], tmp_path, capsys, 30)
    assert "policy.pt: non-finite values in net.2.weight; a policy holds finite weights" in line


def test_a_spec_copy_that_is_a_fifo_or_dev_zero_is_refused_at_once(fake_run, tmp_path, capsys):
    """Before: a FIFO in spec/ blocked `rollout` forever, a manifest entry at /dev/zero read until
    memory ran out."""
    csv = _states_csv(tmp_path / "s.csv", fake_run[1], fake_run[1].sets["test"].states[:1])
    for variant in ("fifo", "link-to-fifo"):
        fifo_run = _copy_run(fake_run[0], tmp_path / variant)
        copy = fifo_run / "spec" / "01_rocket6dof.yaml"
        copy.unlink()
        if variant == "fifo":
            os.mkfifo(copy)
        else:
            os.mkfifo(tmp_path / "a-fifo")
            copy.symlink_to(tmp_path / "a-fifo")
        argv = ["rollout", str(fifo_run), "--states", str(csv), "--out", str(tmp_path / "r.npz")]
        line = refused(argv, tmp_path, capsys, 10)
        # (a run directory may refuse links of its own accord: either way, at once and named)
        assert "01_rocket6dof.yaml" in line and ("is a FIFO, not a regular file" in line or "link" in line), line
    zero_run = _copy_run(fake_run[0], tmp_path / "zero")
    manifest = json.loads((zero_run / "manifest.json").read_text())
    manifest["sources"][1]["file"] = "/dev/zero"
    (zero_run / "manifest.json").write_text(json.dumps(manifest))
    line = refused(
        ["rollout", str(zero_run), "--states", str(csv), "--out", str(tmp_path / "r.npz")], tmp_path, capsys, 10
    )
    assert "/dev/zero: cannot read file: is a character device, not a regular file" in line


class SilentServer:
    """A TCP server on 127.0.0.1 that accepts every connection and never sends a byte."""

    def __init__(self) -> None:
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(16)
        self.conns: list[socket.socket] = []
        self.port = self.sock.getsockname()[1]
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self.conns.append(conn)

    def close(self) -> None:
        for c in self.conns:
            c.close()
        self.sock.close()


@pytest.mark.parametrize("verb", ["solve", "run"])
def test_a_scheduler_that_accepts_and_never_answers_fails_in_bounded_time(tmp_path, capsys, monkeypatch, verb):
    """Before: `solve` and `run` hung (Dask's timeout covers opening the connection only)."""
    pytest.importorskip("distributed")
    from gps_casadi.util import parallel

    monkeypatch.setattr(parallel, "HANDSHAKE_TIMEOUT_S", 2.0)  # 10 s in use; the bound, not its size
    server = SilentServer()
    try:
        out = tmp_path / ("x.npz" if verb == "solve" else "run")
        argv = [verb, str(QUICK), "--scheduler", f"tcp://127.0.0.1:{server.port}", "--out", str(out)]
        line = refused(argv + (["--limit", "2"] if verb == "solve" else []), tmp_path, capsys, 15)
    finally:
        server.close()
    assert "did not answer as a Dask scheduler within 2 s" in line and f":{server.port}" in line


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def _interrupt(argv: list[str], ready, timeout: float = 120) -> tuple[float, int, list[int]]:
    """Start ``gps-casadi argv``, wait for ``ready(proc)``, send SIGINT to the process alone:
    (seconds from the signal to its exit, exit code, its children at the signal)."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "gps_casadi.cli", "--quiet", *argv],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + timeout
        while not ready(proc):
            assert proc.poll() is None, f"ended before the signal: {proc.stderr.read() if proc.stderr else ''}"
            assert time.monotonic() < deadline, "never became ready"
            time.sleep(0.1)
        kids = _children(proc.pid)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        code = proc.wait(30)
        return time.monotonic() - t0, code, kids
    finally:
        proc.kill()
        proc.wait()


def test_sigint_ends_a_rollout_within_a_second(fake_run, tmp_path):
    """Before: SIGINT was ignored for 30 s to 10 minutes during a rollout."""
    run, problem = fake_run
    X = np.repeat(problem.sets["test"].states, 250, axis=0)  # 1000 states: about a minute of DOP853
    csv = _states_csv(tmp_path / "s.csv", problem, X)
    started = time.monotonic()
    took, code, _ = _interrupt(
        ["rollout", str(run), "--states", str(csv), "--out", str(tmp_path / "r.npz")],
        lambda proc: time.monotonic() - started > 8,  # past loading: inside the rollout loop
    )
    assert code == 130 and took < 1.0, (code, took)  # 0.07-0.6 s measured (the guard leaves at 0.5 s)
    assert not (tmp_path / "r.npz").exists()


def test_sigint_ends_a_pool_solve_and_its_workers(tmp_path):
    """`solve --workers 2`: SIGINT to the parent alone ends it with 130 and terminates the pool's
    workers instead of waiting for their chunks."""
    took, code, kids = _interrupt(
        ["solve", str(QUICK), "--workers", "2", "--out", str(tmp_path / "x.npz")],
        lambda proc: len(_children(proc.pid)) >= 2,  # the pool has started: the parent waits on it
    )
    assert code == 130 and took < 3.0, (code, took)
    deadline = time.monotonic() + 5
    while any(_alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert kids and not any(_alive(k) for k in kids)


# -- bounded reads -------------------------------------------------------------------------------


def _lying_npz(path: Path, shape: tuple[int, ...]) -> Path:
    """An .npz whose X.npy header claims ``shape`` but holds 8 bytes of data."""
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": shape})
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("X.npy", buf.getvalue() + b"\0" * 8)
        zf.writestr("U.npy", _npy(np.zeros((31, 3))))
    return path


def _npy(a: np.ndarray) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


def test_npz_members_are_checked_before_they_are_loaded(tmp_path, capsys, monkeypatch):
    """Before: a 3.9 MB --init npz with one unused 4 GB member took 4 GB and 16-23 s."""
    X = np.zeros((31, 14))
    junk = tmp_path / "junk.npz"
    with zipfile.ZipFile(junk, "w") as zf:
        zf.writestr("X.npy", _npy(X))
        zf.writestr("U.npy", _npy(np.zeros((31, 3))))
        zf.writestr("junk.npy", _npy(np.zeros(10)))
    line = refused(["solve", str(QUICK), "--init", str(junk), "--out", str(tmp_path / "o.npz")], tmp_path, capsys, 15)
    assert "junk.npz: unexpected member(s) junk.npy in a .npz guess file; its arrays are U, U_paper, X," in line
    lying = _lying_npz(tmp_path / "lying.npz", (10**6, 31, 14))
    line = refused(["solve", str(QUICK), "--init", str(lying), "--out", str(tmp_path / "o.npz")], tmp_path, capsys, 15)
    assert "array 'X' claims shape (1000000, 31, 14) (3,472,000,000 bytes) in a member of" in line
    big = tmp_path / "big.npz"  # 2 MB of zeros compress to a few kB: the directory tells the size
    with zipfile.ZipFile(big, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("X.npy", _npy(np.zeros((8000, 31))))
        zf.writestr("U.npy", _npy(np.zeros((31, 3))))
    assert big.stat().st_size < 20_000
    monkeypatch.setenv("GPS_CASADI_MAX_BINARY_BYTES", "1000000")
    line = refused(["solve", str(QUICK), "--init", str(big), "--out", str(tmp_path / "o.npz")], tmp_path, capsys, 15)
    assert "its members hold 1,98" in line and "--max-binary-bytes or GPS_CASADI_MAX_BINARY_BYTES" in line


def test_pickles_and_foreign_files_are_not_npz_inputs(tmp_path):
    from gps_casadi.util.files import read_npz

    obj = tmp_path / "obj.npz"
    np.savez(obj, X=np.array([{"a": 1}], dtype=object))
    with pytest.raises(InputError, match="array 'X' holds Python objects"):
        read_npz(obj, ["X"])
    (tmp_path / "text.npz").write_text("not a zip")
    with pytest.raises(InputError, match="text.npz: not a readable .npz file"):
        read_npz(tmp_path / "text.npz", ["X"])
    ok = tmp_path / "ok.npz"
    np.savez(ok, X=np.arange(6.0).reshape(2, 3), names=np.array(["a", "bc"]), F=np.asfortranarray(np.eye(3)[:, :2]))
    got = read_npz(ok, ["X", "names", "F"])
    with np.load(ok) as ref:
        for k in ("X", "names", "F"):
            np.testing.assert_array_equal(got[k], ref[k])


@pytest.mark.parametrize(
    "what, env, make, words",
    [
        ("states", "GPS_CASADI_MAX_STATES", "rows", "s.csv:7: 6 states in a state CSV exceed the limit of 5"),
        ("text", "GPS_CASADI_MAX_TEXT_BYTES", "rows", "bytes in a CSV or JSON file exceed the limit of 1,000"),
    ],
)
def test_inputs_beyond_their_size_limits_are_refused_naming_the_flag(
    tmp_path, capsys, quick_problem, monkeypatch, what, env, make, words
):
    """Before: 10,000 states took 356 s and 5.6 GB, a 10^6-row CSV 24 s and 1.2 GB."""
    from gps_casadi.util.files import LIMITS

    csv = _states_csv(tmp_path / "s.csv", quick_problem, np.repeat(quick_problem.sets["test"].states, 2, axis=0)[:6])
    monkeypatch.setenv(env, "5" if what == "states" else "1000")
    line = refused(["solve", str(QUICK), "--states", str(csv), "--out", str(tmp_path / "o.npz")], tmp_path, capsys, 15)
    assert words in line and f"raise it with {LIMITS[what].flag} or {env}" in line


def test_a_large_model_file_is_refused_before_it_is_parsed(tmp_path, capsys):
    """Before: a 5 MB model file made a cache-hit `build` take 146 s and 1.5 GB."""
    model = (REPO / "models" / "rocket6dof.yaml").read_text()
    (tmp_path / "m.yaml").write_text(model + ("# padding " + "x" * 90 + "\n") * 3000)
    (tmp_path / "p.yaml").write_text(ROCKET.read_text().replace("../models/rocket6dof.yaml", "m.yaml"))
    line = refused(["build", str(tmp_path / "p.yaml")], tmp_path, capsys, 5)
    assert "m.yaml: 30" in line and "bytes in a model, problem or module file exceed the limit of 262,144" in line
    # the flag raises it (and is forgotten after the command)
    assert main(["--quiet", "--max-spec-bytes", "1000000", "build", str(tmp_path / "p.yaml")]) == 0
    assert "GPS_CASADI_MAX_SPEC_BYTES" not in os.environ


def test_a_changed_copy_in_a_run_is_refused_by_its_recorded_hash(fake_run, tmp_path, capsys):
    run = _copy_run(fake_run[0], tmp_path / "run")
    copy = run / "spec" / "01_rocket6dof.yaml"
    copy.write_text(copy.read_text().replace("T_max:      {value: 6.0", "T_max:      {value: 7.0"))
    csv = _states_csv(tmp_path / "s.csv", fake_run[1], fake_run[1].sets["test"].states[:1])
    line = refused(["rollout", str(run), "--states", str(csv), "--out", str(tmp_path / "r.npz")], tmp_path, capsys, 15)
    assert "does not match the manifest's" in line and "was changed" in line


def test_a_subproblem_solve_is_bounded_in_wall_time(quick_problem):
    """Every Clarabel solve has a wall-clock limit (``time_limit``, 60 s by default,
    ``ptr.clarabel.time_limit`` to change it): a solve that reaches it ends with status MaxTime,
    which PTR reports as a failed subproblem in one status line instead of hanging. Here the
    limit is set far below one interior-point iteration so that the first solve reaches it."""
    from gps_casadi.scp.initial import interpolation
    from gps_casadi.scp.ptr import solve_ptr
    from gps_casadi.scp.solver import SOLVE_SECONDS, clarabel_settings
    from gps_casadi.scp.workspace import compile_problem

    assert clarabel_settings().time_limit == SOLVE_SECONDS == 60.0
    p = quick_problem
    ptr = p.ptr.with_overrides(clarabel=(("time_limit", 1e-9),))
    ws = compile_problem(p, ptr)
    x0 = p.sets["test"].states[0]
    t0 = time.perf_counter()
    r = solve_ptr(p, ws.disc, ws.sub, x0, *interpolation(p, "straight-line").guess(x0), ptr)
    assert time.perf_counter() - t0 < 10.0
    assert not r.converged and "MaxTime" in r.status, r.status
