"""The optimal mode's plain PTR steps inside one trajectory update (``_update_task``), pinned
bitwise: guarded and unguarded (``gps.optimal_guard``, record 0041), a fixed count and
``gps.optimal_steps: auto`` (record 0038), the paper mode's 0 steps, a fixed and a free final time,
a scaled PTR and the rocket's ``ptr.scaling: none`` (the golden iterates' path).

Each case's result (X, U, t_f, the samples Xs and Us, the defect ``vc``) is hashed with
:func:`result_digest` and compared with the digest of the code before the guarded and the
unguarded loops were merged into one function (commit a1453e3, where they were
``guarded_optimal_steps`` and the loop inline in ``_update_task``, now ``optimal_mode_steps``);
the number of steps taken is compared as it is. The digests were generated at that commit by
running every case of :func:`cases` through ``_update_task`` and printing ``result_digest`` and
``optimal_steps``, in one process, with the cases in this order and reversed (the same digests:
each update starts a fresh solver). They change only with the iterates, e.g. with a change of
PTR's subproblem, not with the structure of the loop."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from dataclasses import replace
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from gps_casadi.learning.gps import GPSItem, _update_task, lqr_weights, optimal_guard, problem_scaling, sigma_vectors
from gps_casadi.scp.initial import interpolation
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.workspace import ProblemRef, compile_problem
from gps_casadi.spec.problem import Problem, load_problem
from gps_casadi.spec.settings import AUTO_OPTIMAL_STEPS

REPO = Path(__file__).resolve().parents[1]
QUAD = REPO / "problems" / "quadrotor_quick.yaml"  # fixed t_f, scaled PTR: plain steps settle (0038)
# the quadrotor's first training state when the digests were made (its file's grid then; since
# record 0051 the file draws its training states), so that the digests pin the loop, not the set
QUAD_X0 = np.array([0.0, -0.4, 0.8, 0.0, 0.0, 0.0])
ROVER = REPO / "problems" / "rover_mintime_quick.yaml"  # free t_f, scaled PTR
TINY = REPO / "tests" / "data" / "rocket_tiny.yaml"  # ptr.scaling: none, the golden policy's problem
# the rocket under the schema's PTR: its plain steps outrun the linearization, the guard acts (0041)
SCALED_ROCKET = """extends: {base}
ptr: {{w_tr: null, trust_region: null, scaling: null, quaternion_final: null, eps_nu: null, eps_tr: null,
       optimal: null, nu_scale: null, clarabel: null}}
