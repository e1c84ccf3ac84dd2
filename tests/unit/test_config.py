"""Configuration errors: each bad input names the file, the key path and the line."""

from pathlib import Path

import pytest
import yaml

from hdpt.config import load_cycle, load_schedule, load_vehicle
from hdpt.errors import ConfigError
from tests.conftest import CYCLES, HD16T, SCHEDULES, VEHICLES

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


def test_malformed_yaml_names_line(tmp_path):
    p = write(tmp_path, "v.yaml", HD16T_TEXT.replace("mass_kg: 16000.0", "mass_kg: [16000.0"))
    with pytest.raises(ConfigError) as e:
        load_vehicle(p)
    path, line, msg = problem(e.value)
    assert "malformed YAML" in msg and line is not None and str(p) in str(e.value)


def _line_of(text: str, needle: str) -> int:
    return text[: text.index(needle)].count("\n") + 1


@pytest.mark.parametrize(
    "old, new, key, msg",
    [
        ("mass_kg: 16000.0", "mass_kg: 16000.0\n  colour: red", "body.colour", "unknown key"),
        ("  mass_kg: 16000.0\n", "", "body.mass_kg", "missing required key"),
        ("mass_kg: 16000.0", "mass_kg: heavy", "body.mass_kg", "valid number"),
        ("mass_kg: 16000.0", "mass_kg: -5", "body.mass_kg", "greater than 500"),
        ("wheel_radius_m: 0.488", "wheel_radius_m: 0.0", "body.wheel_radius_m", "greater than 0.2"),
        ("  idle_speed_rpm: 600.0", "  idle_speed_rpm: 600.0\n  idle_speed_rmp: 600.0", "engine.idle_speed_rmp", "unknown key"),
        ("schema_version: 1", "schema_version: 7", "schema_version", "Input should be 1"),
    ],
)
def test_vehicle_errors(tmp_path, old, new, key, msg):
    text = HD16T_TEXT.replace(old, new, 1)
    assert text != HD16T_TEXT
    p = write(tmp_path, "v.yaml", text)
    with pytest.raises(ConfigError) as e:
        load_vehicle(p)
    path, line, m = problem(e.value)
    assert path == key and msg in m
    if "missing" not in msg:
        assert line == _line_of(text, new.strip().split("\n")[-1].strip())


def test_non_monotone_axis_points_at_the_row(tmp_path):
    text = HD16T_TEXT.replace("speed_rpm: [600.0, 1400.0, 1600.0", "speed_rpm: [600.0, 1400.0, 1300.0", 1)
    assert text != HD16T_TEXT
    with pytest.raises(ConfigError) as e:
        load_vehicle(write(tmp_path, "v.yaml", text))
    path, line, m = problem(e.value)
    assert path == "engine.torque_time_constant.speed_rpm[2]" and "strictly increasing" in m and line is not None


def test_converter_efficiency_above_one(tmp_path):
    d = yaml.safe_load(HD16T_TEXT)
    d["torque_converter"]["torque_ratio"][10] = 1.5  # i = 0.8: K·i = 1.2
    p = tmp_path / "v.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    with pytest.raises(ConfigError) as e:
        load_vehicle(p)
    path, line, m = problem(e.value)
    assert path == "torque_converter.torque_ratio[10]" and "efficiency K·i = 1.2000 exceeds 1" in m
    assert line is not None


def test_every_problem_reported_at_once(tmp_path):
    text = HD16T_TEXT.replace("mass_kg: 16000.0", "mass_kg: -1").replace("drag_area_m2: 5.6", "drag_area_m2: 55")
    with pytest.raises(ConfigError) as e:
        load_vehicle(write(tmp_path, "v.yaml", text))
    keys = {p for p, _, _ in e.value.problems}
    assert {"body.mass_kg", "body.drag_area_m2"} <= keys


def test_cycle_time_backwards(tmp_path):
    text = "schema_version: 1\nname: back\ntime_s: [0, 1, 3, 2]\nspeed_mps: [0, 1, 2, 3]\n"
    with pytest.raises(ConfigError) as e:
        load_cycle(write(tmp_path, "c.yaml", text))
    path, line, m = problem(e.value)
    assert path == "time_s[3]" and line == 3 and "time runs backwards" in m


def test_cycle_needs_one_speed_unit(tmp_path):
    text = "schema_version: 1\nname: two\ntime_s: [0, 1]\nspeed_mps: [0, 1]\nspeed_kmh: [0, 3.6]\n"
    with pytest.raises(ConfigError, match="exactly one of speed_mps"):
        load_cycle(write(tmp_path, "c.yaml", text))


def test_cycle_csv_errors_name_the_csv(tmp_path):
    (tmp_path / "c.csv").write_text("time_s,speed_mps\n0,0\n1,abc\n")
    with pytest.raises(ConfigError, match=r"c\.csv:3: column 'speed_mps': not a number"):  # the cell is not echoed
        load_cycle(write(tmp_path, "c.yaml", "schema_version: 1\nname: c\ncsv: c.csv\n"))


def test_missing_file():
    with pytest.raises(ConfigError, match="does not exist"):
        load_vehicle("no/such/vehicle.yaml")


def test_schedule_kind_needs_its_section(tmp_path):
    text = "schema_version: 1\nname: s\nkind: speed_throttle\nengine_speed:\n  upshift_rpm: [1]\n  downshift_rpm: [0]\n"
    with pytest.raises(ConfigError) as e:
        load_schedule(write(tmp_path, "s.yaml", text))
    assert any("needs a speed_throttle" in m for _, _, m in e.value.problems)


def test_schedule_downshift_below_upshift(tmp_path):
    text = ("schema_version: 1\nname: s\nkind: speed_throttle\nspeed_throttle:\n  lines:\n"
            "    - {from_gear: 1, pedal_pct: [0, 100], upshift_speed_mph: [10, 15], downshift_speed_mph: [11, 12]}\n")
    with pytest.raises(ConfigError, match="must lie below the upshift line"):
        load_schedule(write(tmp_path, "s.yaml", text))


def test_tables_from_csv_equal_inline(tmp_path):
    d = yaml.safe_load(HD16T_TEXT)
    fm = d["engine"]["fuel_map"]
    rows = ["speed_rpm,torque_nm,fuel_g_per_s"] + [
        f"{n},{t},{fm['fuel_g_per_s'][i][j]}" for i, n in enumerate(fm["speed_rpm"]) for j, t in enumerate(fm["torque_nm"])]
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
