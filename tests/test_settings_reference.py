"""The settings schema: mode switches typed ``Literal`` with the checker derived from the type,
a tier and a meaning on every field, and the generated reference in docs/model-language.md."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal, get_args, get_origin, get_type_hints

import pytest

from gps_casadi.spec import settings as S
from gps_casadi.spec.reference import COMMAND, format_number, render

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "model-language.md"


def all_fields():
    """(class, field, resolved type) of every settings field, nested sections included."""
    seen, out, todo = set(), [], list(S.SETTINGS_SECTIONS.values())
    while todo:
        cls = todo.pop()
        if cls in seen:
            continue
        seen.add(cls)
        hints = get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if (cls, f.name) in S.SECTION_TYPES:
                todo.append(S.SECTION_TYPES[(cls, f.name)])
            else:
                out.append((cls, f, hints[f.name]))
    return out


def test_the_settings_reference_in_the_docs_is_generated_from_the_dataclasses():
    text = DOC.read_text(encoding="utf-8")
    assert render(text) == text, (
        f"docs/model-language.md's settings reference differs from gps_casadi/spec/settings.py: run `{COMMAND}`"
    )


def test_the_reference_names_every_setting_once():
    text = DOC.read_text(encoding="utf-8")
    for section, cls in S.SETTINGS_SECTIONS.items():
        for row in S.setting_docs(cls, section + "."):
            assert text.count(f"| `{row.key}` |") == 1, row.key
    assert "| `gps.train_set` |" in text and "| `gps.imitation.steps` |" in text


def test_every_field_has_a_tier_and_a_meaning():
    for cls, f, _ in all_fields():
        assert f.metadata["tier"] in ("day-to-day", "expert"), f"{cls.__name__}.{f.name}"
        assert len(f.metadata["doc"]) > 10, f"{cls.__name__}.{f.name}"


def test_a_mode_accepts_exactly_the_values_of_its_literal_type():
    modes = [(cls, f, hint) for cls, f, hint in all_fields() if get_origin(hint) is Literal]
    names = {f"{cls.__name__}.{f.name}" for cls, f, _ in modes}
    assert {"PTRSettings.stop", "PTRSettings.trust_region", "PTRSettings.quaternion_final", "GPSSettings.mode"} <= names
    assert {"GPSSettings.baseline", "NetworkSettings.activation", "PTRSettings.buffers"} <= names
    for cls, f, hint in modes:
        check = S.checker_of(cls, f.name)
        for value in get_args(hint):
            assert check(value) == value
        assert f.default in get_args(hint)
        with pytest.raises(S.Bad, match=r"got 'not-a-mode'"):
            check("not-a-mode")


def test_no_setting_is_a_string_checked_against_fixed_choices():
    """A plain ``str`` field is a name or an address (free text); a switch is a Literal."""
    strings = {f"{cls.__name__}.{f.name}" for cls, f, hint in all_fields() if hint in (str, str | None)}
    assert strings == {"GPSSettings.train_set", "ExecutionSettings.scheduler"}


def test_a_switch_reads_yaml_booleans_and_names_them_in_its_message():
    check = S.checker_of(S.PTRSettings, "buffers")
    assert (check(True), check(False), check("auto")) == ("on", "off", "auto")
    with pytest.raises(S.Bad, match=r"^must be true, false or auto, got 'maybe'$"):
        check("maybe")


def test_scaling_takes_its_named_values_from_the_literal():
    assert get_args(S.ScalingMode) == ("none", "auto")
    assert S.scaling_setting("none") == "none"
    with pytest.raises(S.Bad, match=r"must be none, auto or a mapping"):
        S.scaling_setting("off")


def test_a_schema_refuses_a_default_outside_its_literal_and_a_field_without_a_tier():
    with pytest.raises(TypeError, match=r"default 'c' is not one of \('a', 'b'\)"):

        @S.schema
        @dataclasses.dataclass(frozen=True)
        class Bad1:
            x: Literal["a", "b"] = S.switch("c", "a mode", tier="expert")

    with pytest.raises(TypeError, match=r"every setting needs a tier"):

        @S.schema
        @dataclasses.dataclass(frozen=True)
        class Bad2:
            y: int = dataclasses.field(default=1, metadata={"check": S.integer(0), "doc": "a count"})


def test_render_refuses_a_document_without_the_markers():
    with pytest.raises(ValueError, match=r"no settings-reference markers for 'horizon'"):
        render("# no tables here\n")


@pytest.mark.parametrize(
    "value, text", [(1e4, "1e4"), (1e-6, "1e-6"), (2.5e-5, "2.5e-5"), (0.25, "0.25"), (1.0, "1.0"), (7, "7")]
)
def test_defaults_are_written_as_a_problem_file_would(value, text):
    assert format_number(value) == text


def test_the_solve_flag_offers_the_stop_types_values():
    assert S.choices_of(S.PTRSettings, "stop") == get_args(S.Stop) == ("paper", "optimal")
