"""No option is silently dropped: options × horizon kinds × initializers.

Every option below is written in the model or problem file of the minimum-time point mass
(``tests/data/point2d_mintime*.yaml``, with its horizon fixed at 4.45 s or free in [1, 10] s)
and solved by PTR from each initializer: straight-line, slerp, a waypoint CSV, a trajectory
``.npz`` and a policy (an untrained network: what PolicyInitializer rolls out does not need to
be good). For every combination the option either changes what PTR does (the run's iterates,
its cost, its stop, or the subproblem's rows), compared with the same file without it, or the
file is refused at load time with one line naming the file, the key and why (a setting no
path would read: ``ptr.adaptive`` with a fixed trust region, ``ptr.quaternion_final`` without a
quaternion fixed at t_f, ``ptr.buffers: true`` without a non-convex row; ``continuous`` where
its rows cannot mean what it says).

An option that belongs to another one is compared with that one set in both files
(``ptr.optimal`` with ``stop: optimal``; ``eps_nu`` where ν is not driven to 0 by w_ν), and an
option that acts only in a case the baseline does not reach, in that case in both files:
``ptr.restart`` and ``ptr.max_restarts`` (record 0040) on a target out of reach
(:data:`UNREACHABLE`), where PTR ends every run, from every initializer, in the infeasible stall
the restart is for (``test_restart_fires_when_on_and_auto_follows_the_trust_region``).
One option acts on one kind of initializer only, by its definition: ``ptr.guess_input`` is the
input guess of the interpolating initializers (straight-line, slerp, waypoints); a trajectory
file and a policy bring their own inputs, which the test checks are the ones used.

The GPS path builds its subproblem from the same discretizer and layout (learning/gps.py), so
the rows an option adds are checked there too (``test_gps_subproblem_has_the_between_node_rows``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from gps_casadi.dynamics.discretize import load_discretizer
from gps_casadi.errors import SpecError
from gps_casadi.scp.initial import GuessFile, interpolation
from gps_casadi.scp.ptr import PTRResult, solve_ptr
from gps_casadi.scp.subproblem import Subproblem
from gps_casadi.spec.problem import Problem, load_problem

DATA = Path(__file__).resolve().parent / "data"
MODEL = (DATA / "point2d_mintime.yaml").read_text()
PROBLEM = (DATA / "point2d_mintime_problem.yaml").read_text()
FLAG = ", continuous: true"
BASE_MODEL = MODEL.replace(FLAG, "")  # the baseline holds the circle at the nodes only
FREE = "t_f: {min: 1.0, max: 10.0, guess: 5.0}"
FIXED = "t_f: 4.45"
PTR_LINE = 'ptr:\n  guess_input: "[0.1, 0.1]"\n'
# rest to rest over |(5, 5)| = 7.07 m at |a| ≤ 0.2 m/s² takes at least 2 √(7.07 / 0.2) = 11.9 s,
# beyond t_f (4.45 s, or at most 10 s): the least residual ν > 0 of the linearization is where
# PTR stalls, the infeasible stall of ptr.restart (two restarts per run within its 50 iterations)
UNREACHABLE = "parameters: {a_max: 0.2}\n"


@dataclass(frozen=True)
class Option:
    """An option as an edit of the baseline's files; ``refused`` holds the words of its refusal."""

    name: str
    model: str = BASE_MODEL
    ptr: str = ""  # lines added under ptr:
    guess_input: str | None = None  # replaces the baseline's "[0.1, 0.1]"
    refused: str | None = None
    refused_in: str = "point2d_mintime.yaml"  # the file the refusal names
    inputs_only: bool = False  # acts on the interpolating initializers' inputs only
    base_ptr: str = ""  # lines under ptr: of the baseline too (an option of the optimal stop)
    horizon: str | None = None  # replaces the horizon's K and substeps
    base_problem: str = ""  # top-level lines of the baseline's problem file too (the case it acts in)


