"""Hostile and degenerate input through the CLI: a clean error and exit code, quickly, nothing left behind."""

import json
import math
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numba
import pytest
import yaml
from click.testing import CliRunner
from pydantic import ValidationError

from hdpt.cli import main
from tests.conftest import HD16T, ROOT, Forbidden, make_vehicle, stalling_engine

NYCC = ROOT / "cycles" / "nycc.yaml"


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _clean(r, code=2):
    assert r.exit_code == code, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert "Traceback" not in r.output and r.stderr.startswith("error: ")


def _vehicle(tmp: Path, change=None, text=None) -> Path:
    (tmp / "vehicles").mkdir(exist_ok=True)
    p = tmp / "vehicles" / "v.yaml"
    if text is None:
        d = yaml.safe_load(HD16T.read_text())
        if change:
            change(d)
        text = yaml.safe_dump(d, sort_keys=False)
    p.write_text(text)
    return p


def _cycle(tmp: Path, body: str, name="c.yaml") -> Path:
    p = tmp / name
    p.write_text("schema_version: 1\nname: c\n" + body)
    return p


@pytest.mark.parametrize(
    "body, msg",
    [
        ("time_s: [0, 1, 2]\nspeed_mps: [0, .nan, 0]\n", "finite number"),
        ("time_s: [0, 1, 2]\nspeed_mps: [0, 1, 0]\ngrade_frac: [0, .inf, 0]\n", "finite number"),
        ("time_s: [0, 1.0e12]\nspeed_mps: [0, 0]\n", "over the limit of 1000000 s"),
        ("time_s: [0, 1]\nspeed_mps: [0, 0]\nspeed_mps: [1, 1]\n", "duplicate key 'speed_mps'"),
        ("csv: /etc/hostname\n", "absolute path"),
        ("csv: ../../../../etc/hostname\n", "leaves the folder"),
        ("csv: sub\n", "is a directory"),
        ("csv: bad_columns.csv\n", "column 'grade_percent' is not a key of this table"),
        ("time_s: [0, 1]\nspeed_mps: [0, 0]\ngrade_frac: [0.5, 0]\n", r"grade_frac\[0\]: grade 50 %"),
        ("time_s: [0, 100]\nspeed_mps: [0, 1.0e300]\n", "beyond any road vehicle's speed"),
        ("time_s: [0, 1.0e-6]\nspeed_mps: [0, 0]\n", "must last at least 1 s"),
        ("time_s: [0, 1]\nspeed_mps: [0, 0]\ncsv: good.csv\n", "given both inline and in the CSV"),
        ("csv: long_field.csv\n", "not a readable CSV table"),
        ("csv: passwd.csv\n", "passwd.csv:2: column 1: not a number"),  # nothing of the file is echoed
        ("1: [0, 1]\ntime_s: [0, 1]\nspeed_mps: [0, 0]\n", "Keys should be strings"),
    ],
)
def test_bad_cycle_files(tmp_path, body, msg):
    (tmp_path / "sub").mkdir()
    (tmp_path / "bad_columns.csv").write_text("time_s,speed_mps,grade_percent\n0,0,5\n10,5,5\n")
    (tmp_path / "good.csv").write_text("time_s,speed_mps\n0,0\n10,5\n")
    (tmp_path / "long_field.csv").write_text("time_s,speed_mps\n0," + "1" * 200_000 + "\n")
    (tmp_path / "passwd.csv").write_text("root:x:0:0:root:/root:/bin/bash\ndaemon:x:1:1\n")
    c = _cycle(tmp_path, body)
    t0 = time.monotonic()
    r = invoke("run", HD16T, "--cycle", c, "--no-log", "--out", tmp_path / "o")
    _clean(r)
    assert msg.replace("\\", "") in r.stderr or __import__("re").search(msg, r.stderr), r.stderr
    assert "/bin/bash" not in r.stderr
    assert time.monotonic() - t0 < 10
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_alias_bomb_and_deep_nesting_are_refused_quickly(tmp_path):
    lines = ["a0: &a0 [1, 2, 3, 4, 5, 6, 7, 8, 9]"]
    for k in range(1, 9):
        lines.append(f"a{k}: &a{k} [" + ", ".join([f"*a{k - 1}"] * 9) + "]")
    bomb = _vehicle(tmp_path, text=HD16T.read_text() + "\nbomb:\n" + "\n".join("  " + ln for ln in lines) + "\n")
    t0 = time.monotonic()
    r = invoke("validate", bomb)
    assert r.exit_code == 2 and "after expanding aliases" in r.output
    assert time.monotonic() - t0 < 10
    deep = tmp_path / "deep.yaml"
    deep.write_text("schema_version: 1\nname: d\nx: " + "[" * 5000 + "]" * 5000 + "\n")
    r = invoke("validate", deep)
    assert r.exit_code == 2 and "Traceback" not in r.output


