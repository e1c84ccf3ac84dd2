"""Shared pieces of the configuration models: the strict base class and table helpers."""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, get_args

from pydantic import BaseModel, ConfigDict, ValidationInfo, model_validator

from hdpt.config.files import note_named

SCHEMA_VERSION = 1


class Spec(BaseModel):
    """Strict base: unknown keys are errors, values are immutable once validated, and a yes/no value
    is not a number (YAML reads ``yes``, ``on``, ``true`` as booleans, which pydantic would take as 1)."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _no_booleans_for_numbers(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for name, field in cls.model_fields.items():
                key = field.alias or name
                if key in data and _numeric(field.annotation):
                    where = _boolean_at(data[key])
                    if where is not None:
                        raise at_key(key + where, "a yes/no value where a number is expected")
        return data


def _numeric(annotation: Any) -> bool:
    """Does a field's type take a number (int or float, also inside lists, optionals or literals) and not a bool?"""
    seen: set[Any] = set()

    def walk(a: Any) -> tuple[bool, bool]:  # (takes a number, takes a bool)
        if a is bool:
            return False, True
        if a in (int, float):
            return True, False
        if isinstance(a, (int, float)):  # a Literal's value
            return (False, True) if isinstance(a, bool) else (True, False)
        if id(a) in seen:
            return False, False
        seen.add(id(a))
        num = boo = False
        for arg in get_args(a):
            n, b = walk(arg)
            num, boo = num or n, boo or b
        return num, boo

    num, boo = walk(annotation)
    return num and not boo


def _boolean_at(value: Any) -> str | None:
    """The key-path suffix of the first boolean in a value (``""`` for the value itself), else None."""
    if isinstance(value, bool):
        return ""
    if isinstance(value, list):
        for i, v in enumerate(value):
            sub = _boolean_at(v)
            if sub is not None:
                return f".{i}{sub}"
    return None


def at_key(path: str, msg: str) -> ValueError:
    """An error located at a key below the model being validated, e.g. ``at_key("time_s.3", ...)``.

    The loader turns the ``[path]`` prefix into a longer key path, so the message names the key
    and its line rather than the line of the enclosing mapping.
    """
    return ValueError(f"[{path}] {msg}")


def strictly_increasing(values: list[float], what: str) -> None:
    for i, (a, b) in enumerate(zip(values, values[1:]), start=1):
        if not b > a:
            raise at_key(f"{what}.{i}", f"{what} must be strictly increasing, but {b:g} follows {a:g}")


def same_length(named: Mapping[str, Sequence[Any] | None]) -> None:
    lens = {k: len(v) for k, v in named.items() if v is not None}
    if len(set(lens.values())) > 1:
        raise ValueError("columns must have the same length, got " + ", ".join(f"{k}: {n}" for k, n in lens.items()))


def table_path(base_dir: Path, rel: str) -> Path:
    """The file a ``csv:`` key names: relative, and in or below the configuration file's folder."""
    p = Path(rel)
    if p.is_absolute():
        raise ValueError(f"csv: {rel!r} is an absolute path; name a file in or below the folder of this file")
    # a symbolic link on the way (to the table, or to this file's folder) that later leads elsewhere: the input
    # cache must see it, as this check would
    note_named(base_dir / p)
    note_named(base_dir)
    try:
        full = (base_dir / p).resolve()
    except (OSError, RuntimeError):  # a symbolic-link loop (RuntimeError before Python 3.13)
        raise ValueError(f"csv: {rel!r} is a loop of symbolic links") from None
    try:
        full.relative_to(base_dir.resolve())
    except ValueError:
        raise ValueError(f"csv: {rel!r} leaves the folder of this file; tables must be in or below it") from None
    return full


def _column_label(header: list[str], name: str) -> str:
    """A column's name if it looks like a table key, else only its position (echo nothing else)."""
    if re.fullmatch(r"[A-Za-z][A-Za-z0-9_]{0,39}", name):
        return repr(name)
    return f"{header.index(name) + 1}"


