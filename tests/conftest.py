"""Shared fixtures: a per-session compile cache, the repository root, the bundled problems and
one compiled discretizer of the quick problem (built once per session)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session", autouse=True)
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh GPS_CASADI_CACHE for the whole session (never the user's cache)."""
    path = tmp_path_factory.mktemp("gps_casadi_cache")
    old = os.environ.get("GPS_CASADI_CACHE")
    os.environ["GPS_CASADI_CACHE"] = str(path)
    yield path
    if old is None:
        os.environ.pop("GPS_CASADI_CACHE", None)
    else:
        os.environ["GPS_CASADI_CACHE"] = old


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def quick_problem_path(repo: Path) -> Path:
    return repo / "problems" / "rocket_quick.yaml"


@pytest.fixture(scope="session")
def quick_problem(quick_problem_path: Path):
    from gps_casadi.spec.problem import load_problem

    return load_problem(quick_problem_path)


@pytest.fixture(scope="session")
def rocket_problem(repo: Path):
    from gps_casadi.spec.problem import load_problem

    return load_problem(repo / "problems" / "rocket.yaml")


@pytest.fixture(scope="session")
def compiled_disc(quick_problem, cache_dir):
    """(Discretizer, BuildResult) of the quick problem, compiled into the session cache."""
    from gps_casadi.scp.workspace import problem_discretizer

    p = quick_problem
    return problem_discretizer(p)


@pytest.fixture(scope="session")
def vm_disc(quick_problem):
    """(Discretizer, BuildResult) of the quick problem on CasADi's virtual machine."""
    from gps_casadi.scp.workspace import problem_discretizer

    p = quick_problem
    return problem_discretizer(p, compiled=False)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory: pytest.TempPathFactory, cache_dir: Path) -> Path:
    """One `run` of tests/data/rocket_tiny.yaml (2 GPS iterations of 300 steps, its evaluation
    included) shared by the session's read-only users: tests must not write into it."""
    from gps_casadi.cli.main import main

    run = tmp_path_factory.mktemp("tiny_run") / "run"
    assert (
        main(["--quiet", "run", str(REPO / "tests" / "data" / "rocket_tiny.yaml"), "--out", str(run), "--workers", "1"])
        == 0
    )
    return run


class _Status:
    """Clarabel's solution with another status (what ``Subproblem`` reads of it otherwise as is)."""

    def __init__(self, sol: object, status: str):
        self._sol, self.status = sol, status

    def __getattr__(self, name: str) -> object:
        return getattr(self._sol, name)


@pytest.fixture
def clarabel_failure(monkeypatch: pytest.MonkeyPatch):
    """``fail(n, count=1)``: Clarabel's solves n .. n + count − 1 from then on reported as
    InsufficientProgress; returns the list that logs the calls into Clarabel in order: "fresh"
    (a write that asks for a new solver), "update", "solve"."""
    from gps_casadi.scp.subproblem import ClarabelUpdates

    def fail(n: int, count: int = 1) -> list[str]:
        solve, send = ClarabelUpdates.solve, ClarabelUpdates.send
        calls: list[str] = []

        def failing_solve(self):
            sol, x = solve(self)
            calls.append("solve")
            failed = n <= calls.count("solve") < n + count
            return (_Status(sol, "InsufficientProgress") if failed else sol), x

        def logged_send(self, P, q, A, b, P_changed, fresh):
            calls.append("fresh" if fresh else "update")
            return send(self, P, q, A, b, P_changed, fresh)

        monkeypatch.setattr(ClarabelUpdates, "solve", failing_solve)
        monkeypatch.setattr(ClarabelUpdates, "send", logged_send)
        return calls

    return fail


# the suite bar's box of the planar quadrotor's test states (tools/gps_weights.py's overlay)
PLANAR_QUADROTOR_BOX = {"x": [-0.3, 0.3], "z": [0.8, 1.2], "vx": [-0.3, 0.3], "vz": [-0.2, 0.2]}


@pytest.fixture
def planar_quadrotor_suite_bar(tmp_path: Path):
    """problems/planar_quadrotor_quick.yaml with the sets of the suite bar's overlay at seed 1
    (tools/gps_weights.py: 10 test states, 48 training and 8 validation states in the test box at
    seeds 1002, 1003): ``ptr.scaling: auto`` reads its state scales from every set, so the
    subproblems are those of that run only with its sets."""
    import yaml

    from gps_casadi.spec.problem import load_problem

    data = yaml.safe_load((REPO / "problems" / "planar_quadrotor_quick.yaml").read_text())
    data["model"] = str(REPO / "models" / "planar_quadrotor.yaml")
    base = data["initial_states"]["test"]["base"]
    box = PLANAR_QUADROTOR_BOX
    data["initial_states"] = {
        name: {"base": dict(base), "uniform": {k: list(v) for k, v in box.items()}, "count": count, "seed": seed}
        for name, count, seed in (("test", 10, 3), ("train", 48, 1002), ("validation", 8, 1003))
    }
    path = tmp_path / "planar_quadrotor_suite_bar.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))  # the draws follow the key order
    return load_problem(path)
