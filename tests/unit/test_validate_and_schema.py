"""`hdpt validate` and `hdpt schema`, and the committed JSON Schemas the editors use."""

from pathlib import Path

import jsonschema
import pytest
import yaml
from click.testing import CliRunner

from hdpt.cli import main
from hdpt.config import load_vehicle
from hdpt.config.validate import detect_kind, json_schema_text
from hdpt.errors import ConfigError
from tests.conftest import CYCLES, HD16T, ROOT, SCHEDULES, VEHICLES

SHIPPED = [(p, "vehicle") for p in VEHICLES] + [(p, "cycle") for p in CYCLES] + [(p, "schedule") for p in SCHEDULES]


@pytest.mark.parametrize("kind", ["vehicle", "cycle", "schedule", "jobs"])
def test_committed_schema_equals_hdpt_schema(kind):
    r = CliRunner().invoke(main, ["schema", kind])
    assert r.exit_code == 0
    committed = (ROOT / "schemas" / f"{kind}.schema.json").read_text()
    assert r.output == committed == json_schema_text(kind), "regenerate: hdpt schema KIND > schemas/KIND.schema.json"


@pytest.mark.parametrize("path, kind", SHIPPED, ids=lambda x: x.name if isinstance(x, Path) else x)
def test_shipped_files_point_at_and_satisfy_their_schema(path, kind):
    first = path.read_text().splitlines()[0]
    assert first == f"# yaml-language-server: $schema=../schemas/{kind}.schema.json"
    schema = yaml.safe_load((ROOT / "schemas" / f"{kind}.schema.json").read_text())
    jsonschema.validate(yaml.safe_load(path.read_text()), schema)
    assert detect_kind(yaml.safe_load(path.read_text()), path) == kind


# that the schema rejects what the loader rejects: tests/unit/test_spec.py (test_a_bad_file_...)


def test_validate_ok_and_every_problem_at_once(tmp_path):
    r = CliRunner().invoke(main, ["validate", *map(str, [p for p, _ in SHIPPED])])
    assert r.exit_code == 0 and r.output.count(": ok (") == len(SHIPPED)
    text = HD16T.read_text().replace("mass_kg: 16000.0", "mass_kg: -1").replace("drag_area_m2: 5.6", "drag_area_m2: 55\n  colour: red")
    (tmp_path / "v.yaml").write_text(text)
    with pytest.raises(ConfigError) as e:  # the loader collects them all ...
        load_vehicle(tmp_path / "v.yaml")
    assert {"body.mass_kg", "body.drag_area_m2", "body.colour"} <= {p for p, _, _ in e.value.problems}
    (tmp_path / "c.yaml").write_text("schema_version: 1\nname: c\ntime_s: [0, 1]\nspeed_mps: [0, -1]\n")
    r = CliRunner().invoke(main, ["validate", str(tmp_path / "v.yaml"), str(tmp_path / "c.yaml"), str(HD16T)])
    assert r.exit_code == 2
    err = r.stderr
    lines = text.splitlines()
    mass_line = lines.index("  mass_kg: -1") + 1
    drag_line = lines.index("  drag_area_m2: 55") + 1
    colour_line = lines.index("  colour: red") + 1
    assert f"v.yaml:{mass_line}: body.mass_kg: Input should be greater than 500" in err  # ... and validate prints them all
    assert f"v.yaml:{drag_line}: body.drag_area_m2: Input should be less than 20" in err
    assert f"v.yaml:{colour_line}: body.colour: unknown key" in err
    assert "c.yaml:4: speed_mps[1]: speed_mps must be >= 0" in err
    assert "2 of 3 file(s) have problems" in err
    assert f"{HD16T}: ok (vehicle)" in r.stdout


def test_validate_kind_option_and_undetectable(tmp_path):
    (tmp_path / "x.yaml").write_text("schema_version: 1\nname: x\n")
    r = CliRunner().invoke(main, ["validate", str(tmp_path / "x.yaml")])
    assert r.exit_code == 2 and "cannot tell the kind" in r.stderr
    r = CliRunner().invoke(main, ["validate", "--kind", "cycle", str(tmp_path / "x.yaml")])
    assert r.exit_code == 2 and "time_s: missing required key" in r.stderr


def test_a_written_schedule_points_at_a_schema_that_exists_or_at_none(tmp_path):
    from hdpt.config import load_schedule
    from hdpt.study.runner import write_schedule

    sched = load_schedule(SCHEDULES[0])
    (tmp_path / "schemas").mkdir()
    (tmp_path / "schemas" / "schedule.schema.json").write_text((ROOT / "schemas" / "schedule.schema.json").read_text())
    deep = tmp_path / "runs" / "optimize" / "s.yaml"
    write_schedule(sched, deep)
    first = deep.read_text().splitlines()[0]
    assert first == "# yaml-language-server: $schema=../../schemas/schedule.schema.json"
    assert (deep.parent / first.split("$schema=")[1]).resolve() == (tmp_path / "schemas" / "schedule.schema.json").resolve()
    assert load_schedule(deep) == sched
    (tmp_path / "schemas" / "schedule.schema.json").unlink()  # nowhere to point: no comment rather than a dead path
    write_schedule(sched, deep)
    assert not deep.read_text().startswith("#") and load_schedule(deep) == sched
