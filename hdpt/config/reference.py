"""The parameter reference (docs/parameters.md), generated from the JSON Schemas of the file kinds.

    python -m hdpt.config.reference > docs/parameters.md

A test keeps the committed file equal to this output, so the reference cannot drift from the models.
"""

from __future__ import annotations

import json
import sys
from typing import Any

from hdpt.config.validate import json_schema

KINDS = (
    ("vehicle", "The vehicle file (`vehicles/*.yaml`)"),
    ("cycle", "The cycle file (`cycles/*.yaml`)"),
    ("schedule", "The shift-schedule file (`schedules/*.yaml`)"),
    ("jobs", "The batch job file (`hdpt batch jobs.yaml`)"),
)


def _type(p: dict[str, Any]) -> str:
    if "$ref" in p:
        name = p["$ref"].rsplit("/", 1)[1]
        return f"[{name}](#{name.lower()})"
    if "anyOf" in p:
        kinds = [_type(x) for x in p["anyOf"] if x.get("type") != "null"]
        return " or ".join(kinds) + (" or null" if any(x.get("type") == "null" for x in p["anyOf"]) else "")
    if "enum" in p:
        return " \\| ".join(f"`{v}`" for v in p["enum"])
    if "const" in p:
        return f"`{p['const']}`"
    t = p.get("type", "any")
    if t == "array":
        return f"list of {_type(p.get('items', {}))}"
    return str(t)


def _bounds(p: dict[str, Any]) -> str:
    src = p
    if "anyOf" in p:
        src = next((x for x in p["anyOf"] if x.get("type") not in (None, "null")), p)
    out = []
    for key, sym in (("minimum", "≥"), ("exclusiveMinimum", ">"), ("maximum", "≤"), ("exclusiveMaximum", "<")):
        if key in src:
            out.append(f"{sym} {src[key]:g}")
    for key, fmt in (("minItems", "at least {} items"), ("maxItems", "at most {} items"), ("minLength", "length ≥ {}"), ("maxLength", "length ≤ {}")):
        if key in src:
            out.append(fmt.format(src[key]))
    if "pattern" in src:
        out.append(f"pattern `{src['pattern']}`")
    return ", ".join(out)


def _cell(text: Any) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _table(schema: dict[str, Any]) -> list[str]:
    req = set(schema.get("required", []))
    lines = ["| key | type | required / default | bounds | description |", "|---|---|---|---|---|"]
    for key, p in schema.get("properties", {}).items():
        default = "required" if key in req else ("—" if "default" not in p else f"`{json.dumps(p['default'], ensure_ascii=False)}`")
        lines.append(f"| `{key}` | {_cell(_type(p))} | {_cell(default)} | {_cell(_bounds(p))} | {_cell(p.get('description', ''))} |")
    return lines


def parameter_reference() -> str:
    out = [
        "# Parameter reference",
        "",
        "Generated from the file kinds' JSON Schemas (`python -m hdpt.config.reference > docs/parameters.md`; a test",
        "keeps this file current). Every key carries its unit in its name; unknown keys are errors; tables may come",
        "from a CSV next to the file (`csv:`), whose columns are the table's keys. Cross-field rules (a converter",
        "that creates no energy, a full-load curve that reaches 0 N·m, pressure profiles within the line pressure,",
        "…) are checked on top of these bounds; `hdpt validate` lists every problem with its line.",
        "",
    ]
    for kind, title in KINDS:
        s = json_schema(kind)
        out += [f"## {title}", "", _cell(s.get("description", "")), ""]
        out += _table(s)
        out.append("")
        for name, sub in sorted(s.get("$defs", {}).items()):
            out += [f"### {name}", "", _cell(sub.get("description", "")), ""]
            out += _table(sub)
            out.append("")
    return "\n".join(out).rstrip() + "\n"


if __name__ == "__main__":
    sys.stdout.write(parameter_reference())
