"""Read YAML while remembering the line of every key, so errors can point at it."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any, Callable

import yaml

from hdpt.config.files import note_read
from hdpt.errors import ConfigError

# libyaml's loader when PyYAML has it (it composes tens of times faster), else the pure-Python one
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


MAX_FILE_BYTES = 64 * 1024 * 1024  # a CSV table larger than this is refused
MAX_YAML_BYTES = 2 * 1024 * 1024  # a YAML file larger than this is refused (big tables belong in a CSV)
MAX_YAML_VALUES = 500_000  # values in a document after expanding its aliases (a YAML "alias bomb" is refused)


class YamlLimit(Exception):
    """A document beyond MAX_YAML_VALUES, or a duplicate key; carries the line."""

    def __init__(self, line: int | None, msg: str):
        self.line = line
        super().__init__(msg)


def _record_lines(root: yaml.Node, out: dict[tuple, int]) -> None:
    """Record the line of every key path, without recursion, counting values after alias expansion."""
    stack: list[tuple[yaml.Node, tuple]] = [(root, ())]
    count = 0
    while stack:
        node, path = stack.pop()
        count += 1
        if count > MAX_YAML_VALUES:
            raise YamlLimit(
                node.start_mark.line + 1, f"more than {MAX_YAML_VALUES:,} values after expanding aliases (anchors referenced over and over); refused"
            )
        out.setdefault(path, node.start_mark.line + 1)
        if isinstance(node, yaml.MappingNode):
            seen: set[str] = set()
            for key_node, value_node in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    # merge keys (<<: *anchor) contribute the anchor's keys at this level; their
                    # values count like any others (a merged alias bomb is still a bomb)
                    merged = value_node.value if isinstance(value_node, yaml.SequenceNode) else [value_node]
                    for m in merged:
                        for k2, v2 in getattr(m, "value", []):
                            if isinstance(k2, yaml.ScalarNode):
                                out.setdefault(path + (k2.value,), k2.start_mark.line + 1)
                                stack.append((v2, path + (k2.value,)))
                    continue
                key = key_node.value if isinstance(key_node, yaml.ScalarNode) else str(key_node.value)
                if key in seen:
                    where = ".".join(str(p) for p in path + (key,))
                    raise YamlLimit(key_node.start_mark.line + 1, f"duplicate key {where!r}: give each key once")
                seen.add(key)
                out[path + (key,)] = key_node.start_mark.line + 1
                stack.append((value_node, path + (key,)))
        elif isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                out[path + (i,)] = item.start_mark.line + 1
                stack.append((item, path + (i,)))


def read_limited(path: Path, what: str = "file", limit: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of a regular file no larger than ``limit`` (no devices, fifos or folders). The file is opened
    first (without blocking) and checked through that handle, so it cannot be swapped between check and read."""
    import os
    import stat as _stat

    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise ValueError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if _stat.S_ISDIR(st.st_mode):
            raise ValueError(f"{what} {path} is a directory")
        if not _stat.S_ISREG(st.st_mode):
            raise ValueError(f"{what} {path} is not a regular file")
        if st.st_size > limit:
            raise ValueError(
                f"{what} {path} is {st.st_size / 2**20:.1f} MiB, over the {limit / 2**20:g} MiB limit"
                + (" (put large tables in a CSV next to it)" if limit == MAX_YAML_BYTES else "")
            )
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise ValueError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    if len(data) > limit:
        raise ValueError(f"{what} {path} is over the {limit / 2**20:g} MiB limit")
    note_read(path, data)
    return data


class LoadedYaml:
    """The parsed document plus a map from key path to line number."""

    def __init__(self, path: Path, data: Any, lines: dict[tuple, int], sha256: str = ""):
        self.path = path
        self.data = data
        self.lines = lines
        self.sha256 = sha256  # of the bytes parsed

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
    try:
        exists, is_dir = path.exists(), path.is_dir()
    except OSError as exc:  # a folder on the way that may not be searched
        raise ConfigError(str(path), [("", None, f"cannot read file: {exc.strerror or exc}")]) from None
    if not exists:
        raise ConfigError(str(path), [("", None, "file does not exist")])
    if is_dir:
        raise ConfigError(str(path), [("", None, "is a directory, expected a YAML file")])
    try:
        raw = read_limited(path, "YAML file", MAX_YAML_BYTES)
        text = raw.decode("utf-8")
    except ValueError as exc:
        raise ConfigError(str(path), [("", None, str(exc))]) from None
    except UnicodeDecodeError as exc:
        raise ConfigError(str(path), [("", None, f"cannot read file: {exc}")]) from None
    try:
        node = yaml.compose(text, Loader=_SAFE_LOADER)
        lines: dict[tuple, int] = {}
        if node is not None:
            _record_lines(node, lines)  # before constructing: refuses alias bombs and duplicate keys
        data = yaml.load(text, Loader=_SAFE_LOADER)
    except YamlLimit as exc:
        raise ConfigError(str(path), [("", exc.line, str(exc))]) from None
    except ValueError as exc:  # e.g. an integer of thousands of digits
        raise ConfigError(str(path), [("", None, f"a value cannot be read: {str(exc)[:120]}")]) from None
    except RecursionError:
        raise ConfigError(str(path), [("", None, "nesting too deep (hundreds of levels of [ or {): refused")]) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        msg = f"malformed YAML: {exc.problem or exc}"
        if exc.context:
            msg += f" ({exc.context})"
        raise ConfigError(str(path), [("", line, msg)]) from None
    except yaml.YAMLError as exc:
        raise ConfigError(str(path), [("", None, f"malformed YAML: {exc}")]) from None
    if not isinstance(data, dict):
        hint = ""
        if path.suffix.lower() == ".csv":
            hint = f" — this looks like a CSV table: wrap it in a cycle file (schema_version: 1, name: …, csv: {path.name}) next to it, see cycles/*.yaml"
        raise ConfigError(str(path), [("", 1, "expected a mapping of keys at the top level" + hint)])
    return LoadedYaml(path, data, lines, hashlib.sha256(raw).hexdigest())


def with_lines(err: ConfigError) -> ConfigError:
    """``err`` with the line of each of its key paths filled in from its YAML file: for the checks made
    after loading, against another file (a schedule's gears against the vehicle's gearbox). The error as
    it is when the file cannot be read again or has no such key."""
    if all(line is not None or not path for path, line, _ in err.problems):
        return err
    try:
        doc = load_yaml(err.file)
    except (ConfigError, OSError, ValueError):
        return err
    problems = []
    for path, line, msg in err.problems:
        loc = tuple(int(p) if p.isdigit() else p for p in path.split("."))
        while line is None and loc:  # the deepest prefix of the key path the file has (not the document's first line)
            line = doc.lines.get(loc)
            loc = loc[:-1]
        problems.append((path, line, msg))
    return ConfigError(err.file, problems)


def json_key_lines(text: str) -> Callable[[tuple], int | None]:
    """``line_of`` for a JSON document that ``json`` has parsed: JSON is YAML's flow style, so YAML's
    composer gives each key's line. Composed only when an error first asks; a document YAML cannot
    compose (a tab where YAML wants spaces) gives no lines."""
    found: list[LoadedYaml] = []

    def line_of(loc: tuple) -> int | None:
        if not found:
            lines: dict[tuple, int] = {}
            try:
                node = yaml.compose(text, Loader=_SAFE_LOADER)
                if node is not None:
                    _record_lines(node, lines)
            except (yaml.YAMLError, YamlLimit, ValueError, RecursionError):
                lines = {}
            found.append(LoadedYaml(Path(), None, lines))
        return found[0].line_of(loc)

    return line_of
