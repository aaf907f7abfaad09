"""The exported C initializer loaded back into Python (gps_casadi/export/loaded.py): its guess is
the compiled RK4 rollout of the policy, PTR starts from it unchanged, and failures are named."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gps_casadi.errors import CompileError, InputError
from gps_casadi.export.loaded import CInitializer, build_shared_library
from gps_casadi.formats.rundir import load_run_problem
from gps_casadi.learning.fastpolicy import FastPolicyInitializer
from gps_casadi.learning.network import load_policy
from gps_casadi.scp.ptr import solve_ptr
from gps_casadi.scp.workspace import compile_problem

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def loaded(tiny_run, tmp_path_factory):
    problem = load_run_problem(tiny_run)
    return problem, tiny_run, CInitializer.from_run(problem, tiny_run, tmp_path_factory.mktemp("loaded"), "tiny")


def test_c_guess_is_the_compiled_rk4_rollout_and_ptr_starts_from_it(loaded):
    problem, run, c_init = loaded
    policy = load_policy(run / "policy.pt", problem.model.nx, problem.model.nu)[0]
    ws = compile_problem(problem)
    disc, sub = ws.disc, ws.sub
    fast = FastPolicyInitializer(problem, policy, "gps", disc)
    settings = problem.ptr.with_overrides(stop="paper")
    for x0 in problem.sets["test"].states[:3]:
        Xc, Uc = c_init.guess(x0)
        Xp, Up = fast.guess(x0)
        np.testing.assert_allclose(Xc, Xp, rtol=0, atol=1e-9)
        np.testing.assert_allclose(Uc, Up, rtol=0, atol=1e-9)
        assert c_init.guess_t_f(x0) == problem.t_f
        rc, rp = (solve_ptr(problem, disc, sub, x0, X, U, settings) for X, U in ((Xc, Uc), (Xp, Up)))
        # (the iterates' sensitivity to a 1e-12 change of the guess is tests/test_export_c.py's)
        assert rc.converged and rc.iterations == rp.iterations
        assert problem.cost(rc.X, rc.U) == pytest.approx(problem.cost(rp.X, rp.U), rel=1e-7)


def test_bad_input_and_a_failing_compiler_are_named(loaded, tmp_path):
    problem, _, c_init = loaded
    x0 = problem.sets["test"].states[0].copy()
    with pytest.raises(InputError, match=r"shape \(14,\)"):
        c_init.guess(x0[:5])
    x0[0] = np.nan
    with pytest.raises(InputError, match="returned 1 .x0 holds a NaN"):
        c_init.guess(x0)
    with pytest.raises(InputError, match="no nothing.c"):
        CInitializer(tmp_path, "nothing", problem.K, problem.model.nx, problem.model.nu)
    (tmp_path / "bad.c").write_text("this is not C\n")
    (tmp_path / "bad_casadi.c").write_text("\n")
    with pytest.raises(CompileError, match="failed"):
        build_shared_library(tmp_path, "bad")