OPTIONS = [
    Option("continuous", model=MODEL),
    Option("ptr.buffers", ptr="  buffers: false\n"),
    Option("ptr.scaling", ptr="  scaling: none\n"),
    Option("ptr.trust_region", ptr="  trust_region: fixed\n"),
    Option("ptr.stop", ptr="  stop: optimal\n"),
    Option("ptr.w_tr", ptr="  w_tr: 30.0\n"),
    Option("ptr.eps_tr", ptr="  eps_tr: 0.3\n"),
    Option("ptr.max_iterations", ptr="  max_iterations: 2\n"),
    Option("ptr.guess_input", guess_input="[0.8, -0.6]", inputs_only=True),
    Option("ptr.w_nu", ptr="  w_nu: 10.0\n"),
    # with w_ν = 0.1 the virtual control stays near 2 (ε_ν = 1e-6 never holds): ε_ν decides the stop
    Option("ptr.eps_nu", ptr="  eps_nu: 10.0\n", base_ptr="  w_nu: 0.1\n"),
    Option("ptr.nu_scale", ptr="  nu_scale: 0.01\n"),
    Option("ptr.adaptive", ptr="  adaptive: {relax_above: 0.5, grow: 3.0}\n"),
    Option("ptr.scaling (explicit)", ptr="  scaling: {x: {px: 10.0, py: 10.0}, cost: 2.0}\n"),
    Option("ptr.clarabel", ptr="  clarabel: {tol_gap_abs: 1.0e-4, tol_gap_rel: 1.0e-4}\n"),
    Option("ptr.optimal", ptr="  optimal: {patience: 1, rel_cost_tol: 1.0e-3}\n", base_ptr="  stop: optimal\n"),
    # against the baseline's auto: on with the adaptive trust region, off with the fixed one
    Option("ptr.restart", ptr="  restart: off\n", base_problem=UNREACHABLE),
    Option(
        "ptr.restart (fixed trust region)",
        ptr="  restart: on\n",
        base_ptr="  trust_region: fixed\n",
        base_problem=UNREACHABLE,
    ),
    Option("ptr.max_restarts", ptr="  max_restarts: 1\n", base_problem=UNREACHABLE),
    Option("horizon.substeps", horizon="K: 12, substeps: 5"),
    Option("horizon.K", horizon="K: 16, substeps: 2"),
    Option(
        "continuous at some nodes",
        model=MODEL.replace("where: all, continuous", "where: last, continuous"),
        refused="constraints.keep_out.continuous: holds the constraint between every pair of nodes, which "
        "needs where: all (or all_but_last), got where: last",
    ),
    Option(
        "ptr.adaptive with a fixed trust region",
        ptr="  trust_region: fixed\n  adaptive: {grow: 3.0}\n",
        refused="ptr.adaptive: a setting of the adaptive trust region, but ptr.trust_region is fixed: it "
        "would be unused",
        refused_in="problem.yaml",
    ),
    Option(
        "ptr.quaternion_final without a quaternion",
        ptr="  quaternion_final: all\n",
        refused="ptr.quaternion_final: no unit quaternion is fixed at t_f (boundary.final): it would be unused",
        refused_in="problem.yaml",
    ),
    Option(
        "ptr.restart neither on, off nor auto",
        ptr="  restart: sometimes\n",
        refused="ptr.restart: must be true, false or auto, got 'sometimes'",
        refused_in="problem.yaml",
    ),
    Option(
        "ptr.max_restarts with the restart off",
        ptr="  restart: off\n  max_restarts: 1\n",
        refused="ptr.max_restarts: ptr.restart is off, so PTR never restarts: it would be unused",
        refused_in="problem.yaml",
    ),
    Option(
        "ptr.max_restarts with the fixed trust region's auto restart",
        ptr="  trust_region: fixed\n  max_restarts: 1\n",
        refused="ptr.max_restarts: ptr.restart is auto, off with the fixed trust region, so PTR never restarts: "
        "it would be unused",
        refused_in="problem.yaml",
    ),
    Option(
        "ptr.restart on with no restart allowed",
        ptr="  restart: on\n  max_restarts: 0\n",
        refused="ptr.restart: ptr.max_restarts is 0, so PTR never restarts: it would be unused",
        refused_in="problem.yaml",
    ),
    Option(
        "ptr.buffers without a non-convex row",
        model="\n".join(line for line in BASE_MODEL.splitlines() if "keep_out" not in line) + "\n",
        ptr="  buffers: true\n",
        refused="ptr.buffers: the model has no non-convex constraint, so no row to buffer: it would be unused",
        refused_in="problem.yaml",
    ),
    Option(
        "continuous with time-varying dynamics",
        model=MODEL.replace("  v: a\n", "  v: a + [0.01 * sin(t), 0.0]\n"),
        refused="constraints.keep_out.continuous: needs time-invariant dynamics",
    ),
]
HORIZONS = ["fixed", "free"]
INITIALIZERS = ["straight-line", "slerp", "waypoints", "file", "policy"]
X0 = np.zeros(4)


