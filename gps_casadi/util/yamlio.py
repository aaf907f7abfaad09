"""YAML loading that remembers where every value came from.

``load_yaml(path)`` returns the plain data and a ``Located`` view that maps a key path
(``("horizon", "K")``) to its 1-based line, so validation errors can cite ``file:line``.
"""

from __future__ import annotations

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
    """Line numbers of a loaded YAML document, by key path."""

    file: str
    lines: dict[KeyPath, int] = field(default_factory=dict)

    def line(self, path: KeyPath) -> int | None:
        """Line of ``path``, or of its nearest ancestor that has one."""
        path = tuple(path)
        while path:
            if path in self.lines:
                return self.lines[path]
            path = path[:-1]
        return self.lines.get((), None)

    def issue(self, path: KeyPath, message: str) -> SpecIssue:
        return SpecIssue(self.file, self.line(path), dotted(path), message)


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


def load_yaml_text(text: str, file: str) -> tuple[Any, Located]:
    """Parse ``text`` (named ``file`` in errors) into data and line locations."""
    loc = Located(file)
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
