"""hdpt import fastsim on FASTSim 3.1.0's own Chrysler Pacifica (tests/data/fastsim/README.md)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from hdpt.cli import main
from hdpt.config import load_vehicle
from hdpt.fastsim_import import import_fastsim
from tests.conftest import ROOT

VEH = ROOT / "tests" / "data" / "fastsim" / "2026_Chrysler_Pacifica_Select.yaml"
HD16T = yaml.safe_load((ROOT / "vehicles" / "hd16t.yaml").read_text())
ALIAS_BOMB = "a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n" + "".join(f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]\n" for i in range(1, 9))
FASTSIM_UDDS_FUEL_MJ = 36.595  # FASTSim 3.1.0 on its own UDDS with this vehicle (bench/bench_fastsim.py, this repository's README)


def test_the_vehicle_carries_fastsims_numbers_and_names_what_fastsim_lacks():
    imp = import_fastsim(VEH)
    v, e, b = imp.vehicle, imp.vehicle["engine"], imp.vehicle["body"]
    assert imp.name == "2026_Chrysler_Pacifica_Select"
    assert b["mass_kg"] == 2398.14286 and b["rolling_resistance_coefficient"] == 0.0064798953284486704
    assert b["drag_area_m2"] == pytest.approx(0.3303036837542712 * 3.05124164)
    assert b["wheel_radius_m"] == 0.36865 and b["wheel_inertia_kgm2"] == pytest.approx(0.815 * 4)
    scale = 211.088 / HD16T["engine"]["rated_power_kw"]
    assert e["rated_power_kw"] == pytest.approx(211.088)
    assert max(e["full_load"]["torque_nm"]) == pytest.approx(max(HD16T["engine"]["full_load"]["torque_nm"]) * scale, abs=1e-3)
    assert e["accessory_load"]["power_kw"] == [0.7]
    # the fuel map, by hand: at 1392.31 rpm and the grid's 7th torque, P = T·ω, η from FASTSim's
    # curve at P / 211,088 W, fuel = P / η / LHV; at 0 N·m the idle fuel power 13 kW
    n, t, q = np.array(e["fuel_map"]["speed_rpm"]), np.array(e["fuel_map"]["torque_nm"]), np.array(e["fuel_map"]["fuel_g_per_s"])
    i = int(np.flatnonzero(np.isclose(n, 1392.31))[0])
    p_out = t[6] * 1392.31 * math.pi / 30
    frac = [0.0, 0.005, 0.015, 0.04, 0.06, 0.1, 0.14, 0.2, 0.4, 0.6, 0.8, 1.0]
    eff = [0.0, 0.09338201, 0.1379206, 0.2211109, 0.2799027, 0.3063719, 0.3152537, 0.3073243, 0.3039319, 0.2905037, 0.2905037, 0.2905037]
    lhv = HD16T["engine"]["fuel_lhv_mj_per_kg"] * 1e6
    assert q[i, 6] == pytest.approx(p_out / np.interp(p_out / 211088.0, frac, eff) / lhv * 1000, rel=1e-5)
    assert q[i, 0] == pytest.approx(13000.0 / lhv * 1000, rel=1e-5)
    assert np.all(np.diff(q, axis=1) >= 0)  # never less fuel for more torque
    assert all(g["efficiency"] == 0.95 for g in v["gearbox"]["gears"]) and v["final_drive"]["efficiency"] == 1.0
    assert v["final_drive"]["side_ratio"] == pytest.approx(HD16T["final_drive"]["side_ratio"] * 0.36865 / HD16T["body"]["wheel_radius_m"], rel=1e-6)
    tc = v["torque_converter"]["input_torque_at_reference_nm"]
    assert tc[0] == pytest.approx(HD16T["torque_converter"]["input_torque_at_reference_nm"][0] * scale, abs=1e-3)
    text = " ".join(imp.notes)
    for lacking in ("engine speeds", "torque lag", "torque converter", "gears, clutches", "pressure profiles", "throttle table (α)", "idle governor", "brake"):
        assert lacking in text, lacking
    assert all(f"[{n}]" in v["provenance"] for n in imp.notes)


def test_import_cli_writes_a_project_that_validates_and_drives_udds(tmp_path):
    r = CliRunner().invoke(main, ["import", "fastsim", str(VEH), "--out", str(tmp_path), "--name", "pacifica"])
    assert r.exit_code == 0, r.output
    assert "torque converter" in r.output and "wrote" in r.output
    veh = tmp_path / "vehicles" / "pacifica.yaml"
    load_vehicle(veh)
    r = CliRunner().invoke(main, ["run", str(veh), "--cycle", "udds", "--no-log", "--json", "--stepping", "adaptive", "--out", str(tmp_path / "runs")])
    assert r.exit_code == 0, r.output
    s = json.loads(r.output[: r.output.rindex("}") + 1])
    assert all(term["negative_steps"] == 0 for term in s["loss_sign_check"].values())
    assert abs(s["energy_audit"]["residual_frac"]) < 1e-5
    # FASTSim's own result for this van on UDDS is 36.6 MJ; hdpt's, with the template's converter
    # automatic, no start-stop and a 13 kW idle, is 1.46 × that (README): a unit slip would be 1000 ×
    assert 1.0 < s["energy_audit"]["fuel_energy_j"] / 1e6 / FASTSIM_UDDS_FUEL_MJ < 2.0


def _mutate(doc: dict, keys: str, value) -> None:
    *head, last = keys.split(".")
    for k in head:
        doc = doc[k]
    if value is KeyError:
        del doc[last]
    else:
        doc[last] = value


@pytest.mark.parametrize(
    ("keys", "value", "message"),
    [
        ("pt_type", {"BEV": {}}, "hdpt simulates a conventional powertrain"),
        ("chassis.drag_coef", KeyError, "chassis.drag_coef: missing"),
        ("chassis.wheel_radius_meters", "big", "chassis.wheel_radius_meters: expected a number"),
        ("mass_kilograms", True, "mass_kilograms: expected a number"),
        ("mass_kilograms", -5.0, "mass_kilograms: -5 is outside"),
        ("pt_type.Conv.fc.pwr_out_max_watts", float("nan"), "expected a number"),
        ("pt_type.Conv.fc.eff_interp_from_pwr_out.data.values", [0.1] * 11 + [1.5], "efficiencies in [0, 1]"),
        ("pt_type.Conv.fc.eff_interp_from_pwr_out.data.grid", [[0.0, 0.5, 0.4] + [1.0] * 9], "increasing"),
        ("pt_type.Conv.transmission.eff_interp", "x", "expected an efficiency"),
        ("mass_kilograms", 10**400, "mass_kilograms: expected a number"),
        ("pwr_aux_base_watts", -700.0, "pwr_aux_base_watts: -700 is outside"),
        ("chassis.wheel_rr_coef", 0.0, "chassis.wheel_rr_coef: 0 is outside 0 … 0.05 (ends excluded)"),
        ("pt_type.Conv.fc.eff_interp_from_pwr_out.data.values", [0.0] + [1e-6] * 11, "an efficiency below 0.01"),
        ("pt_type.Conv.fc.eff_interp_from_pwr_out.data.grid", [[0.0, 1.0], [0.0, 1.0]], "one list"),
        ("chassis.num_wheels", 2.5, "expected a whole number"),
    ],
    ids=["bev", "missing-key", "string", "bool", "negative", "nan", "efficiency", "grid", "transmission"]
    + ["huge-int", "aux", "rr-zero", "tiny-efficiency", "grid-2d", "wheels"],
)
def test_bad_fastsim_input_is_exit_2_with_the_key_and_nothing_written(tmp_path, keys, value, message):
    doc = yaml.safe_load(VEH.read_text())
    _mutate(doc, keys, value)
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(doc))
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["import", "fastsim", str(bad), "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert message in r.output and str(bad) in r.output and "Traceback" not in r.output
    assert not out.exists() or not any(out.rglob("*.yaml"))


def test_a_bad_value_in_a_json_vehicle_names_its_line(tmp_path):
    """FASTSim's JSON (Vehicle.to_json) gets file, line and key path, as YAML does."""
    doc = yaml.safe_load(VEH.read_text())
    doc["chassis"]["drag_coef"] = "big"
    text = json.dumps(doc, indent=2)
    line = next(i for i, ln in enumerate(text.splitlines(), start=1) if '"drag_coef"' in ln)
    bad = tmp_path / "bad.json"
    bad.write_text(text)
    r = CliRunner().invoke(main, ["import", "fastsim", str(bad), "--out", str(tmp_path / "out")])
    assert r.exit_code == 2 and f"{bad}:{line}: chassis.drag_coef: expected a number" in r.output, r.output
    bad.write_text("\ufeff" + text, encoding="utf-8")  # with a byte-order mark: the same
    r = CliRunner().invoke(main, ["import", "fastsim", str(bad), "--out", str(tmp_path / "out")])
    assert r.exit_code == 2 and f"{bad}:{line}: chassis.drag_coef: expected a number" in r.output, r.output
    bad.write_text(json.dumps(doc))  # all on one line
    r = CliRunner().invoke(main, ["import", "fastsim", str(bad), "--out", str(tmp_path / "out")])
    assert r.exit_code == 2 and f"{bad}:1: chassis.drag_coef" in r.output, r.output


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("v.yaml", "chassis: [1, 2\n", "v.yaml:2: malformed YAML"),
        ("v.json", '{"chassis": ', "v.json:1: not valid JSON"),
        ("v.yaml", "- 1\n- 2\n", "expected a mapping of keys at the top level"),
        ("v.json", "[1, 2]", "expected a FASTSim vehicle"),
        ("v.yaml", ALIAS_BOMB, "values after expanding aliases"),
        ("v.csv", "a,b\n", "expected a FASTSim 3 vehicle file"),
    ],
    ids=["yaml", "json", "list", "json-list", "alias-bomb"] + ["suffix"],
)
def test_unreadable_fastsim_files_are_exit_2(tmp_path, name, text, message):
    f = tmp_path / name
    f.write_text(text)
    r = CliRunner().invoke(main, ["import", "fastsim", str(f), "--out", str(tmp_path / "out")])
    assert r.exit_code == 2, r.output
    assert message in r.output and "Traceback" not in r.output


