"""Problem files that extend another (``extends:``): the merge, the chain, the refusals, the
lines an error cites, and the run directory's copy of the chain."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from gps_casadi.errors import SpecError
from gps_casadi.formats.rundir import check_resumable, load_run_problem, read_manifest, write_run_spec
from gps_casadi.spec.problem import load_problem
from gps_casadi.spec.sources import Sources
from gps_casadi.util.yamlio import load_yaml_text, merge_overlay, merge_patch

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "tests" / "data" / "rocket_tiny.yaml"


def line_of(text: str, needle: str) -> int:
    """1-based number of the only line of ``text`` containing ``needle``."""
    hits = [i + 1 for i, line in enumerate(text.splitlines()) if needle in line]
    assert len(hits) == 1, f"test setup: {needle!r} is on lines {hits}"
    return hits[0]


@pytest.fixture
def base(tmp_path: Path) -> Path:
    """The tiny rocket problem as ``base.yaml`` in a folder of its own (model by absolute path)."""
    folder = tmp_path / "base"
    folder.mkdir()
    text = TINY.read_text().replace("model: ../../models/", f"model: {REPO / 'models'}/")
    (folder / "base.yaml").write_text(text)
    return folder / "base.yaml"


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_merge_is_json_merge_patch_with_the_setting_file_located():
    """Mappings merge key by key, a list or a scalar replaces, null removes, a new key is added
    after the base's; every key keeps the file and line that set it."""
    base_text = "a: {x: 1, y: [1, 2], z: {p: 1}}\nb: 2\nc: 3\n"
    over_text = "a:\n  y: [3]\n  z: null\n  w: 4\nc: {k: null, m: 1}\nd: 5\n"
    data, loc = merge_overlay(
        *load_yaml_text(base_text, "base.yaml", "base.yaml"), *load_yaml_text(over_text, "o.yaml", "o.yaml")
    )
    assert data == {"a": {"x": 1, "y": [3], "w": 4}, "b": 2, "c": {"m": 1}, "d": 5}
    assert list(data["a"]) == ["x", "y", "w"]  # the base's order, new keys after it
    assert loc.origin(("a", "x")) == ("base.yaml", "base.yaml") and loc.line(("a", "x")) == 1
    assert loc.origin(("a", "y")) == ("o.yaml", "o.yaml") and loc.line(("a", "y")) == 2
    assert loc.origin(("a", "y", 0)) == ("o.yaml", "o.yaml")  # a list's items are the overlay's
    assert loc.origin(("b",)) == ("base.yaml", "base.yaml") and loc.line(("b",)) == 2
    assert loc.origin(("c", "m")) == ("o.yaml", "o.yaml") and loc.line(("c", "m")) == 5
    assert ("a", "z", "p") not in loc.lines  # removed with its key


def test_the_plain_merge_of_a_tools_documents_is_the_overlays_rule():
    """merge_patch (tools/gps_weights.py's suite files) merges as an overlay does, and changes
    neither document: the result shares no mapping or list with them."""
    base_text = "a: {x: 1, y: [1, 2], z: {p: 1}}\nb: 2\nc: 3\n"
    over_text = "a:\n  y: [3]\n  z: null\n  w: 4\nc: {k: null, m: 1}\nd: 5\n"
    base, over = load_yaml_text(base_text, "b", "b")[0], load_yaml_text(over_text, "o", "o")[0]
    data = merge_patch(base, over)
    assert data == merge_overlay(*load_yaml_text(base_text, "b", "b"), *load_yaml_text(over_text, "o", "o"))[0]
    data["a"]["y"].append(9), data["c"].update(n=2)
    assert over["a"]["y"] == [3] and over["c"] == {"k": None, "m": 1} and base["a"]["z"] == {"p": 1}


def test_an_overlay_changes_only_what_it_sets(base: Path):
    over = write(
        base.parent / "over.yaml",
        "extends: base.yaml\n"
        "gps:\n"
        "  mode: optimal\n"
        "  network: {hidden: [16, 16]}\n"
        "initial_states:\n"
        "  train:\n"
        "    grid: {rz: null}\n",
    )
    p, b = load_problem(over), load_problem(base)
    assert p.gps.mode == "optimal" and p.gps.network.hidden == (16, 16)
    assert p.gps.network.activation == b.gps.network.activation  # merged, not replaced
    assert p.sets["train"].states.shape[0] == b.sets["train"].states.shape[0] // 2  # one axis fewer
    assert p.settings.ptr == b.settings.ptr and p.final_fixed == b.final_fixed
    np.testing.assert_array_equal(p.sets["test"].states, b.sets["test"].states)
    assert p.chain == ("over.yaml", "base.yaml") and set(p.sources.files) >= {"over.yaml", "base.yaml"}
    assert p.file == str(over)


