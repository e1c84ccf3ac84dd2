"""Configuration errors: each bad input names the file, the key path and the line (loader, command line, schema)."""

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import jsonschema
import pytest
import yaml
from click.testing import CliRunner

from hdpt.cli import main
from hdpt.config import load_cycle, load_schedule, load_vehicle
from hdpt.errors import ConfigError
from tests.conftest import CYCLES, HD16T, ROOT, SCHEDULES, VEHICLES

HD16T_TEXT = HD16T.read_text()


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def problem(exc: ConfigError):
    assert len(exc.problems) >= 1
    return exc.problems[0]


@pytest.mark.parametrize("path", VEHICLES, ids=lambda p: p.name)
def test_every_shipped_vehicle_loads(path):
    v = load_vehicle(path)
    assert v.schema_version == 1 and v.provenance


@pytest.mark.parametrize("path", CYCLES, ids=lambda p: p.name)
def test_every_shipped_cycle_loads(path):
    c = load_cycle(path)
    assert c.source and c.licence and len(c.time_s) > 100


@pytest.mark.parametrize("path", SCHEDULES, ids=lambda p: p.name)
def test_every_shipped_schedule_loads(path):
    assert load_schedule(path).source


def _line_of(text: str, needle: str) -> int:
    return text[: text.index(needle)].count("\n") + 1


def _efficiency_above_one(text: str) -> str:
    d = yaml.safe_load(text)
    d["torque_converter"]["torque_ratio"][10] = 1.5  # i = 0.8: K·i = 1.2
    return yaml.safe_dump(d, sort_keys=False)


ANY = "any"  # the message names some line


@dataclass
class Bad:
    """A bad file: how it is made from hd16t.yaml (or a cycle text), the key path, the message and
    the line the loader must report; whether the committed JSON Schema (the editors') rejects it too."""

    id: str
    text: Callable[[str], str] | str | None  # edits hd16t.yaml's text, or a cycle file's text; None: no file
    key: str | None
    msg: str
    line: int | str | None = ANY  # a line number, ANY, or None (the key is missing: no line)
    schema: str | None = None  # a regex the schema's complaint matches; None: not checked
    kind: str = "vehicle"


def _edit(old, new):
    return lambda text: text.replace(old, new, 1)


BAD = [
    Bad("malformed", _edit("mass_kg: 16000.0", "mass_kg: [16000.0"), None, "malformed YAML"),
    Bad("unknown key", _edit("mass_kg: 16000.0", "mass_kg: 16000.0\n  colour: red"), "body.colour", "unknown key", "colour: red", "colour"),
    Bad("missing key", _edit("  mass_kg: 16000.0\n", ""), "body.mass_kg", "missing required key", "\nbody:", "mass_kg"),  # the parent's line
    Bad("wrong type", _edit("mass_kg: 16000.0", "mass_kg: heavy"), "body.mass_kg", "Input should be a valid number", "mass_kg: heavy", "not of type 'number'"),
    Bad("below range", _edit("mass_kg: 16000.0", "mass_kg: -5"), "body.mass_kg", "greater than 500", "mass_kg: -5", "minimum"),
    # (PyYAML, which the schema check here uses, reads 1.0e9 as a string: the schema is not asked)
    Bad("above range", _edit("mass_kg: 16000.0", "mass_kg: 1.0e9"), "body.mass_kg", "Input should be less than", "mass_kg: 1.0e9"),
    Bad("radius", _edit("wheel_radius_m: 0.488", "wheel_radius_m: 0.0"), "body.wheel_radius_m", "greater than 0.2", "wheel_radius_m: 0.0", "minimum"),
    Bad(
        "misspelt key",
        _edit("  idle_speed_rpm: 600.0", "  idle_speed_rpm: 600.0\n  idle_speed_rmp: 600.0"),
        "engine.idle_speed_rmp",
        "unknown key",
        "idle_speed_rmp: 600.0",
        "idle_speed_rmp",
    ),
    Bad("schema version", _edit("schema_version: 1", "schema_version: 7"), "schema_version", "Input should be 1", "schema_version: 7", "1 was expected"),
    # YAML reads yes / on / true as booleans, which pydantic alone would take as the number 1
    Bad("yes for a number", _edit("mass_kg: 16000.0", "mass_kg: yes"), "body.mass_kg", "a yes/no value where a number", "mass_kg: yes", "not of type 'number'"),
    Bad("true as the version", _edit("schema_version: 1", "schema_version: true"), "schema_version", "a yes/no value where a number", "schema_version: true"),
    Bad(
        "boolean in a list",
        _edit("speed_rpm: [600.0, 1400.0, 1600.0", "speed_rpm: [600.0, on, 1600.0"),
        "engine.torque_time_constant.speed_rpm[1]",
        "a yes/no value where a number is expected",
    ),
    Bad(
        "non-monotone",
        _edit("speed_rpm: [600.0, 1400.0, 1600.0", "speed_rpm: [600.0, 1400.0, 1300.0"),
        "engine.torque_time_constant.speed_rpm[2]",
        "strictly increasing",
    ),
    Bad("efficiency", _efficiency_above_one, "torque_converter.torque_ratio[10]", "efficiency K·i = 1.2000 exceeds 1"),
    Bad(
        "time backwards", "schema_version: 1\nname: back\ntime_s: [0, 1, 3, 2]\nspeed_mps: [0, 1, 2, 3]\n", "time_s[3]", "time runs backwards", 3, kind="cycle"
    ),
    # a clutch's name becomes JSON keys and table columns of the log (a quote would break the JSON)
    Bad("clutch name", _edit("\n    CH:\n", "\n    'C\"H':\n"), "gearbox.clutches", "clutch name 'C\"H': a clutch name is a letter", "  clutches:"),
    Bad("no such file", None, None, "file does not exist", None),
]


