"""The input cache (hdpt.io.input_cache): a second run of unchanged files reads the compiled inputs back,
gives the same files as a first run, and sees every change that could alter them."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from hdpt import api
from hdpt.cli import main
from hdpt.errors import ConfigError
from hdpt.io import input_cache

from ..conftest import HD16T, ROOT


@pytest.fixture
def project(tmp_path, monkeypatch) -> Path:
    """A project folder (the working folder) with a vehicle and a 120 s cycle whose table is a CSV, and a cache of its own."""
    monkeypatch.setenv("HDPT_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("HDPT_INPUT_CACHE", raising=False)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "vehicles").mkdir()
    (tmp_path / "cycles").mkdir()
    shutil.copy(HD16T, tmp_path / "vehicles" / "truck.yaml")
    rows = ["time_s,speed_mps"] + [f"{t},{min(t, 60) * 0.25 if t < 100 else 0.0}" for t in range(121)]
    (tmp_path / "cycles" / "short.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "cycles" / "short.yaml").write_text("schema_version: 1\nname: short\ncsv: short.csv\n")
    return tmp_path


def prepare(project: Path, **options) -> api.Prepared:
    return api.prepare_files(project / "vehicles" / "truck.yaml", cycle=options.pop("cycle", "cycles/short.yaml"), **options)


def test_a_second_run_is_read_from_the_cache_and_writes_the_same_files(project):
    first = prepare(project)
    second = prepare(project)
    assert not first.cached and second.cached
    a = api.run_prepared(first, out_dir=project / "a")
    b = api.run_prepared(second, out_dir=project / "b")
    assert a.summary == b.summary
    assert a.mcap_path.read_bytes() == b.mcap_path.read_bytes()  # simulated log times: the same run, the same file
    assert second.facts == first.facts


def test_an_edit_to_any_file_read_is_seen(project):
    base = api.run_prepared(prepare(project), write_log=False)
    csv = project / "cycles" / "short.csv"
    csv.write_text(csv.read_text().replace(",15.0\n", ",12.0\n"))  # the cycle's table: its cruise slower
    slower = prepare(project)
    assert not slower.cached
    assert api.run_prepared(slower, write_log=False).summary["distance_km"] < base.summary["distance_km"]
    assert prepare(project).cached
    veh = project / "vehicles" / "truck.yaml"
    d = yaml.safe_load(veh.read_text())
    d["body"]["mass_kg"] *= 1.5
    veh.write_text(yaml.safe_dump(d))
    heavier = prepare(project)
    assert not heavier.cached
    assert heavier.compiled.params.veh.mass_kg == pytest.approx(1.5 * slower.compiled.params.veh.mass_kg)


def test_a_file_that_would_now_be_found_first_is_seen(project):
    """A stem found shipped with hdpt: a project file of that name made later is found first, and used."""
    shipped = prepare(project, cycle="nycc")
    assert not shipped.cached and prepare(project, cycle="nycc").cached
    assert shipped.facts.cycle_path.parent.parent.name == "data"  # hdpt/data/cycles/nycc.yaml
    (project / "cycles" / "nycc.yaml").write_text("schema_version: 1\nname: nycc_mine\ncsv: short.csv\n")
    mine = prepare(project, cycle="nycc")
    assert not mine.cached and mine.facts.cycle == "nycc_mine"


def test_the_options_are_part_of_the_entry(project):
    assert not prepare(project).cached
    other = prepare(project, alpha_deg=55.0)
    assert not other.cached and other.facts.alpha_deg == 55.0
    assert prepare(project, alpha_deg=55.0).cached and prepare(project).facts.alpha_deg != 55.0
    assert not prepare(project, rows=False).cached


def test_a_damaged_entry_is_a_miss_and_is_written_again(project):
    prepare(project)
    (entry,) = input_cache.folder().glob("*.pkl")
    entry.write_bytes(entry.read_bytes()[:100])
    again = prepare(project)
    assert not again.cached
    assert prepare(project).cached


def test_an_invalid_edit_after_a_cached_run_is_reported_from_the_file(project):
    runner = CliRunner()
    args = ["run", "vehicles/truck.yaml", "--cycle", "cycles/short.yaml", "--no-log", "--out", "runs"]
    assert runner.invoke(main, args).exit_code == 0
    assert runner.invoke(main, args).exit_code == 0  # from the cache
    veh = project / "vehicles" / "truck.yaml"
    veh.write_text(veh.read_text().replace("  mass_kg: 16000.0", "  mass_kg: -1.0"))
    res = runner.invoke(main, args)
    assert res.exit_code == 2, res.output
    assert "truck.yaml" in res.output and "body.mass_kg" in res.output
    with pytest.raises(ConfigError):
        prepare(project)


@pytest.mark.parametrize("value", ["0", "false", "Off", "no"])
def test_it_can_be_turned_off(project, monkeypatch, value):
    monkeypatch.setenv("HDPT_INPUT_CACHE", value)
    assert not prepare(project).cached and not prepare(project).cached
    assert not input_cache.folder().exists()


def _csv(speed: float) -> str:
    return "time_s,speed_mps\n" + "".join(f"{t},{speed if 5 <= t <= 50 else 0.0}\n" for t in range(61))


def test_a_symbolic_link_that_now_leads_elsewhere_is_seen(project):
    """A folder link swapped (``current -> release-2``), and a csv: that is a link repointed inside the folder."""
    for release, speed in (("r1", 10.0), ("r2", 5.0)):
        (project / release / "cycles").mkdir(parents=True)
        (project / release / "cycles" / "c.yaml").write_text("schema_version: 1\nname: c\ncsv: c.csv\n")
        (project / release / "cycles" / "c.csv").write_text(_csv(speed))
    (project / "current").symlink_to("r1")
    first = prepare(project, cycle="current/cycles/c.yaml")
    assert prepare(project, cycle="current/cycles/c.yaml").cached
    (project / "current").unlink()
    (project / "current").symlink_to("r2")
    swapped = prepare(project, cycle="current/cycles/c.yaml")
    assert not swapped.cached
    assert api.run_prepared(swapped, write_log=False).summary["distance_km"] < 0.6 * api.run_prepared(first, write_log=False).summary["distance_km"]
    cyc = project / "cycles"
    (cyc / "fast.csv").write_text(_csv(10.0))
    (cyc / "slow.csv").write_text(_csv(5.0))
    (cyc / "now.csv").symlink_to("fast.csv")
    (cyc / "linked.yaml").write_text("schema_version: 1\nname: linked\ncsv: now.csv\n")
    fast = prepare(project, cycle="cycles/linked.yaml")
    assert prepare(project, cycle="cycles/linked.yaml").cached
    (cyc / "now.csv").unlink()
    (cyc / "now.csv").symlink_to("slow.csv")
    slow = prepare(project, cycle="cycles/linked.yaml")
    assert not slow.cached and slow.compiled.params.cyc_v_mps.max() == pytest.approx(0.5 * fast.compiled.params.cyc_v_mps.max())


def test_a_folder_link_that_now_puts_a_table_outside_its_file_s_folder_is_refused(project):
    """The same YAML and the same table, but the YAML's folder now leads elsewhere, where the table lies outside
    it: a fresh load refuses that, so the cache must not serve the old result."""
    (project / "P" / "cycles" / "data").mkdir(parents=True)
    (project / "P" / "cycles" / "data" / "c.csv").write_text(_csv(8.0))
    (project / "P" / "cycles" / "c.yaml").write_text("schema_version: 1\nname: inside\ncsv: data/c.csv\n")
    (project / "Q" / "cycles").mkdir(parents=True)
    (project / "Q" / "cycles" / "c.yaml").symlink_to("../../P/cycles/c.yaml")
    (project / "Q" / "cycles" / "data").symlink_to("../../P/cycles/data")
    (project / "cur").symlink_to("P")
    assert not prepare(project, cycle="cur/cycles/c.yaml").cached and prepare(project, cycle="cur/cycles/c.yaml").cached
    (project / "cur").unlink()
    (project / "cur").symlink_to("Q")
    with pytest.raises(ConfigError, match="leaves the folder"):
        prepare(project, cycle="cur/cycles/c.yaml")


def test_a_file_read_that_became_a_fifo_is_reported_not_waited_for(project):
    """The cache's own check reads regular files only: a fifo where the cycle's table was does not block it."""
    # the entry `hdpt run … --no-log` looks up (made here: a run in a child would compile the JIT's kernel in CI)
    assert not api.prepare_files("vehicles/truck.yaml", cycle="cycles/short.yaml", rows=False).cached
    assert api.prepare_files("vehicles/truck.yaml", cycle="cycles/short.yaml", rows=False).cached
    run = [sys.executable, "-m", "hdpt", "run", "vehicles/truck.yaml", "--cycle", "cycles/short.yaml", "--no-log", "--out", "runs"]
    (project / "cycles" / "short.csv").unlink()
    os.mkfifo(project / "cycles" / "short.csv")
    res = subprocess.run(run, cwd=project, env=_env(project), capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "not a regular file" in res.stderr


def test_a_temporary_file_a_killed_write_left_is_removed(project):
    prepare(project)
    stale = input_cache.folder() / ".abc-killed.tmp"
    stale.write_bytes(b"half")
    os.utime(stale, (time.time() - 7200, time.time() - 7200))
    fresh = input_cache.folder() / ".def-writing.tmp"
    fresh.write_bytes(b"half")
    prepare(project, alpha_deg=50.0)  # a new entry: the folder is pruned
    assert not stale.exists() and fresh.exists()


def test_a_cached_run_imports_no_configuration_model(project):
    """The point of the cache: a run of unchanged files starts without pydantic (0.15–0.25 s of imports here)."""
    code = (
        "import sys; from hdpt import api; "
        "p = api.prepare_files('vehicles/truck.yaml', cycle='cycles/short.yaml'); "
        "print(json.dumps([p.cached, 'pydantic' in sys.modules]))"
    )
    seen = []
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", "import json; " + code], cwd=project, capture_output=True, text=True, check=True, env=_env(project))
        seen.append(json.loads(out.stdout))
    assert seen == [[False, True], [True, False]]  # the first run loads the files (pydantic), the second does not


def _env(project: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "HDPT_INPUT_CACHE"}
    return {**env, "HDPT_CACHE_DIR": str(project / "cache"), "PYTHONPATH": str(ROOT)}
