"""The package's architecture: layers whose imports follow the data flow, no import cycle, torch
only in the learning layer, and never imported by ``build`` or a straight-line ``solve``.

Layers, lowest first (docs/design.md): the package root (errors, version) and ``util`` →
``spec`` → ``formats`` → ``dynamics`` → ``scp`` → ``learning`` → ``evaluation`` / ``export`` →
``cli``. A module may import its own layer and the ones below it, function-local imports
included (they hide an edge, they do not remove it).
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PKG = REPO / "gps_casadi"
LAYERS = {
    "": 0,
    "util": 0,
    "spec": 1,
    "formats": 2,
    "dynamics": 3,
    "scp": 4,
    "learning": 5,
    "evaluation": 6,
    "export": 6,
    "pipeline": 7,
    "cli": 8,
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in PKG.rglob("*.py"):
        rel = path.relative_to(REPO).with_suffix("")
        name = ".".join(rel.parts)
        out[name.removesuffix(".__init__")] = path
    return out


def _imports(name: str, path: Path) -> list[tuple[str, int]]:
    """Absolute names of the package's modules imported by ``name`` (with line numbers)."""
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                stem = ".".join(base[: len(base) - node.level + 1] + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            for alias in node.names:
                found.append((f"{stem}.{alias.name}", node.lineno))
                found.append((stem, node.lineno))
        elif isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
    return [(m, line) for m, line in found if m == "gps_casadi" or m.startswith("gps_casadi.")]


def _layer(module: str) -> int:
    parts = module.split(".")
    sub = parts[1] if len(parts) > 2 or (len(parts) == 2 and parts[1] in LAYERS) else ""
    return LAYERS[sub]


def test_every_subpackage_has_a_layer():
    subs = {p.name for p in PKG.iterdir() if p.is_dir() and (p / "__init__.py").is_file()}
    assert subs <= set(LAYERS), f"subpackages without a layer: {subs - set(LAYERS)}"


def test_imports_follow_the_layers():
    mods = _modules()
    bad = []
    for name, path in mods.items():
        for target, line in _imports(name, path):
            while target not in mods and "." in target:
                target = target.rsplit(".", 1)[0]
            if target in mods and _layer(target) > _layer(name):
                bad.append(f"{path.relative_to(REPO)}:{line}: {name} imports {target}")
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def test_no_import_cycle():
    mods = _modules()
    edges: dict[str, set[str]] = {m: set() for m in mods}
    for name, path in mods.items():
        for target, _ in _imports(name, path):
            while target not in mods and "." in target:
                target = target.rsplit(".", 1)[0]
            if target in mods and target != name and not mods[target].name == "__init__.py":
                edges[name].add(target)
    # depth-first search for a back edge
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(v: str, stack: list[str]) -> bool:
        state[v] = 1
        for w in sorted(edges[v]):
            if state.get(w) == 1:
                cycle.extend(stack[stack.index(w) :] + [v, w] if w in stack else [v, w])
                return True
            if w not in state and visit(w, stack + [v]):
                return True
        state[v] = 2
        return False

    for m in sorted(mods):
        if m not in state and visit(m, []):
            break
    assert not cycle, " -> ".join(cycle)


def test_torch_only_in_the_learning_layer():
    users = []
    for path in PKG.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom) and not node.level
                else []
            )
            if any(n == "torch" or n.startswith("torch.") for n in names):
                users.append(path.relative_to(PKG).parts[0])
    assert set(users) == {"learning"}, users


def test_build_and_straight_line_solve_never_import_torch(tmp_path, cache_dir):
    """In a fresh interpreter: `build` and a straight-line `solve`, then torch is not loaded."""
    code = (
        "import sys\n"
        "from gps_casadi.cli.main import main\n"
        f"assert main(['--quiet', 'build', {str(REPO / 'problems' / 'rocket_quick.yaml')!r}]) == 0\n"
        f"assert main(['--quiet', 'solve', {str(REPO / 'problems' / 'rocket_quick.yaml')!r}, '--limit', '1', "
        f"'--workers', '1', '--out', {str(tmp_path / 'one.npz')!r}]) == 0\n"
        "print('torch' in sys.modules)\n"
    )
    env = {**os.environ, "GPS_CASADI_CACHE": str(cache_dir)}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "False"


def test_every_data_file_of_the_package_is_package_data():
    """A non-Python file under gps_casadi/ (the export-c templates) is read at run time: a
    non-editable install carries it only if pyproject.toml declares it as package data."""
    import fnmatch

    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10: the same parser, vendored by pip
        from pip._vendor import tomli as tomllib  # type: ignore[no-redef]

    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())
    declared = cfg["tool"]["setuptools"].get("package-data", {})
    data = [
        p
        for p in (REPO / "gps_casadi").rglob("*")
        if p.is_file() and p.suffix not in (".py", ".pyc") and "__pycache__" not in p.parts
    ]
    assert data, "expected the export templates"
    for p in data:
        rel = p.relative_to(REPO)
        covered = any(
            fnmatch.fnmatch(str(rel.relative_to(Path(*pkg.split(".")))), pattern)
            for pkg, patterns in declared.items()
            if rel.is_relative_to(Path(*pkg.split(".")))
            for pattern in patterns
        )
        assert covered, f"{rel} is not declared in [tool.setuptools.package-data] of pyproject.toml"


