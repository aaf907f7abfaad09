"""Command-line values through the settings' own checkers, and one-line usage errors.

A flag that sets a settings field (``--w-nu``, ``--workers``) is typed by :func:`setting_flag`,
which parses the text and then runs the field's checker from :mod:`gps_casadi.spec.settings`:
the flag refuses exactly what the problem file refuses (0, negatives, NaN, infinity, ...), with
the same words. :class:`Parser` reports a usage error in one line naming the flag (exit 2).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Callable
from typing import Any, NoReturn

from ..spec.settings import Bad, Checker, checker_of, integer


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``error: argument --w-nu: must be a number > 0, got 0.0``."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"error: {message} (see {self.prog} --help)\n")
        raise SystemExit(2)


def checked(parse: Callable[[str], Any], check: Checker, what: str) -> Callable[[str], Any]:
    """An argparse ``type``: ``parse`` the text (a float, an int), then ``check`` the value."""

    def convert(text: str) -> Any:
        try:
            value = parse(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
        try:
            return check(value)
        except Bad as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return convert


def setting_flag(cls: type, name: str) -> Callable[[str], Any]:
    """The ``type`` of a flag that overrides field ``name`` of settings class ``cls``."""
    check = checker_of(cls, name)
    default = next(f.default for f in dataclasses.fields(cls) if f.name == name)
    is_int = isinstance(default, int) and not isinstance(default, bool)  # the field's type, by its default
    return checked(int, check, "an integer") if is_int else checked(float, check, "a number")


def count_flag(lo: int) -> Callable[[str], Any]:
    """An integer flag of at least ``lo`` that no settings field backs (``--limit``)."""
    return checked(int, integer(lo), "an integer")
