"""Shared fixtures: a per-session compile cache, the repository root, the bundled problems and
one compiled discretizer of the quick problem (built once per session)."""

from __future__ import annotations

import importlib.util
import os
import sys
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


def load_tool(name: str):
    """tools/<name>.py as a module (the tools are scripts, not a package)."""
    spec = importlib.util.spec_from_file_location(f"tool_{name}", REPO / "tools" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    # registered first, as an import would: a dataclass in a tool resolves its annotations
    # through sys.modules[its module]
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="session")
def golden_tool():
    """tools/golden.py: the golden files' generator and its environment record."""
    return load_tool("golden")


@pytest.fixture(scope="session")
def tool_module():
    """``tool_module(name)``: tools/<name>.py as a module."""
    return load_tool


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