@pytest.mark.parametrize("case", BAD, ids=lambda c: c.id)
def test_a_bad_file_names_the_file_key_and_line_and_the_command_exits_2(tmp_path, case):
    # the loader: a ConfigError whose first problem has the key path, the message and the line
    path = tmp_path / ("v.yaml" if case.kind == "vehicle" else "c.yaml")
    text = None
    if case.text is not None:
        text = case.text(HD16T_TEXT) if callable(case.text) else case.text
        assert text != HD16T_TEXT
        path.write_text(text)
    load = load_vehicle if case.kind == "vehicle" else load_cycle
    with pytest.raises(ConfigError) as e:
        load(path)
    key, line, msg = problem(e.value)
    assert case.msg in msg and str(path) in str(e.value)
    if case.key is not None:
        assert key == case.key
    if case.line is None:
        assert line is None
    elif case.line == ANY:
        assert line is not None
    else:
        assert line == (case.line if isinstance(case.line, int) else _line_of(text, case.line) + case.line.startswith("\n"))
    # the command line: exit 2 and one clean message naming the file (and the line), nothing written
    out = tmp_path / "out"
    args = [path] if case.kind == "vehicle" else [HD16T, "--cycle", path]
    r = CliRunner().invoke(main, ["run", *map(str, args), "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert r.stderr.startswith("error: ") and "Traceback" not in r.output
    where = rf"{re.escape(str(path))}" + (rf":{line}" if line is not None else "") + (rf": {re.escape(key)}" if key else "")
    assert re.search(where + r": .*" + re.escape(case.msg), r.stderr), r.stderr
    assert not out.exists() or not any(out.iterdir())
    # the JSON Schema the editors use rejects what it can describe
    if case.schema is not None:
        schema = json.loads((ROOT / "schemas" / f"{case.kind}.schema.json").read_text())
        with pytest.raises(jsonschema.ValidationError, match=case.schema):
            jsonschema.validate(yaml.safe_load(text), schema)


# every problem of a file reported at once: tests/unit/test_validate_and_schema.py


def test_cycle_needs_one_speed_unit(tmp_path):
    text = "schema_version: 1\nname: two\ntime_s: [0, 1]\nspeed_mps: [0, 1]\nspeed_kmh: [0, 3.6]\n"
    with pytest.raises(ConfigError, match="exactly one of speed_mps"):
        load_cycle(write(tmp_path, "c.yaml", text))


def test_cycle_csv_errors_name_the_csv(tmp_path):
    (tmp_path / "c.csv").write_text("time_s,speed_mps\n0,0\n1,abc\n")
    with pytest.raises(ConfigError, match=r"c\.csv:3: column 'speed_mps': not a number"):  # the cell is not echoed
        load_cycle(write(tmp_path, "c.yaml", "schema_version: 1\nname: c\ncsv: c.csv\n"))


def test_a_csv_with_a_byte_order_mark_reads_as_without(tmp_path):
    """A spreadsheet's "CSV UTF-8" export begins with a byte-order mark: it is not part of the first column's name."""
    (tmp_path / "c.csv").write_bytes(b"\xef\xbb\xbftime_s,speed_mps\r\n0,0\r\n10,5\r\n")
    (tmp_path / "d.csv").write_text("time_s,speed_mps\n0,0\n10,5\n")
    a = load_cycle(write(tmp_path, "c.yaml", "schema_version: 1\nname: c\ncsv: c.csv\n"))
    b = load_cycle(write(tmp_path, "d.yaml", "schema_version: 1\nname: c\ncsv: d.csv\n"))
    assert a.time_s == b.time_s == [0.0, 10.0] and a.speed_si() == b.speed_si()


def test_schedule_kind_needs_its_section(tmp_path):
    text = "schema_version: 1\nname: s\nkind: speed_throttle\nengine_speed:\n  upshift_rpm: [1]\n  downshift_rpm: [0]\n"
    with pytest.raises(ConfigError) as e:
        load_schedule(write(tmp_path, "s.yaml", text))
    assert any("needs a speed_throttle" in m for _, _, m in e.value.problems)


def test_schedule_downshift_below_upshift(tmp_path):
    text = (
        "schema_version: 1\nname: s\nkind: speed_throttle\nspeed_throttle:\n  lines:\n"
        "    - {from_gear: 1, pedal_pct: [0, 100], upshift_speed_mph: [10, 15], downshift_speed_mph: [11, 12]}\n"
    )
    with pytest.raises(ConfigError, match="must lie below the upshift line"):
        load_schedule(write(tmp_path, "s.yaml", text))


def test_tables_from_csv_equal_inline(tmp_path):
    d = yaml.safe_load(HD16T_TEXT)
    fm = d["engine"]["fuel_map"]
    rows = ["speed_rpm,torque_nm,fuel_g_per_s"] + [
        f"{n},{t},{fm['fuel_g_per_s'][i][j]}" for i, n in enumerate(fm["speed_rpm"]) for j, t in enumerate(fm["torque_nm"])
    ]
    (tmp_path / "fuel.csv").write_text("\n".join(rows) + "\n")
    fl = d["engine"]["full_load"]
    (tmp_path / "fl.csv").write_text("speed_rpm,torque_nm\n" + "".join(f"{n},{t}\n" for n, t in zip(fl["speed_rpm"], fl["torque_nm"])))
    d["engine"]["fuel_map"] = {"source": "csv", "csv": "fuel.csv"}
    d["engine"]["full_load"] = {"csv": "fl.csv"}
    p = tmp_path / "v.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    v, ref = load_vehicle(p), load_vehicle(HD16T)
    assert v.engine.fuel_map.fuel_g_per_s == ref.engine.fuel_map.fuel_g_per_s
    assert v.engine.full_load.torque_nm == ref.engine.full_load.torque_nm
    (tmp_path / "fuel.csv").write_text("\n".join(rows[:-1]) + "\n")
    with pytest.raises(ConfigError, match="not a full grid"):
        load_vehicle(p)


def test_an_unreadable_file_is_named_as_the_input_it_is(tmp_path, monkeypatch):
    """A file that may not be read (permissions) is a ConfigError naming it, not an error of the output."""
    import os

    from hdpt.config.yaml_io import load_yaml

    f = tmp_path / "v.yaml"
    f.write_text("schema_version: 1\n")
    real_open = os.open

    def refuse(path, *args, **kwargs):
        if str(path) == str(f):
            raise PermissionError(13, "Permission denied")
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(os, "open", refuse)
    with pytest.raises(ConfigError) as exc:
        load_yaml(f)
    assert "cannot read YAML file" in str(exc.value) and "Permission denied" in str(exc.value) and "v.yaml" in str(exc.value)
