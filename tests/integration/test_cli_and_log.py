"""The command line through click's runner, output files, and an MCAP round trip."""

import json
import os
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from mcap.reader import NonSeekingReader, make_reader

from hdpt.api import load_inputs, run
from hdpt.cli import main
from hdpt.errors import Interrupted, SimulationFault
from hdpt.sim.layout import LOG
from tests.conftest import HD16T, ROOT, Forbidden, inputs_with, make_cycle, make_vehicle, stalling_engine

SHORT = ROOT / "cycles" / "nycc.yaml"  # 598 s


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def test_run_writes_log_and_summary(tmp_path):
    r = invoke("run", HD16T, "--cycle", "nycc", "--out", tmp_path)
    assert r.exit_code == 0, r.output
    mcap = tmp_path / "hd16t-nycc-baseline_engine_speed.mcap"
    summ = tmp_path / "hd16t-nycc-baseline_engine_speed.summary.json"
    assert mcap.exists() and summ.exists()
    assert f"wrote {mcap}" in r.output and "fuel economy" in r.output
    s = json.loads(summ.read_text())
    for key in (
        "fuel_kg",
        "fuel_l",
        "fuel_l_per_100km",
        "mpg_us",
        "distance_km",
        "target_distance_km",
        "duration_s",
        "shift_count",
        "time_in_gear_s",
        "speed_error_rms_mps",
        "speed_error_max_mps",
        "trace_violation_s",
        "alpha_deg",
        "dt_s",
        "hdpt_version",
        "energy_audit",
    ):
        assert key in s
    assert {"residual_j", "residual_frac", "fuel_energy_j"} <= set(s["energy_audit"])
    assert s["fuel_l"] == pytest.approx(s["fuel_kg"] / 0.832)
    assert s["mpg_us"] == pytest.approx((s["distance_km"] / 1.609344) / (s["fuel_l"] / 3.785411784))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary files left


def test_json_option_and_options_reach_the_run(tmp_path):
    r = invoke("run", HD16T, "--cycle", SHORT, "--schedule", "hd16t_speed_throttle", "--alpha", "65", "--dt-ms", "0.5", "--out", tmp_path, "--no-log", "--json")
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert s["alpha_deg"] == 65 and s["dt_s"] == 0.0005 and s["schedule"] == "hd16t_speed_throttle"
    # the overrides are in the name, so a run with other settings cannot overwrite this one
    assert list(tmp_path.iterdir()) == [tmp_path / "hd16t-nycc-hd16t_speed_throttle-a65-dt0.5ms.summary.json"]
    r = invoke("run", HD16T, "--cycle", SHORT, "--schedule", "hd16t_speed_throttle", "--alpha", "20", "--dt-ms", "0.5", "--out", tmp_path, "--no-log")
    assert r.exit_code == 0 and len(list(tmp_path.iterdir())) == 2


# Bad input files (exit 2, the file, key and line named, nothing written): tests/unit/test_spec.py


def test_engine_stall_is_a_fault_with_time_and_state(tmp_path):
    # the API: a SimulationFault that says when, and the state then
    with pytest.raises(SimulationFault) as e:
        run(inputs_with(vehicle=make_vehicle(stalling_engine), cycle=make_cycle([0, 60], [0, 0])), write_log=False)
    assert e.value.kind == "engine_stall"
    assert 0 < e.value.time_s < 60
    assert e.value.state["spd_engine_rpm"] < 300
    assert "t = " in str(e.value) and "spd_engine_rpm=" in str(e.value)
    # the command line: exit 3, the fault on stderr, and only the log up to the fault is kept
    d = yaml.safe_load(HD16T.read_text())
    stalling_engine(d)
    (tmp_path / "vehicles").mkdir()
    p = tmp_path / "vehicles" / "weak.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    r = CliRunner().invoke(
        main, ["run", str(p), "--cycle", str(SHORT), "--schedule", str(ROOT / "schedules/baseline_engine_speed.yaml"), "--out", str(tmp_path / "o")]
    )
    assert r.exit_code == 3
    assert "engine_stall" in r.stderr and "t = " in r.stderr
    assert sorted(x.name for x in (tmp_path / "o").iterdir()) == ["hd16t-nycc-baseline_engine_speed.fault.mcap"]


