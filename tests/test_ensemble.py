"""Ensembles (gps.ensemble): the members' mean as one network, and the ensemble run."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from gps_casadi.errors import InputError, SpecError
from gps_casadi.learning.ensemble import member_dir, merge_policies, merge_time_heads
from gps_casadi.learning.fastpolicy import NumpyPolicy
from gps_casadi.learning.network import Policy, TimeHead, load_policy, save_policy
from gps_casadi.spec.problem import load_problem

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "tests" / "data" / "rocket_tiny.yaml"


def _member(seed: int, hidden: list[int], nx: int = 14, nu: int = 3) -> Policy:
    """A policy with random weights and its own (non-trivial) normalization."""
    torch.manual_seed(seed)
    pol = Policy(nx, nu, hidden)
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((500, nx)) * rng.uniform(0.1, 3.0, nx) + rng.standard_normal(nx)
    u = rng.standard_normal((500, nu)) * rng.uniform(0.1, 3.0, nu) + rng.standard_normal(nu)
    pol.set_normalization(x, u)
    return pol


def test_merged_policy_is_the_members_mean():
    """Members of different widths and normalizations: the merged network's output (torch and
    numpy) is their mean to rounding, and it survives policy.pt."""
    members = [_member(1, [20, 30]), _member(2, [16, 16]), _member(3, [8, 40])]
    merged = merge_policies(members)
    assert merged.hidden == [44, 86]
    X = np.random.default_rng(0).standard_normal((300, 14)) * 2.0
    mean = np.mean([m(X) for m in members], axis=0)
    scale = np.max(np.abs(mean))
    assert np.max(np.abs(merged(X) - mean)) <= 1e-12 * scale
    assert np.max(np.abs(NumpyPolicy(merged)(X) - mean)) <= 1e-12 * scale


def test_merged_affine_policies_are_their_mean():
    """Members without hidden layers (affine maps): the merge is one affine map, their mean."""
    members = [_member(6, []), _member(7, [])]
    merged = merge_policies(members)
    assert merged.hidden == []
    X = np.random.default_rng(2).standard_normal((40, 14))
    mean = np.mean([m(X) for m in members], axis=0)
    assert np.max(np.abs(merged(X) - mean)) <= 1e-12 * np.max(np.abs(mean))


def test_merged_policy_file_round_trip(tmp_path):
    merged = merge_policies([_member(4, [10, 10]), _member(5, [10, 10])])
    save_policy(merged, tmp_path / "policy.pt", {"ensemble": 2})
    loaded, data = load_policy(tmp_path / "policy.pt", 14, 3)
    X = np.random.default_rng(1).standard_normal((50, 14))
    np.testing.assert_array_equal(loaded(X), merged(X))
    assert data["ensemble"] == 2 and loaded.hidden == [20, 20]


def test_merged_time_head_is_the_heads_mean():
    rng = np.random.default_rng(3)
    heads = [TimeHead(rng.standard_normal(5), rng.uniform(0.5, 2, 5), rng.standard_normal(6)) for _ in range(3)]
    X0 = rng.standard_normal((40, 5))
    np.testing.assert_allclose(merge_time_heads(heads)(X0), np.mean([h(X0) for h in heads], axis=0), rtol=0, atol=1e-12)


def test_members_of_other_shapes_are_refused():
    with pytest.raises(InputError, match="member 1"):
        merge_policies([_member(1, [10, 10]), _member(2, [10, 10, 10])])
    with pytest.raises(InputError, match="member 1"):
        merge_policies([_member(1, [10]), _member(2, [10], nu=2)])


@pytest.fixture(scope="module")
def ensemble_run(tmp_path_factory) -> tuple[Path, list[str]]:
    """`gps-casadi run` with gps.ensemble: 2 in lockstep on the tiny problem (the workers: every
    core, so two here): (run directory, the command)."""
    tmp = tmp_path_factory.mktemp("ensemble")
    spec = TINY.read_text().replace("  seed: 0\n", "  seed: 0\n  ensemble: 2\n  ensemble_schedule: lockstep\n", 1)
    assert "ensemble: 2" in spec
    (tmp / "tiny_ensemble.yaml").write_text(spec.replace("../../models/", str(REPO / "models") + "/"))
    out = tmp / "run"
    cmd = [sys.executable, "-m", "gps_casadi.cli", "--quiet", "run", str(tmp / "tiny_ensemble.yaml"), "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    return out, cmd


def test_ensemble_run_trains_its_members_and_deploys_their_mean(ensemble_run):
    """Two members with seeds 0 and 1 under RUN/members/, one data set, the run's policy.pt the
    mean of the members' networks, the evaluation with the members' learning curves."""
    out, _cmd = ensemble_run
    members = [load_policy(member_dir(out, j) / "policy.pt")[0] for j in range(2)]
    assert not np.array_equal(members[0].layers()[0][0], members[1].layers()[0][0])  # other seeds
    merged, data = load_policy(out / "policy.pt")
    assert data["ensemble"] == 2 and data["seeds"] == [0, 1]
    X = load_problem(out / "spec" / "00_tiny_ensemble.yaml").sets["test"].states
    mean = np.mean([m(X) for m in members], axis=0)
    assert np.max(np.abs(merged(X) - mean)) <= 1e-12 * np.max(np.abs(mean))
    assert not (out / "members" / "m0" / "datasets.npz").exists() and (out / "datasets.npz").is_file()
    assert (out / "evaluation" / "report.md").is_file()
    assert (out / "evaluation" / "learning.png").is_file()  # the members' learning curves
    assert load_problem(TINY).gps.ensemble == 1  # the tiny problem itself is one run


def test_ensemble_member_is_the_standalone_run_of_its_seed(ensemble_run, tmp_path):
    """Member j of an ensemble is, to the bit, a standalone run of the same problem with gps.seed
    + j: so an ensemble's run directory may be assembled from standalone runs of those seeds
    (docs/results/2026-12-22/full-size-precise-deep-teacher-ensemble.md did)."""
    from dataclasses import replace

    from gps_casadi.learning.gps import GPSRun
    from gps_casadi.util.parallel import SerialExecutor

    out, _cmd = ensemble_run
    p = load_problem(TINY)
    GPSRun(p.with_settings(gps=replace(p.gps, seed=1)), tmp_path / "seed1", SerialExecutor(), say=lambda s: None).run()
    alone = load_policy(tmp_path / "seed1" / "policy.pt")[0].layers()
    member = load_policy(member_dir(out, 1) / "policy.pt")[0].layers()
    assert len(alone) == len(member)
    for (Wa, ba), (Wm, bm) in zip(alone, member, strict=True):
        assert np.array_equal(Wa, Wm) and np.array_equal(ba, bm)


def test_ensemble_restart_without_resume_is_refused(ensemble_run):
    """The members hold checkpoints: a second start without --resume is refused, nothing lost."""
    out, cmd = ensemble_run
    before = (out / "policy.pt").read_bytes()
    again = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    assert again.returncode != 0 and "--resume" in again.stderr
    assert (out / "policy.pt").read_bytes() == before


@pytest.mark.skipif(shutil.which("cc") is None or shutil.which("make") is None, reason="needs cc and make")
def test_ensemble_export_matches_python(ensemble_run, tmp_path):
    """`gps-casadi export-c` of an ensemble run: the C initial guesses (built with the export's
    Makefile, whose flags are the strict ones) equal the Python rollout of the merged policy to 1e-9."""
    from gps_casadi.formats.rundir import load_run_problem
    from gps_casadi.learning.deploy import PolicyInitializer

    run, _cmd = ensemble_run
    out = tmp_path / "c"
    cmd = [sys.executable, "-m", "gps_casadi.cli", "--quiet", "export-c", str(run), "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "_layer_ranges(" in (out / "gps_init.c").read_text()  # the block-diagonal layers skip their zeros
    subprocess.run(["make", "-s"], cwd=out, check=True, capture_output=True)
    problem = load_run_problem(run)
    X0 = problem.sets["test"].states[:5]
    text = "\n".join(" ".join(repr(float(v)) for v in x) for x in X0) + "\n"
    lines = subprocess.run(["./example"], cwd=out, input=text, capture_output=True, text=True, check=True)
    rows = lines.stdout.splitlines()
    init = PolicyInitializer.from_run(problem, run)
    K, nx, i = problem.K, problem.model.nx, 0
    for x0 in X0:
        assert int(rows[i].split()[1]) == 0
        C = np.array([[float(t) for t in rows[i + 2 + k].split()] for k in range(K)])
        i += 2 + K
        X, U = init.guess(x0)
        assert np.max(np.abs(C[:, :nx] - X)) < 1e-9 and np.max(np.abs(C[:, nx:] - U)) < 1e-9


def test_ensemble_setting_is_validated(tmp_path):
    spec = TINY.read_text().replace("  seed: 0\n", "  seed: 0\n  ensemble: 0\n", 1)
    (tmp_path / "bad.yaml").write_text(spec.replace("../../models/", str(REPO / "models") + "/"))
    with pytest.raises(SpecError, match=r"gps.ensemble: must be an integer >= 1, got 0"):
        load_problem(tmp_path / "bad.yaml")


TIMINGS = ("t_update", "t_train", "t_validate")  # wall times: the only fields the schedules may change


def _ensemble_problem(schedule: str):
    from dataclasses import replace

    p = load_problem(TINY)
    return p.with_settings(gps=replace(p.gps, ensemble=2, ensemble_schedule=schedule))


def _assert_same_member_files(a: Path, b: Path, iterations: int) -> None:
    """Member by member: every checkpoint's references, policy, Adam state and log (without the
    wall times) bitwise equal, and the members' policy.pt weights and the merged policy equal."""
    for j in range(2):
        for it in range(1, iterations + 1):
            ca = torch.load(member_dir(a, j) / "checkpoints" / f"iter_{it:03d}.pt", weights_only=True)
            cb = torch.load(member_dir(b, j) / "checkpoints" / f"iter_{it:03d}.pt", weights_only=True)
            for key in ("X", "U"):
                assert torch.equal(ca[key], cb[key]), (j, it, key)
            assert ca["policy"].keys() == cb["policy"].keys()
            for key in ca["policy"]:
                assert torch.equal(ca["policy"][key], cb["policy"][key]), (j, it, key)
            sa, sb = ca["optimizer"]["state"], cb["optimizer"]["state"]
            assert sa.keys() == sb.keys() and sa
            for key in sa:
                for name in sa[key]:
                    assert torch.equal(sa[key][name], sb[key][name]), (j, it, key, name)
            assert ca.get("time_head") == cb.get("time_head"), (j, it)
            la, lb = json.loads(ca["logs"]), json.loads(cb["logs"])
            for x, y in zip(la, lb, strict=True):
                assert {k: v for k, v in x.items() if k not in TIMINGS} == {
                    k: v for k, v in y.items() if k not in TIMINGS
                }
    for rel in [Path("policy.pt")] + [member_dir(Path(""), j) / "policy.pt" for j in range(2)]:
        pa, pb = load_policy(a / rel)[0], load_policy(b / rel)[0]
        for (Wa, ba), (Wb, bb) in zip(pa.layers(), pb.layers(), strict=True):
            assert np.array_equal(Wa, Wb) and np.array_equal(ba, bb), rel


