"""Check configuration files without simulating: every problem at once, with file, line and key."""

from __future__ import annotations

import json
from pathlib import Path

from hdpt.config import kinds, validate_doc
from hdpt.config.files import resolve_file
from hdpt.config.yaml_io import load_yaml
from hdpt.errors import ConfigError, UsageError

SCHEMA_DIR_NAME = "schemas"


def detect_kind(data: dict, path: Path) -> str | None:
    """The file kind from its keys (or, failing that, its folder name)."""
    if "matrix" in data or "runs" in data:
        return "jobs"
    if "engine" in data or "gearbox" in data:
        return "vehicle"
    if "kind" in data or "engine_speed" in data or "speed_throttle" in data:
        return "schedule"
    if "time_s" in data or any(str(k).startswith("speed_") for k in data) or ("csv" in data and "name" in data):
        return "cycle"
    folder = path.parent.name
    return {"vehicles": "vehicle", "cycles": "cycle", "schedules": "schedule"}.get(folder)


def validate_file(path: str | Path, kind: str | None = None) -> tuple[str | None, list[str]]:
    """(kind, problems) for one file; no problems means it is valid."""
    path = Path(path)
    try:
        doc = load_yaml(path)
    except ConfigError as exc:
        return kind, exc.format().splitlines()
    kind = kind or detect_kind(doc.data, path)
    if kind is None:
        return None, [f"{path}: cannot tell the kind of file (vehicle, cycle or schedule); give --kind"]
    try:
        model = validate_doc(kinds()[kind], doc)
    except ConfigError as exc:
        return kind, exc.format().splitlines()
    problems = []
    if kind == "vehicle":
        for key, k in (("default_cycle", "cycle"), ("default_schedule", "schedule")):
            try:
                ref = resolve_file(getattr(model, key), k, path)
                if not ref.exists():
                    raise UsageError(f"{ref} does not exist")
            except UsageError as exc:
                problems.append(f"{path}:{doc.line_of((key,))}: {key}: {exc}")
    return kind, problems


def json_schema(kind: str) -> dict:
    schema = kinds()[kind].model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = f"hdpt {kind} file"
    return schema


def json_schema_text(kind: str) -> str:
    return json.dumps(json_schema(kind), indent=2, ensure_ascii=False) + "\n"
