"""Issue 14: bad input, damaged files and foreign run directories end in one clear line (a typed
error and its exit code), never a traceback, a crash, a wrong model or lost work.

Each test names the guarantee it checks (docs/reliability.md lists them with their figures).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from gps_casadi.cli.main import main
from gps_casadi.dynamics import codegen
from gps_casadi.errors import InputError, SpecError
from gps_casadi.formats.rundir import load_run_problem, write_run_spec
from gps_casadi.spec.problem import load_problem
from gps_casadi.spec.units import UnitError, radians_factor
from gps_casadi.util.yamlio import load_yaml_text

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "problems" / "rocket.yaml"  # one file: the tests below edit its text
MODEL_TEXT = (REPO / "models" / "rocket6dof.yaml").read_text()
QUICK_TEXT = QUICK.read_text()


def _specs(tmp_path: Path, model_text: str = MODEL_TEXT, problem_text: str = QUICK_TEXT) -> Path:
    """A model + problem pair in ``tmp_path``; returns the problem's path."""
    (tmp_path / "m.yaml").write_text(model_text)
    problem = tmp_path / "p.yaml"
    problem.write_text(problem_text.replace("model: ../models/rocket6dof.yaml", "model: m.yaml"))
    return problem


def _one_error_line(text: str) -> str:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), text
    return lines[0]


# -- 1. one namespace, a unit vocabulary ---------------------------------------------------------


def test_a_name_shared_by_a_state_and_an_input_names_both_declarations(tmp_path):
    bad = MODEL_TEXT.replace("names: [Tx, Ty, Tz]", "names: [Tx, ry, Tz]")
    with pytest.raises(SpecError) as info:
        load_problem(_specs(tmp_path, bad))
    lines = MODEL_TEXT.splitlines()
    r_line = next(i + 1 for i, ln in enumerate(lines) if ln.startswith("  r: "))
    t_line = next(i + 1 for i, ln in enumerate(lines) if ln.startswith("  T: "))
    msg = str(info.value)
    assert "name 'ry' is declared twice: states.r.names (" in msg
    assert f"m.yaml:{r_line})" in msg and f"m.yaml:{t_line})" in msg


def test_a_parameter_named_like_a_state_component_is_refused(tmp_path):
    bad = MODEL_TEXT.replace("  m_dry:      {value: 1.0, unit: U_M}", "  vx:      {value: 1.0, unit: U_M}")
    with pytest.raises(SpecError, match=r"name 'vx' is declared twice: parameters\.vx .* and states\.v\.names"):
        load_problem(_specs(tmp_path, bad))


@pytest.mark.parametrize(
    "unit, factor",
    [
        ("deg", math.pi / 180),
        ("degree", math.pi / 180),
        ("degrees", math.pi / 180),
        ("°", math.pi / 180),
        ("rad", 1.0),
        ("-", 1.0),
        ("", 1.0),
        ("1", 1.0),
        ("U_L/U_T^2", 1.0),
        ("U_M*U_L^2", 1.0),
        ("deg/U_T", math.pi / 180),
        ("1/deg", 180 / math.pi),
        ("(deg/U_T)^2", (math.pi / 180) ** 2),
        ("m/s^2", 1.0),
    ],
)
def test_known_units_convert_to_the_model_units(unit, factor):
    assert radians_factor(unit) == pytest.approx(factor, rel=1e-15)


@pytest.mark.parametrize("unit", ["dgr", "km", "U_L/", "U_L^x", "deg^99", "U_L**2", "(U_L", "m s"])
def test_unknown_units_are_refused_with_the_vocabulary(unit):
    with pytest.raises(UnitError, match="known units: U_M, U_L"):
        radians_factor(unit)


def test_the_bundled_model_keeps_its_values(quick_problem):
    p = quick_problem.model.params
    assert p["delta_max"] == pytest.approx(math.radians(20.0), rel=1e-15)
    assert p["omega_max"] == pytest.approx(math.radians(60.0), rel=1e-15)
    assert p["T_max"] == 6.0 and p["g_I"].tolist() == [0.0, 0.0, -1.0]


# -- 2. CLI values through the YAML checkers -----------------------------------------------------


