"""The unit vocabulary of model parameters: a unit string in, the factor to radians out.

Parameters are declared in readable units (``20.0 deg``) and stored in the model's units, where
angles are radians. A unit string is a product of known names with optional integer powers:

    unit   := term (('*' | '/') term)*
    term   := name ('^' int)? | '(' unit ')'

Known names: the model's own base units (``U_M``, ``U_L``, ``U_T``; any ``U_<LETTERS>``), the
coherent SI units (``m``, ``s``, ``kg``, ``N``, ``J``, ``W``, ``Pa``: a model in SI is in its own
units, so they carry no factor; prefixed ones such as ``km`` would need one and are refused), the
angles ``rad`` and every spelling of degrees (``deg``, ``degree``, ``degrees``, ``°``), and the
explicit dimensionless spellings ``-``, ``1`` and the empty string. Everything else is refused
with the vocabulary, so a typo (``dge``) can never silently leave a value in the wrong unit.
Only angles carry a factor (π/180 per degree, raised to the degree's power); the base units
are already the model's units.
"""

from __future__ import annotations

import math
import re

DIMENSIONLESS = ("-", "1", "")
ANGLE_FACTORS: dict[str, float] = {
    "rad": 1.0,
    "deg": math.pi / 180.0,
    "degree": math.pi / 180.0,
    "degrees": math.pi / 180.0,
    "°": math.pi / 180.0,
}
BASE_UNIT = re.compile(r"U_[A-Z]+")
SI_UNITS = ("m", "s", "kg", "N", "J", "W", "Pa")
MAX_POWER = 12  # |power| beyond this is a typo, and would overflow the factor of a degree
VOCABULARY = ("U_M", "U_L", "U_T (any U_<LETTERS>)", *SI_UNITS, *ANGLE_FACTORS, "- or 1 (dimensionless)")

_TOKEN = re.compile(r"\s*(?:(?P<name>°|[A-Za-z_][A-Za-z0-9_]*)|(?P<num>[-+]?\d+)|(?P<op>[*/^()]))")


class UnitError(ValueError):
    """A unit string outside the vocabulary (the message lists what is allowed)."""


def radians_factor(unit: str) -> float:
    """The factor that turns a value in ``unit`` into the model's units (radians for angles)."""
    text = unit.strip()
    if text in DIMENSIONLESS:
        return 1.0
    tokens = _tokenize(text, unit)
    factor, pos = _product(tokens, 0, unit)
    if pos != len(tokens):
        raise _fail(unit, f"unexpected {tokens[pos][1]!r}")
    return factor


def _fail(unit: str, what: str) -> UnitError:
    return UnitError(f"unit {unit!r}: {what}; {_allowed()}")


def _allowed() -> str:
    return "known units: " + ", ".join(VOCABULARY) + "; combine with *, / and ^ (U_L/U_T^2)"


def _tokenize(text: str, unit: str) -> list[tuple[str, str]]:
    """(kind, text) tokens; anything that is not a name, an integer or an operator is refused."""
    tokens: list[tuple[str, str]] = []
    pos = 0
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None or m.end() == pos:
            raise _fail(unit, f"unexpected {text[pos:].strip()[:10]!r}")
        kind = m.lastgroup or "op"
        tokens.append((kind, m.group(kind)))
        pos = m.end()
        while pos < len(text) and text[pos].isspace():
            pos += 1
    return tokens


def _product(tokens: list[tuple[str, str]], pos: int, unit: str) -> tuple[float, int]:
    """term (('*' | '/') term)*, from ``pos``; returns the factor and the next position."""
    factor, pos = _term(tokens, pos, unit)
    while pos < len(tokens) and tokens[pos] in (("op", "*"), ("op", "/")):
        op = tokens[pos][1]
        f, pos = _term(tokens, pos + 1, unit)
        factor = factor * f if op == "*" else factor / f
    return factor, pos


def _term(tokens: list[tuple[str, str]], pos: int, unit: str) -> tuple[float, int]:
    """name ('^' int)? or '(' unit ')' ('^' int)?"""
    if pos >= len(tokens):
        raise _fail(unit, "ends where a unit name was expected")
    kind, text = tokens[pos]
    if (kind, text) == ("op", "("):
        base, pos = _product(tokens, pos + 1, unit)
        if pos >= len(tokens) or tokens[pos] != ("op", ")"):
            raise _fail(unit, "unbalanced parenthesis")
        pos += 1
    elif kind == "name":
        base = _name_factor(text, unit)
        pos += 1
    elif (kind, text) == ("num", "1"):
        base = 1.0  # 1/U_T
        pos += 1
    else:
        raise _fail(unit, f"unexpected {text!r}")
    if pos < len(tokens) and tokens[pos] == ("op", "^"):
        if pos + 1 >= len(tokens) or tokens[pos + 1][0] != "num":
            raise _fail(unit, "'^' must be followed by an integer power")
        power = int(tokens[pos + 1][1])
        if abs(power) > MAX_POWER:
            raise _fail(unit, f"power {power} out of range [-{MAX_POWER}, {MAX_POWER}]")
        return base**power, pos + 2
    return base, pos


def _name_factor(name: str, unit: str) -> float:
    if name in ANGLE_FACTORS:
        return ANGLE_FACTORS[name]
    if BASE_UNIT.fullmatch(name) or name in SI_UNITS:
        return 1.0
    raise _fail(unit, f"unknown unit {name!r}")