def test_a_csv_that_is_not_a_regular_file_is_refused(tmp_path):
    os.symlink("/dev/zero", tmp_path / "zero.csv")  # points outside the folder
    os.mkfifo(tmp_path / "fifo.csv")  # would block a reader for ever
    t0 = time.monotonic()
    r = invoke("validate", _cycle(tmp_path, "csv: zero.csv\n"))
    assert r.exit_code == 2 and "leaves the folder" in r.output
    r = invoke("validate", _cycle(tmp_path, "csv: fifo.csv\n", name="f.yaml"))
    assert r.exit_code == 2 and "not a regular file" in r.output
    assert time.monotonic() - t0 < 5


@pytest.mark.parametrize(
    "change, msg",
    [
        (lambda d: d["engine"].update(stall_speed_rpm=650.0), "must be below idle_speed_rpm"),
        (lambda d: d["engine"]["fuel_map"]["fuel_g_per_s"][3].__setitem__(4, 1e300), "above 1000"),
        (lambda d: d["body"].update(max_brake_deceleration_mps2=float("inf")), "finite number"),
        (lambda d: d["gearbox"]["shift"].update(line_pressure_bar=float("nan")), "finite number"),
        (lambda d: d["gearbox"]["shift_profiles"]["power_on_upshift"].update(pressure_bar=[2.5, 2.5, math.nan, 7.0]), "finite number"),
        (lambda d: d["driver"].update(throttle_rate_per_s=math.inf), "finite number"),
        (lambda d: d["engine"]["accessory_load"].update(power_kw=[20.0]), "accessories take 318 N·m at idle"),
        (lambda d: d["gearbox"]["clutches"]["CL"].update(piston_damping_n_s_per_m=1265.0), "damping ratio"),
        (lambda d: d["gearbox"]["shift_profiles"]["coast_downshift"].update(pressure_bar=[1.0, 1.0, 1.0, 1.0]), "cannot close clutch"),
    ],
    ids=[
        "stall above idle",
        "fuel rate",
        "inf brake",
        "nan line pressure",
        "nan profile pressure",
        "inf pedal rate",
        "accessories above the governor",
        "piston damping",
        "profile too weak to close",
    ],
)
def test_bad_vehicle_values(tmp_path, change, msg):
    with pytest.raises(ValidationError, match=msg):  # the model ...
        make_vehicle(change)
    r = invoke("run", _vehicle(tmp_path, change), "--cycle", NYCC, "--no-log", "--out", tmp_path / "o")  # ... and the command
    _clean(r)
    assert msg in r.stderr


