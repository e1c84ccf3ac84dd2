"""hdpt batch on the local pool and on a two-worker Dask LocalCluster, from a folder outside the checkout;
the engines' retry and failure rules; hdpt init; the shipped data as package data."""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path

import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from hdpt.cli import main
from hdpt.study import batch as B
from hdpt.study.engine import DaskEngine, LocalEngine, TaskFailure
from tests.conftest import ROOT, stalling_engine, vehicle_dict

JOB = """\
schema_version: 1
name: fleet
matrix:
  vehicles:
    - hd16t
    - vehicle: citybus
      variants: [{name: laden, payload_kg: 3000}]
  cycles: [nycc, us06, udds]
  alpha_deg: [30, 40, 65]
"""


@pytest.fixture(scope="module")
def dask2():
    eng = DaskEngine("local:2")
    yield eng
    eng.close()


@pytest.fixture()
def elsewhere(tmp_path, monkeypatch):
    """A folder outside the checkout: the shipped vehicles and cycles must come from the package."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.slow
def test_batch_on_dask_equals_serial_and_resumes(elsewhere, dask2):
    (elsewhere / "jobs.yaml").write_text(JOB)
    job = B.load_job("jobs.yaml")
    serial = B.run_batch(job, "jobs.yaml", "serial", engine=LocalEngine(1))
    assert len(serial.rows) == 18 and serial.computed == 18 and not serial.failures
    B.run_batch(job, "jobs.yaml", "dask", engine=dask2)
    assert dask2.workers == 2
    a, b = pd.read_parquet("serial/runs.parquet"), pd.read_parquet("dask/runs.parquet")
    assert a.shape == b.shape == (18, a.shape[1]) and a.shape[1] > 100
    pd.testing.assert_frame_equal(a, b)  # every figure of every run, bit for bit
    assert pd.read_csv("dask/runs.csv").shape == a.shape
    # each vehicle × variant × cycle × α once; the variant's mass is the file's plus the payload
    assert sorted(set(a["vehicle"] + "." + a["variant"])) == ["citybus.laden", "hd16t."]
    base = yaml.safe_load((ROOT / "vehicles" / "citybus.yaml").read_text())["body"]["mass_kg"]
    assert set(a.loc[a["vehicle"] == "citybus", "mass_kg"]) == {base + 3000}
    assert (a["status"] == "ok").all() and a["fuel_kg"].gt(0).all()
    assert {"drivability.peak_jerk_p95_mps3", "trace_violation_s", "energy_audit.residual_frac", "shift_count"} <= set(a.columns)
    # resumable: nothing is recomputed, the table is the same
    again = B.run_batch(job, "jobs.yaml", "dask", engine=dask2)
    assert again.reused == 18 and again.computed == 0
    pd.testing.assert_frame_equal(pd.read_parquet("dask/runs.parquet"), b)
    # a changed setting is part of every run's key: all are recomputed
    job2 = B.load_job("jobs.yaml").model_copy(update={"dt_ms": 2.0})
    assert B.run_batch(job2, "jobs.yaml", "dask", engine=dask2).computed == 18


def test_a_failing_run_is_retried_once_then_reported_and_the_others_kept(elsewhere):
    d = vehicle_dict()
    stalling_engine(d)
    d["name"] = "stalls"
    (elsewhere / "vehicles").mkdir()
    (elsewhere / "vehicles" / "stalls.yaml").write_text(yaml.safe_dump(d))
    (elsewhere / "jobs.yaml").write_text(
        "schema_version: 1\nname: mixed\nruns:\n  - {vehicle: stalls, cycle: nycc}\n  - {vehicle: hd16t, cycle: nycc}\n  - {vehicle: citybus, cycle: nycc}\n"
    )
    r = CliRunner().invoke(main, ["batch", "jobs.yaml", "--jobs", "2"])
    assert r.exit_code == 3, r.output
    assert "failed: stalls-nycc" in r.output and "tried 2×" in r.output
    t = pd.read_parquet("runs/mixed/runs.parquet")
    assert list(t["status"]) == ["failed", "ok", "ok"]
    assert "stall" in t["error"][0].lower() and t["fuel_kg"][1] > 0
    rep = json.loads(Path("runs/mixed/batch.json").read_text())
    assert rep["failed"] == 1 and rep["failures"][0]["attempts"] == 2 and rep["computed"] == 2
    # the two good runs are not recomputed when the batch is run again; the failed one is tried again
    r = CliRunner().invoke(main, ["batch", "jobs.yaml", "--jobs", "1"])
    assert r.exit_code == 3 and "2 of 3 runs finished by an earlier call" in r.output
    # a reused summary damaged by hand is computed again, never trusted or a crash
    p = Path("runs/mixed/runs/hd16t-nycc-baseline_engine_speed-a40.summary.json")
    d = json.loads(p.read_text())
    d["batch"], d["status"] = "x", "evil"
    p.write_text(json.dumps(d))
    r = CliRunner().invoke(main, ["batch", "jobs.yaml", "--jobs", "1"])
    assert r.exit_code == 3 and "1 of 3 runs finished by an earlier call" in r.output, r.output
    assert list(pd.read_parquet("runs/mixed/runs.parquet")["status"]) == ["failed", "ok", "ok"]


def _flaky(arg):
    marker, fail_always = arg
    if fail_always:
        raise ValueError("always fails")
    p = Path(marker)
    if not p.exists():
        p.write_text("1")
        raise RuntimeError("fails the first time")
    return "ok"


@pytest.mark.parametrize("engine", ["local1", "local2", "dask"])
def test_engines_retry_once_and_collect_failures(tmp_path, engine, request):
    eng = {"local1": lambda: LocalEngine(1), "local2": lambda: LocalEngine(2), "dask": lambda: request.getfixturevalue("dask2")}[engine]()
    items = [(str(tmp_path / "a"), False), (str(tmp_path / "b"), True), (str(tmp_path / "c"), False)]
    seen = []
    out = eng.map(_flaky, items, retries=1, collect=True, each=lambda k, r: seen.append(k))
    assert out[0] == out[2] == "ok"
    assert isinstance(out[1], TaskFailure) and out[1].kind == "ValueError" and out[1].attempts == 2
    assert sorted(seen) == [0, 1, 2]
    # without retries the first failure is raised (a study's table is all or nothing)
    with pytest.raises(RuntimeError, match="first time"):
        eng.map(_flaky, [(str(tmp_path / "d"), False)])


def test_job_file_errors_name_the_file_key_and_line(elsewhere):
    (elsewhere / "jobs.yaml").write_text("schema_version: 1\nname: bad\nmatrix:\n  vehicles: [hd16t]\n  cycles: [ftp75]\n  alpha_deg: [40, 95]\n")
    r = CliRunner().invoke(main, ["batch", "jobs.yaml"])
    assert r.exit_code == 2 and "jobs.yaml:6" in r.output and "alpha_deg" in r.output, r.output
    (elsewhere / "jobs.yaml").write_text(
        "schema_version: 1\nname: bad\nruns:\n  - {vehicle: hd16t, cycle: nosuchcycle}\n  - {vehicle: nosuchtruck, cycle: ftp75}\n"
    )
    r = CliRunner().invoke(main, ["batch", "jobs.yaml"])
    assert r.exit_code == 2 and "2 problems" in r.output, r.output  # every problem at once, each with its line
    assert "jobs.yaml:4: runs.0.cycle: unknown cycle 'nosuchcycle'" in r.output and "jobs.yaml:5: runs.1.vehicle: unknown vehicle 'nosuchtruck'" in r.output
    (elsewhere / "jobs.yaml").write_text(
        "schema_version: 1\nname: big\nmatrix:\n  vehicles: [hd16t]\n  cycles: ["
        + ",".join(["ftp75"] * 100)
        + "]\n  alpha_deg: ["
        + ",".join(str(a) for a in range(1, 90))
        + "]\n  schedules: ["
        + ",".join(["derived"] * 2)
        + "]\n"
    )
    r = CliRunner().invoke(main, ["batch", "jobs.yaml"])
    assert r.exit_code == 2 and "17800 runs, over the limit" in r.output
    (elsewhere / "jobs.yaml").write_text("schema_version: 1\nname: bad\n")
    r = CliRunner().invoke(main, ["batch", "jobs.yaml"])
    assert r.exit_code == 2 and "no runs" in r.output
    assert not Path("runs").exists()  # nothing written for a bad job file
    r = CliRunner().invoke(main, ["batch", "jobs.yaml", "--scheduler", "nonsense"])
    assert r.exit_code == 2


def test_what_compiling_a_run_would_refuse_is_a_job_error_before_any_run(elsewhere):
    """A schedule whose gear the vehicle lacks, a step too small for the cycle, an α too small for the throttle
    table: each valid in its own file, refused together before any run starts (exit 2, the run named, nothing
    written), not run, retried and reported as failed runs with exit 3 (the attacker's job files of 0.6)."""
    (elsewhere / "fx9.yaml").write_text("schema_version: 1\nname: fx9\nkind: fixed\nfixed: {gear: 9}\n")
    cases = [
        ("runs:\n  - {vehicle: hd16t, cycle: nycc, schedule: fx9.yaml}\n", "fx9.yaml:4: fixed.gear: gear 9 does not exist"),
        ("dt_ms: 1.0e-320\nruns:\n  - {vehicle: hd16t, cycle: nycc}\n", "exceed the limit"),
        ("runs:\n  - {vehicle: hd16t, cycle: nycc, alpha_deg: 1.0e-320}\n", "gives a throttle table that is not finite"),
    ]
    for body, msg in cases:
        (elsewhere / "jobs.yaml").write_text("schema_version: 1\nname: bad\n" + body)
        r = CliRunner().invoke(main, ["batch", "jobs.yaml", "--jobs", "1"])
        assert r.exit_code == 2 and msg in r.output and "run hd16t-nycc-" in r.output, r.output
        assert not Path("bad").exists() and not Path("runs").exists()


def test_init_makes_a_project_that_runs_and_validates_from_anywhere(elsewhere):
    r = CliRunner().invoke(main, ["init", "my-truck"])
    assert r.exit_code == 0, r.output
    proj = elsewhere / "my-truck"
    files = {p.relative_to(proj).as_posix() for p in proj.rglob("*") if p.is_file()}
    assert {"vehicles/my-truck.yaml", "schedules/baseline_engine_speed.yaml", "cycles/ftp75.yaml", "cycles/ftp75.csv", "jobs.yaml"} <= files
    assert {"schemas/vehicle.schema.json", "schemas/cycle.schema.json", "schemas/schedule.schema.json", "schemas/jobs.schema.json"} <= files
    for p in [*proj.glob("*/*.yaml"), proj / "jobs.yaml"]:  # every $schema reference resolves
        ref = p.read_text().splitlines()[0].split("$schema=")[1]
        assert (p.parent / ref).is_file(), p
    r = CliRunner().invoke(main, ["validate", *map(str, [*proj.glob("*/*.yaml"), proj / "jobs.yaml"])])
    assert r.exit_code == 0, r.output
    os.chdir(proj)
    assert len(B.plan(B.load_job("jobs.yaml"), "jobs.yaml")) == 27
    r = CliRunner().invoke(main, ["run", "vehicles/my-truck.yaml", "--cycle", "nycc", "--no-log", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output[: r.output.rindex("}") + 1])["vehicle"] == "my-truck"
    assert CliRunner().invoke(main, ["init", "."]).exit_code == 2  # not an empty folder: nothing overwritten


def test_shipped_stems_work_from_any_folder_and_every_data_file_is_packaged(elsewhere):
    from hdpt.api import load_inputs
    from hdpt.config.files import shipped_dir

    inp = load_inputs("hd16t", cycle="us06")
    assert inp.vehicle.name == "hd16t" and inp.cycle.name == "us06" and inp.schedule_path.is_file()
    assert inp.vehicle_path.resolve() == (shipped_dir("vehicle") / "hd16t.yaml").resolve()
    patterns = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["hdpt"]
    data = ROOT / "hdpt" / "data"
    files = [p.relative_to(ROOT / "hdpt") for p in data.rglob("*") if p.is_file()]
    assert len(files) >= 25
    unpackaged = [f for f in files if not any(f.match(pat) for pat in patterns)]
    assert not unpackaged, f"package-data in pyproject.toml misses {unpackaged}"


@pytest.mark.slow
def test_compare_schedules_on_dask_equals_the_local_pool(dask2):
    """The paper's studies run on the same engine as batches (--scheduler)."""
    from hdpt.study import runner
    from hdpt.study.derive import DeriveSettings
    from tests.conftest import HD16T

    veh = runner.load_vehicle(HD16T)
    cycles = runner.resolve_cycles("nycc,us06", HD16T)
    base = runner.parse_config("alpha=40,schedule=baseline_engine_speed", veh, HD16T)
    cand = [runner.parse_config("alpha=65,schedule=hd16t_speed_throttle", veh, HD16T)]
    local = runner.compare(HD16T, cycles, base, cand, DeriveSettings(), engine=LocalEngine(1))
    dist = runner.compare(HD16T, cycles, base, cand, DeriveSettings(), engine=dask2)
    assert local == dist and len(dist["rows"]) == 2


def test_a_scheduler_address_that_never_speaks_dask_fails_in_time():
    """A server that accepts the connection and stays silent (a wrong port) must not hold the batch for ever."""
    import socket
    import time

    from hdpt.errors import UsageError

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    try:
        t0 = time.monotonic()
        with pytest.raises(UsageError, match="no Dask scheduler answered|cannot reach"):
            DaskEngine(f"tcp://127.0.0.1:{srv.getsockname()[1]}", connect_timeout_s=2.0)
        assert time.monotonic() - t0 < 10
    finally:
        srv.close()


def test_a_fifo_or_folder_in_place_of_an_output_is_refused_before_running(elsewhere):
    import time

    (elsewhere / "jobs.yaml").write_text("schema_version: 1\nname: f\nruns:\n  - {vehicle: hd16t, cycle: nycc}\n")
    runs = elsewhere / "runs" / "f" / "runs"
    runs.mkdir(parents=True)
    os.mkfifo(runs / "hd16t-nycc-baseline_engine_speed-a40.summary.json")
    t0 = time.monotonic()
    r = CliRunner().invoke(main, ["batch", "jobs.yaml", "--jobs", "1"])
    assert r.exit_code == 2 and "is not a regular file" in r.output and time.monotonic() - t0 < 30, r.output
    assert not (elsewhere / "runs" / "f" / "runs.parquet").exists()


def test_a_local_cluster_starts_while_dasks_default_port_is_taken():
    """Another cluster on the machine holds 8787: ours must start without a warning (an error here)."""
    import socket

    holder = socket.socket()
    holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        holder.bind(("0.0.0.0", 8787))
        holder.listen()
    except OSError:
        pass  # already taken by someone else: the same situation
    try:
        eng = DaskEngine("local:1")
        try:
            assert eng.map(abs, [-1, -2]) == [1, 2]
        finally:
            eng.close()
    finally:
        holder.close()
