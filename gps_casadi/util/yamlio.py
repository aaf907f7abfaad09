"""YAML loading that remembers where every value came from.

``load_yaml(path)`` returns the plain data and a ``Located`` view that maps a key path
(``("horizon", "K")``) to its 1-based line, so validation errors can cite ``file:line``.
:func:`merge_overlay` merges an overlay document onto its base (a problem file's ``extends:``)
and keeps, for every key, the file and line that set it.
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ..errors import SpecError, SpecIssue
from .files import read_text

KeyPath = tuple[Any, ...]


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e4`` as a float (YAML 1.1 wants ``1.0e+4``)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.VERBOSE,
    ),
    list("-+0123456789."),
)


@dataclass
class Located:
    """Line numbers of a loaded YAML document, by key path, and (for a merged document) the
    file each key path was set in.

    ``file`` names the document in messages; ``origins`` maps a key path set by another file
    (the base of an overlay) to that file's (name, key), ``key`` being whatever the caller uses
    to find the file again (a :class:`~gps_casadi.spec.sources.Sources` key). A path without an
    entry belongs to ``file`` (``key``)."""

    file: str
    lines: dict[KeyPath, int] = field(default_factory=dict)
    key: str = ""
    origins: dict[KeyPath, tuple[str, str]] = field(default_factory=dict)

    def _anchor(self, path: KeyPath) -> KeyPath:
        """``path`` or its nearest ancestor that has a line (``()`` when none has)."""
        path = tuple(path)
        while path and path not in self.lines:
            path = path[:-1]
        return path

    def line(self, path: KeyPath) -> int | None:
        """Line of ``path``, or of its nearest ancestor that has one."""
        return self.lines.get(self._anchor(path))

    def origin(self, path: KeyPath) -> tuple[str, str]:
        """(name, key) of the file that set ``path`` (or its nearest located ancestor)."""
        return self.origins.get(self._anchor(path), (self.file, self.key))

    def issue(self, path: KeyPath, message: str) -> SpecIssue:
        return SpecIssue(self.origin(path)[0], self.line(path), dotted(path), message)


def dotted(path: KeyPath) -> str:
    """``("a", 0, "b")`` -> ``"a[0].b"``."""
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def _walk(node: yaml.Node, path: KeyPath, loc: Located, file: str, issues: list[SpecIssue]) -> None:
    loc.lines[path] = node.start_mark.line + 1
    if isinstance(node, yaml.MappingNode):
        seen: dict[Any, int] = {}
        for knode, vnode in node.value:
            key = knode.value
            if key in seen:
                issues.append(
                    SpecIssue(
                        file,
                        knode.start_mark.line + 1,
                        dotted(path + (key,)),
                        f"duplicate key (first defined on line {seen[key]})",
                    )
                )
            seen[key] = knode.start_mark.line + 1
            _walk(vnode, path + (key,), loc, file, issues)
            loc.lines[path + (key,)] = knode.start_mark.line + 1
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _walk(item, path + (i,), loc, file, issues)


def refuse_aliases(text: str, file: str) -> None:
    """Specs are refused with anchors or aliases (``&a`` / ``*a``).

    An alias is a reference: a few hundred bytes of aliases to aliases describe a document of
    billions of nodes, which the line-number walk (and any consumer) would expand. Specs are
    short and written by hand, so the cheap and complete rule is none at all; the event stream
    is scanned before anything is composed, so refusing takes time linear in the text.
    """
    for event in yaml.parse(text, Loader=_Loader):
        anchor = getattr(event, "anchor", None)
        if isinstance(event, yaml.AliasEvent) or anchor is not None:
            what = f"alias *{anchor}" if isinstance(event, yaml.AliasEvent) else f"anchor &{anchor}"
            raise SpecError(
                SpecIssue(
                    file,
                    event.start_mark.line + 1,
                    "",
                    f"YAML anchors and aliases are not allowed in a spec (found {what}); write the values out",
                )
            )


def load_yaml_text(text: str, file: str, key: str = "") -> tuple[Any, Located]:
    """Parse ``text`` (named ``file`` in errors, found again by ``key``) into data and line
    locations."""
    loc = Located(file, key=key)
    issues: list[SpecIssue] = []
    try:
        refuse_aliases(text, file)
        node = yaml.compose(text, Loader=_Loader)
        data = yaml.load(text, Loader=_Loader)
        if node is not None:
            _walk(node, (), loc, file, issues)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        problem = getattr(exc, "problem", None) or str(exc)
        raise SpecError(SpecIssue(file, line, "", f"malformed YAML: {problem}")) from None
    except RecursionError:  # PyYAML composes recursively: [[[[...]]]] thousands deep
        raise SpecError(SpecIssue(file, None, "", "malformed YAML: nested too deeply")) from None
    if issues:
        raise SpecError(issues)
    return data, loc


def load_yaml(path: str | Path) -> tuple[Any, Located]:
    """Read and parse a YAML file; an unreadable one is an ``InputError`` naming it."""
    return load_yaml_text(read_text(path), str(path))


def _under(path: KeyPath, prefix: KeyPath) -> bool:
    return path[: len(prefix)] == prefix


def _take(dst: Located, src: Located, prefix: KeyPath) -> None:
    """Drop ``dst``'s locations at and under ``prefix``, then copy ``src``'s there."""
    for table in (dst.lines, dst.origins):
        for p in [p for p in table if _under(p, prefix)]:
            del table[p]
    for p, line in src.lines.items():
        if _under(p, prefix):
            dst.lines[p] = line
            dst.origins[p] = src.origin(p)


def _merge(base: dict, over: dict, path: KeyPath, loc: Located | None, over_loc: Located | None) -> dict:
    """RFC 7396 (JSON merge patch) of ``over`` onto ``base`` at ``path``, locations alongside
    (none when ``loc`` is None: :func:`merge_patch`)."""
    out = dict(base)  # the base's key order; new keys after it
    for key, value in over.items():
        p = path + (key,)
        if value is None:  # null removes the key
            out.pop(key, None)
            if loc is not None:
                _take(loc, Located(""), p)
        elif isinstance(value, dict):  # a mapping merges into the base's (or into {})
            into = out.get(key)
            if not isinstance(into, dict):
                into = {}
                if loc is not None:
                    _take(loc, Located(""), p)
            out[key] = _merge(into, value, p, loc, over_loc)
            if loc is not None and over_loc is not None:
                loc.lines[p] = over_loc.lines[p]
                loc.origins[p] = over_loc.origin(p)
        else:  # a scalar or a list replaces
            out[key] = value
            if loc is not None and over_loc is not None:
                _take(loc, over_loc, p)
    return out


def merge_patch(base: dict, over: dict) -> dict:
    """``over`` merged onto ``base`` by the overlays' rule (:func:`merge_overlay`, RFC 7396),
    for documents without locations (a tool's generated file). Neither argument is changed:
    what the result shares with them is copied."""
    return copy.deepcopy(_merge(base, over, (), None, None))


def merge_overlay(base: dict, base_loc: Located, over: dict, over_loc: Located) -> tuple[dict, Located]:
    """``over`` merged onto ``base``, with every key located in the file that set it.

    The rule is RFC 7396's JSON merge patch: a mapping merges key by key, recursively (into an
    empty one where the base has no mapping); a null removes the key; any other value (a
    number, a string, a list) replaces the base's. The result's locations name ``over_loc``'s
    file for what the overlay set and ``base_loc``'s (or its own origins) for the rest, so a
    validation error after the merge cites the line that set the value."""
    loc = Located(over_loc.file, {}, over_loc.key)
    for p, line in base_loc.lines.items():
        loc.lines[p] = line
        loc.origins[p] = base_loc.origin(p)
    data = _merge(base, over, (), loc, over_loc)
    loc.lines[()] = over_loc.lines.get((), 1)
    loc.origins.pop((), None)
    return data, loc
