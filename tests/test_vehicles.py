"""The three example vehicles (models/ + problems/*_quick.yaml) through the CLI: `run` (a tiny
GPS), then `solve` of the test set from straight-line and from the trained policy. Converged
solutions pass the solve_ivp node check, and the policy start needs fewer PTR iterations."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gps_casadi.cli.main import main
from gps_casadi.dynamics.verify import node_defects
from gps_casadi.formats.trajectories import load_trajectories
from gps_casadi.spec.problem import load_problem

REPO = Path(__file__).resolve().parents[1]
VEHICLES = ["lander_quick", "quadrotor_quick", "rover_mintime_quick"]


@pytest.mark.parametrize("name", VEHICLES)
def test_vehicle_quick_pipeline(tmp_path, name):
    problem_file = REPO / "problems" / f"{name}.yaml"
    p = load_problem(problem_file)
    run = tmp_path / "run"
    assert main(["--quiet", "run", str(problem_file), "--out", str(run), "--workers", "1"]) == 0
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["gps_iterations"] == p.gps.max_iterations and np.isfinite(metrics["test_ivp"]["cost"])
    if p.free_t_f is not None:  # the policy predicts the time: rollouts on its own horizon
        assert p.free_t_f.min <= metrics["test_ivp"]["t_f"] <= p.free_t_f.max
        _check_free_time_imitation(p, run)
    iterations = {}
    for init in ("straight-line", str(run)):
        out = tmp_path / f"{Path(init).name}.npz"
        assert (
            main(
                [
                    "--quiet",
                    "solve",
                    str(problem_file),
                    "--set",
                    "test",
                    "--workers",
                    "1",
                    "--init",
                    init,
                    "--out",
                    str(out),
                ]
            )
            == 0
        )
        d = load_trajectories(out, p)
        assert d["converged"].all(), (init, d["status"])
        for i in range(len(d["X"])):
            t_f = float(d["t_f"][i]) if "t_f" in d else None
            # PTR's RK4 map (ν ≤ ε_ν) against DOP853: RK4's own error on the converged inputs, 1.3e-5
            # on one rover state from the GPS policy of decision record 0036
            assert node_defects(p, d["X"][i], d["U"][i], t_f=t_f).max() <= 2e-5
        iterations[init] = d["iterations"].mean()
    assert iterations[str(run)] < iterations["straight-line"], iterations
    _check_export(p, run, tmp_path)


def _check_export(p, run: Path, tmp_path: Path) -> None:
    """Issue 13 on every example vehicle: `export-c` of the run compiles warning-free with the
    strict flags, and its rollout from the test states equals `rollout --integrator rk4`."""
    from test_export_c import _build, _c_rollouts

    from gps_casadi.spec.states import write_states_csv

    out = tmp_path / "c"
    assert main(["--quiet", "export-c", str(run), "--out", str(out), "--name", "veh"]) == 0
    exe, _lib = _build(out, "veh")
    X0 = p.sets["test"].states
    codes, Xc, Uc, Tc = _c_rollouts(exe, X0, p.K, p.model.nx, p.model.nu)
    assert codes == [0] * len(X0)
    csv = tmp_path / "test_states.csv"
    write_states_csv(csv, p.model, X0)
    npz = tmp_path / "rk4.npz"
    assert main(["--quiet", "rollout", str(run), "--states", str(csv), "--integrator", "rk4", "--out", str(npz)]) == 0
    d = load_trajectories(npz, p)
    np.testing.assert_allclose(Xc, d["X"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(Uc, d["U"], rtol=0, atol=1e-9)
    if p.free_t_f is not None:
        np.testing.assert_allclose(Tc, d["t_f"], rtol=0, atol=1e-9)


def _check_free_time_imitation(p, run: Path) -> None:
    """The imitation baseline with a free final time: trained by `run` with a time head fitted to
    the training solutions' t_f, its solve_ivp rollouts on horizons within [min, max], and its rows
    in `evaluate`'s Table 2 and Table 3."""
    from gps_casadi.learning.network import load_policy

    imitation, _ = load_policy(run / "imitation.pt", p.model.nx, p.model.nu)
    assert imitation.time_head is not None
    with np.load(run / "datasets.npz") as f:
        T_train = f["train_ptr_T"]
        assert T_train.shape == (len(f["train"]),) and np.all((p.free_t_f.min <= T_train) & (T_train <= p.free_t_f.max))
        # the head reproduces the solutions' times on the training states (ridge: not exactly)
        np.testing.assert_allclose(imitation.time_head(f["train"]), T_train, rtol=0.05)
    ev = json.loads((run / "evaluation" / "metrics.json").read_text())
    assert "imitation" in ev["policies"]
    for name in ("validation", "test"):
        t_f = ev["table2"][name]["imitation"]["deployed"]["t_f"]
        assert p.free_t_f.min <= t_f["mean"] <= t_f["max"] <= p.free_t_f.max, t_f
        gps = ev["table2"][name]["gps"]["deployed"]["t_f"]
        assert p.free_t_f.min <= gps["mean"] <= gps["max"] <= p.free_t_f.max, gps
    row = ev["table3"]["per_initializer"]["imitation"]
    assert row["best"]["n"] == len(ev["table3"]["per_initializer"]["straight-line"]["best_iterations"])
    assert row["default"]["n_success"] > 0