def test_a_chain_of_overlays_in_other_folders(base: Path, tmp_path: Path):
    """Each extends is relative to the file that says it; the last one wins."""
    mid = write(tmp_path / "mid" / "mid.yaml", "extends: ../base/base.yaml\ngps: {seed: 3, samples: 5}\n")
    top = write(tmp_path / "top" / "deep" / "top.yaml", "extends: ../../mid/mid.yaml\ngps: {seed: 7}\n")
    p = load_problem(top)
    assert (p.gps.seed, p.gps.samples) == (7, 5)
    assert p.chain == ("top.yaml", "../../mid/mid.yaml", "../../base/base.yaml")
    assert p.sources.digest() != load_problem(mid).sources.digest()  # the digest covers every file


def test_a_model_and_csv_path_are_relative_to_the_file_that_set_them(base: Path, tmp_path: Path):
    header = "m,rx,ry,rz,vx,vy,vz,qw,qx,qy,qz,wx,wy,wz\n"
    write(base.parent / "states.csv", header + "2,2,0,2,0,0,-1,1,0,0,0,0,0,0\n")
    text = base.read_text().replace("initial_states:\n", "initial_states:\n  from_csv: {csv: states.csv}\n", 1)
    base.write_text(text)
    p = load_problem(write(tmp_path / "elsewhere" / "o.yaml", "extends: ../base/base.yaml\n"))
    assert p.sets["from_csv"].states.shape == (1, 14)
    assert p.model.nx == 14


def test_an_error_inside_an_overlay_names_the_overlays_line(base: Path):
    text = "extends: base.yaml\n# a comment\nptr:\n  w_nu: -1.0\ngps:\n  network: {activation: sigmoid}\n  bogus: 1\n"
    over = write(base.parent / "over.yaml", text)
    with pytest.raises(SpecError) as info:
        load_problem(over)
    lines = str(info.value).splitlines()
    assert f"{over}:4: ptr.w_nu: must be a number > 0, got -1.0" in lines
    assert f"{over}:6: gps.network.activation: must be one of relu, tanh, got 'sigmoid'" in lines
    assert any(line.startswith(f"{over}:7: gps.bogus: unknown key 'bogus'") for line in lines)
    assert len(lines) == 3


def test_an_error_in_the_base_names_the_bases_line(base: Path):
    text = base.read_text().replace("  w_tr: 1.0 ", "  w_trr: 1.0 ", 1)
    base.write_text(text)
    over = write(base.parent / "over.yaml", "extends: base.yaml\nptr: {w_nu: 2.0}\n")
    with pytest.raises(SpecError) as info:
        load_problem(over)
    assert str(info.value).startswith(f"{base}:{line_of(text, 'w_trr:')}: ptr.w_trr: unknown key 'w_trr'")


def test_null_removing_a_required_key_is_reported_at_the_overlay(base: Path):
    over = write(base.parent / "over.yaml", "extends: base.yaml\nhorizon:\n  K: null\n")
    with pytest.raises(SpecError, match=rf"^{over}:2: horizon: missing required key 'K'$"):
        load_problem(over)


@pytest.mark.parametrize(
    "files, message",
    [
        ({"a.yaml": "extends: b.yaml\n", "b.yaml": "extends: a.yaml\n"}, r"a\.yaml -> .*b\.yaml -> .*a\.yaml"),
        ({"a.yaml": "extends: a.yaml\n"}, r"cycle: .*a\.yaml -> .*a\.yaml"),
        ({"a.yaml": "extends: missing.yaml\n"}, r"a\.yaml:1: extends: problem file not found: .*missing\.yaml$"),
        (
            {"a.yaml": "extends: [b.yaml]\n"},
            r"a\.yaml:1: extends: must be the path of a problem file, got \['b\.yaml'\]$",
        ),
        ({"a.yaml": "extends: b.yaml\n", "b.yaml": "- 1\n"}, r"b\.yaml:1: a problem file must be a mapping, got list$"),
    ],
    ids=["cycle", "self", "missing", "not_a_path", "base_not_a_mapping"],
)
def test_a_bad_chain_is_refused_in_one_line(tmp_path: Path, files: dict, message: str):
    for name, text in files.items():
        write(tmp_path / name, text)
    with pytest.raises(SpecError, match=message) as info:
        load_problem(tmp_path / "a.yaml")
    assert len(str(info.value).splitlines()) == 1


def test_a_model_file_cannot_extend(tmp_path: Path):
    write(tmp_path / "m.yaml", "extends: other.yaml\nname: m\n")
    write(tmp_path / "p.yaml", "model: m.yaml\nhorizon: {t_f: 1.0, K: 3}\ncost: {terminal: -m}\n")
    with pytest.raises(SpecError, match=r"m\.yaml:1: extends: a model file cannot extend another") as info:
        load_problem(tmp_path / "p.yaml")
    assert len(str(info.value).splitlines()) == 1


@pytest.mark.parametrize("key, typo", [("horizon", "horizom"), ("cost", "cots"), ("model", "modle"), ("gps", "gsp")])
def test_a_top_level_typo_is_one_line_with_the_closest_key(base: Path, key: str, typo: str):
    """Not the typo and then every key the file now misses."""
    text = re.sub(rf"^{key}:", f"{typo}:", base.read_text(), count=1, flags=re.MULTILINE)
    base.write_text(text)
    with pytest.raises(SpecError) as info:
        load_problem(base)
    (line,) = str(info.value).splitlines()
    where = f"{base}:{line_of(text, typo + ':')}"
    assert line.startswith(f"{where}: {typo}: unknown key {typo!r} (did you mean {key!r}?); allowed keys: model,")