gps: {{w_trp: null, lqr: null, mode: null, optimal_steps: null, optimal_w_tr: null}}
"""

# case: (steps taken, sha256 of the result), from commit a1453e3 (module docstring). At that commit
# the guarded rocket's penalized step and its steps 1-2 exceed ptr.optimal.defect_tol (3e-6; scaled
# defects 8.8e-3, 1.9e-2, 3.0e-4), so its trust region tightens; "rocket 5 guarded" returns its
# 4th iterate (1.4e-6), not the 5th (2.2e-5): every branch of the guard is in these digests.
EXPECTED: dict[str, tuple[int, str]] = {
    "quad paper": (0, "949d10987bc34144eba9198615dbd9ed49c94ee229ff198a4a6a4a5c92eb9cfb"),
    "quad 0 steps guarded": (0, "949d10987bc34144eba9198615dbd9ed49c94ee229ff198a4a6a4a5c92eb9cfb"),
    "quad 3": (3, "9615484fe6011e824f34531a99c0fd0fca870666ac282841df0839f5910e5aff"),
    "quad 3 guarded": (3, "9615484fe6011e824f34531a99c0fd0fca870666ac282841df0839f5910e5aff"),
    "quad auto": (2, "29ea7d09ffacac8d95158a04926dac52b7189254b924d44689be376f9b9dcdae"),
    "quad auto guarded": (2, "29ea7d09ffacac8d95158a04926dac52b7189254b924d44689be376f9b9dcdae"),
    "rocket 5": (5, "8b74d4053f1fb01f985a7fc83127cf777cf01b816c224b6f7c5b82f905a5c4d6"),
    "rocket 5 guarded": (5, "7ad0a2df831f3b39de387897c4af8e0f4166361ce7355848c4259b626b92a6be"),
    "rocket auto": (10, "a5bd57b845d8423efc74a996ecf2ff592d4f625f526fb82d17f07815d742f8ce"),
    "rocket auto guarded": (10, "b93089740b2cf1d03ee5da8438312c17cba5c5272a320bfa66835b9c405c492a"),
    "rover paper": (0, "2b0ecebbbfb6b4d935867967782bd997145fa5d6977b3d7409add3abf363bc61"),
    "rover 3": (3, "c639bb3e8de5e0baf5e8a74bcb4779e72ce1155cefa03263d2854e5f2671dfad"),
    "rover 3 guarded": (3, "c639bb3e8de5e0baf5e8a74bcb4779e72ce1155cefa03263d2854e5f2671dfad"),
    "rover auto": (1, "9483cea65ca43854f38a991e6746c0960c8ad15d67b306129dd099d1e51a4864"),
    "rover auto guarded": (1, "9483cea65ca43854f38a991e6746c0960c8ad15d67b306129dd099d1e51a4864"),
    "tiny paper": (0, "d0eb5d0e7c3fe7bbe638161d98f05bac4d3d388f94796cba4820fd9eda1e61cf"),
    "tiny 3": (3, "77a228651227767bfebc714ea6845c19c6ce7dea8c96aae8a710234f0a286191"),
    "tiny auto": (10, "d6d8d19e0e16791611eecf874da4a773ce6bf884dfc220082a570f6c7ed212d4"),
}


def result_digest(result: dict) -> str:
    """sha256 over the shape and float64 bytes of X, U, t_f, Xs, Us and vc (t_f None: b"None")."""
    h = hashlib.sha256()
    for key in ("X", "U", "t_f", "Xs", "Us", "vc"):
        value = result[key]
        if value is None:
            h.update(b"None")
            continue
        arr = np.ascontiguousarray(np.asarray(value, dtype=np.float64))
        h.update(repr(arr.shape).encode())
        h.update(arr.tobytes())
    return h.hexdigest()


@cache
def _reference(name: str, path: Path) -> tuple[Problem, np.ndarray, np.ndarray, np.ndarray, float | None]:
    """The first training state's (the quadrotor's: :data:`QUAD_X0`) straight-line PTR solution at
    the paper rule (the references of ``gps.start: solutions``): (problem, x0, X, U, t_f)."""
    p = load_problem(path)
    ctx = compile_problem(p, p.ptr)
    x0 = QUAD_X0 if path == QUAD else p.sets["train"].states[0]
    X, U = interpolation(p, "straight-line").guess(x0)
    t_f = p.t_f if p.free_t_f is not None else None
    sol = solve_ptr(p, ctx.disc, ctx.sub, x0, X, U, p.ptr.with_overrides(stop="paper"), t_f=t_f)
    assert sol.converged, name
    return p, x0, sol.X, sol.U, sol.t_f


def _item(
    p: Problem, x0: np.ndarray, X: np.ndarray, U: np.ndarray, t_f: float | None, *, steps: int, auto: bool, guard: bool
) -> GPSItem:
    """One trajectory's update from (X, U, t_f) with the policy's targets off the reference (half
    an input scale, 10 % of t_f), so that the penalized step moves it and the plain steps have work."""
    sig, sig_e = sigma_vectors(p)
    on = optimal_guard(p.with_settings(gps=replace(p.gps, optimal_guard="on"))) if guard else None
    return GPSItem(
        problem=ProblemRef.of(p),
        ptr=p.ptr,
        index=3,
        x0=x0,
        t_f=t_f,
        t_target=None if t_f is None else 1.1 * t_f,
        X=X,
        U=U,
        U_target=U + 0.5 * problem_scaling(p).u,
        w_trp=p.gps.w_trp,
        w_nu=p.ptr.w_nu,
        lqr=lqr_weights(p),
        sigma=sig,
        sigma_euler=sig_e,
        S=2,
        seed=7,
        iteration=1,
        optimal_steps=steps,
        optimal_w_tr=p.gps.optimal_w_tr,
        optimal_until_settled=auto,
        X_policy=None,
        project_labels=False,
        optimal_guard=on,
    )


def _scaled_rocket(tmp: Path) -> Path:
    path = tmp / "rocket_scaled.yaml"
    path.write_text(SCALED_ROCKET.format(base=REPO / "problems" / "rocket_quick.yaml"))
    return path


# (case, problem, optimal_steps, until settled, guard on)
CONFIGS: list[tuple[str, str, int, bool, bool]] = [
    ("quad paper", "quad", 0, False, False),
    ("quad 0 steps guarded", "quad", 0, False, True),
    ("quad 3", "quad", 3, False, False),
    ("quad 3 guarded", "quad", 3, False, True),
    ("quad auto", "quad", AUTO_OPTIMAL_STEPS, True, False),
    ("quad auto guarded", "quad", AUTO_OPTIMAL_STEPS, True, True),
    ("rocket 5", "rocket", 5, False, False),
    ("rocket 5 guarded", "rocket", 5, False, True),
    ("rocket auto", "rocket", AUTO_OPTIMAL_STEPS, True, False),
    ("rocket auto guarded", "rocket", AUTO_OPTIMAL_STEPS, True, True),
    ("rover paper", "rover", 0, False, False),
    ("rover 3", "rover", 3, False, False),
    ("rover 3 guarded", "rover", 3, False, True),
    ("rover auto", "rover", AUTO_OPTIMAL_STEPS, True, False),
    ("rover auto guarded", "rover", AUTO_OPTIMAL_STEPS, True, True),
    ("tiny paper", "tiny", 0, False, False),
    ("tiny 3", "tiny", 3, False, False),
    ("tiny auto", "tiny", AUTO_OPTIMAL_STEPS, True, False),
]


def cases(tmp: Path) -> Iterator[tuple[str, GPSItem]]:
    """Every configuration of :data:`CONFIGS` as the item ``_update_task`` reads."""
    paths = {"quad": QUAD, "rocket": _scaled_rocket(tmp), "rover": ROVER, "tiny": TINY}
    for name, problem, steps, auto, guard in CONFIGS:
        p, x0, X, U, t_f = _reference(problem, paths[problem])
        yield name, _item(p, x0, X, U, t_f, steps=steps, auto=auto, guard=guard)


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    return {name: _update_task(item) for name, item in cases(tmp_path_factory.mktemp("optimal_steps"))}


@pytest.mark.parametrize("case", [c[0] for c in CONFIGS])
def test_the_optimal_steps_are_those_of_the_unmerged_loops(results, case):
    """Bitwise the X, U, t_f, samples and step count of the code before the merge (docstring)."""
    r = results[case]
    assert r["ok"]
    assert (r["optimal_steps"], result_digest(r)) == EXPECTED[case]


def test_the_cases_exercise_what_they_name(results):
    """Not vacuous: the guard changes the rocket's reference and not the quadrotor's (linear
    dynamics, no defect), auto stops before its cap, and a free t_f moves."""
    assert result_digest(results["rocket 5"]) != result_digest(results["rocket 5 guarded"])
    assert result_digest(results["quad 3"]) == result_digest(results["quad 3 guarded"])
    assert 1 <= results["quad auto"]["optimal_steps"] < AUTO_OPTIMAL_STEPS
    assert results["rover 3"]["t_f"] != results["rover paper"]["t_f"]
    assert results["quad paper"]["optimal_steps"] == 0


def test_a_failed_plain_step_is_solved_again_by_a_new_solver(clarabel_failure, tmp_path):
    """A plain step the updated solver fails (InsufficientProgress forced on the 3rd solve: the
    penalized step, step 1, then step 2) is written to a new solver and solved again (record
    0047), so the update takes all its steps and ends where the undisturbed one does; without
    the new solver the failure would have ended the steps at 1."""
    name, item = next((n, i) for n, i in cases(tmp_path) if n == "quad 3")
    plain = _update_task(item)
    assert (plain["optimal_steps"], result_digest(plain)) == EXPECTED[name]
    calls = clarabel_failure(3)
    result = _update_task(item)
    third = [i for i, c in enumerate(calls) if c == "solve"][2]
    assert calls[third + 1 : third + 3] == ["fresh", "solve"]
    assert result["optimal_steps"] == plain["optimal_steps"] == 3
    # a new solver equilibrates for the step's own data: the same iterate to solver accuracy
    np.testing.assert_allclose(result["X"], plain["X"], rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(result["U"], plain["U"], rtol=1e-6, atol=1e-8)