def test_a_total_that_becomes_nan_is_a_fault_not_a_summary(tmp_path, monkeypatch):
    """Division is IEEE's in the kernel (hdpt._jit.ERROR_MODEL): a NaN that reached only an accumulated total,
    not the state the kernel checks, stops the run at the end of its segment as a numerical fault (exit 3),
    with nothing but the fault's log written."""
    import hdpt._aot as aot
    from hdpt.sim.layout import A

    real = aot.call

    def poisoned(fn, *args):
        status = real(fn, *args)
        if getattr(fn, "__name__", "") == "run_segment" and args[4] > 0:  # the second segment on
            args[3][A.e_aero] = np.nan
        return status

    monkeypatch.setattr(aot, "call", poisoned)
    with pytest.raises(SimulationFault) as e:
        run(load_inputs(HD16T, cycle=str(SHORT)), out_dir=tmp_path)
    assert e.value.kind == "nan" and e.value.time_s == pytest.approx(200.0)
    assert "accumulated" in str(e.value)
    assert [p.name for p in tmp_path.iterdir()] == ["hd16t-nycc-baseline_engine_speed.fault.mcap"]


def test_a_nan_in_a_piston_is_a_fault_named_by_the_state(tmp_path):
    """A spring rate that passes validation but is subnormal (5e-324 N/m, no preload) makes clutch CH's piston
    target infinite and its position NaN when it is first applied (the attacker's file of 0.6). The kernel checks
    the speeds each step; the run checks the whole state after each segment: a fault (exit 3) at the first log
    row that holds the NaN, naming the slot, with the log up to there kept and readable."""

    def tiny_spring(d: dict) -> None:
        d["gearbox"]["clutches"]["CH"] |= {"spring_rate_n_per_m": 5e-324, "spring_preload_n": 0}

    inputs = load_inputs(HD16T, cycle=str(SHORT))
    with pytest.raises(SimulationFault) as e:
        run(inputs_with(vehicle=make_vehicle(tiny_spring), cycle=inputs.cycle), out_dir=tmp_path)
    assert e.value.kind == "nan" and "clutch CH piston_pos" in str(e.value)
    assert 50 < e.value.time_s < 70  # the first log row with the NaN, not the segment's end (100 s)
    (log,) = tmp_path.iterdir()
    assert log.name.endswith(".fault.mcap")
    with log.open("rb") as f:
        reader = make_reader(f)
        assert sum(1 for _ in reader.iter_messages(topics=["/vehicle"])) > 0
        events = [(m.log_time, json.loads(m.data)) for _, _, m in reader.iter_messages(topics=["/events"])]
    # nothing the kernel did after the fault (it ran on to the segment's end) is in the log; FATAL is at the fault
    t_fault_ns = 946_684_800 * 10**9 + round(e.value.time_s * 1e9)
    assert events[-1][1]["level"] == 5 and events[-1][0] == t_fault_ns
    assert all(t <= t_fault_ns for t, _ in events)


def test_interrupt_leaves_no_files(tmp_path):
    def stop(done, total):
        raise KeyboardInterrupt

    with pytest.raises(Interrupted, match="interrupted after 100 of 1874 s simulated"):
        run(inputs_with(), out_dir=tmp_path, progress=stop)
    assert list(tmp_path.iterdir()) == []


