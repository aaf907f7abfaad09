"""gps.train.polish_weights (decision record 0056): the polish's rows weighted by their node's
share of the closed-loop sensitivity of the final conditions; the weighted fit; the refusal
where there is no polish."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from gps_casadi.errors import GpsCasadiError
from gps_casadi.learning.gps import GPSRun, lqr_weights, problem_scaling, read_sample_rows, read_samples
from gps_casadi.learning.network import Policy, fit, load_policy, make_optimizer, torch_load
from gps_casadi.learning.sensitivity import closed_loop_shares, node_weights
from gps_casadi.scp.workspace import problem_discretizer
from gps_casadi.spec.problem import load_problem
from gps_casadi.util.parallel import SerialExecutor

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "tests" / "data" / "rocket_tiny.yaml"


def test_open_loop_integrator_shares_evenly_and_a_deadbeat_loop_all_at_the_last_applied_node():
    """x_{k+1} = x_k + u_k: without feedback every applied node moves x(t_f) alike (σ_k = 1/(K−1),
    the last node's input is never applied); with the deadbeat gain K = −I every earlier error is
    undone, so only the last applied node is left."""
    n, nx = 5, 2
    A, B = np.repeat(np.eye(nx)[None], n, 0), np.repeat(np.eye(nx)[None], n, 0)
    rows, S_u = np.eye(nx), np.ones(nx)
    even = closed_loop_shares(A, B, np.zeros((n, nx, nx)), rows, S_u)
    np.testing.assert_allclose(even, [*([1 / n] * n), 0.0], rtol=0, atol=1e-15)
    deadbeat = closed_loop_shares(A, B, -np.repeat(np.eye(nx)[None], n, 0), rows, S_u)
    np.testing.assert_array_equal(deadbeat, [0, 0, 0, 0, 1, 0])
    # a fixed component no input reaches is left out of the mean, the others' shares kept
    B2 = B.copy()
    B2[:, 1, 1] = 0.0
    np.testing.assert_allclose(closed_loop_shares(A, B2, np.zeros((n, nx, nx)), rows, S_u), even, rtol=0, atol=1e-15)


def test_node_weights_along_solved_references_have_mean_one_and_half_on_the_last_node(tiny_run):
    """On the tiny run's references: K weights of mean 1, ½ on the unapplied last node, and the
    largest on the last applied one (the teacher's feedback corrects what comes before it)."""
    p = load_problem(TINY)
    disc, _ = problem_discretizer(p)
    ckpt = torch_load(sorted((tiny_run / "checkpoints").glob("iter_*.pt"))[-1])
    w = node_weights(p, disc, ckpt["X"].numpy(), ckpt["U"].numpy(), lqr_weights(p), problem_scaling(p))
    assert w.shape == (p.K,) and abs(w.mean() - 1.0) < 1e-12
    assert w[-1] == 0.5 and np.all(w >= 0.5)
    assert int(np.argmax(w)) == p.K - 2


def test_node_weights_of_a_free_final_time_linearize_at_each_references_own_t_f():
    """A free t_f (the minimum-time rover): each reference is linearized at its own final time;
    the weights keep mean 1 and ½ on the last node, and depend on the final times given."""
    from gps_casadi.scp.initial import interpolation

    p = load_problem(REPO / "problems" / "rover_mintime_quick.yaml")
    assert p.free_t_f is not None
    disc, _ = problem_discretizer(p)
    init = interpolation(p, "straight-line")
    X, U = map(np.stack, zip(*(init.guess(x) for x in p.sets["test"].states[:3]), strict=True))
    w = node_weights(p, disc, X, U, lqr_weights(p), problem_scaling(p), np.full(3, 10.0))
    assert w.shape == (p.K,) and abs(w.mean() - 1.0) < 1e-12 and w[-1] == 0.5
    other = node_weights(p, disc, X, U, lqr_weights(p), problem_scaling(p), np.full(3, 4.0))
    assert not np.allclose(w, other)


def test_unit_weights_fit_bit_for_bit_the_plain_fit_and_zero_weights_drop_rows():
    """w = 1 is the plain MSE bit for bit (1.0 · e² = e²); w = 0 leaves a row out: two labels for
    one state, the first weighted 1 and the second 0, fit the first."""
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(64, 3)), rng.normal(size=(64, 2))

    def fitted(weights, x=x, u=u, steps=30):
        torch.manual_seed(0)
        pol = Policy(3, 2, [8])
        pol.set_normalization(x, u)
        res = fit(pol, make_optimizer(pol, 1e-2), x, u, steps, 16, 1e-2, 1e-3, 0, weights=weights)
        return pol, res

    plain, r0 = fitted(None)
    ones, r1 = fitted(np.ones(len(x)))
    assert r0.loss_last == r1.loss_last
    for a, b in zip(plain.state_dict().values(), ones.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    xs = np.repeat(x[:2], 32, 0)  # two states, each with two labels: the unweighted fit lands between them
    us = np.where(np.arange(64)[:, None] % 2 == 0, 1.0, -1.0) * np.array([1.0, -1.0])
    pol, _ = fitted(np.tile([1.0, 0.0], 32), xs, us, steps=400)
    got = pol(x[:2])
    np.testing.assert_allclose(got, np.tile([1.0, -1.0], (2, 1)), atol=0.1)
    with pytest.raises(ValueError, match=r"expected 64 finite weights >= 0, got shape \(64,\), min -1"):
        fitted(-np.ones(len(x)))


def test_sample_rows_carry_their_node_index(tmp_path):
    """read_sample_rows: the rows of read_samples, each with its node k (the paper's flattening)."""
    from gps_casadi.learning.gps import SamplesFile

    X, U = np.arange(2 * 4 * 3.0).reshape(2, 4, 3), np.arange(2 * 4 * 1.0).reshape(2, 4, 1)
    np.savez(tmp_path / "s.npz", X=X, U=U)
    files = [SamplesFile(tmp_path / "s.npz", 1, 0, None)]
    xs, us, ks = read_sample_rows(files)
    np.testing.assert_array_equal(ks, [0, 1, 2, 3, 0, 1, 2, 3])
    for a, b in zip((xs, us), read_samples(files), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(xs[ks == 2], X[:, 2])


def test_sensitivity_polish_weights_the_rows_records_the_weights_and_resumes_bitwise(tmp_path):
    p = load_problem(TINY)
    tr = replace(p.gps.train, polish_steps=200, polish_weights="sensitivity")
    q = p.with_settings(gps=replace(p.gps, train=tr))
    GPSRun(q, tmp_path / "w", SerialExecutor(), say=lambda s: None).run()
    info = json.loads((tmp_path / "w" / "polish.json").read_text())
    assert info["weights"] == "sensitivity" and len(info["node_weights"]) == p.K
    assert abs(np.mean(info["node_weights"]) - 1.0) < 1e-5 and info["node_weights"][-1] == 0.5
    u = p.with_settings(gps=replace(p.gps, train=replace(tr, polish_weights="uniform")))
    GPSRun(u, tmp_path / "u", SerialExecutor(), say=lambda s: None).run()
    plain = json.loads((tmp_path / "u" / "polish.json").read_text())
    assert "node_weights" not in plain and plain["rows"] == info["rows"]
    weighted = load_policy(tmp_path / "w" / "policy.pt")[0].state_dict()
    uniform = load_policy(tmp_path / "u" / "policy.pt")[0].state_dict()
    assert any(not torch.equal(weighted[k], uniform[k]) for k in weighted)
    GPSRun(q, tmp_path / "cut", SerialExecutor(), say=lambda s: None).run(stop_after=q.gps.max_iterations - 1)
    GPSRun(q, tmp_path / "cut", SerialExecutor(), say=lambda s: None).run(resume=True)
    resumed = load_policy(tmp_path / "cut" / "policy.pt")[0].state_dict()
    assert all(torch.equal(weighted[k], resumed[k]) for k in weighted)


def test_applied_polish_leaves_out_the_last_nodes_rows_whose_input_is_never_applied(tmp_path):
    """``applied``: the rows of nodes 0..K−2 only, (K−1)/K of the uniform polish's."""
    p = load_problem(TINY)
    rows = {}
    for mode in ("uniform", "applied"):
        tr = replace(p.gps.train, polish_steps=50, polish_weights=mode)
        GPSRun(
            p.with_settings(gps=replace(p.gps, train=tr)), tmp_path / mode, SerialExecutor(), say=lambda s: None
        ).run()
        info = json.loads((tmp_path / mode / "polish.json").read_text())
        assert info["weights"] == mode and "node_weights" not in info
        rows[mode] = info["rows"]
    assert rows["applied"] * p.K == rows["uniform"] * (p.K - 1)


@pytest.mark.parametrize(
    ("train", "why"),
    [
        ("{polish_steps: 0, polish_weights: sensitivity}", "polish_steps is 0"),
        ("{polish_weights: sensitivity}", "auto, none with ptr.scaling: none"),
    ],
)
def test_sensitivity_weights_are_refused_without_a_polish(tmp_path, train, why):
    base = REPO / "problems" / "rocket.yaml" if "0" in train else TINY
    f = tmp_path / "problem.yaml"
    f.write_text(f"extends: {base}\ngps:\n  train: {train}\n")
    with pytest.raises(GpsCasadiError, match=f"gps.train.polish_weights: expected uniform, got sensitivity: .*{why}"):
        load_problem(f)
