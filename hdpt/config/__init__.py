"""Configuration files: load YAML, validate with pydantic, report errors with file, key and line."""

from __future__ import annotations

import re
from pathlib import Path
from typing import TypeVar

from pydantic import BaseModel, ValidationError
from pydantic_core import ErrorDetails

from hdpt.config.cycle import Cycle
from hdpt.config.files import resolve_file
from hdpt.config.schedule import Schedule
from hdpt.config.vehicle import Vehicle
from hdpt.config.yaml_io import LoadedYaml, load_yaml
from hdpt.errors import ConfigError

__all__ = ["Cycle", "Schedule", "Vehicle", "resolve_file", "load_spec", "load_vehicle", "load_cycle", "load_schedule", "kinds"]


def kinds() -> dict[str, type[BaseModel]]:
    """The kinds of configuration file, by name. The batch job file's models are built on this first
    call, not at import: a run never needs them."""
    from hdpt.config.jobs import JobFile

    return {"vehicle": Vehicle, "cycle": Cycle, "schedule": Schedule, "jobs": JobFile}


M = TypeVar("M", bound=BaseModel)


def _format_loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _message(err: ErrorDetails) -> str:
    kind = err.get("type", "")
    if kind == "extra_forbidden":
        return "unknown key (not part of the schema; check the spelling)"
    if kind == "missing":
        return "missing required key"
    msg = err.get("msg", "invalid value")
    for prefix in ("Value error, ", "Assertion failed, "):
        if msg.startswith(prefix):
            msg = msg[len(prefix) :]
    if "input" in err and kind not in ("model_type",) and not isinstance(err["input"], (dict, list)):
        msg += f" (got {err['input']!r})"
    return msg


_AT_KEY = re.compile(r"^\[([A-Za-z0-9_.]+)\] ")


def validation_problems(exc: ValidationError, doc: LoadedYaml) -> list[tuple[str, int | None, str]]:
    problems = []
    for err in exc.errors():
        loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function-")))
        msg = _message(err)
        m = _AT_KEY.match(msg)
        if m:  # a validator named the key (see hdpt.config.base.at_key)
            loc += tuple(int(x) if x.isdigit() else x for x in m.group(1).split("."))
            msg = msg[m.end() :]
        where = _format_loc(loc)
        if len(where) > 80:
            where = where[:77] + "..."
        problems.append((where, doc.line_of(loc), msg))
    return problems


def validate_doc(model: type[M], doc: LoadedYaml) -> M:
    if "schema_version" not in doc.data:
        # not an hdpt file at all: say so once, and echo none of its contents
        kind = {Vehicle: "vehicle", Cycle: "cycle", Schedule: "schedule"}.get(model, "configuration")
        raise ConfigError(
            str(doc.path),
            [("schema_version", doc.lines.get((), 1), f"missing: this is not an hdpt {kind} file (every hdpt file starts with schema_version: 1)")],
        )
    try:
        return model.model_validate(doc.data, context={"base_dir": doc.path.parent})
    except ValidationError as exc:
        raise ConfigError(str(doc.path), validation_problems(exc, doc)) from None


def load_spec(model: type[M], path: str | Path) -> M:
    return validate_doc(model, load_yaml(path))


def load_vehicle(path: str | Path) -> Vehicle:
    return load_spec(Vehicle, path)


def load_vehicle_and_hash(path: str | Path) -> tuple[Vehicle, str]:
    """The vehicle and the SHA-256 of the bytes it was validated from (read once)."""
    doc = load_yaml(path)
    return validate_doc(Vehicle, doc), doc.sha256


def load_cycle(path: str | Path) -> Cycle:
    return load_spec(Cycle, path)


def load_schedule(path: str | Path) -> Schedule:
    return load_spec(Schedule, path)