def test_mcap_round_trip(tmp_path):
    cyc = make_cycle([0, 20, 40, 60], [0, 10, 10, 0], name="short")
    out = run(inputs_with(cycle=cyc), out_dir=tmp_path, log_rate_hz=50)
    mem = run(inputs_with(cycle=cyc), log_rate_hz=50).result.log
    with out.mcap_path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {"/driver", "/engine", "/converter", "/gearbox", "/vehicle", "/fuel", "/kernel", "/events"}
        schemas = {summary.schemas[c.schema_id].name for c in topics.values()}
        assert "foxglove.Log" in schemas
        for c in topics.values():
            sch = summary.schemas[c.schema_id]
            assert c.message_encoding == "json" and sch.encoding == "jsonschema"
            text = sch.data.decode()
            assert "$ref" not in text and "anyOf" not in text and "null" not in text
        assert all(ch.compression == "zstd" for ch in summary.chunk_indexes)
        assert summary.statistics.message_count == (len(topics) - 1) * len(mem) + summary.statistics.channel_message_counts[topics["/events"].id]
        speeds, gears, events, times = [], [], [], []
        for _schema, channel, msg in reader.iter_messages(topics=["/vehicle", "/gearbox", "/events"]):
            d = json.loads(msg.data)
            if channel.topic == "/vehicle":
                speeds.append(d["spd_vehicle_mps"])
                times.append(msg.log_time)
            elif channel.topic == "/gearbox":
                gears.append(d["gear"])
                assert set(d["clutches"]) == {"CL", "CH", "CR", "C1", "C2"}
            else:
                events.append(d)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: json.loads(a.data) for a in reader.iter_attachments()}
    assert np.allclose(speeds, mem[:, LOG.spd_vehicle_mps], rtol=1e-6, atol=1e-12)
    assert gears == mem[:, LOG.gear].astype(int).tolist()
    # nanosecond log times: simulated time by default (the wall-clock start plus simulated time with --log-time wall)
    assert np.diff(times).min() == 20_000_000 and times[0] == 946_684_800 * 10**9  # simulated time from 2000-01-01 by default (--log-time sim)
    assert any("shift 1→2 started" in e["message"] for e in events) and all(e["level"] in (2, 3, 5) for e in events)
    assert meta["run_config"]["vehicle"] == "hd16t" and meta["run_config"]["alpha_deg"] == "40"
    assert float(meta["run_summary"]["fuel_kg"]) == pytest.approx(out.summary["fuel_kg"])
    assert attachments["vehicle.json"]["name"] == "hd16t" and attachments["cycle.json"]["name"] == "short"
    assert "schedule.json" in attachments


def _mcap_contents(path: Path) -> dict:
    """Everything a reader sees in an MCAP file, read twice: through the summary and indexes (the
    seeking reader) and record by record with every CRC checked (the streaming reader)."""
    with path.open("rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        channels = {
            c.id: (c.topic, c.message_encoding, summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].data) for c in summary.channels.values()
        }
        messages = [(channels[m.channel_id][0], m.log_time, m.publish_time, m.sequence, m.data) for _, _, m in reader.iter_messages(log_time_order=False)]
        indexed = [(channels[m.channel_id][0], m.log_time, m.data) for _, _, m in reader.iter_messages()]  # through the indexes, in time order
        st = summary.statistics
        stats = (
            st.message_count,
            st.message_start_time,
            st.message_end_time,
            st.channel_count,
            st.schema_count,
            {channels[cid][0]: n for cid, n in st.channel_message_counts.items()},
        )
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: (a.media_type, a.log_time, a.data) for a in reader.iter_attachments()}
        n_chunks = len(summary.chunk_indexes)
    with path.open("rb") as fh:
        streamed = [
            (channels[m.channel_id][0], m.log_time, m.publish_time, m.sequence, m.data) for _, _, m in NonSeekingReader(fh, validate_crcs=True).iter_messages()
        ]
    return {
        "channels": sorted(channels.values()),
        "messages": messages,
        "indexed": indexed,
        "streamed": streamed,
        "stats": stats,
        "meta": meta,
        "attachments": attachments,
        "n_chunks": n_chunks,
    }


