"""End to end through the CLI on the quick problem: solve, run, rollout, solve --init RUN_DIR."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from gps_casadi.cli.main import main
from gps_casadi.formats.trajectories import load_trajectories
from gps_casadi.spec.problem import load_problem
from gps_casadi.spec.states import write_states_csv
from gps_casadi.util.environment import library_environment

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "problems" / "rocket_quick.yaml"


TINY = REPO / "tests" / "data" / "rocket_tiny.yaml"


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A GPS run of ``tests/data/rocket_tiny.yaml`` (2 short iterations) in its own tree:
    ``tree/problems/tiny.yaml`` naming ``../models/rocket6dof.yaml``, as in the repository."""
    tree = tmp_path_factory.mktemp("tree")
    (tree / "problems").mkdir()
    (tree / "models").mkdir()
    shutil.copy(REPO / "models" / "rocket6dof.yaml", tree / "models" / "rocket6dof.yaml")
    problem = tree / "problems" / "tiny.yaml"
    problem.write_text(TINY.read_text().replace("model: ../../models/", "model: ../models/"))
    run = tree / "run"
    assert main(["--quiet", "run", str(problem), "--out", str(run), "--workers", "1"]) == 0
    return problem, run


def test_tiny_gps_policy_is_golden(tiny_run):
    """The trained weights equal tests/golden/tiny_gps_policy.npz (made by `python tools/golden.py`):
    bitwise in the recorded environment, else to 5e-5. 600 Adam steps amplify last-bit
    differences of another BLAS or CPU: with the same library versions an AMD EPYC differs from
    the recorded Intel Xeon by up to 4.6e-6 (a relative 5e-4) in these weights, of order 0.1."""
    _, run = tiny_run
    state = torch.load(run / "policy.pt", weights_only=True)["state_dict"]
    recorded = json.loads((REPO / "tests" / "golden" / "gps_environment.json").read_text())
    same_env = library_environment(torch=True) == recorded
    with np.load(REPO / "tests" / "golden" / "tiny_gps_policy.npz") as ref:
        assert set(ref.files) == set(state)
        for k in ref.files:
            got = state[k].numpy()
            if same_env:
                assert np.array_equal(got, ref[k]), k
            else:
                np.testing.assert_allclose(got, ref[k], rtol=0, atol=5e-5, err_msg=k)


def test_run_rollout_and_policy_init(tiny_run, tmp_path):
    problem, run = tiny_run
    for f in ("config.yaml", "manifest.json", "policy.pt", "metrics.json", "log.jsonl", "datasets.npz"):
        assert (run / f).is_file(), f
    assert list((run / "checkpoints").glob("iter_*.pt"))
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["gps_iterations"] == 2
    assert set(metrics["validation_ivp"]) >= {"cost", "max_violation", "final_r", "final_v"}
    torch.load(run / "policy.pt", weights_only=True)
    # a second run into the same directory without --resume is refused, nothing overwritten
    before = (run / "manifest.json").read_bytes()
    assert main(["--quiet", "run", str(problem), "--out", str(run)]) == 2
    assert (run / "manifest.json").read_bytes() == before
    p = load_problem(problem)
    csv = tmp_path / "v.csv"
    write_states_csv(csv, p.model, p.sets["validation"].states)
    assert main(["rollout", str(run), "--states", str(csv), "--out", str(tmp_path / "r.npz")]) == 0
    r = load_trajectories(tmp_path / "r.npz", p)
    assert np.all(np.isfinite(r["X"])) and r["X"].shape[0] == len(p.sets["validation"].states)
    out = tmp_path / "warm.npz"
    assert main(["solve", str(problem), "--set", "test", "--init", str(run), "--workers", "1", "--out", str(out)]) == 0
    w = load_trajectories(out, p)
    assert w["converged"].any()


def test_run_directory_is_self_contained(tiny_run, tmp_path):
    """Editing, then deleting, the problem and model files after a run leaves the run's rollout
    bitwise unchanged: the run loads its own copies (checked against their sha256)."""
    problem, run = tiny_run
    p = load_problem(problem)
    csv = tmp_path / "s.csv"
    write_states_csv(csv, p.model, p.sets["test"].states)

    def rollout(name: str) -> dict:
        assert main(["--quiet", "rollout", str(run), "--states", str(csv), "--out", str(tmp_path / name)]) == 0
        return load_trajectories(tmp_path / name)

    ref = rollout("ref.npz")
    model = problem.parent.parent / "models" / "rocket6dof.yaml"
    saved = problem.read_text(), model.read_text()
    try:
        problem.write_text(saved[0].replace("K: 31", "K: 21"))
        model.write_text(saved[1].replace("T_max", "T_maxx"))
        edited = rollout("edited.npz")
        problem.unlink()
        model.unlink()
        deleted = rollout("deleted.npz")
    finally:
        problem.write_text(saved[0])
        model.write_text(saved[1])
    for other in (edited, deleted):
        assert np.array_equal(other["X"], ref["X"]) and np.array_equal(other["U"], ref["U"])
    # a changed copy inside the run is refused, naming the file
    copy = next((run / "spec").glob("*_tiny.yaml"))
    text = copy.read_text()
    try:
        copy.write_text(text + "\n# edited\n")
        assert main(["--quiet", "rollout", str(run), "--states", str(csv), "--out", str(tmp_path / "x.npz")]) == 2
    finally:
        copy.write_text(text)


def test_global_json_reaches_rollout(tiny_run, tmp_path, capsys):
    problem, run = tiny_run
    p = load_problem(problem)
    csv = tmp_path / "s.csv"
    write_states_csv(csv, p.model, p.sets["test"].states[:2])
    capsys.readouterr()
    assert main(["--json", "rollout", str(run), "--states", str(csv), "--out", str(tmp_path / "j.npz")]) == 0
    data = json.loads(capsys.readouterr().out)
    assert {"cost", "max_violation", "final_r"} <= set(data) and all(np.isfinite(v) for v in data.values())


def test_solve_on_dask_workers_in_another_directory(tmp_path, monkeypatch):
    """`solve` with a relative problem path and a Dask cluster whose workers run in another
    directory gives the local pool's bits: work items carry the problem's contents, not paths."""
    distributed = pytest.importorskip("distributed")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    rel = "problems/rocket_quick.yaml"
    monkeypatch.chdir(elsewhere)  # the workers start here, where the relative path means nothing
    with (
        distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl,
        distributed.Client(cl) as client,
    ):
        cwds = set(client.run(os.getcwd).values())
        assert cwds == {str(elsewhere)}, cwds
        monkeypatch.chdir(REPO)
        assert (
            main(
                [
                    "--quiet",
                    "solve",
                    rel,
                    "--limit",
                    "4",
                    "--scheduler",
                    cl.scheduler_address,
                    "--out",
                    str(tmp_path / "dask.npz"),
                ]
            )
            == 0
        )
    assert main(["--quiet", "solve", rel, "--limit", "4", "--workers", "2", "--out", str(tmp_path / "pool.npz")]) == 0
    dask, pool = load_trajectories(tmp_path / "dask.npz"), load_trajectories(tmp_path / "pool.npz")
    assert dask["converged"].all()
    for key in ("X", "U", "iterations", "cost"):
        assert np.array_equal(dask[key], pool[key]), key