# the calls that run a file as a module: importlib's loaders and runpy
_LOAD_BY_PATH = {"spec_from_file_location", "SourceFileLoader", "run_path", "load_source"}


def _docstring_nodes(tree: ast.AST) -> set[int]:
    """ids of the docstring constants of a module, its classes and functions."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                out.add(id(first.value))
    return out


def _path_edits_and_script_loads(path: Path, scripts: set[str]) -> list[str]:
    """Where ``path`` touches ``sys.path``, loads a file as a module, names a tool script
    outside a docstring (a subprocess running it by path), or imports a tool script other than
    tools/common.py."""
    tree = ast.parse(path.read_text(), str(path))
    docs = _docstring_nodes(tree)
    found = []
    for node in ast.walk(tree):
        line = f"{path.relative_to(REPO)}:{getattr(node, 'lineno', '?')}"
        if isinstance(node, ast.Attribute) and node.attr == "path" and isinstance(node.value, ast.Name):
            if node.value.id == "sys":
                found.append(f"{line}: sys.path")
        elif isinstance(node, ast.ImportFrom) and node.module == "sys" and any(a.name == "path" for a in node.names):
            found.append(f"{line}: from sys import path")
        elif isinstance(node, ast.Call):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""
            if name in _LOAD_BY_PATH:
                found.append(f"{line}: {name}(...) loads a file by path")
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            if Path(node.value).name in scripts and Path(node.value).stem != "common":
                found.append(f"{line}: names the script {node.value!r}")
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            for mod in mods:
                if f"{mod.split('.')[0]}.py" in scripts and mod != "common":
                    found.append(f"{line}: imports the tool script {mod}")
    return found


def test_no_sys_path_edits_and_no_script_loaded_by_path():
    """Tests and tools import the package as installed: no file in tests/ or tools/ touches
    ``sys.path``; no test loads or runs a script of tools/ by its path (tests test the package
    functions the scripts call), and a script imports no other script, only tools/common.py."""
    scripts = {p.name for p in (REPO / "tools").glob("*.py")}
    assert "common.py" in scripts
    files = sorted((REPO / "tests").rglob("*.py")) + sorted((REPO / "tools").rglob("*.py"))
    found = [hit for path in files for hit in _path_edits_and_script_loads(path, scripts)]
    assert not found, "\n".join(found)


def test_one_constructor_for_the_compiled_problem():
    """Inside the package only gps_casadi/scp/workspace.py builds a discretizer
    (``load_discretizer``) or a subproblem (``Subproblem(...)``): every other module takes the
    process's one (problem, discretizer, subproblem) from it, so nothing rebuilds the triple
    with its own idea of the cache key. A name imported under another name counts as a call."""
    owner = PKG / "scp" / "workspace.py"
    names = {"load_discretizer", "Subproblem"}
    bad = []
    for path in sorted(PKG.rglob("*.py")):
        if path == owner:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                hidden = [a.name for a in node.names if a.name in names and a.asname not in (None, a.name)]
                bad += [f"{path.relative_to(REPO)}:{node.lineno}: imports {n} under another name" for n in hidden]
            if not isinstance(node, ast.Call):
                continue
            func = node.func
            called = func.id if isinstance(func, ast.Name) else func.attr if isinstance(func, ast.Attribute) else None
            if called in names:
                bad.append(f"{path.relative_to(REPO)}:{node.lineno}: calls {called}")
    assert not bad, "build the compiled problem with gps_casadi.scp.workspace:\n" + "\n".join(bad)


def test_the_run_and_evaluate_verbs_only_render_the_pipeline():
    """`run` and `evaluate` reach their stages through gps_casadi.pipeline only: cli/run.py and
    cli/evaluate.py import nothing that trains, solves or evaluates (learning, scp,
    evaluation.run, the executors), so a run's flow descends cli → pipeline → the layers below."""
    doing = ("gps_casadi.learning", "gps_casadi.scp", "gps_casadi.evaluation.run", "gps_casadi.util.parallel")
    bad = []
    for verb in ("run", "evaluate"):
        path = PKG / "cli" / f"{verb}.py"
        for target, line in _imports(f"gps_casadi.cli.{verb}", path):
            if target.startswith(doing):
                bad.append(f"{path.relative_to(REPO)}:{line}: imports {target}")
    assert not bad, "\n".join(bad)
    uses = {t for t, _ in _imports("gps_casadi.cli.run", PKG / "cli" / "run.py")}
    assert "gps_casadi.pipeline.run_experiment" in uses