def test_mcap_fallback_writer_writes_what_the_fast_path_writes(tmp_path, monkeypatch):
    """FastWriter.add_records appends pre-encoded records to the mcap writer's private chunk builder;
    without those internals (another mcap version) it falls back to add_message per message. Both
    must give the same file contents. The wall clock is fixed so the two runs' log times agree."""
    import types

    import hdpt.api
    import hdpt.io.mcap_writer as ml

    monkeypatch.setattr(hdpt.api, "time", types.SimpleNamespace(time_ns=lambda: 1_700_000_000_123_456_789, perf_counter=time.perf_counter))
    # 250 s: three kernel segments (three blocks of rows with events among them), many zstd chunks
    cyc = make_cycle([0, 30, 120, 150, 200, 250], [0, 12, 12, 4, 15, 0], name="short")
    fast = run(inputs_with(cycle=cyc), out_dir=tmp_path / "fast", log_rate_hz=50)
    calls = {"add_message": 0}
    real_add_message = ml.FastWriter.add_message

    def counting_add_message(self, *a, **k):
        calls["add_message"] += 1
        return real_add_message(self, *a, **k)

    monkeypatch.setattr(ml.FastWriter, "_internals", lambda self: (None, None))  # the mcap internals are gone
    monkeypatch.setattr(ml.FastWriter, "add_message", counting_add_message)
    slow = run(inputs_with(cycle=cyc), out_dir=tmp_path / "fallback", log_rate_hz=50)
    a, b = _mcap_contents(fast.mcap_path), _mcap_contents(slow.mcap_path)
    n_rows = 250 * 50  # 50 Hz for 250 s
    assert a["stats"][0] == (len(a["stats"][5]) - 1) * n_rows + a["stats"][5]["/events"] and a["n_chunks"] > 3  # the fast path is the reference
    assert calls["add_message"] == b["stats"][0]  # every message went through add_message: the fallback ran
    assert len(b["messages"]) == len(a["messages"]) == a["stats"][0]
    for key in ("channels", "stats", "meta", "attachments"):
        assert b[key] == a[key], key
    for key in ("messages", "indexed", "streamed"):
        assert len(b[key]) == len(a[key]), key
        diff = next((i for i, (x, y) in enumerate(zip(a[key], b[key])) if x != y), None)
        if diff is not None:
            x, y = b[key][diff], a[key][diff]
            pytest.fail(f"{key}[{diff}]: fallback {x[:-1]} {x[-1][-40:]!r} != fast path {y[:-1]} {y[-1][-40:]!r}")
    assert b["n_chunks"] > 3


@pytest.mark.skipif(shutil.which("node") is None or not os.environ.get("HDPT_MCAP_CHECK"), reason="set HDPT_MCAP_CHECK to the checker folder")
def test_independent_checker_accepts_the_log(tmp_path):
    import subprocess

    out = run(inputs_with(), out_dir=tmp_path)
    res = subprocess.run(["node", str(Path(os.environ["HDPT_MCAP_CHECK"]) / "check.mjs"), str(out.mcap_path), "--json"], capture_output=True, text=True)
    report = json.loads(res.stdout)
    assert res.returncode == 0 and report["ok"] and report["errors"] == [], report["errors"]


def test_interrupt_reports_progress_through_the_cli(tmp_path, monkeypatch):
    import hdpt.sim.run as simrun

    calls = {"n": 0}
    real = simrun.K.run_segment

    def interrupting(*args):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(simrun.K, "run_segment", interrupting)
    r = CliRunner().invoke(main, ["run", str(HD16T), "--out", str(tmp_path)])
    assert r.exit_code == 130
    assert "interrupted after 200 of 1874 s simulated" in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_the_guards_see_a_run(tmp_path, forbid):
    """The "... before simulating" tests below forbid hdpt.api.simulate: it must be what a run calls."""
    import hdpt.api

    started = forbid(hdpt.api, "simulate")  # hdpt.api holds its own reference to simulate
    r = CliRunner().invoke(main, ["run", str(HD16T), "--cycle", "nycc", "--out", str(tmp_path)])
    assert len(started) == 1 and isinstance(r.exception, Forbidden), r.output


