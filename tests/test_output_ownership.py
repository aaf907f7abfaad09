"""A command writes only what it owns: an output is never one of its inputs nor inside one,
`export-c` does not write into a folder that holds other files unless told to (`--force`), and
a prefix whose files would collide with the export's own is refused. Every refusal is one line,
exit 2, before the work, with the folder hashed unchanged.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import pytest
from test_bounded_commands import QUICK, REPO, ROCKET, _states_csv, fake_run, refused  # noqa: F401

from gps_casadi.cli.main import main


@pytest.fixture()
def own_problem(tmp_path) -> Path:
    """The quick problem and its model copied into ``tmp_path`` (so the user's tree is the test's)."""
    shutil.copy(REPO / "models" / "rocket6dof.yaml", tmp_path / "m.yaml")
    problem = tmp_path / "x.yaml"
    problem.write_text(ROCKET.read_text().replace("../models/rocket6dof.yaml", "m.yaml"))
    return problem


@pytest.mark.parametrize(
    "out, words",
    [
        ("x.yaml", "--out {d}/x.yaml: is the input {d}/x.yaml"),
        ("m.yaml", "--out {d}/m.yaml: is the input {d}/m.yaml"),
        ("m.npz", "--out {d}/m.jsonl: is the input {d}/m.jsonl"),  # the log beside m.npz
        ("x.jsonl", "the iteration log goes to OUT.jsonl"),
        ("link.npz", "--out {d}/link.npz: is the input {d}/x.yaml"),  # a link to the input is the input
    ],
)
def test_solve_never_writes_over_its_own_inputs(own_problem, capsys, out, words):
    """Before: `solve problems/x.yaml --out problems/x.yaml` replaced the problem with an .npz."""
    d = own_problem.parent
    (d / "m.jsonl").write_text("{}\n")
    argv = ["solve", str(own_problem), "--limit", "1", "--out", str(d / out)]
    if out == "m.npz":
        argv += ["--init", str(d / "m.jsonl")]
    if out == "link.npz":
        (d / "link.npz").symlink_to(own_problem)
    line = refused(argv, d, capsys, 15)
    assert words.format(d=d) in line


def test_solve_never_writes_over_its_states_csv(own_problem, capsys, quick_problem):
    d = own_problem.parent
    csv = _states_csv(d / "a.csv", quick_problem, quick_problem.sets["test"].states[:1])
    line = refused(["solve", str(own_problem), "--states", str(csv), "--out", str(csv)], d, capsys, 15)
    assert f"--out {csv}: is the input {csv}" in line


def test_rollout_never_writes_into_the_run(fake_run, tmp_path, capsys):  # noqa: F811 - the fixture
    """Before: `rollout RUN --out RUN/policy.pt` replaced the policy with an .npz, exit 0."""
    run, problem = fake_run
    csv = _states_csv(tmp_path / "s.csv", problem, problem.sets["test"].states[:1])
    for out, words in (
        (run / "policy.pt", f"lies inside the input {run}"),
        (run / "spec" / "r.npz", f"lies inside the input {run}"),
        (csv, f"is the input {csv}"),
    ):
        line = refused(["rollout", str(run), "--states", str(csv), "--out", str(out)], run.parent, capsys, 15)
        assert f"--out {out}: {words}" in line


@pytest.mark.parametrize("name", ["example", "Example", "Makefile", "CMakeLists"])
def test_an_export_prefix_that_collides_with_the_generated_files_is_refused(fake_run, tmp_path, capsys, name):  # noqa: F811
    """Before: `export-c --name example` wrote its initializer into example.c, then the example
    program over it; exit 0 and `make` failed."""
    line = refused(["export-c", str(fake_run[0]), "--out", str(tmp_path / "c"), "--name", name], tmp_path, capsys, 5)
    assert f"--name {name!r}: its files" in line and "would collide with the export's example.c, Makefile" in line


def test_export_into_a_folder_with_other_files_needs_force(fake_run, tmp_path, capsys):  # noqa: F811
    """Before: `export-c` into a non-empty folder replaced the user's Makefile and example.c."""
    if shutil.which("cc") is None:
        pytest.skip("no C compiler")
    dest = tmp_path / "c"
    dest.mkdir()
    (dest / "Makefile").write_text("all:\n\techo the user's own\n")
    (dest / "notes.txt").write_text("mine\n")
    line = refused(["export-c", str(fake_run[0]), "--out", str(dest)], tmp_path, capsys, 5)
    assert f"--out {dest}: is not empty (Makefile, notes.txt); the export would replace Makefile" in line
    assert "pass --force" in line
    assert main(["--quiet", "export-c", str(fake_run[0]), "--out", str(dest), "--force"]) == 0
    assert (dest / "notes.txt").read_text() == "mine\n" and "gps_init" in (dest / "Makefile").read_text()


def test_export_output_is_probed_before_the_work(fake_run, tmp_path, capsys):  # noqa: F811
    """Before: an unwritable `export-c --out` failed after the code generation, exit 1."""
    a_file = tmp_path / "a-file"
    a_file.write_text("")
    run = fake_run[0]
    for out, words, folder in (
        (a_file, "exists and is not a directory", tmp_path),
        (a_file / "c", "is not a directory", tmp_path),
        (run / "c", f"lies inside the input {run}", run.parent),
    ):
        t0 = time.perf_counter()
        line = refused(["export-c", str(run), "--out", str(out)], folder, capsys, 5)
        assert f"--out {out}" in line and words in line, line
        assert time.perf_counter() - t0 < 2
