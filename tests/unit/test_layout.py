"""The shipped Foxglove layout refers only to channels and fields the log has."""

from __future__ import annotations

import json

from click.testing import CliRunner

from hdpt.cli import main
from hdpt.io.mcap_log import channel_schema

CLUTCHES = ("CL", "CH", "CR", "C1", "C2")


def _paths(node, out):
    if isinstance(node, dict):
        for k, v in node.items():
            if k in ("value", "topicToRender") and isinstance(v, str) and v.startswith("/"):
                out.append(v)
            else:
                _paths(v, out)
    elif isinstance(node, list):
        for v in node:
            _paths(v, out)
    return out


def _has(schema: dict, fields: list[str]) -> bool:
    for f in fields:
        props = schema.get("properties", {})
        if f not in props:
            return False
        schema = props[f]
    return True


def test_every_path_of_the_layout_is_a_field_of_the_log():
    r = CliRunner().invoke(main, ["layout"])
    assert r.exit_code == 0
    doc = json.loads(r.output)
    assert doc["version"] == 1
    paths = _paths(doc, [])
    assert "/events" in paths and "/engine.spd_engine_rpm" in paths and "/engine.spd_vehicle_kph" in paths
    panels = json.dumps(doc)
    assert panels.count('"panelType": "Plot"') + panels.count('"panelType":"Plot"') >= 6
    for p in paths:
        if p == "/events":
            continue
        topic, *fields = p.split(".")
        assert _has(channel_schema(topic, CLUTCHES), fields), f"{p} is not a field of the log's {topic} channel"


def test_the_layout_follows_the_vehicle_clutches():
    r = CliRunner().invoke(main, ["layout", "--vehicle", "citybus"])
    assert r.exit_code == 0 and "/gearbox.clutches." in r.output