def test_output_dir_that_cannot_be_created_fails_before_simulating(tmp_path, forbid):
    import hdpt.api

    started = forbid(hdpt.api, "simulate")
    (tmp_path / "file").write_text("x")
    r = CliRunner().invoke(main, ["run", str(HD16T), "--out", str(tmp_path / "file" / "sub")])
    assert r.exit_code == 2 and "cannot create output directory" in r.stderr
    assert not started


def test_unwritable_output_dir_fails_before_simulating(tmp_path, monkeypatch, forbid):
    import hdpt.api
    import hdpt.io.atomic as atomic

    def deny(*a, **k):
        raise PermissionError(13, "Permission denied")

    started = forbid(hdpt.api, "simulate")
    monkeypatch.setattr(atomic.tempfile, "mkstemp", deny)
    r = CliRunner().invoke(main, ["run", str(HD16T), "--out", str(tmp_path / "ro")])
    assert r.exit_code == 2 and "is not writable: Permission denied" in r.stderr
    assert not started


def test_too_little_space_is_detected_before_simulating(tmp_path, monkeypatch, forbid):
    import collections

    import hdpt.api
    import hdpt.io.atomic as atomic

    started = forbid(hdpt.api, "simulate")
    usage = collections.namedtuple("usage", "total used free")
    monkeypatch.setattr(atomic.shutil, "disk_usage", lambda p: usage(10**9, 10**9 - 5_000_000, 5_000_000))
    r = CliRunner().invoke(main, ["run", str(HD16T), "--out", str(tmp_path)])
    assert r.exit_code == 2 and re.search(r"5 MB free; this run needs about \d+ MB", r.stderr)
    assert list(tmp_path.iterdir()) == []
    assert not started


def test_disk_full_while_writing_leaves_no_files(tmp_path, monkeypatch):
    import hdpt.io.mcap_writer as ml

    def full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(ml.FastWriter, "add_records", full)
    r = CliRunner().invoke(main, ["run", str(HD16T), "--cycle", str(SHORT), "--out", str(tmp_path)])
    assert r.exit_code == 2 and "No space left on device" in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_fuel_map_excursion_is_reported_and_strict_makes_it_an_error(tmp_path):
    r = invoke("run", HD16T, "--out", tmp_path / "a", "--json")
    s = json.loads(r.stdout)
    assert s["fuel_map_outside_s"] > 0  # the idle governor dips below the map's 600 rpm row at launches
    assert s["fuel_map_worst_point"]["speed_rpm"] < 590
    with (tmp_path / "a" / "hd16t-ftp75-baseline_engine_speed.mcap").open("rb") as fh:
        msgs = [json.loads(m.data)["message"] for _, _, m in make_reader(fh).iter_messages(topics=["/events"])]
    assert any("outside the fuel map" in m for m in msgs)
    r = CliRunner().invoke(main, ["run", str(HD16T), "--strict", "--out", str(tmp_path / "b")])
    assert r.exit_code == 3 and "fuel_map_outside" in r.stderr and "spd_engine_rpm=" in r.stderr
    assert [p.name for p in (tmp_path / "b").iterdir()] == ["hd16t-ftp75-baseline_engine_speed.fault.mcap"]