@pytest.fixture(scope="module")
def schedules(tmp_path_factory) -> tuple[Path, Path]:
    """The tiny problem's 2-member ensemble trained sequentially and in lockstep on 2 workers."""
    from gps_casadi.learning.ensemble import run_ensemble
    from gps_casadi.util.parallel import LocalExecutor

    tmp = tmp_path_factory.mktemp("schedules")
    ex = LocalExecutor(2)
    try:
        for schedule in ("sequential", "lockstep"):
            run_ensemble(_ensemble_problem(schedule), tmp / schedule, ex, say=lambda s: None)
    finally:
        ex.close()
    return tmp / "sequential", tmp / "lockstep"


def test_lockstep_members_are_the_sequential_members(schedules):
    """Lockstep (one map of both members' trajectories, the two fits in two worker processes)
    trains each member bitwise as the sequential schedule does: checkpoints, policies, merge."""
    sequential, lockstep = schedules
    _assert_same_member_files(sequential, lockstep, 2)


def test_lockstep_members_under_the_default_recipe_are_the_sequential_members(tmp_path):
    """The scaled recipe (the quick rover: free final time, float32 fits, on-policy rollouts cut
    at the teacher's reach, the best iteration kept) trains the same members in lockstep."""
    from dataclasses import replace

    from gps_casadi.learning.ensemble import run_ensemble
    from gps_casadi.util.parallel import LocalExecutor

    over = tmp_path / "rover.yaml"
    rover = REPO / "problems" / "rover_mintime_quick.yaml"
    over.write_text(
        f"extends: {rover}\ngps: {{max_iterations: 2, min_iterations: 2, train: {{steps: 30}}, baseline: none, "
        "ensemble: 2}\n"
    )
    p = load_problem(over)
    ex = LocalExecutor(2)
    try:
        for schedule in ("sequential", "lockstep"):
            q = p.with_settings(gps=replace(p.gps, ensemble_schedule=schedule))
            run_ensemble(q, tmp_path / schedule, ex, say=lambda s: None)
    finally:
        ex.close()
    _assert_same_member_files(tmp_path / "sequential", tmp_path / "lockstep", 2)