def test_the_sources_hold_the_chain_and_rebuild_the_same_problem(base: Path):
    """A worker or a Dask node gets the contents, not the paths: the frozen sources of an
    overlay load the same problem without the disk."""
    over = write(base.parent / "over.yaml", "extends: base.yaml\ngps: {samples: 3}\n")
    p = load_problem(over)
    q = load_problem(Sources(p.sources.root, dict(p.sources.files), None))
    assert q.settings == p.settings and q.sources.digest() == p.sources.digest() and q.chain == p.chain


def test_a_run_directory_copies_the_chain_and_reloads_the_same_problem(base: Path, tmp_path: Path):
    over = write(tmp_path / "o" / "over.yaml", "extends: ../base/base.yaml\ngps: {samples: 3, seed: 4}\n")
    p = load_problem(over)
    run = tmp_path / "run"
    write_run_spec(run, p)
    manifest = read_manifest(run)
    assert manifest["chain"] == ["over.yaml", "../base/base.yaml"]
    copied = {e["key"]: e["file"] for e in manifest["sources"]}
    assert set(manifest["chain"]) <= set(copied)
    assert (run / copied["../base/base.yaml"]).read_text() == base.read_text()
    base.write_text("not: the problem any more\n")  # the run keeps its own copies
    q = load_run_problem(run)
    assert q.settings == p.settings and q.chain == p.chain and q.sources.digest() == p.sources.digest()
    for name, s in p.sets.items():
        np.testing.assert_array_equal(q.sets[name].states, s.states)
    check_resumable(run, q)  # what `run --resume` and `evaluate` load passes the resume check


def test_a_few_line_overlay_over_the_full_size_rocket_loads(tmp_path: Path):
    over = write(
        tmp_path / "mine.yaml",
        f"extends: {REPO / 'problems' / 'rocket.yaml'}\n"
        "initial_states: {test: {count: 10, seed: 7}}\n"
        "gps: {max_iterations: 2, min_iterations: 2, network: {hidden: [32, 32]}}\n",
    )
    p = load_problem(over)
    rocket = load_problem(REPO / "problems" / "rocket.yaml")
    assert p.sets["test"].states.shape == (10, 14) and p.gps.network.hidden == (32, 32)
    assert p.settings.ptr == rocket.settings.ptr and p.settings.horizon == rocket.settings.horizon
    assert p.gps.lqr == rocket.gps.lqr and p.gps.max_iterations == 2


@pytest.mark.parametrize(
    "name, base_name, lines",
    [
        ("rocket_paper", "rocket", 40),  # the paper's every PTR and GPS setting
        ("rocket_quick", "rocket_paper", 25),
        ("rocket_optimal", "rocket_paper", 25),
        ("rocket_precise", "rocket_paper", 25),
        ("rocket_precise_deep", "rocket_precise", 25),
        ("rocket_precise_ensemble", "rocket_precise", 25),
        ("rocket_precise_deep_ensemble", "rocket_precise_deep", 25),
    ],
)
def test_the_rocket_files_are_overlays_of_a_few_lines(name: str, base_name: str, lines: int):
    """One base (problems/rocket.yaml, the default recipe) and overlays: each extends the file it varies
    (rocket_paper.yaml the paper's settings, the others that)."""
    text = (REPO / "problems" / f"{name}.yaml").read_text()
    keys = [line for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    assert keys[0] == f"extends: {base_name}.yaml"
    assert len(keys) <= lines, f"{name}.yaml sets {len(keys)} lines"


def test_rocket_paper_holds_the_papers_table_1_and_algorithm_1():
    """problems/rocket_paper.yaml: Table 1's weights and tolerances, the paper's network and
    Algorithm 1 (every GPS auto resolves to the paper's with ptr.scaling: none)."""
    from gps_casadi.learning.gps import gps_mode, keep_mode, on_policy_count, optimal_guard, start_mode

    p = load_problem(REPO / "problems" / "rocket_paper.yaml")
    ptr, g = p.ptr, p.gps
    assert (ptr.w_nu, ptr.w_tr, ptr.eps_nu, ptr.eps_tr, ptr.max_iterations) == (1e4, 1.0, 1e-6, 1e-3, 50)
    assert (ptr.trust_region, ptr.scaling, ptr.quaternion_final) == ("fixed", "none", "all")
    assert (g.w_trp, g.samples, g.network.hidden, g.train.polish_steps) == (10.0, 20, (50, 50, 50), 0)
    assert (start_mode(p), gps_mode(p), on_policy_count(p), keep_mode(p), optimal_guard(p)) == (
        "straight-line",
        "paper",
        0,
        "last",
        None,
    )
    default = load_problem(REPO / "problems" / "rocket.yaml")
    assert (default.ptr.scaling, default.ptr.trust_region) == ("auto", "adaptive")
    assert (start_mode(default), gps_mode(default), keep_mode(default)) == ("solutions", "optimal", "best")