def _short(cell: str) -> str:
    return cell if len(cell) <= 24 else cell[:21] + "..."


def read_csv_columns(path: Path) -> dict[str, list[float]]:
    """Numeric CSV with a header row -> {column: values}. Errors name the file and line."""
    from hdpt.config.yaml_io import read_limited

    try:
        exists = path.exists()
    except OSError as exc:  # a folder on the way that may not be searched
        raise ValueError(f"cannot read CSV file {path}: {exc.strerror or exc}") from None
    if not exists:
        raise ValueError(f"CSV file {path} does not exist")
    try:
        text = read_limited(path, "CSV file").decode("utf-8-sig")  # a byte-order mark (a spreadsheet's UTF-8 export) is not part of the header
    except UnicodeDecodeError:
        raise ValueError(f"CSV file {path} is not UTF-8 text") from None
    cols: dict[str, list[float]] = {}
    reader = csv.reader(io.StringIO(text, newline=""))
    lineno = 1
    try:
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise ValueError(f"CSV file {path} is empty") from None
        for h in header:
            cols[h] = []
        for lineno, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise ValueError(f"{path}:{lineno}: expected {len(header)} values, found {len(row)}")
            for h, cell in zip(header, row):
                try:
                    if "_" in cell:  # Python's float() reads "1_0" as 10; a table should not
                        raise ValueError
                    cols[h].append(float(cell) if cell.strip() else float("nan"))
                except ValueError:
                    # the cell itself is not echoed: the file may not be a table at all
                    raise ValueError(f"{path}:{lineno}: column {_column_label(header, h)}: not a number") from None
    except csv.Error as exc:
        raise ValueError(f"{path}:{lineno}: not a readable CSV table ({exc})") from None
    return cols


def _columns_optional_in_schema(schema: dict) -> None:
    """In the published JSON Schema the columns are optional: they may come from ``csv:`` instead."""
    cols = [k for k in schema.get("required", []) if k not in ("schema_version", "name", "capacity_form")]
    schema["required"] = [k for k in schema.get("required", []) if k not in cols]
    if not schema["required"]:
        del schema["required"]


class CsvBacked(Spec):
    """A table whose columns are given inline, or read from ``csv:`` (a file next to the YAML).

    The CSV's header names must be the column keys of the table; other CSV columns are ignored.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False, json_schema_extra=_columns_optional_in_schema)

    @model_validator(mode="before")
    @classmethod
    def _load_csv(cls, data: Any, info: ValidationInfo) -> Any:
        if not isinstance(data, dict) or "csv" not in data:
            return data
        base = Path((info.context or {}).get("base_dir", "."))
        rel = data["csv"]
        if not isinstance(rel, str):
            raise ValueError("csv must be a file name")
        cols = read_csv_columns(table_path(base, rel))
        known = {n for n in cls.model_fields if n not in ("csv", "source")}
        unknown = [c for c in cols if c not in known]
        if unknown and len(unknown) == len(cols):
            # none of the header is ours: do not echo it (the file may not be a table at all)
            raise ValueError(f"{rel}: its header names none of this table's columns ({', '.join(sorted(known))})")
        if unknown:
            raise ValueError(
                f"{rel}: column {_short(unknown[0])!r} is not a key of this table (its columns: "
                f"{', '.join(sorted(known))}); a misspelt column would otherwise be ignored"
            )
        twice = [c for c in cols if c in data]
        if twice:
            raise ValueError(f"{rel}: column {twice[0]!r} is given both inline and in the CSV; give the table in one place")
        out = dict(data)
        for name, _field in cls.model_fields.items():
            if name in ("csv", "source") or name in out:
                continue
            if name in cols:
                vals = cols[name]
                if any(v != v for v in vals):
                    row = next(i for i, v in enumerate(vals) if v != v) + 2
                    raise ValueError(f"{rel}:{row}: column {name!r} has an empty or NaN cell")
                out[name] = vals
        return out