def test_lockstep_resumes_every_member_from_its_checkpoint(schedules, tmp_path):
    """A lockstep run stopped after iteration 1, with member 2's checkpoint of it lost (the
    members then stand at iterations 1 and 0), resumes each member from its own checkpoint and
    ends bitwise where the uninterrupted run did."""
    from gps_casadi.learning.ensemble import run_ensemble
    from gps_casadi.util.parallel import LocalExecutor

    sequential, _ = schedules
    problem, out = _ensemble_problem("lockstep"), tmp_path / "run"
    ex = LocalExecutor(2)
    try:
        states = run_ensemble(problem, out, ex, say=lambda s: None, stop_after=1)
        assert [s.iteration for s in states] == [1, 1]
        for f in (member_dir(out, 1) / "checkpoints").glob("iter_001.pt*"):
            f.unlink()
        said: list[str] = []
        states = run_ensemble(problem, out, ex, say=said.append)
    finally:
        ex.close()
    assert [s.iteration for s in states] == [2, 2]
    assert any("lockstep" in s for s in said)
    _assert_same_member_files(sequential, out, 2)


def test_lockstep_is_refused_where_it_cannot_run():
    """Lockstep under Dask (the fits read the run directory), or with a fit on more than one
    thread (fit_threads: 0 resolves to the 2 local workers' cores), is refused in one line;
    sequential runs anywhere."""
    from dataclasses import replace
    from types import SimpleNamespace

    from gps_casadi.learning.ensemble import ensemble_schedule
    from gps_casadi.util.parallel import DaskExecutor, SerialExecutor

    dask = DaskExecutor.__new__(DaskExecutor)  # no cluster needed: the schedule reads the type only
    dask.workers = 4
    lockstep, sequential = _ensemble_problem("lockstep"), _ensemble_problem("sequential")
    assert ensemble_schedule(lockstep, SimpleNamespace(workers=2)) == "lockstep"
    assert ensemble_schedule(lockstep, SerialExecutor()) == "lockstep"
    assert ensemble_schedule(sequential, dask) == "sequential"
    with pytest.raises(InputError, match="gps.ensemble_schedule: expected sequential under a Dask scheduler"):
        ensemble_schedule(lockstep, dask)
    threaded = lockstep.with_settings(execution=replace(lockstep.settings.execution, fit_threads=0))
    with pytest.raises(InputError, match="fit plan is 2 thread"):
        ensemble_schedule(threaded, SimpleNamespace(workers=2))


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ("  ensemble_schedule: lockstep\n", r"gps.ensemble_schedule: gps.ensemble is 1 .* unused"),
        (
            "  ensemble: 2\n  ensemble_schedule: lockstep\n",
            r"gps.ensemble_schedule: lockstep .* expected execution.fit_threads 1 and device cpu or auto, got 2",
        ),
    ],
)
def test_unusable_ensemble_schedule_is_refused_at_load(tmp_path, extra, message):
    spec = TINY.read_text().replace("  seed: 0\n", "  seed: 0\n" + extra, 1)
    if "ensemble: 2" in extra:
        spec = spec.replace("  workers: 0 ", "  fit_threads: 2\n  workers: 0 ", 1)
    (tmp_path / "bad.yaml").write_text(spec.replace("../../models/", str(REPO / "models") + "/"))
    with pytest.raises(SpecError, match=message):
        load_problem(tmp_path / "bad.yaml")