@pytest.mark.parametrize(
    "change, msg",
    [
        (lambda d: d["engine_controller"].update(alpha_deg=5e-324), "a division by zero"),
        (lambda d: d["torque_converter"].update(reference_speed_rpm=1e200), "a number beyond a float's range"),
        (lambda d: d["torque_converter"].update(reference_speed_rpm=1e-300), "non-finite tc.capacity_nms2"),
    ],
    ids=["subnormal alpha", "huge reference speed", "tiny reference speed"],
)
def test_values_valid_alone_whose_arithmetic_fails(tmp_path, change, msg):
    """Each value passes its own bounds, but compiling them divides by zero, overflows a float or gives an
    infinite table (the attacker's files of 0.6): exit 2 naming the file, not a traceback."""
    path = _vehicle(tmp_path, change)
    r = invoke("run", path, "--cycle", NYCC, "--no-log", "--out", tmp_path / "o")
    _clean(r)
    assert msg in r.stderr and str(path) in r.stderr
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_a_converter_with_no_capacity_runs_without_dividing_by_zero(tmp_path):
    """Capacities of 1e-320 N·m pass validation and are exactly 0 once divided by the reference speed squared:
    the converter carries nothing, so it sets no step limit (hdpt.sim.params.step_limits), and the run ends
    normally with the truck standing still."""

    def no_capacity(d: dict) -> None:
        tc = d["torque_converter"]
        tc["input_torque_at_reference_nm"] = [1e-320 if i <= 1.0 else -1e-320 for i in tc["speed_ratio"]]  # over-run rows negative

    r = invoke("run", _vehicle(tmp_path, no_capacity), "--cycle", NYCC, "--no-log", "--out", tmp_path / "o", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["distance_km"] < 0.001


@pytest.mark.parametrize(
    "args, msg",
    [
        (["run", HD16T, "--dt-ms", "nan", "--no-log"], "outside (0, 100] ms"),
        (["run", HD16T, "--dt-ms", "1e-300", "--no-log"], "exceed the limit of 5e+08 steps"),
        (["run", HD16T, "--stepping", "adaptive", "--dt-long-ms", "300", "--no-log"], "and 100 ms"),
        (["run", HD16T, "--stepping", "adaptive", "--dt-long-ms", "33.3", "--no-log"], "not a whole number of 1 ms steps"),
        (["run", HD16T, "--stepping", "adaptive", "--dt-long-ms", "0.5", "--no-log"], "between the step"),
        (["run", HD16T, "--stepping", "adaptive", "--dt-long-ms", "inf", "--no-log"], "between the step"),
        (["run", HD16T, "--dt-long-ms", "20", "--no-log"], "give --stepping adaptive"),
        (["run", HD16T, "--log-rate-hz", "nan", "--no-log"], "log rate"),
        (["run", HD16T, "--cycle", "", "--no-log"], "--cycle is empty"),
        (["run", HD16T, "--cycle", ROOT / "cycles" / "nycc.csv", "--no-log"], "looks like a CSV table: wrap it in a cycle file"),
        (["run", HD16T, "--log-rate-hz", "1e-300"], "0.001 Hz"),
        (["run", HD16T, "--no-log", "--out", ""], "--out is empty"),
        (["compare-schedules", HD16T, "--candidate", "alpha=65,schedule=derived,schedule=baseline_engine_speed"], "given twice"),
        (["derive-schedule", HD16T, "-o", "x.yaml", "--accelerations", "nan"], "accelerations must be finite"),
        (["derive-schedule", HD16T, "-o", "x.yaml", "--accelerations", "1e-6"], "accelerations must be finite"),
        (["derive-schedule", HD16T, "-o", "x.yaml", "--hysteresis-mph", "-5"], "hysteresis"),
        (["derive-schedule", HD16T, "-o", "x.yaml", "--min-upshift-mph", "1000"], "minimum upshift speed"),
        (["compare-schedules", HD16T, "--candidate", "alpha=40,schedule=derived,name=../../escape"], "becomes part of output file names"),
        (["compare-schedules", HD16T, "--candidate", "alpha=40,schedule=derived,name=a/b"], "becomes part of output file names"),
        (["run", HD16T, "--cycle", "nope"], "unknown cycle 'nope'"),
        (["sweep-alpha", HD16T, "--cycles", "ftp75,nosuch"], "unknown cycle 'nosuch'"),
        (["derive-schedule", HD16T, "--alpha", "95", "-o", "x.yaml"], "strictly between 0 and 90"),
        (["compare-schedules", HD16T, "--candidate", "alpha=40"], "schedule= is required"),
        (["compare-schedules", HD16T, "--candidate", "alpha=40,schedule=nosuch"], "unknown schedule 'nosuch'"),
        # fails after its output folder runs/optimize was made: the empty folders go again
        (["optimize", HD16T, "--start", "none", "--scheduler", "bogus://x"], "give tcp://host:port"),
    ],
)
def test_bad_arguments(tmp_path, args, msg):
    """Run in an empty folder: the default outputs (runs/, studies/..., -o x.yaml) would land there."""
    os.chdir(tmp_path)
    try:
        r = invoke(*args)
    finally:
        os.chdir(ROOT)
    _clean(r)
    assert msg in r.stderr, r.stderr
    assert not list(tmp_path.iterdir())  # nothing written, not even an empty output folder


def test_the_derive_guard_sees_a_derivation(tmp_path, forbid):
    """The "... before deriving" tests forbid hdpt.study.derive.derive: it must be what the command calls."""
    import hdpt.study.derive

    started = forbid(hdpt.study.derive, "derive")
    r = invoke("derive-schedule", HD16T, "-o", tmp_path / "s.yaml", "--method", "quasi-static")
    assert len(started) == 1 and isinstance(r.exception, Forbidden), r.output


def test_derive_into_a_path_under_a_file_is_refused_before_deriving(tmp_path, forbid):
    import hdpt.study.derive

    started = forbid(hdpt.study.derive, "derive")
    (tmp_path / "afile").write_text("x")
    t0 = time.monotonic()
    r = invoke("derive-schedule", HD16T, "-o", tmp_path / "afile" / "s.yaml", "--method", "quasi-static")
    _clean(r)
    assert time.monotonic() - t0 < 10
    assert not started


def test_a_fault_inside_the_process_pool_exits_3(tmp_path):
    v = _vehicle(tmp_path, stalling_engine)
    c = _cycle(tmp_path, "time_s: [0, 60]\nspeed_mps: [0, 0]\n")
    r = invoke(
        "compare-schedules",
        v,
        "--cycles",
        c,
        "--candidate",
        f"alpha=65,schedule={ROOT / 'schedules' / 'hd16t_speed_throttle.yaml'}",
        "--jobs",
        "2",
        "--out",
        tmp_path / "o",
    )
    _clean(r, 3)
    assert "engine_stall" in r.stderr


def test_standing_still_compares_without_dividing_by_zero(tmp_path):
    c = _cycle(tmp_path, "time_s: [0, 30]\nspeed_mps: [0, 0]\n")
    r = invoke("compare-schedules", HD16T, "--cycles", c, "--candidate", "alpha=65,schedule=baseline_engine_speed", "--jobs", "1", "--out", tmp_path / "o")
    assert r.exit_code == 0, r.output
    assert "–" in r.output  # the economy gain has no meaning without distance


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_end_a_run_like_ctrl_c(tmp_path, sig):
    out = tmp_path / "o"
    p = subprocess.Popen(
        [sys.executable, "-m", "hdpt", "run", str(HD16T), "--cycle", "long_haul_truck", "--out", str(out)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env={**os.environ},
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out.exists() and any(out.iterdir())):
        time.sleep(0.2)
    time.sleep(1.0)
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err.decode()
    assert b"Traceback" not in err
    assert not out.exists()  # the partial log was removed, and the empty folder the run made


@pytest.mark.parametrize(
    "damage",
    [
        b"\xff\xfe damaged",  # as after a crash while numba wrote it
        # a sound header, a wrong payload: found when numba reads it, the whole folder is rebuilt
        pytest.param(pickle.dumps(numba.__version__) + pickle.dumps([1, 2, 3]), marks=pytest.mark.slow),
    ],
    ids=["junk", "wrong-payload"],
)
def test_a_damaged_compiled_code_cache_is_rebuilt(tmp_path, damage):
    import shutil

    from hdpt import _jit_cache
    from hdpt.api import load_inputs, run

    run(load_inputs(HD16T, cycle="nycc"), write_log=False)  # compiled and cached in this process (if not yet)
    # a copy of this session's compiled cache (same source hash), with every index file damaged
    here = _jit_cache.active_folder()
    if here is None or not any(here.rglob("*.nbi")):
        pytest.skip("no hdpt-managed numba cache in this session")
    copy = tmp_path / f"numba-{_jit_cache.source_hash()}"
    shutil.copytree(here, copy)
    damaged = [f for f in copy.rglob("*.nbi") if "torques" in f.name or "accessory_torque" in f.name]
    assert damaged, sorted(f.name for f in copy.rglob("*.nbi"))  # else nothing below is tested
    for f in damaged:
        f.write_bytes(damage)
    # the JIT's cache, whatever else is installed (an ahead-of-time kernel would not read it)
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"} | {"HDPT_CACHE_DIR": str(tmp_path), "HDPT_JIT": "1"}
    p = subprocess.run(
        [sys.executable, "-m", "hdpt", "run", str(HD16T), "--cycle", "nycc", "--no-log", "--out", str(tmp_path / "o")],
        cwd=ROOT,
        env=env,
        capture_output=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr.decode()[-2000:]
    assert b"Traceback" not in p.stderr
    for f in damaged:  # rebuilt: numba wrote a good index again
        assert not f.exists() or f.read_bytes() != damage


@pytest.mark.slow
def test_sigterm_ends_a_study_and_its_workers(tmp_path):
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hdpt",
            "sweep-alpha",
            str(HD16T),
            "--cycles",
            "ftp75,us06,udds",
            "--alpha",
            "5:85:5",
            "--jobs",
            "2",
            "--out",
            str(tmp_path / "o"),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    time.sleep(4.0)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err.decode()[-2000:]
    assert b"Traceback" not in err
    time.sleep(0.5)
    left = subprocess.run(["pgrep", "-g", str(p.pid)], capture_output=True)  # the study's process group
    assert left.stdout == b"", left.stdout
    assert not (tmp_path / "o" / "sweep.json").exists()


def test_output_folder_replaced_by_a_file_mid_run_is_a_clean_output_error(tmp_path):
    import shutil

    from hdpt.api import load_inputs, run
    from hdpt.errors import OutputError

    out = tmp_path / "o"

    def sabotage(done_s, total_s):
        if out.is_dir():
            shutil.rmtree(out)
            out.write_text("not a folder")

    with pytest.raises(OutputError, match="cannot (write|use)"):
        run(load_inputs(HD16T, cycle="nycc"), out_dir=out, progress=sabotage)
    assert out.read_text() == "not a folder"


def test_fair_comparisons_allow_only_a_small_tracking_slack():
    from hdpt.study.runner import tracking_bound

    assert tracking_bound(0.0) == 1.0  # 1 s ...
    assert tracking_bound(176.4) == pytest.approx(176.4 * 1.02)  # ... or 2 %, whichever is more


def test_derive_with_an_unwritable_plot_folder_writes_no_schedule(tmp_path, forbid):
    import hdpt.study.derive

    started = forbid(hdpt.study.derive, "derive")
    out = tmp_path / "s.yaml"
    r = invoke("derive-schedule", HD16T, "-o", out, "--plots", "/proc/hdpt-plots", "--method", "quasi-static")
    _clean(r)
    assert not out.exists() and not started  # checked before the derivation: nothing half done


def test_outputs_never_replace_devices_or_folders(tmp_path):
    r = invoke("derive-schedule", HD16T, "-o", "/dev/null", "--method", "quasi-static")
    _clean(r)
    assert "not a regular file" in r.stderr and Path("/dev/null").is_char_device()
    out = tmp_path / "o"
    (out / "hd16t-nycc-baseline_engine_speed.summary.json").mkdir(parents=True)  # a folder where the summary goes
    r = invoke("run", HD16T, "--cycle", "nycc", "--out", out)
    _clean(r)
    assert sorted(p.name for p in out.iterdir()) == ["hd16t-nycc-baseline_engine_speed.summary.json"]  # no log, no .partial


def test_a_file_that_is_not_an_hdpt_file_is_not_echoed(tmp_path):
    secret = tmp_path / "secret.yaml"
    secret.write_text("root: x:0:0:secret-hash-1\ndaemon: x:1:1:secret-hash-2\n")
    r = invoke("run", HD16T, "--cycle", "nycc", "--schedule", secret, "--no-log")
    _clean(r)
    assert "not an hdpt schedule file" in r.stderr and "secret-hash" not in r.stderr


def test_close_alphas_get_distinct_output_names(tmp_path):
    invoke("run", HD16T, "--cycle", "nycc", "--alpha", "65", "--no-log", "--out", tmp_path)
    invoke("run", HD16T, "--cycle", "nycc", "--alpha", "65.0000001", "--no-log", "--out", tmp_path)
    assert len(list(tmp_path.glob("*.summary.json"))) == 2


def test_a_fuel_map_csv_with_holes_is_named_without_listing_them_all(tmp_path):
    rows = "\n".join(f"{600 + i},{i * 0.5},1" for i in range(3000))
    (tmp_path / "vehicles").mkdir()
    (tmp_path / "vehicles" / "fm.csv").write_text("speed_rpm,torque_nm,fuel_g_per_s\n" + rows + "\n")
    d = yaml.safe_load(HD16T.read_text())
    d["engine"]["fuel_map"] = {"csv": "fm.csv"}
    p = tmp_path / "vehicles" / "v.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    t0 = time.monotonic()
    r = invoke("validate", p)
    assert r.exit_code == 2 and "not a full grid of 3000 speeds × 3000 torques" in r.output
    assert time.monotonic() - t0 < 10


@pytest.mark.slow
def test_sigterm_to_the_whole_process_group_of_a_study(tmp_path):
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hdpt",
            "compare-schedules",
            str(HD16T),
            "--cycles",
            "long_haul_truck,nycc",
            "--candidate",
            "alpha=65,schedule=baseline_engine_speed",
            "--jobs",
            "2",
            "--log",
            "--out",
            str(tmp_path / "o"),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    time.sleep(6.0)
    os.killpg(p.pid, signal.SIGTERM)  # as a terminal's hang-up or a job scheduler does: every process at once
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err.decode()[-2000:]
    assert b"Traceback" not in err
    assert not list((tmp_path / "o").rglob("*.partial-*"))
    time.sleep(0.5)
    assert subprocess.run(["pgrep", "-g", str(p.pid)], capture_output=True).stdout == b""


def test_plot_refuses_fifos_and_echoes_nothing_of_a_foreign_file(tmp_path):
    secret = tmp_path / "secret.mcap"
    secret.write_text("TOPSECRET_TOKEN=abc\n")
    r = invoke("plot", secret)
    _clean(r)
    assert "TOPSECRET" not in r.stderr and "(84, 79" not in r.stderr
    os.mkfifo(tmp_path / "fifo.mcap")
    t0 = time.monotonic()
    r = invoke("plot", tmp_path / "fifo.mcap")
    _clean(r)
    assert "not a regular file" in r.stderr and time.monotonic() - t0 < 5


def test_an_integer_of_thousands_of_digits_is_a_clean_error(tmp_path):
    v = _vehicle(tmp_path, text=HD16T.read_text().replace("mass_kg: 16000.0", "mass_kg: " + "1" * 5001))
    r = invoke("validate", v)
    assert r.exit_code == 2 and "Traceback" not in r.output and "cannot be read" in r.output


def test_a_one_gear_vehicle_cannot_derive_a_schedule(tmp_path):
    v = _vehicle(tmp_path, lambda d: d["gearbox"].update(gears=d["gearbox"]["gears"][:1]))
    r = invoke("derive-schedule", v, "-o", tmp_path / "s.yaml", "--method", "quasi-static")
    _clean(r)
    assert "needs at least two" in r.stderr


def test_the_schedule_cache_sees_a_changed_csv_table(tmp_path, monkeypatch):
    from hdpt.study.derive import DeriveSettings
    from hdpt.study.runner import cache_dir, derived_schedule

    monkeypatch.setenv("HDPT_CACHE_DIR", str(tmp_path / "cache"))
    d = yaml.safe_load(HD16T.read_text())
    tc = d["torque_converter"]
    cols = ("speed_ratio", "torque_ratio", "input_torque_at_reference_nm")
    (tmp_path / "vehicles").mkdir()
    table = tmp_path / "vehicles" / "tc.csv"
    table.write_text(",".join(cols) + "\n" + "\n".join(",".join(str(tc[c][i]) for c in cols) for i in range(len(tc["speed_ratio"]))) + "\n")
    for c in cols:
        del tc[c]
    tc["csv"] = "tc.csv"
    v = tmp_path / "vehicles" / "v.yaml"
    v.write_text(yaml.safe_dump(d, sort_keys=False))
    s = DeriveSettings(method="quasi_static")
    derived_schedule(v, 65.0, s)
    n_before = len(list(cache_dir().glob("*.yaml")))
    table.write_text(table.read_text().replace(",655.108", ",700.0"))  # the YAML is unchanged, the table is not
    derived_schedule(v, 65.0, s)
    assert len(list(cache_dir().glob("*.yaml"))) == n_before + 1  # a new cache entry, not the stale one


def test_a_csv_that_is_a_symlink_loop_is_a_clean_error(tmp_path):
    (tmp_path / "c.csv").symlink_to("c.csv")
    cyc = tmp_path / "cyc.yaml"
    cyc.write_text("schema_version: 1\nname: loop\ncsv: c.csv\n")
    r = invoke("validate", "--kind", "cycle", cyc)
    assert r.exit_code == 2 and "Traceback" not in r.output and "loop of symbolic links" in r.output, r.output
    r = invoke("run", HD16T, "--cycle", cyc, "--no-log", "--out", tmp_path / "o")
    _clean(r)
    assert "loop of symbolic links" in r.stderr


def test_an_unwritable_standard_output_is_a_clean_error(tmp_path):
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full")
    with open("/dev/full", "w") as full:
        p = subprocess.run([sys.executable, "-m", "hdpt", "schema", "vehicle"], cwd=ROOT, stdout=full, stderr=subprocess.PIPE, timeout=120)
    assert p.returncode == 2 and b"Traceback" not in p.stderr and b"cannot write the output" in p.stderr, p.stderr.decode()


def test_a_reader_that_stops_early_ends_the_command_quietly(tmp_path):
    """`hdpt schema vehicle | head -1`: no message, no traceback, the exit code of a SIGPIPE (141)."""
    import fcntl

    r, w = os.pipe()
    fcntl.fcntl(r, getattr(fcntl, "F_SETPIPE_SZ", 1031), 4096)  # smaller than the schema: the write meets the closed end
    os.close(r)  # the reader is gone
    try:
        p = subprocess.run([sys.executable, "-m", "hdpt", "schema", "vehicle"], cwd=ROOT, stdout=w, stderr=subprocess.PIPE, timeout=120)
    finally:
        os.close(w)
    assert p.returncode == 141 and p.stderr == b"", p.stderr.decode()


def test_an_unusable_cache_folder_falls_back_to_a_keyed_temporary_one(tmp_path, monkeypatch):
    """Never numba's own place beside the sources: it is not keyed on the inlined modules."""
    from hdpt import _jit_cache

    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setattr(_jit_cache, "_folder", None)
    monkeypatch.setenv("HDPT_CACHE_DIR", str(blocker))
    monkeypatch.setattr(_jit_cache.tempfile, "gettempdir", lambda: str(tmp_path / "tmp"))
    got = _jit_cache._prepared_folder()
    assert got is not None and got.name == f"numba-{_jit_cache.source_hash()}" and str(got).startswith(str(tmp_path / "tmp"))


@pytest.mark.slow
def test_sigterm_stops_a_parallel_study_promptly_even_behind_a_long_run(tmp_path):
    """The first task in order is the 23-hour cycle: the study must not wait for it to honour SIGTERM."""
    p = subprocess.Popen(
        [sys.executable, "-m", "hdpt", "compare-schedules", str(HD16T), "--cycles", "long_haul_truck,us06",
         "--candidate", "alpha=65,schedule=baseline_engine_speed", "--jobs", "2", "--out", str(tmp_path / "o")],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
    )  # fmt: skip
    time.sleep(6.0)
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130 and b"Traceback" not in err, err.decode()[-2000:]
    assert time.monotonic() - t0 < 10.0  # a worker's run stops at its next kernel segment
    assert not (tmp_path / "o" / "compare.json").exists()


@pytest.mark.parametrize(
    ("body", "where"),
    [
        ("kind: gear_sequence\ngear_sequence:\n  time_s: [0, 10, 20]\n  gear: [1, 2, 9]\n", ":7: gear_sequence.gear.2: gear 9 does not exist"),
        ("kind: fixed\nfixed:\n  gear: 7\n", ":6: fixed.gear: gear 7 does not exist"),
        ("kind: engine_speed\nengine_speed:\n  upshift_rpm: [1500, 1600]\n  downshift_rpm: [1000, 1100]\n", ":6: engine_speed.upshift_rpm: needs 3 values"),
        ("kind: engine_speed\nengine_speed:\n  upshift_rpm: [1500, 1600]\n  downshift_rpm: [1000, 1100]\n", ":7: engine_speed.downshift_rpm: needs 3 values"),
        ("kind: gear_sequence\ngear_sequence:\n  time_s: [0, 10, 20, 30]\n  gear: [1, 9,\n    2, 7]\n", ":8: gear_sequence.gear.3: gear 7 does not exist"),
    ],
)
def test_a_schedule_that_does_not_fit_the_vehicle_names_its_line(tmp_path, body, where):
    """Checks of the schedule against the vehicle's gearbox (made when the run is compiled) point at the line."""
    sched = tmp_path / "s.yaml"
    sched.write_text("schema_version: 1\nname: s\n" + "\n" + body)
    r = invoke("run", HD16T, "--schedule", sched, "--cycle", "nycc", "--no-log", "--out", tmp_path / "o")
    _clean(r)
    assert f"{sched}{where}" in r.stderr and "vehicle hd16t" in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()


def test_a_flow_style_schedule_that_does_not_fit_names_the_keys_line(tmp_path):
    sched = tmp_path / "s.yaml"
    sched.write_text("{schema_version: 1, name: s,\n kind: fixed,\n fixed: {gear: 7}}\n")
    r = invoke("run", HD16T, "--schedule", sched, "--cycle", "nycc", "--no-log", "--out", tmp_path / "o")
    _clean(r)
    assert f"{sched}:3: fixed.gear: gear 7" in r.stderr, r.stderr  # the key's own line, not the file's first
    r = invoke("run", HD16T, "--alpha", "999", "--cycle", "nycc", "--no-log", "--out", tmp_path / "o")
    _clean(r)
    assert "α = 999° (given for this run" in r.stderr and "hd16t.yaml" not in r.stderr, r.stderr


def test_a_closed_standard_error_keeps_the_errors_exit_code(tmp_path):
    """The error message cannot be written (stderr's reader is gone): the exit code still says bad input (2)."""
    r, w = os.pipe()
    os.close(r)
    try:
        p = subprocess.run([sys.executable, "-m", "hdpt", "run", str(tmp_path / "missing.yaml")], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=w, timeout=120)
    finally:
        os.close(w)
    assert p.returncode == 2