def test_the_log_sink_on_its_own_thread_sees_what_the_inline_sink_sees_and_raises_its_errors():
    """simulate(sink_thread=True) calls the sink with the same rows and events, in order; a sink
    failure reaches the caller, and no sink call runs after simulate has returned or raised."""
    from hdpt.api import load_inputs
    from hdpt.compile import compile_run
    from hdpt.sim.run import simulate

    inp = load_inputs(HD16T, cycle=SHORT)
    c = compile_run(inp.vehicle, inp.cycle, inp.schedule, dt_s=1e-3, log_rate_hz=50.0)
    seen: dict[bool, list] = {True: [], False: []}
    for threaded in (False, True):
        simulate(c, sink=lambda rows, ev, th=threaded: seen[th].append((rows.copy(), ev.copy())), sink_thread=threaded)
    assert len(seen[True]) == len(seen[False]) > 1
    for (r1, e1), (r0, e0) in zip(seen[True], seen[False]):
        assert np.array_equal(r1, r0) and np.array_equal(e1, e0)

    calls = []

    def failing(rows, ev):
        calls.append(time.monotonic())
        if len(calls) == 2:
            raise OSError(28, "No space left on device")

    with pytest.raises(OSError, match="No space"):
        simulate(c, sink=failing, sink_thread=True)
    n = len(calls)
    time.sleep(0.2)
    assert n == len(calls) == 2  # the failure stopped the run at the next segment; nothing ran on