def _texts(option: Option, horizon: str) -> tuple[str, str]:
    problem = PROBLEM.replace(FREE, FIXED) if horizon == "fixed" else PROBLEM
    assert FREE in PROBLEM and PTR_LINE in problem and "K: 12, substeps: 2" in problem
    if option.horizon is not None:
        problem = problem.replace("K: 12, substeps: 2", option.horizon)
    ptr = PTR_LINE if option.guess_input is None else PTR_LINE.replace("[0.1, 0.1]", option.guess_input)
    return option.model, problem.replace(PTR_LINE, ptr + option.base_ptr + option.ptr) + option.base_problem


@pytest.fixture(scope="module")
def load(tmp_path_factory):
    """``load(model_text, problem_text)``: the problem and its discretizer, once per pair, from
    files in a folder of this module's."""
    root = tmp_path_factory.mktemp("option_matrix")

    @cache
    def _load(model: str, problem: str) -> tuple[Problem, object]:
        folder = root / f"p{len(list(root.iterdir()))}"
        folder.mkdir()
        (folder / "point2d_mintime.yaml").write_text(model)
        (folder / "problem.yaml").write_text(problem)
        p = load_problem(folder / "problem.yaml")
        disc, _ = load_discretizer(p.model, p.t_f, p.K, p.substeps, free_time=p.free_t_f is not None)
        return p, disc

    _load.root = root  # type: ignore[attr-defined]
    return _load


def _initializer(p: Problem, kind: str, folder: Path):
    """The initializer ``kind`` for problem ``p`` (files written to ``folder``)."""
    if kind in ("straight-line", "slerp"):
        return interpolation(p, kind)
    if kind == "waypoints":
        f = folder / "detour.csv"
        f.write_text("t,px,py\n0,0,0\n2.2,0.5,4.0\n4.45,5,5\n")
        return GuessFile(p, f)
    if kind == "file":
        X, U = interpolation(p, "straight-line").guess(X0)
        bump = 1.5 * np.sin(np.linspace(0, np.pi, p.K))  # a detour to the circle's far side
        X[:, 0] -= bump
        X[:, 1] += bump
        f = folder / "guess.npz"
        extra = {"t_f": 4.6} if p.free_t_f is not None else {}
        np.savez(f, X=X, U=np.full_like(U, 0.2), **extra)
        return GuessFile(p, f)
    import torch

    from gps_casadi.learning.deploy import PolicyInitializer
    from gps_casadi.learning.network import Policy

    torch.manual_seed(3)
    return PolicyInitializer(p, Policy(p.model.nx, p.model.nu, [8], "tanh"), "policy(untrained)")


def _run(p: Problem, disc, init) -> tuple[PTRResult, Subproblem, tuple[np.ndarray, np.ndarray]]:
    guess = init.guess(X0)
    t_f = init.guess_t_f(X0) if p.free_t_f is not None and hasattr(init, "guess_t_f") else None
    sub = Subproblem(p, disc.sym, p.ptr)
    return solve_ptr(p, disc, sub, X0, *guess, p.ptr, t_f=t_f), sub, guess


