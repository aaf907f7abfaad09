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
                issues.append(SpecIssue(file, knode.start_mark.line + 1, dotted(path + (key,)),
                                        f"duplicate key (first defined on line {seen[key]})"))
            seen[key] = knode.start_mark.line + 1
            _walk(vnode, path + (key,), loc, file, issues)
            loc.lines[path + (key,)] = knode.start_mark.line + 1
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _walk(item, path + (i,), loc, file, issues)


def load_yaml_text(text: str, file: str) -> tuple[Any, Located]:
    """Parse ``text`` (named ``file`` in errors) into data and line locations."""
    loc = Located(file)
    try:
        node = yaml.compose(text, Loader=_Loader)
        data = yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        problem = getattr(exc, "problem", None) or str(exc)
        raise SpecError(SpecIssue(file, line, "", f"malformed YAML: {problem}")) from None
    issues: list[SpecIssue] = []
    if node is not None:
        _walk(node, (), loc, file, issues)
    if issues:
        raise SpecError(issues)
    return data, loc


def load_yaml(path: str | Path) -> tuple[Any, Located]:
    """Read and parse a YAML file; a missing file is a ``SpecError`` naming it."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise SpecError(SpecIssue(str(path), None, "", f"cannot read file: {exc.strerror}")) from None
    return load_yaml_text(text, str(path))