def test_a_run_imports_no_scipy_linalg(tmp_path):
    """numba's BLAS probe (scipy.linalg, half a second) is kept off the run path (hdpt._jit_cache);
    numba's own version check imports scipy's top package (0.03 s), which is left alone."""
    import subprocess
    import sys

    code = (
        "import sys; from hdpt import api; "
        f"api.run(api.load_inputs({str(HD16T)!r}, cycle={str(SHORT)!r}), out_dir={str(tmp_path)!r}); "
        "print(sorted(m for m in sys.modules if m.startswith('scipy.linalg')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"  # nor the probe's "missing" mark left behind


def test_a_run_without_a_log_imports_neither_mcap_nor_the_job_models(tmp_path):
    """``--no-log`` never opens an MCAP file, so the mcap library (hdpt.io.mcap_writer imports it when a log is
    first opened) and hdpt's log writer (hdpt.io.mcap_log, with its encoder's thread pool) stay unimported, as do
    the batch job file's models (hdpt.config.kinds); a run with its log imports both."""
    import subprocess
    import sys

    def imported(write_log: bool) -> list[str]:
        code = (
            "import sys; from hdpt import api; "
            f"api.run(api.load_inputs({str(HD16T)!r}, cycle={str(SHORT)!r}), out_dir={str(tmp_path)!r}, write_log={write_log}); "
            "import json; print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] == 'mcap' or m in ('hdpt.config.jobs', 'hdpt.io.mcap_log'))))"
        )
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
        return json.loads(out.stdout.strip().splitlines()[-1])

    assert imported(False) == []
    assert {"mcap.writer", "hdpt.io.mcap_log"} <= set(imported(True))


def test_the_console_command_ends_a_run_at_once_with_its_output_whole(tmp_path):
    """``hdpt run`` through the console entry (``hdpt.cli.entry``) ends without Python's teardown (an
    exit handler does not run) once its output is flushed: a piped stdout still holds the whole table
    and the summary is complete (mutations: not asking for the quick end, or not flushing, fail it).
    Other commands end the ordinary way."""
    import shlex
    import subprocess
    import sys

    def command(*args: str) -> subprocess.CompletedProcess:
        code = (
            "import atexit, sys; atexit.register(lambda: print('teardown ran', file=sys.stderr)); "
            f"sys.argv = ['hdpt', *{list(args)!r}]; from hdpt.cli import entry; entry()"
        )
        return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)

    r = command("run", str(HD16T), "--cycle", str(SHORT), "--no-log", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "teardown ran" not in r.stderr
    assert "fuel" in r.stdout and r.stdout.rstrip().endswith(".summary.json")
    assert json.loads(next(tmp_path.glob("*.summary.json")).read_text())["shift_count"] > 0
    bad = command("run", str(tmp_path / "missing.yaml"), "--out", str(tmp_path))
    assert bad.returncode == 2 and "teardown ran" in bad.stderr  # an error exits the ordinary way
    assert "teardown ran" in command("validate", str(HD16T)).stderr
    # standard output closed from the start (sys.stdout is None): still exit 0, the summary written
    argv = ["hdpt", "run", str(HD16T), "--cycle", str(SHORT), "--no-log", "--out", str(tmp_path / "closed")]
    code = f"import sys; sys.argv = {argv!r}; from hdpt.cli import entry; entry()"
    closed = subprocess.run(f"{sys.executable} -c {shlex.quote(code)} >&-", shell=True, capture_output=True, text=True, cwd=ROOT)
    assert closed.returncode == 0 and "Traceback" not in closed.stderr, closed.stderr
    assert list((tmp_path / "closed").glob("*.summary.json"))
    argv[-1] = str(tmp_path / "closed-stderr")  # standard error closed: the progress bar and warnings have nowhere to go
    code = f"import sys; sys.argv = {argv!r}; from hdpt.cli import entry; entry()"
    no_err = subprocess.run(f"{sys.executable} -c {shlex.quote(code)} 2>&-", shell=True, capture_output=True, text=True, cwd=ROOT)
    assert no_err.returncode == 0 and "fuel" in no_err.stdout
    assert list((tmp_path / "closed-stderr").glob("*.summary.json"))
    # under a profiler the ordinary exit runs, so the profile is written
    prof = tmp_path / "run.prof"
    profiled = subprocess.run(
        [
            sys.executable,
            "-m",
            "cProfile",
            "-o",
            str(prof),
            "-m",
            "hdpt",
            "run",
            str(HD16T),
            "--cycle",
            str(SHORT),
            "--no-log",
            "--out",
            str(tmp_path / "prof"),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert profiled.returncode == 0 and prof.stat().st_size > 0, profiled.stderr


def _last_write_fails(monkeypatch):
    """The log file's last write (the flush when it is closed) fails, as under a file-size limit."""
    import hdpt.io.run_files as rf

    real_open = rf.RunFiles.open_log

    class Cut:
        def __init__(self, f):
            self.f = f

        def __getattr__(self, name):
            return getattr(self.f, name)

        def close(self):
            self.f.close()
            raise OSError(27, "File too large")

    def open_log(self, **kw):
        log = real_open(self, **kw)
        if self._stream is not None:
            self._stream = Cut(self._stream)  # the writer writes to the file itself; closing it fails
        return log

    monkeypatch.setattr(rf.RunFiles, "open_log", open_log)


def test_a_log_whose_last_write_fails_is_not_committed(tmp_path, monkeypatch):
    """A failed flush at close (a full disk, ulimit -f) is exit 2 with nothing under a final name, never a
    cut-short MCAP that looks written; on a fault the fault is still reported (exit 3) and says its log was lost."""
    _last_write_fails(monkeypatch)
    r = CliRunner().invoke(main, ["run", str(HD16T), "--cycle", str(SHORT), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "File too large" in r.stderr, r.output
    assert not (tmp_path / "o").exists() or list((tmp_path / "o").iterdir()) == []
    d = yaml.safe_load(HD16T.read_text())
    stalling_engine(d)
    (tmp_path / "vehicles").mkdir()
    p = tmp_path / "vehicles" / "weak.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    sched = str(ROOT / "schedules/baseline_engine_speed.yaml")
    r = CliRunner().invoke(main, ["run", str(p), "--cycle", str(SHORT), "--schedule", sched, "--out", str(tmp_path / "f")])
    assert r.exit_code == 3 and "engine_stall" in r.stderr and "the log up to the fault could not be kept" in r.stderr, r.output
    assert not (tmp_path / "f").exists() or list((tmp_path / "f").iterdir()) == []