@pytest.mark.parametrize(
    "flag, value, words",
    [
        ("--w-nu", "0", "must be a number > 0"),
        ("--w-nu", "-1", "must be a number > 0"),
        ("--w-tr", "nan", "must be finite"),
        ("--w-tr", "inf", "must be finite"),
        ("--workers", "-1", "must be an integer >= 0"),
        ("--limit", "0", "must be an integer >= 1"),
        ("--w-nu", "abc", "must be a number"),
    ],
)
def test_cli_values_are_refused_like_yaml_values(flag, value, words, tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        main(["solve", str(QUICK), "--out", str(tmp_path / "x.npz"), flag, value])
    assert info.value.code == 2
    line = _one_error_line(capsys.readouterr().err)
    assert f"argument {flag}: {words}" in line


# -- 3. one reader, one last-resort handler ------------------------------------------------------


def test_unreadable_inputs_end_in_one_line_with_exit_2(tmp_path, capsys):
    latin1 = tmp_path / "latin1.yaml"
    latin1.write_bytes(QUICK_TEXT.encode() + "# caf\xe9\n".encode("latin-1"))
    for path, words in (
        (latin1, "not UTF-8 text"),
        (tmp_path, "cannot read file"),
        (tmp_path / "missing.yaml", "cannot read file"),
        ("a\0b.yaml", "cannot read file"),
    ):
        assert main(["build", str(path)]) == 2
        assert words in _one_error_line(capsys.readouterr().err)


def test_a_bom_is_not_part_of_a_state_csv_header(tmp_path, quick_problem):
    from gps_casadi.spec.states import read_states_csv, write_states_csv

    m = quick_problem.model
    plain = tmp_path / "s.csv"
    write_states_csv(plain, m, quick_problem.sets["test"].states)
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    np.testing.assert_array_equal(read_states_csv(bom, m), read_states_csv(plain, m))


def test_an_unexpected_exception_is_one_line_and_the_traceback_needs_debug(monkeypatch, capsys):
    from gps_casadi.cli import build

    def boom(args):
        raise RuntimeError("something nobody checked\nsecond line")

    monkeypatch.setattr(build, "_cmd_build", boom)
    assert main(["build", str(QUICK)]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert "unexpected RuntimeError: something nobody checked" in line and "--debug" in line
    assert main(["--debug", "build", str(QUICK)]) == 1
    assert "Traceback (most recent call last)" in capsys.readouterr().err


# -- 7. YAML aliases and sizes -------------------------------------------------------------------


def test_a_yaml_alias_bomb_fails_fast():
    levels = ["a: &a [x, x, x, x, x, x, x, x, x]"]
    for i, name in enumerate("bcdefgh"):
        prev = "abcdefgh"[i]
        levels.append(f"{name}: &{name} [" + ", ".join([f"*{prev}"] * 9) + "]")
    text = "\n".join(levels) + "\n"
    assert len(text) < 400  # ~9^8 = 43 million nodes when expanded
    t0 = time.perf_counter()
    with pytest.raises(SpecError, match=r"bomb\.yaml:1: YAML anchors and aliases are not allowed"):
        load_yaml_text(text, "bomb.yaml")
    assert time.perf_counter() - t0 < 1.0


@pytest.mark.parametrize(
    "old, new, words",
    [
        ("  K: 31 ", "  K: 5000 ", "horizon.K: must be an integer <= 2000"),
        ("  substeps: 7 ", "  substeps: 1000 ", "horizon.substeps: must be an integer <= 100"),
        ("hidden: [128, 128, 128]", "hidden: [128, 100000, 128]", "network.hidden: must be an integer <= 4096"),
        ("    count: 100\n", "    count: 1000000000\n", "initial_states.test.count: must be an integer <= 100000"),
    ],
)
def test_sizes_are_bounded_with_messages(tmp_path, old, new, words):
    assert QUICK_TEXT.count(old) == 1
    with pytest.raises(SpecError, match=words.replace(".", r"\.")):
        load_problem(_specs(tmp_path, problem_text=QUICK_TEXT.replace(old, new)))


# -- 5. cache entries ----------------------------------------------------------------------------


def _tiny_functions() -> dict[str, ca.Function]:
    x = ca.SX.sym("x", 2)
    return {"hardening_f": ca.Function("hardening_f", [x], [ca.sin(x) * 2.0])}


@pytest.mark.parametrize("damage", ["truncate", "garbage", "no-meta"])
def test_a_damaged_cache_entry_is_rebuilt_with_a_warning(tmp_path, damage):
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler")
    # built by another process: damaging a library this process has mapped would SIGBUS *it*
    build = (
        "import casadi as ca; from gps_casadi.dynamics import codegen; x = ca.SX.sym('x', 2); "
        "codegen.compile_functions({'hardening_f': ca.Function('hardening_f', [x], [ca.sin(x) * 2.0])}, "
        f"stem='hard', cache={str(tmp_path)!r})"
    )
    subprocess.run([sys.executable, "-c", build], check=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    (lib,) = tmp_path.glob("hard-*/libhard_*.so")
    size = lib.stat().st_size
    if damage == "truncate":  # loading it would kill the process with SIGBUS
        with open(lib, "r+b") as fh:
            fh.truncate(size // 3)
    elif damage == "garbage":
        lib.write_bytes(os.urandom(size))
    else:
        (lib.parent / "meta.json").unlink()
    with pytest.warns(RuntimeWarning, match="damaged cache entry .*; rebuilding it"):
        again = codegen.compile_functions(_tiny_functions(), stem="hard", cache=tmp_path)
    assert not again.hit and again.library == lib
    assert np.allclose(np.array(again.functions["hardening_f"]([0.5, 1.0])).ravel(), 2 * np.sin([0.5, 1.0]))
    meta = json.loads((again.cache_dir / "meta.json").read_text())
    assert meta["library_size"] == lib.stat().st_size and len(meta["library_sha256"]) == 64
    assert codegen.compile_functions(_tiny_functions(), stem="hard", cache=tmp_path).hit


def test_an_unwritable_cache_falls_back_to_a_temporary_folder(tmp_path, monkeypatch):
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler")
    blocker = tmp_path / "a-file"
    blocker.write_text("")  # a cache below a file cannot be created, even by root
    monkeypatch.setattr(codegen, "_FALLBACK_ROOT", None)
    with pytest.warns(RuntimeWarning, match="is not writable .* set GPS_CASADI_CACHE"):
        res = codegen.compile_functions(_tiny_functions(), stem="hard", cache=blocker / "cache")
    assert res.kind == "compiled" and not str(res.library).startswith(str(blocker))


def test_build_without_a_compiler_exits_3(capsys, monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    assert main(["build", str(QUICK)]) == 3
    assert "no C compiler found" in _one_error_line(capsys.readouterr().err)


# -- 4. run directories tied to their problem -----------------------------------------------------


@pytest.mark.parametrize(
    "old, new, words",
    [
        ("  seed: 0\n", "  seed: 1\n", "seed 0 -> 1"),
        ("  K: 31 ", "  K: 21 ", "K 31 -> 21"),
        ("hidden: [128, 128, 128]", "hidden: [20, 20]", "network '[128, 128, 128] relu' -> '[20, 20] relu'"),
    ],
)
def test_resume_with_another_problem_is_refused_and_the_run_is_left_as_it_was(tmp_path, capsys, old, new, words):
    run = tmp_path / "run"
    original = _specs(tmp_path)
    write_run_spec(run, load_problem(original))
    (run / "checkpoints").mkdir()
    (run / "checkpoints" / "iter_001.pt").write_bytes(b"a checkpoint")
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    assert original.read_text().count(old) == 1
    other = tmp_path / "other.yaml"
    other.write_text(original.read_text().replace(old, new))
    assert main(["--quiet", "run", str(other), "--out", str(run), "--resume", "--workers", "1"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "p.yaml, not " in line and words in line
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before


def test_run_without_the_sets_it_needs_is_refused_before_solving(tmp_path, capsys):
    start, end = QUICK_TEXT.index("  validation:"), QUICK_TEXT.index("\ngps:")
    problem = _specs(tmp_path, problem_text=QUICK_TEXT[:start] + QUICK_TEXT[end:])  # train only
    t0 = time.perf_counter()
    assert main(["--quiet", "run", str(problem), "--out", str(tmp_path / "run"), "--workers", "1"]) == 2
    assert "missing: validation, test" in _one_error_line(capsys.readouterr().err)
    assert time.perf_counter() - t0 < 5 and not (tmp_path / "run").exists()


def test_data_sets_are_recomputed_when_their_definition_changed(tmp_path, quick_problem):
    from gps_casadi.formats.rundir import datasets_definition
    from gps_casadi.learning.gps import GPSRun
    from gps_casadi.util.parallel import SerialExecutor

    said: list[str] = []
    run = GPSRun(quick_problem, tmp_path, SerialExecutor(), say=said.append)
    path = tmp_path / "datasets.npz"
    np.savez(path, train=np.zeros((2, 14)), definition=np.array("another grid"))
    assert run._stored_datasets(path, datasets_definition(quick_problem)) is None
    assert "another definition of the data sets" in said[-1]
    np.savez(path, train=np.ones((2, 14)), definition=np.array(datasets_definition(quick_problem)))
    np.testing.assert_array_equal(
        run._stored_datasets(path, datasets_definition(quick_problem))["train"], np.ones((2, 14))
    )
    moved = quick_problem.with_settings(ptr=quick_problem.ptr.with_overrides(w_tr=2.0))
    assert datasets_definition(moved) != datasets_definition(quick_problem)


def test_data_sets_definition_covers_the_cost_and_the_final_conditions(tmp_path):
    """The stored training solutions are PTR's answers for one cost and one set of final
    conditions: changing either (in the problem file) must not reuse them; a comment must."""
    from gps_casadi.formats.rundir import datasets_definition
    from gps_casadi.spec.problem import load_problem

    text = (REPO / "tests" / "data" / "rocket_tiny.yaml").read_text()
    model = (REPO / "models" / "rocket6dof.yaml").resolve()

    def definition(t: str, name: str) -> str:
        f = tmp_path / name
        f.write_text(t.replace("../../models/rocket6dof.yaml", str(model)))
        return datasets_definition(load_problem(f))

    base = definition(text, "base.yaml")
    assert "terminal: -m" in text and "vz: -0.1" in text
    assert definition("# a comment\n" + text, "comment.yaml") == base
    assert definition(text.replace("terminal: -m", "terminal: -2 * m"), "cost.yaml") != base
    assert definition(text.replace("vz: -0.1", "vz: -0.2"), "final.yaml") != base


# -- 6. a run directory is data -------------------------------------------------------------------


MARKER_MODULE = """
import pathlib
pathlib.Path(__file__).with_name("EXECUTED").write_text("the module ran")

def dynamics(t, x, u, p):
    return {"p": x["v"], "v": u["a"]}
"""

POINTMASS_MODEL = """
name: pointmass
states:
  p: {size: 2, names: [px, py], unit: m}
  v: {size: 2, names: [vx, vy], unit: m/s}
inputs:
  a: {size: 2, names: [ax, ay], unit: m/s^2}
python: pm.py
"""

POINTMASS_PROBLEM = """
model: pm.yaml
horizon: {t_f: 4.0, K: 11, substeps: 2}
cost: {running: "0.1 * (vx + vy)"}
"""


def test_a_run_directory_runs_no_code_unless_trusted(tmp_path, capsys):
    src = tmp_path / "src"
    src.mkdir()
    (src / "pm.py").write_text(textwrap.dedent(MARKER_MODULE))
    (src / "pm.yaml").write_text(POINTMASS_MODEL)
    (src / "p.yaml").write_text(POINTMASS_PROBLEM)
    run = tmp_path / "run"
    write_run_spec(run, load_problem(src / "p.yaml"))
    (src / "EXECUTED").unlink()  # loading the user's own problem ran it; now only the run's copies
    with pytest.raises(SpecError, match="--trust-code"):
        load_run_problem(run)
    assert main(["rollout", str(run), "--states", str(tmp_path / "s.csv"), "--out", str(tmp_path / "r.npz")]) == 2
    assert "pass --trust-code" in _one_error_line(capsys.readouterr().err)
    assert not list(tmp_path.rglob("EXECUTED"))
    assert load_run_problem(run, trust_code=True).model.name == "pointmass"


def test_policy_shapes_come_from_the_tensors(tmp_path):
    import torch

    from gps_casadi.learning.network import Policy, load_policy, save_policy

    pol = Policy(14, 3, [8, 8])
    path = tmp_path / "policy.pt"
    save_policy(pol, path)
    assert load_policy(path, 14, 3)[0].hidden == [8, 8]
    with pytest.raises(InputError, match="policy maps 14 -> 3, the model has nx = 4, nu = 2"):
        load_policy(path, 4, 2)
    data = torch.load(path, weights_only=True)
    data["hidden"] = [10**9, 10**9]  # would be ~8e18 bytes if built from the metadata
    torch.save(data, path)
    t0 = time.perf_counter()
    with pytest.raises(InputError, match=r"metadata claims .*hidden=\(1000000000, 1000000000\)"):
        load_policy(path, 14, 3)
    assert time.perf_counter() - t0 < 2
    path.write_bytes(b"not a torch file")
    with pytest.raises(InputError, match="not a readable policy file"):
        load_policy(path)


# -- 8. output paths probed before the work -------------------------------------------------------


def test_unwritable_outputs_are_refused_before_the_work(tmp_path, capsys):
    a_file = tmp_path / "a-file"
    a_file.write_text("")
    cases = [
        ["solve", str(QUICK), "--out", str(a_file / "x.npz")],
        ["solve", str(QUICK), "--out", str(tmp_path)],
        ["codegen", str(QUICK), "--out", str(a_file)],
        ["run", str(QUICK), "--out", str(a_file)],
        ["rollout", str(tmp_path), "--states", "s.csv", "--out", str(a_file / "r.npz")],
    ]
    for argv in cases:
        t0 = time.perf_counter()
        assert main(["--quiet", *argv]) == 2, argv
        assert "--out" in _one_error_line(capsys.readouterr().err)
        assert time.perf_counter() - t0 < 5, argv


def test_a_failed_final_write_goes_to_a_fallback_and_the_summary_is_printed(tmp_path, monkeypatch, capsys):
    from gps_casadi.cli import solve

    real = solve.save_trajectories
    wanted = tmp_path / "sol.npz"

    def failing(path, *a, **k):
        if Path(path) == wanted:
            raise OSError(28, "No space left on device")
        return real(path, *a, **k)

    monkeypatch.setattr(solve, "save_trajectories", failing)
    assert main(["solve", str(QUICK), "--limit", "1", "--workers", "1", "--out", str(wanted)]) == 0
    cap = capsys.readouterr()
    assert "1/1" in cap.out and "No space left on device" in cap.err
    alt = Path(cap.err.split("written to ")[1].split()[0])
    try:
        assert np.load(alt)["X"].shape == (1, 31, 14) and not wanted.exists()
    finally:
        alt.unlink()


# -- 9, 10. workers die with their parent; an unreachable scheduler --------------------------------


POOL_SCRIPT = """
import os, sys, time
from gps_casadi.util.parallel import LocalExecutor

def pid(_):
    return os.getpid()

if __name__ == "__main__":
    ex = LocalExecutor(2)
    pids = sorted(set(ex.map(pid, list(range(8)))))
    print(" ".join(map(str, pids)), flush=True)
    time.sleep(600)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not yet reaped by init) is gone for our purpose
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def test_workers_die_with_their_parent(tmp_path):
    script = tmp_path / "pool.py"
    script.write_text(POOL_SCRIPT)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        pids = [int(p) for p in proc.stdout.readline().split()]
        assert pids and all(_alive(p) for p in pids)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        deadline = time.monotonic() + 5.0
        while any(_alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(p) for p in pids), "workers outlived their SIGKILLed parent"
    finally:
        proc.kill()


def test_an_unreachable_scheduler_fails_fast_in_one_line(tmp_path, capsys):
    pytest.importorskip("distributed")
    t0 = time.perf_counter()
    assert (
        main(
            ["solve", str(QUICK), "--limit", "2", "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path / "x.npz")]
        )
        == 2
    )
    assert "cannot reach a Dask scheduler" in _one_error_line(capsys.readouterr().err)
    assert time.perf_counter() - t0 < 15


def test_a_csv_with_only_some_euler_columns_is_refused(tmp_path, quick_problem):
    """roll_deg without pitch_deg and yaw_deg is a missing column, not a silent 0."""
    from gps_casadi.spec.states import read_states_csv

    p = quick_problem
    cols = [n for n in p.model.state_names if not n.startswith("q")] + ["roll_deg"]
    csv = tmp_path / "partial.csv"
    csv.write_text(",".join(cols) + "\n" + ",".join(["2.0"] + ["0.0"] * (len(cols) - 1)) + "\n")
    with pytest.raises(InputError, match=r"partial.csv:1: missing column\(s\) pitch_deg, yaw_deg"):
        read_states_csv(csv, p.model)


# -- the weak groups of the second round: named checks instead of a fallback ------------------------


def test_waypoint_csvs_go_through_the_shared_reader(tmp_path, capsys):
    """Non-UTF-8 bytes end in one line (before: a traceback-free but unnamed UnicodeDecodeError),
    and a byte-order mark is not part of the header (before: ``'\\ufefft'`` was not ``t``)."""
    from gps_casadi.scp.initial import GuessFile

    problem = load_problem(QUICK)
    rows = "t,rx,rz\n0.0,2.0,2.5\n5.0,0.0,0.0\n"
    latin1 = tmp_path / "w.csv"
    latin1.write_bytes(rows.encode() + "# caf\xe9\n".encode("latin-1"))
    argv = ["--quiet", "solve", str(QUICK), "--limit", "1", "--init", str(latin1), "--out", str(tmp_path / "o.npz")]
    assert main(argv) == 2
    assert "w.csv: not UTF-8 text (byte 37: b'\\xe9')" in _one_error_line(capsys.readouterr().err)
    plain, bom = tmp_path / "p.csv", tmp_path / "b.csv"
    plain.write_text(rows)
    bom.write_bytes(b"\xef\xbb\xbf" + rows.encode())
    x0 = problem.sets["test"].states[0]
    for a, b in zip(GuessFile(problem, plain).guess(x0), GuessFile(problem, bom).guess(x0), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_full_disk_under_torch_save_says_no_space(tmp_path, monkeypatch, capsys):
    """torch.save to a path reports a failed write as ``unexpected pos 704 vs 598``; the retry
    through a file object surfaces the OSError, and the CLI's line says "no space"."""
    import errno

    from gps_casadi.cli import build
    from gps_casadi.learning.network import Policy, torch_save

    data = Policy(14, 3, [8]).to_file()
    with pytest.raises(OSError) as info:
        torch_save(data, "/dev/full")  # every write to /dev/full fails with ENOSPC
    assert info.value.errno == errno.ENOSPC

    def save_to_full_disk(args):
        torch_save(data, "/dev/full")

    monkeypatch.setattr(build, "_cmd_build", save_to_full_disk)
    assert main(["build", str(QUICK)]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert "no space left on device" in line and "unexpected" not in line


HINT_MODEL = """
name: divider
states:
  p: {size: 2, names: [px, py], unit: m}
  v: {size: 2, names: [vx, vy], unit: m/s}
inputs:
  a: {size: 2, names: [ax, ay], unit: m/s^2}
dynamics:
  p: v
  v: a / px
"""


@pytest.mark.parametrize("vehicle", ["rocket", "divider"])
def test_the_mass_hint_is_given_only_where_a_mass_is(tmp_path, vehicle):
    """The "mass <= 0? NaN guess?" hint was printed for every model: now the rocket's message
    names its mass at the node, another model's the node and its largest component, and a NaN
    guess is named as the reference, before the dynamics."""
    from gps_casadi.errors import SubproblemError
    from gps_casadi.scp.initial import interpolation
    from gps_casadi.scp.subproblem import Penalty, Subproblem
    from gps_casadi.scp.workspace import problem_discretizer

    if vehicle == "rocket":
        p = load_problem(QUICK)
    else:
        (tmp_path / "d.yaml").write_text(HINT_MODEL)
        (tmp_path / "p.yaml").write_text(
            "model: d.yaml\nhorizon: {t_f: 2.0, K: 6, substeps: 1}\ncost: {running: 'ax * ax'}\n"
            "boundary: {final: {px: 0.0, py: 0.0}}\n"
            "initial_states:\n  train:\n    base: {vx: 0.0, vy: 0.0}\n    grid: {px: [1.0], py: [1.0]}\n"
        )
        p = load_problem(tmp_path / "p.yaml")
    disc, _ = problem_discretizer(p, compiled=False)
    x0 = p.sets[next(iter(p.sets))].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    X[3, 0] = 0.0  # the rocket's mass, the divider's px
    sub = Subproblem(p, disc.sym, p.ptr)
    with np.errstate(all="ignore"), pytest.raises(SubproblemError) as info:
        sub.write(x0, disc.discretize(X, U), Penalty.trust_region(1.0, X, U), w_nu=1.0, fresh=True)
    msg = str(info.value)
    if vehicle == "rocket":
        assert "the reference's mass m = 0 <= 0 at node 3" in msg
    else:
        assert "mass" not in msg and "dynamics are defined at node 3" in msg
    X[2, 1] = np.nan
    with (
        np.errstate(all="ignore"),
        pytest.raises(SubproblemError, match="non-finite value in x target .* initial guess"),
    ):
        sub.write(x0, disc.discretize(X, U), Penalty.trust_region(1.0, X, U), w_nu=1.0, fresh=True)


@pytest.mark.parametrize(
    "change, words",
    [
        (lambda d: d["state_dict"].update(x_std=d["state_dict"]["x_std"] * 0), "x_std must be > 0"),
        (lambda d: d.update(time_head="x"), "time_head must hold mean, std and coef arrays"),
        (lambda d: d["state_dict"]["net.0.bias"].fill_(float("inf")), "non-finite values in net.0.bias"),
    ],
)
def test_a_damaged_policy_is_refused_by_a_named_check(tmp_path, change, words):
    """Before: x_std = 0 rolled out NaN, a time_head that is not a dict was "unexpected TypeError"."""
    import torch

    from gps_casadi.learning.network import Policy, load_policy, save_policy

    path = tmp_path / "policy.pt"
    save_policy(Policy(14, 3, [8]), path)
    data = torch.load(path, weights_only=True)
    change(data)
    torch.save(data, path)
    with pytest.raises(InputError, match=words):
        load_policy(path, 14, 3)


def test_a_guess_file_of_strings_is_refused_by_a_named_check(tmp_path, capsys):
    """Before: X as strings was "unexpected ValueError: could not convert string to float"."""
    for name, arrays in (
        ("s.npz", {"X": np.array(["a"] * 31), "U": np.zeros((31, 3))}),
        ("c.npz", {"X": np.zeros((31, 14), complex), "U": np.zeros((31, 3))}),
        ("t.npz", {"X": np.zeros((31, 14)), "U": np.zeros((31, 3)), "t_f": np.array(["x"])}),
    ):
        np.savez(tmp_path / name, **arrays)
        argv = [
            "--quiet",
            "solve",
            str(QUICK),
            "--limit",
            "1",
            "--init",
            str(tmp_path / name),
            "--out",
            str(tmp_path / "o.npz"),
        ]
        assert main(argv) == 2, name
        line = _one_error_line(capsys.readouterr().err)
        assert "must hold real numbers, got dtype" in line and "unexpected" not in line, line


def test_waypoints_and_guesses_lie_inside_the_model_envelope(tmp_path):
    from gps_casadi.scp.initial import GuessFile

    problem = load_problem(QUICK)
    w = tmp_path / "w.csv"
    w.write_text("t,rx,rz\n0.0,2.0,2.5\n5.0,1e300,0.0\n")
    with pytest.raises(InputError, match=r"w\.csv:3: column 2 \(rx\): 1e\+300 is outside the model's envelope"):
        GuessFile(problem, w)
    X, U = np.tile(problem.sets["test"].states[0], (problem.K, 1)), np.zeros((problem.K, 3))
    X[4, 5] = -1e7
    np.savez(tmp_path / "g.npz", X=X, U=U)
    with pytest.raises(InputError, match=r"g\.npz: X\[4, 5\] \(vy\) = -1e\+07 is outside the model's envelope"):
        GuessFile(problem, tmp_path / "g.npz")


@pytest.mark.parametrize(
    "value, words",
    [
        ("1.0e+200", "initial_states.test: state 0 has vx = 1e+200, outside the model's envelope [-1e+06, 1e+06]"),
        (".nan", "initial_states.test.uniform.vx: must be a non-empty list of finite numbers"),
    ],
)
def test_a_problem_set_outside_the_model_envelope_is_refused(tmp_path, value, words):
    """A grid or uniform set is a set of states too: inside the envelope; a NaN bound (before:
    "unexpected OverflowError" from numpy's uniform draw) is refused with the key."""
    at = QUICK_TEXT.index("  test:")
    old = "      vx: [-0.1, 0.1]\n"
    cut = QUICK_TEXT.index(old, at)
    text = QUICK_TEXT[:cut] + f"      vx: [{value}, {value}]\n" + QUICK_TEXT[cut + len(old) :]
    with pytest.raises(SpecError) as info:
        load_problem(_specs(tmp_path, problem_text=text))
    assert words in str(info.value)