def _signature(r: PTRResult, sub: Subproblem) -> tuple:
    """What a run did: its stop, iterates and costs, and its subproblem's rows."""
    return (
        r.converged,
        r.iterations,
        r.status,
        tuple(float(rec.cost) for rec in r.records),
        tuple(float(rec.dtr) for rec in r.records),
        None if r.t_f is None else float(r.t_f),
        sub.buffered,
        tuple(sorted({b.name for b in sub.lay.blocks})),
        tuple(rec.restart for rec in r.records),
    )


@pytest.mark.parametrize("initializer", INITIALIZERS)
@pytest.mark.parametrize("horizon", HORIZONS)
@pytest.mark.parametrize("option", OPTIONS, ids=[o.name for o in OPTIONS])
def test_option_is_honoured_or_refused(load, option, horizon, initializer, tmp_path):
    model, problem = _texts(option, horizon)
    if option.refused is not None:
        with pytest.raises(SpecError) as exc:
            load(model, problem)
        (line,) = str(exc.value).splitlines()
        assert line.startswith(str(load.root)) and f"{option.refused_in}:" in line
        assert option.refused in line
        return
    p, disc = load(model, problem)
    p0, disc0 = load(*_texts(Option("baseline", base_ptr=option.base_ptr, base_problem=option.base_problem), horizon))
    r, sub, guess = _run(p, disc, _initializer(p, initializer, tmp_path))
    r0, sub0, guess0 = _run(p0, disc0, _initializer(p0, initializer, tmp_path))
    if option.inputs_only and initializer in ("file", "policy"):
        # the initializer brings its inputs: they, not ptr.guess_input, start PTR (the same run)
        np.testing.assert_array_equal(guess[1], guess0[1])
        assert _signature(r, sub) == _signature(r0, sub0)
        return
    assert _signature(r, sub) != _signature(r0, sub0)


@pytest.mark.parametrize("initializer", INITIALIZERS)
@pytest.mark.parametrize("horizon", HORIZONS)
def test_restart_fires_when_on_and_auto_follows_the_trust_region(load, horizon, initializer, tmp_path):
    """Where PTR stalls infeasibly (:data:`UNREACHABLE`): ``restart: on`` restarts, up to
    ``max_restarts`` (2) times, and its records say why; ``off`` never does; ``auto`` is, bit for
    bit, the run of ``on`` with the adaptive trust region and that of ``off`` with the fixed one
    (record 0040; the rocket files pin ``fixed``)."""

    def run(ptr: str) -> tuple:
        p, disc = load(*_texts(Option("restart", ptr=ptr, base_problem=UNREACHABLE), horizon))
        assert p.ptr.max_restarts == 2
        r, sub, _ = _run(p, disc, _initializer(p, initializer, tmp_path))
        assert not r.converged
        return _signature(r, sub), [rec.restart for rec in r.records if rec.restart]

    for trust, resolved in (("adaptive", "on"), ("fixed", "off")):
        runs = {s: run(f"  trust_region: {trust}\n  restart: {s}\n") for s in ("auto", "on", "off")}
        notes = runs["on"][1]
        assert len(notes) == 2 and all(n.startswith("infeasible stall at iteration") for n in notes), notes
        assert "restart 2 of 2 from the rollout of its inputs" in notes[1]
        assert runs["off"][1] == []
        assert runs["on"][0] != runs["off"][0]
        assert runs["auto"] == runs[resolved], trust


@pytest.mark.parametrize("horizon", HORIZONS)
def test_gps_subproblem_has_the_between_node_rows(load, horizon):
    """GPS's policy-penalized step is written on the layout of the problem's own discretizer:
    with ``continuous`` its rows include the between-node ones, fixed or free t_f."""
    from gps_casadi.scp.subproblem import Penalty

    p, disc = load(*_texts(OPTIONS[0], horizon))
    sub = Subproblem(p, disc.sym, p.ptr)
    names = {b.name for b in sub.lay.blocks}
    assert {"keep_out (between nodes)", "keep_out (closest between nodes)"} <= names
    X, U = interpolation(p, "straight-line").guess(X0)
    t_f = p.t_f if p.free_t_f is not None else None
    sub.write(X0, disc.discretize(X, U, t_f), Penalty.policy(1.0, X, U, t_f))
    sol = sub.solve()
    assert np.all(np.isfinite(sol.X))
