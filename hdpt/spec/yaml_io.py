"""Read YAML while remembering the line of every key, so errors can point at it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from hdpt.errors import ConfigError


class _LineLoader(yaml.SafeLoader):
    """A SafeLoader that records the start line (1-based) of every mapping key and item."""


def _record_lines(node: yaml.Node, path: tuple, out: dict[tuple, int]) -> None:
    out.setdefault(path, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        for key_node, value_node in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                # merge keys (<<: *anchor) contribute the anchor's keys at this level
                merged = value_node.value if isinstance(value_node, yaml.SequenceNode) else [value_node]
                for m in merged:
                    for k2, v2 in getattr(m, "value", []):
                        if isinstance(k2, yaml.ScalarNode):
                            out.setdefault(path + (k2.value,), k2.start_mark.line + 1)
                continue
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else str(key_node.value)
            out[path + (key,)] = key_node.start_mark.line + 1
            _record_lines(value_node, path + (key,), out)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            out[path + (i,)] = item.start_mark.line + 1
            _record_lines(item, path + (i,), out)


class LoadedYaml:
    """The parsed document plus a map from key path to line number."""

    def __init__(self, path: Path, data: Any, lines: dict[tuple, int]):
        self.path = path
        self.data = data
        self.lines = lines

    def line_of(self, loc: tuple) -> int | None:
        """Line of the deepest known prefix of ``loc`` (pydantic locations may go deeper)."""
        loc = tuple(loc)
        while loc:
            if loc in self.lines:
                return self.lines[loc]
            loc = loc[:-1]
        return self.lines.get((), None)


def load_yaml(path: str | Path) -> LoadedYaml:
    path = Path(path)
    if not path.exists():
        raise ConfigError(str(path), [("", None, "file does not exist")])
    if path.is_dir():
        raise ConfigError(str(path), [("", None, "is a directory, expected a YAML file")])
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(str(path), [("", None, f"cannot read file: {exc}")]) from None
    try:
        node = yaml.compose(text, Loader=_LineLoader)
        data = yaml.load(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        msg = f"malformed YAML: {exc.problem or exc}"
        if exc.context:
            msg += f" ({exc.context})"
        raise ConfigError(str(path), [("", line, msg)]) from None
    except yaml.YAMLError as exc:
        raise ConfigError(str(path), [("", None, f"malformed YAML: {exc}")]) from None
    lines: dict[tuple, int] = {}
    if node is not None:
        _record_lines(node, (), lines)
    if not isinstance(data, dict):
        raise ConfigError(str(path), [("", 1, "expected a mapping of keys at the top level")])
    return LoadedYaml(path, data, lines)
