"""The policy fit's levers (decision record 0037): precision, device and threads of the fit, the
float64 policy it deploys, Adam's state in the checkpoints, and the refusal of a missing CUDA."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from gps_casadi.errors import InputError
from gps_casadi.learning.gps import GPSRun
from gps_casadi.learning.network import (
    FitPlan,
    Policy,
    Trainer,
    fit,
    fit_plan,
    idle_cores,
    load_policy,
    problem_fit_plan,
    save_policy,
)
from gps_casadi.pipeline.experiment import run_experiment
from gps_casadi.spec.problem import Problem, load_problem
from gps_casadi.util.parallel import DaskExecutor, SerialExecutor

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "tests" / "data" / "rocket_tiny.yaml"  # ptr.scaling: none, the paper's fit
SCALED = REPO / "problems" / "quadrotor_quick.yaml"  # ptr.scaling: auto (the schema's default)


def _with(p: Problem, precision: str | None = None, **execution) -> Problem:
    """``p`` with ``gps.train.precision`` and ``execution`` fields replaced."""
    gps = p.gps if precision is None else replace(p.gps, train=replace(p.gps.train, precision=precision))
    return p.with_settings(gps=gps, execution=replace(p.settings.execution, **execution))


def _linear_data(n: int = 4000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n pairs (x, W x + c) of one fixed linear map, x drawn under ``seed``."""
    W = np.random.default_rng(0).standard_normal((3, 5))
    x = np.random.default_rng(seed + 1).standard_normal((n, 5))
    return x, x @ W.T + np.array([1.0, -2.0, 0.5])


def _policy(x: np.ndarray, u: np.ndarray, hidden: list[int]) -> Policy:
    torch.manual_seed(0)
    pol = Policy(x.shape[1], u.shape[1], hidden)
    pol.set_normalization(x, u)
    return pol


