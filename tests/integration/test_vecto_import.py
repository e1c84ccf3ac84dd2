"""hdpt import vecto on VECTO's generic Class 9 rigid truck with AT (tests/data/vecto/class9_rigid_at/README.md)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from hdpt.cli import main
from hdpt.config import load_vehicle
from hdpt.vecto import import_vecto
from tests.conftest import ROOT

DATA = ROOT / "tests" / "data" / "vecto" / "class9_rigid_at"
JOB = DATA / "Class_9_RigidTruck_AT_Decl.vecto"


def _vmap():
    rows = [list(map(float, line.split(","))) for line in (DATA / "Engine_220kW.vmap").read_text().splitlines()[1:]]
    return np.array(rows)


def test_the_vehicle_carries_vectos_numbers_and_names_what_vecto_lacks():
    imp = import_vecto(JOB, name="class9")
    v = imp.vehicle
    e = v["engine"]
    assert e["idle_speed_rpm"] == 600.0 and e["inertia_kgm2"] == 3.689 and e["rated_power_kw"] == 220.0
    assert max(e["full_load"]["torque_nm"]) == 1200.0 and e["full_load"]["torque_nm"][-1] == 0.0  # 2600 rpm: 0 N·m, as published
    assert e["motoring"]["torque_nm"][0] == -43.579
    # the fuel map at the published points (g/h → g/s), where the grid's torques meet them
    pts = _vmap()
    n, t, q = np.array(e["fuel_map"]["speed_rpm"]), np.array(e["fuel_map"]["torque_nm"]), np.array(e["fuel_map"]["fuel_g_per_s"])
    for s_rpm, tq, gph in pts[(pts[:, 1] >= 0)][::7]:
        i = int(np.flatnonzero(n == s_rpm)[0])
        row = pts[(pts[:, 0] == s_rpm) & (pts[:, 1] >= 0)]
        if tq > row[:, 1].max() or tq < t[0]:
            continue
        assert np.interp(tq, t, q[i]) == pytest.approx(gph / 3600, rel=0.06, abs=0.02), (s_rpm, tq)
    c = v["torque_converter"]
    assert c["capacity_form"] == "reference_torque" and c["reference_speed_rpm"] == 1000.0
    assert c["input_torque_at_reference_nm"][0] == pytest.approx(404.790015179626) and c["torque_ratio"][0] == 1.8
    assert [g["ratio"] for g in v["gearbox"]["gears"]] == [3.364, 1.909, 1.421, 1.0, 0.72, 0.615]
    assert v["gearbox"]["gears"][3]["efficiency"] == pytest.approx(1 - 78 / 1200)  # Gear_4 loss map at 1200 rpm, 1200 N·m
    assert v["final_drive"]["side_ratio"] * v["final_drive"]["planetary_ratio"] == 6.5
    b = v["body"]
    assert b["mass_kg"] == 7750.0 and b["drag_area_m2"] == 5.8 and b["rolling_resistance_coefficient"] == pytest.approx(0.0055)
    assert b["wheel_radius_m"] == pytest.approx(0.49149) and b["wheel_inertia_kgm2"] == pytest.approx(14.9 * 8)
    text = " ".join(imp.notes)
    for lacking in ("clutches", "pistons", "pressure profiles", "throttle table (α)", "idle governor", "torque lag", "accessory_load", "brake", "curb weight"):
        assert lacking in text, lacking
    assert all(f"[{n}]" in v["provenance"] for n in imp.notes)


def test_import_cli_writes_a_project_that_validates_and_drives_a_cycle(tmp_path):
    r = CliRunner().invoke(main, ["import", "vecto", str(JOB), "--out", str(tmp_path), "--name", "class9"])
    assert r.exit_code == 0, r.output
    assert "clutches" in r.output and "wrote" in r.output
    veh = tmp_path / "vehicles" / "class9.yaml"
    assert veh.read_text().startswith("# yaml-language-server: $schema=../schemas/vehicle.schema.json")
    assert (tmp_path / "schemas" / "vehicle.schema.json").is_file()
    load_vehicle(veh)
    r = CliRunner().invoke(main, ["run", str(veh), "--cycle", "hd_udds", "--no-log", "--json", "--out", str(tmp_path / "runs")])
    assert r.exit_code == 0, r.output
    s = json.loads(r.output[: r.output.rindex("}") + 1])
    # a 7.75 t rigid truck on the heavy-duty urban cycle: follows the trace and burns a plausible amount
    assert s["trace_violation_s"] < 5 and 15 < s["fuel_l_per_100km"] < 45
    assert all(term["negative_steps"] == 0 for term in s["loss_sign_check"].values())  # the VECTO converter creates no energy


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: (d / "Engine_220kW.vfld").unlink(), "full-load curve (.vfld) file 'Engine_220kW.vfld' not found"),
        (lambda d: (d / "Engine_220kW.veng").write_text("{not json"), "not a VECTO JSON file"),
        (lambda d: (d / "Engine_220kW.vmap").write_text("engine speed,torque,fc\n600,0,abc\n"), "line 2: expected 3 numbers"),
        (lambda d: _edit(d / "APT-S Generic TqMax1200.vgbx", lambda b: b["TorqueConverter"].update(Enabled=False)), "has no torque converter"),
        (lambda d: _edit(d / "Class_9_RigidTruck_AT_Decl.vecto", lambda b: b.update(EngineFile="../../etc/passwd")), "must be a relative path"),
        (lambda d: _edit(d / "RigidTruck_6x2.vveh", lambda b: b.update(CdA=None)), "needs CdA"),
        (lambda d: _edit(d / "RigidTruck_6x2.vveh", lambda b: b.update(CdA="abc")), "Body.CdA: CdA = 'abc' is not a finite number"),
    ],
    ids=["missing-table", "bad-json", "bad-number", "no-converter", "path-escape", "no-cda", "cda-text"],
)
def test_bad_vecto_input_is_exit_2_with_the_file_and_nothing_written(tmp_path, change, message):
    d = tmp_path / "job"
    shutil.copytree(DATA, d)
    change(d)
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["import", "vecto", str(d / JOB.name), "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert message in r.output and "Traceback" not in r.output
    assert not out.exists() or not any(out.rglob("*.yaml"))


def test_a_bad_number_in_a_vecto_file_names_its_line(tmp_path):
    d = tmp_path / "job"
    shutil.copytree(DATA, d)
    veh = d / "RigidTruck_6x2.vveh"
    _edit(veh, lambda b: b.update(CurbWeight="heavy"))
    veh.write_text(json.dumps(json.loads(veh.read_text()), indent=2))  # one key a line, as VECTO writes them
    line = next(i for i, ln in enumerate(veh.read_text().splitlines(), start=1) if '"CurbWeight"' in ln)
    r = CliRunner().invoke(main, ["import", "vecto", str(d / JOB.name), "--out", str(tmp_path / "out")])
    assert r.exit_code == 2 and f"{veh}:{line}: Body.CurbWeight: CurbWeight is missing or not a number" in r.output, r.output
    from hdpt import vecto

    assert vecto._LINES == {}  # the line maps are dropped after the import, failed or not


def _edit(path: Path, fn) -> None:
    doc = json.loads(path.read_text())
    fn(doc["Body"])
    path.write_text(json.dumps(doc))


def test_the_generated_schedule_never_hunts():
    imp = import_vecto(JOB)
    es = imp.schedule["engine_speed"]
    ratios = [g["ratio"] for g in imp.vehicle["gearbox"]["gears"]]
    for g, (u, d) in enumerate(zip(es["upshift_rpm"], es["downshift_rpm"])):
        # after a downshift from g+2 to g+1 at d, the input speed must stay below the upshift speed
        assert d * ratios[g] / ratios[g + 1] < u
    assert yaml.safe_dump(imp.schedule)