DEFAULT_PROBLEMS = [REPO / "problems" / f"{n}.yaml" for n in VEHICLES] + [
    REPO / "tests" / "data" / "point2d_problem.yaml"
]


def test_schema_defaults_are_auto_scaling_and_the_adaptive_trust_region():
    """What a new problem gets (decision record 0022 in docs/decisions/), problems/rocket.yaml
    included; the paper's rocket files pin the paper's algorithm, unscaled with the fixed w_tr,
    for its golden iterates and figures."""
    from gps_casadi.spec.settings import PTRSettings

    s = PTRSettings()
    assert (s.scaling, s.trust_region, s.adaptive.merit) == ("auto", "adaptive", "lagrangian")  # record 0033
    assert (s.w_tr, s.w_nu, s.eps_nu, s.eps_tr) == (1.0, 1e4, 1e-6, 1e-3)
    rocket = load_problem(REPO / "problems" / "rocket.yaml")
    assert (rocket.ptr.scaling, rocket.ptr.trust_region) == ("auto", "adaptive")
    for f in ("problems/rocket_paper.yaml", "problems/rocket_quick.yaml", "tests/data/rocket_tiny.yaml"):
        p = load_problem(REPO / f)
        assert (p.ptr.scaling, p.ptr.trust_region) == ("none", "fixed"), f


@pytest.mark.parametrize("problem_file", DEFAULT_PROBLEMS, ids=lambda f: f.stem)
def test_default_weights_converge_from_straight_line_in_both_stops(problem_file):
    """Issue 11: every test and validation state, PTR from straight-line with the schema's
    weights (the vehicles' files set none), paper and optimal stop; the returned iterates meet the
    nonlinear dynamics (solve_ivp node defects) and the optimal stop costs no more than the
    paper's (to 1e-5 relative). Decision record 0022 measured the same (docs/results/2026-12-15/defaults.md)."""
    from gps_casadi.scp.initial import interpolation
    from gps_casadi.scp.ptr import solve_ptr
    from gps_casadi.scp.workspace import compile_problem, problem_discretizer
    from gps_casadi.spec.settings import PTRSettings

    p = load_problem(problem_file)
    d = PTRSettings()
    assert (p.ptr.w_tr, p.ptr.w_nu, p.ptr.eps_nu, p.ptr.eps_tr) == (d.w_tr, d.w_nu, d.eps_nu, d.eps_tr)
    assert (p.ptr.scaling, p.ptr.trust_region) == ("auto", "adaptive")
    disc, _ = problem_discretizer(p)
    init = interpolation(p, "straight-line")
    states = [x for s in ("test", "validation") if s in p.sets for x in p.sets[s].states]
    for stop in ("paper", "optimal"):
        ptr = p.ptr.with_overrides(stop=stop)
        sub = compile_problem(p, ptr).sub
        for x0 in states:
            r = solve_ptr(p, disc, sub, x0, *init.guess(x0), ptr)
            assert r.converged, (stop, x0, r.status, r.iterations)
            assert node_defects(p, r.X, r.U, t_f=r.t_f).max() <= 1e-5, (stop, x0)
            if stop == "optimal" and r.X_paper is not None:
                # within the streak's drift (patience × rel_cost_tol) where the paper's iterate
                # is the optimum already (the rover: 2e-6 above it on one state)
                J_paper = p.cost(r.X_paper, r.U_paper, r.t_f_paper)
                assert p.cost(r.X, r.U, r.t_f) <= J_paper + 1e-5 * abs(J_paper)