def test_auto_is_the_papers_fit_without_scaling_and_float32_with_it(monkeypatch):
    """auto under ptr.scaling: none is float64 on the CPU on one thread (the golden policy's fit);
    under a scaled PTR it is float32, and auto's device is the CPU where torch has no CUDA."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    paper = load_problem(TINY)
    assert paper.ptr.scaling == "none"
    plan = problem_fit_plan(paper, SerialExecutor())
    assert plan == FitPlan("float64", "cpu", 1) and plan.native
    scaled = load_problem(SCALED)
    assert scaled.ptr.scaling != "none"
    assert problem_fit_plan(scaled, SerialExecutor()) == FitPlan("float32", "cpu", 1)
    # a given precision and device are taken as given, in either regime
    assert problem_fit_plan(_with(paper, "float32", device="cpu"), None) == FitPlan("float32", "cpu", 1)
    assert problem_fit_plan(_with(scaled, "float64"), None).native


def test_auto_picks_cuda_under_a_scaled_ptr_only(monkeypatch):
    """Where torch finds CUDA, auto fits there under a scaled PTR, and stays on the CPU with
    ptr.scaling: none (the paper's fit, bit for bit)."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert fit_plan("auto", "auto", 1, paper=False).device == "cuda"
    assert fit_plan("auto", "auto", 1, paper=True) == FitPlan("float64", "cpu", 1)


def test_cuda_without_a_device_is_refused_naming_the_key(monkeypatch, tmp_path):
    """execution.device: cuda on a machine where torch finds none: a one-line InputError naming
    the file and the key, before `run` writes anything, and at the start of GPS (and of the
    imitation baseline's fit)."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    p = _with(load_problem(TINY), device="cuda")
    with pytest.raises(InputError) as exc:
        GPSRun(p, tmp_path / "run", SerialExecutor(), say=lambda s: None)
    msg = str(exc.value)
    assert "\n" not in msg and "execution.device" in msg and "cuda" in msg and "auto or cpu" in msg
    assert msg.startswith(p.file)
    with pytest.raises(InputError, match="execution.device"):
        fit_plan("float32", "cuda", 1, paper=False)
    # `run` refuses it before it writes anything
    with pytest.raises(InputError, match="execution.device"):
        run_experiment(p, tmp_path / "cli_run", workers=1)
    assert not (tmp_path / "cli_run").exists()


def test_fit_threads_zero_is_the_cores_the_workers_leave_idle():
    class FakeClient:
        def nthreads(self) -> dict:
            return {"tcp://elsewhere:1": 8}

    cores = os.cpu_count() or 1
    assert idle_cores(SerialExecutor()) == 1
    assert idle_cores(DaskExecutor(client=FakeClient())) == cores  # the updates ran on the cluster
    pool = type("Pool", (), {"workers": 64})()
    assert idle_cores(pool) == cores  # never more threads than local cores
    assert fit_plan("float64", "cpu", 0, paper=True, executor=SerialExecutor()).threads == 1
    assert fit_plan("float64", "cpu", 3, paper=True).threads == 3


def test_fit_threads_auto_gives_gps_its_idle_cores_and_shared_fits_one(monkeypatch, tmp_path):
    """``execution.fit_threads: auto`` (the default, decision record 0065): GPS's own fits under a
    scaled PTR take the cores the workers leave idle (as 0); the paper's native float64 fit, the
    imitation baseline and an ensemble's lockstep members (``alone`` False) take one thread."""
    from gps_casadi.spec.settings import ExecutionSettings

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(os, "cpu_count", lambda: 4)
    assert ExecutionSettings().fit_threads == "auto"
    pool = type("Pool", (), {"workers": 2})()
    assert fit_plan("auto", "auto", "auto", paper=False, executor=pool) == FitPlan("float32", "cpu", 2)
    assert fit_plan("auto", "auto", "auto", paper=False, executor=pool, alone=False).threads == 1
    assert fit_plan("auto", "auto", "auto", paper=True, executor=pool) == FitPlan("float64", "cpu", 1)
    assert fit_plan("float64", "cpu", "auto", paper=False, executor=pool).threads == 1  # the native path
    assert fit_plan("float32", "cpu", "auto", paper=False, executor=SerialExecutor()).threads == 1
    assert fit_plan("float32", "cpu", 0, paper=False, executor=pool, alone=False).threads == 2  # 0: every fit
    scaled = load_problem(SCALED)
    assert scaled.settings.execution.fit_threads == "auto"
    assert GPSRun(scaled, tmp_path / "alone", pool).trainer.plan.threads == 2
    assert GPSRun(scaled, tmp_path / "lockstep", pool, fit_alone=False).trainer.plan.threads == 1
    from gps_casadi.learning.ensemble import _member_run

    member = _member_run(scaled, tmp_path / "ensemble", pool, 0, lambda _: None, None, alone=False)
    assert member.trainer.plan.threads == 1  # what _lockstep builds its members with


def test_native_trainer_is_the_papers_fit_bit_for_bit():
    """FitPlan() trains the policy's own parameters exactly as :func:`fit` does."""
    x, u = _linear_data(1000)
    a, b = _policy(x, u, [16, 16]), _policy(x, u, [16, 16])
    fit(a, torch.optim.Adam(a.parameters(), lr=1e-3, fused=True), x, u, 300, 64, 1e-3, 1e-4, seed=5)
    t = Trainer(b, 1e-3)
    assert t.net is b.net
    t.fit(x, u, 300, 64, 1e-3, 1e-4, seed=5)
    for pa, pb in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(pa, pb)


def test_float32_fit_learns_as_float64_and_deploys_float64(tmp_path):
    """A float32 fit of a known linear map reaches float64's accuracy; the policy it deploys is
    float64, its weights the float32 ones widened exactly, written in policy.pt's format."""
    x, u = _linear_data()
    out = {}
    for precision in ("float64", "float32"):
        pol = _policy(x, u, [50, 50, 50])
        res = Trainer(pol, 1e-3, FitPlan(precision, "cpu", 1)).fit(x, u, 3000, 512, 3e-3, 1e-4, seed=0)
        assert res.loss_last < 2e-3 * res.loss_first
        out[precision] = (pol, res)
    pol32, res32 = out["float32"]
    _, res64 = out["float64"]
    assert res32.loss_last == pytest.approx(res64.loss_last, rel=0.3)
    xt, ut = _linear_data(500, seed=1)
    rel = np.sqrt(np.mean((pol32(xt) - ut) ** 2, axis=0)) / ut.std(axis=0)
    assert np.all(rel < 0.03), rel
    for t in pol32.state_dict().values():
        assert t.dtype == torch.float64
    for prm in pol32.net.parameters():
        assert torch.equal(prm.float().double(), prm)  # exactly float32 values
    save_policy(pol32, tmp_path / "policy.pt")
    loaded, data = load_policy(tmp_path / "policy.pt", 5, 3)
    assert all(t.dtype == torch.float64 for t in data["state_dict"].values())
    np.testing.assert_array_equal(loaded(xt), pol32(xt))


def test_float32_adam_state_carries_over_and_reloads_bitwise():
    """Adam's float32 moments go through state_dict/load_state_dict (as a checkpoint carries
    them): a second fit from a restored trainer equals the uninterrupted trainer's second fit."""
    x, u = _linear_data(1000)
    plan = FitPlan("float32", "cpu", 1)
    pol = _policy(x, u, [16, 16])
    t = Trainer(pol, 1e-3, plan)
    t.fit(x, u, 100, 64, 1e-3, 1e-4, seed=1)
    state = t.state_dict()
    moments = [v for s in state["state"].values() for k, v in s.items() if k.startswith("exp_avg")]
    assert moments and all(m.dtype == torch.float32 and m.device.type == "cpu" for m in moments)
    saved = {k: v.clone() for k, v in pol.state_dict().items()}
    t.fit(x, u, 100, 64, 1e-3, 1e-4, seed=2)
    # a new process: the policy from its checkpoint, then the trainer's state
    pol2 = _policy(x, u, [16, 16])
    pol2.load_state_dict(saved)
    t2 = Trainer(pol2, 1e-3, plan)
    t2.load_state_dict(state)
    t2.fit(x, u, 100, 64, 1e-3, 1e-4, seed=2)
    for a, b in zip(pol.parameters(), pol2.parameters(), strict=True):
        assert torch.equal(a, b)


def test_threads_are_the_fits_only_and_give_the_same_fit():
    """fit_threads: the fit runs on that many threads, the process returns to one after it; two
    threads fit the same network to rounding."""
    x, u = _linear_data(2000)
    pols = []
    for threads in (1, 2):
        pol = _policy(x, u, [32, 32])
        Trainer(pol, 1e-3, FitPlan("float64", "cpu", threads)).fit(x, u, 200, 256, 1e-3, 1e-4, seed=3)
        assert torch.get_num_threads() == 1
        pols.append(pol)
    np.testing.assert_allclose(pols[0](x[:50]), pols[1](x[:50]), rtol=1e-6, atol=1e-8)


def test_a_fit_widens_its_threads_when_asked_and_fits_the_same():
    """``threads_at`` (the polish once the spare worker's task has ended, record 0066): asked every
    THREAD_POLL_STEPS steps, its answer sets the threads from that step on, the changes are in the
    result, the process returns to one thread after the fit, and the network is the one a fit on
    constant threads trains (to rounding, as two threads against one)."""
    from gps_casadi.learning import network

    x, u = _linear_data(2000)
    steps = 3 * network.THREAD_POLL_STEPS
    asked: list[int] = []

    def threads_at() -> int:
        asked.append(torch.get_num_threads())
        return 1 if len(asked) < 3 else 2  # the task "ends" before the third poll

    pols, results = [], []
    for schedule in (None, threads_at):
        pol = _policy(x, u, [16, 16])
        fr = Trainer(pol, 1e-3, FitPlan("float32", "cpu", 2)).fit(
            x, u, steps, 64, 1e-3, 1e-4, seed=3, threads=1, threads_at=schedule
        )
        assert torch.get_num_threads() == 1
        pols.append(pol)
        results.append(fr)
    assert asked == [1, 1, 1]  # polled at steps 0, 500, 1000: one thread until the third answer
    assert results[0].thread_changes == ()
    assert results[1].thread_changes == ((2 * network.THREAD_POLL_STEPS, 2),)
    np.testing.assert_allclose(pols[0](x[:50]), pols[1](x[:50]), rtol=1e-5, atol=1e-7)


def test_the_polish_starts_beside_the_spare_task_and_widens_after_it(tmp_path, monkeypatch):
    """GPSRun.polish with a ``spare_busy`` probe: one thread fewer than the plan's while it says
    busy, the plan's from the first poll after; polish.json records the start and the change."""
    import json

    from gps_casadi.learning import network
    from gps_casadi.learning.gps import GPSRun

    monkeypatch.setattr(network, "THREAD_POLL_STEPS", 5)
    seen: dict = {}

    def fake_fit(self, x, u, steps, *args, threads=None, threads_at=None, **kw):
        seen["start"] = threads
        seen["answers"] = [threads_at() for _ in range(3)]
        return network.FitResult(1.0, 0.5, steps, 0.0, ((10, seen["answers"][-1]),))

    monkeypatch.setattr(Trainer, "fit", fake_fit)
    scaled = load_problem(SCALED)
    pool = type("Pool", (), {"workers": 2})()
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    run = GPSRun(scaled, tmp_path / "run", pool)
    assert run.trainer.plan.threads == 2
    flags = iter([True, True, False, False])  # busy at the start and the first poll, then done
    monkeypatch.setattr(GPSRun, "samples_files", lambda self, it: [])
    monkeypatch.setattr("gps_casadi.learning.gps.read_sample_rows", lambda files: (np.zeros((4, 1)),) * 3)
    monkeypatch.setattr(GPSRun, "datasets", lambda self: {"validation": np.zeros((0, 1))})
    monkeypatch.setattr("gps_casadi.learning.gps.rollout", lambda *a, **k: (None, None))
    monkeypatch.setattr("gps_casadi.learning.gps.final_times", lambda *a, **k: None)
    monkeypatch.setattr("gps_casadi.learning.gps.rollout_metrics", lambda *a, **k: {"cost": 0.0})
    info = run.polish(0, spare_busy=lambda: next(flags))
    assert seen == {"start": 1, "answers": [1, 2, 2]}
    assert info["threads"] == 1 and info["thread_changes"] == [[10, 2]]
    assert json.loads(run.run_dir.polish.read_text())["thread_changes"] == [[10, 2]]


def test_float32_gps_run_resumes_bitwise(tmp_path):
    """gps.train.precision: float32: a run stopped after one iteration and resumed ends on the
    uninterrupted run's policy bit for bit (Adam's float32 state is in the checkpoint), and
    policy.pt holds float64 tensors."""
    p = _with(load_problem(TINY), "float32")
    ex = SerialExecutor()
    GPSRun(p, tmp_path / "full", ex, say=lambda s: None).run()
    GPSRun(p, tmp_path / "cut", ex, say=lambda s: None).run(stop_after=1)
    GPSRun(p, tmp_path / "cut", ex, say=lambda s: None).run(resume=True)
    full = torch.load(tmp_path / "full" / "policy.pt", weights_only=True)["state_dict"]
    cut = torch.load(tmp_path / "cut" / "policy.pt", weights_only=True)["state_dict"]
    assert full.keys() == cut.keys()
    for k in full:
        assert full[k].dtype == torch.float64 and torch.equal(full[k], cut[k]), k
    ckpt = torch.load(tmp_path / "full" / "checkpoints" / "iter_001.pt", weights_only=True)
    assert any(v.dtype == torch.float32 for s in ckpt["optimizer"]["state"].values() for v in s.values())


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
def test_cuda_fit_deploys_a_cpu_float64_policy():
    x, u = _linear_data(2000)
    pol = _policy(x, u, [32, 32])
    t = Trainer(pol, 1e-3, FitPlan("float32", "cuda", 1))
    res = t.fit(x, u, 500, 256, 3e-3, 1e-4, seed=0)
    assert res.loss_last < 0.1 * res.loss_first
    assert all(p.device.type == "cpu" and p.dtype == torch.float64 for p in pol.parameters())
    assert all(v.device.type == "cpu" for s in t.state_dict()["state"].values() for v in s.values())


def test_float32_imitation_baseline_deploys_float64(tmp_path):
    """The imitation baseline fits through the same Trainer: in float32 its imitation.pt holds
    float64 weights that are float32 values, and two fits give the same bits."""
    from gps_casadi.learning.imitation import train_imitation

    p = _with(load_problem(TINY), "float32")
    ex = SerialExecutor()
    data = GPSRun(p, tmp_path / "gps", ex, say=lambda s: None).datasets()
    weights = []
    for name in ("a", "b"):
        train_imitation(p, tmp_path / name, data, ex, say=lambda s: None)
        sd = torch.load(tmp_path / name / "imitation.pt", weights_only=True)["state_dict"]
        assert all(t.dtype == torch.float64 for t in sd.values())
        assert all(torch.equal(t.float().double(), t) for k, t in sd.items() if k.startswith("net."))
        weights.append(sd)
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