def test_any_shipped_vehicle_serves_as_the_template():
    """The city bus leaves the fuel's heating value at its default: the import takes the validated one."""
    imp = import_fastsim(VEH, template="citybus")
    assert imp.vehicle["body"]["mass_kg"] == 2398.14286
    assert "citybus.yaml" in imp.vehicle["provenance"] and "heating value" in " ".join(imp.notes)
    assert "for 2026_Chrysler_Pacifica_Select:" in imp.schedule["description"]


def test_imports_of_odd_files_are_whole_and_readable(tmp_path, monkeypatch):
    """A file name that is not UTF-8 still gives a vehicle hdpt reads back; a template with CSV tables
    is refused; a write that fails half-way keeps nothing (the attack's findings)."""
    odd = tmp_path / "pac\udcff.yaml"  # the byte 0xff of a file name, as Python sees it
    odd.write_bytes(VEH.read_bytes())
    out = tmp_path / "o"
    r = CliRunner().invoke(main, ["import", "fastsim", str(odd), "--out", str(out), "--name", "pac"])
    assert r.exit_code == 0, r.output
    load_vehicle(out / "vehicles" / "pac.yaml")
    tpl = tmp_path / "tpl"
    (tpl / "vehicles").mkdir(parents=True)
    body = yaml.safe_load((ROOT / "vehicles" / "hd16t.yaml").read_text())
    (tpl / "vehicles" / "tc.csv").write_text(
        "speed_rpm,time_constant_s\n"
        + "\n".join(f"{n},{t}" for n, t in zip(body["engine"]["torque_time_constant"]["speed_rpm"], body["engine"]["torque_time_constant"]["time_constant_s"]))
        + "\n"
    )
    body["engine"]["torque_time_constant"] = {"csv": "tc.csv"}
    (tpl / "vehicles" / "t.yaml").write_text(yaml.safe_dump(body))
    load_vehicle(tpl / "vehicles" / "t.yaml")  # a valid vehicle
    r = CliRunner().invoke(main, ["import", "fastsim", str(VEH), "--out", str(tmp_path / "o2"), "--template", str(tpl / "vehicles" / "t.yaml")])
    assert r.exit_code == 2 and "CSV files" in r.output, r.output
    from pathlib import Path as P

    from hdpt.io import atomic

    # a full disk at the second file: nothing written, and a vehicle file the import would replace is kept
    o3 = tmp_path / "o3"
    (o3 / "vehicles").mkdir(parents=True)
    mine = o3 / "vehicles" / "2026_chrysler_pacifica_select.yaml"
    mine.write_text("my own vehicle\n")
    real_write, calls = P.write_text, []

    def fail_second(self, text, *a, **k):
        if ".partial-" in self.name:
            calls.append(self)
            if len(calls) == 2:
                raise OSError(28, "No space left on device")
        return real_write(self, text, *a, **k)

    monkeypatch.setattr(P, "write_text", fail_second)
    r = CliRunner().invoke(main, ["import", "fastsim", str(VEH), "--out", str(o3), "--name", "2026_chrysler_pacifica_select"])
    assert r.exit_code == 2 and "exists: give --force to replace it" in r.output and mine.read_text() == "my own vehicle\n", r.output
    r = CliRunner().invoke(main, ["import", "fastsim", str(VEH), "--out", str(o3), "--name", "2026_chrysler_pacifica_select", "--force"])
    assert r.exit_code == 2 and "No space left on device" in r.output and "nothing of the import was kept" in r.output, r.output
    assert mine.read_text() == "my own vehicle\n" and [f.name for f in o3.rglob("*") if f.is_file()] == [mine.name]
    monkeypatch.undo()

    # putting the second file in place fails: the first, put already, gets its old file back, itself
    import os

    mine.chmod(0o600)
    before = os.stat(mine)
    real_replace, done = os.replace, []

    def fail_second_put(src, dst):
        if ".partial-" in str(src):
            done.append(Path(dst))
            if len(done) == 2:
                raise OSError(5, "Input/output error")
        real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "replace", fail_second_put)
    r = CliRunner().invoke(main, ["import", "fastsim", str(VEH), "--out", str(o3), "--name", "2026_chrysler_pacifica_select", "--force"])
    assert r.exit_code == 2 and "Input/output error" in r.output, r.output
    after = os.stat(mine)
    assert done[0] == mine and mine.read_text() == "my own vehicle\n" and (after.st_ino, after.st_mode) == (before.st_ino, before.st_mode)
    assert [f.name for f in o3.rglob("*") if f.is_file()] == [mine.name]
