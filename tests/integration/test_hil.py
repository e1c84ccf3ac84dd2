"""Controller in the loop: `hdpt hil` against `hdpt ecu` (two processes on udp_multicast) and hostile frames on a bus.

Each test has its own UDP port (udp_multicast) or virtual channel, so tests running side by side never hear
each other.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest
from mcap.reader import make_reader

from hdpt import hil as H
from hdpt.api import load_inputs
from hdpt.can import j1939 as J
from hdpt.io.events import FATAL

ROOT = Path(__file__).resolve().parents[2]
VEH = "vehicles/hd16t.yaml"
GOLDEN_FTP75 = json.loads((ROOT / "tests/regression/golden/hd16t-ftp75-baseline_engine_speed.json").read_text())


@pytest.fixture(autouse=True)
def _quick_thread_switches():
    """The tests with plant and controller as two threads of one process: hand the GIL over within 0.2 ms, not
    Python's default 5 ms (a lockstep tick is a GIL hand-over each way)."""
    old = sys.getswitchinterval()
    sys.setswitchinterval(2e-4)
    yield
    sys.setswitchinterval(old)


def _port() -> int:
    return random.randint(30000, 60000)


def _hdpt(*args: str) -> list[str]:
    return [sys.executable, "-m", "hdpt", *args]


def _ecu(port: int, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        _hdpt("ecu", VEH, "--bus-port", str(port), "--idle-exit-s", "3", *extra), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _topics(path: Path) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    with path.open("rb") as f:
        for _, ch, msg in make_reader(f).iter_messages():
            out.setdefault(ch.topic, []).append(json.loads(msg.data))
    return out


@pytest.mark.slow
@pytest.mark.start_first
def test_lockstep_ftp75_with_hdpt_ecu_matches_hdpt_run(tmp_path):
    """The whole FTP-75, plant and controller as two processes exchanging J1939 frames each 10 ms tick."""
    port = _port()
    ecu = _ecu(port)
    try:
        res = subprocess.run(
            _hdpt("hil", VEH, "--cycle", "ftp75", "--lockstep", "--bus-port", str(port), "--out", str(tmp_path), "--json", "--log-rate-hz", "10"),
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=1800,  # a hang guard: on a slow machine beside the rest of the suite the run came close to 900 s
        )
    finally:
        ecu_out, ecu_err = ecu.communicate(timeout=60)
    assert res.returncode == 0, res.stderr[-2000:]
    s = json.loads(res.stdout)
    assert abs(s["fuel_kg"] / GOLDEN_FTP75["fuel_kg"] - 1) < 0.005
    assert abs(s["shift_count"] - GOLDEN_FTP75["shift_count"]) <= 0.05 * GOLDEN_FTP75["shift_count"]
    h = s["hil"]
    assert h["mode"] == "lockstep" and h["watchdog_trips"] == 0 and h["ticks"] == 187_400
    assert h["frames_ignored"] == {}  # nothing malformed between hdpt's own two sides
    assert h["frames_accepted"]["TSC1"] >= h["ticks"] and h["frames_accepted"]["TC1"] >= h["ticks"] // 5
    assert ecu.returncode == 0, ecu_err[-2000:]
    assert "ignored: none" in ecu_out


def test_killing_the_controller_trips_the_watchdog(tmp_path):
    """Lockstep: the controller dies after a few seconds; the plant's tick waits for its answer up to the
    timeout, goes to its safe state, stops with exit 3 and leaves a complete log that ends with the FATAL event."""
    port = _port()
    ecu = _ecu(port)
    plant = subprocess.Popen(
        _hdpt("hil", VEH, "--cycle", "ftp75", "--lockstep", "--lockstep-timeout-s", "1", "--bus-port", str(port), "--out", str(tmp_path)),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert plant.stderr is not None
        t_end = time.monotonic() + 120
        for line in plant.stderr:  # wait for the plant to run with its controller
            if "controller connected" in line or time.monotonic() > t_end:
                break
        time.sleep(3.0)
        ecu.send_signal(signal.SIGKILL)
        _, err = plant.communicate(timeout=60)
    finally:
        for p in (ecu, plant):
            if p.poll() is None:
                p.kill()
            p.communicate()  # and close the pipes
    assert plant.returncode == 3, err[-2000:]
    assert "watchdog" in err and "safe state" in err
    fault_log = tmp_path / "hd16t-ftp75-hil-lockstep.fault.mcap"
    assert fault_log.exists() and not (tmp_path / "hd16t-ftp75-hil-lockstep.mcap").exists()
    topics = _topics(fault_log)  # a complete file: it reads to the end through its index
    fatal = [e for e in topics["/events"] if e["level"] == FATAL]
    assert len(fatal) == 1 and "watchdog" in fatal[0]["message"]
    t_trip = fatal[0]["timestamp"]["sec"] + fatal[0]["timestamp"]["nsec"] * 1e-9
    rx = [m["t_s"] for m in topics["/can/rx"] if m["name"] == "TSC1"]
    assert 2.0 < rx[-1] < 1800.0  # the controller lived for a few seconds, and died before the end
    engine_t = [m["t_s"] for m in topics["/engine"]]
    # lockstep: the plant stepped no tick without its answer (the last row is at most one log interval behind)
    assert 0.0 <= rx[-1] - engine_t[-1] < 0.03
    assert t_trip > 1e9  # a log time (ns since the epoch), as the other events'


def _hostile(chan: str, stop: threading.Event) -> None:
    """A node sending malformed, foreign, not-available and forged frames every millisecond."""
    bus = can.Bus(interface="virtual", channel=chan)
    sa = J.CONTROLLER_SA
    tsc1 = J.make_can_id(3, 0, sa, J.ENGINE_SA)
    tc1 = J.make_can_id(3, 0x0100, sa, J.TRANSMISSION_SA)
    body = bytes([2, 0xFF, 0xFF, 200, 0xFF, 0xFF, 0xFF])
    forged = body + bytes([(((J.tsc1_checksum(tsc1, body, 0) + 1) % 8) << 4) | 0])
    junk = [
        can.Message(arbitration_id=tsc1, data=bytes(5)),  # wrong DLC
        can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(8)),  # 11-bit id
        can.Message(arbitration_id=J.make_can_id(6, 0xFEF2, 0x11), data=bytes(8)),  # a PGN not ours
        can.Message(arbitration_id=J.make_can_id(3, 0, sa, 0x21), data=bytes(8)),  # TSC1 to another engine
        can.Message(arbitration_id=tsc1, data=forged),  # a TSC1 whose checksum is wrong
        can.Message(arbitration_id=J.make_can_id(3, 0, 0x44, J.ENGINE_SA), data=bytes(8)),  # TSC1 from a stranger
        can.Message(arbitration_id=tc1, data=bytes([0xFF] * 8)),  # TC1 with the gear not available
        can.Message(arbitration_id=tsc1, is_remote_frame=True, dlc=8),
        can.Message(is_error_frame=True),
    ]
    i = 0
    while not stop.is_set():
        bus.send(junk[i % len(junk)])
        i += 1
        time.sleep(0.001)
    bus.shutdown()


def _virtual_run(tmp_path: Path, hostile: bool) -> dict:
    inputs = load_inputs(VEH, cycle="ftp75")
    chan = f"hil-{os.getpid()}-{random.random()}"
    ecu = threading.Thread(target=H.run_ecu, args=(inputs, H.EcuOptions(interface="virtual", channel=chan, idle_exit_s=1.0)), daemon=True)
    ecu.start()
    stop = threading.Event()
    if hostile:
        threading.Thread(target=_hostile, args=(chan, stop), daemon=True).start()
    try:
        out = H.run_hil(
            inputs, H.HilOptions(interface="virtual", channel=chan, lockstep=True, realtime=None, duration_s=20.0), out_dir=tmp_path, log_rate_hz=10
        )
    finally:
        stop.set()
    ecu.join(timeout=30)
    return out.summary


def test_hostile_frames_are_counted_and_ignored(tmp_path):
    """hdpt's controller on a virtual bus with a node sending junk every millisecond: each kind is counted and
    ignored, and the lockstep run is the one it is without the junk, to the last bit of fuel."""
    s = _virtual_run(tmp_path / "hostile", hostile=True)
    h = s["hil"]
    assert h["watchdog_trips"] == 0 and h["ticks"] == 2000
    ignored = h["frames_ignored"]
    # the junk comes every millisecond while the run lasts: each kind about once per round of the junk list, so
    # about 95 of each in the 1.0 s a 2,000-tick lockstep run took here in 0.6 (more on a slower machine)
    for reason in ("wrong_dlc", "unknown_id", "wrong_destination", "bad_checksum", "wrong_source", "remote_frame", "error_frame"):
        assert ignored.get(reason, 0) > 20, (reason, ignored)
    assert h["signals_ignored"].get("not_available", 0) > h["ticks"]  # TC1's gear, and TSC1's speed (one per tick)
    clean = _virtual_run(tmp_path / "clean", hostile=False)
    assert clean["hil"]["frames_ignored"] == {}
    assert s["fuel_kg"] == clean["fuel_kg"] and s["shift_count"] == clean["shift_count"]


def test_a_short_real_time_run_holds_its_lateness_bound(tmp_path):
    """10 s at --realtime 1 with hdpt ecu in its own process: the ticks start on time."""
    port = _port()
    ecu = _ecu(port)
    try:
        res = subprocess.run(
            _hdpt(
                "hil",
                VEH,
                "--cycle",
                "ftp75",
                "--realtime",
                "1",
                "--duration-s",
                "10",
                "--watchdog-ticks",
                "100",
                "--bus-port",
                str(port),
                "--out",
                str(tmp_path),
                "--json",
            ),
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        ecu.communicate(timeout=60)
    assert res.returncode == 0, res.stderr[-2000:]
    h = json.loads(res.stdout)["hil"]
    assert h["ticks"] == 1000 and h["watchdog_trips"] == 0
    # the README's figures (p99 0.016 ms) are measured on a quiet machine by bench/bench_hil.py; in the suite another
    # worker's tests run beside the spinning plant and the controller on the two cores, so the bound here only
    # catches a pacing loop that has broken (measured here under the suite's load: p50 up to 2.2 ms)
    assert h["lateness_p50_ms"] < 5.0 and h["lateness_p99_ms"] < 50.0
    assert h["overruns"] <= 50 and h["clock_slips"] <= 20


def test_hil_live_view_serves_the_running_plant(tmp_path):
    """`hdpt hil --live`: a Foxglove WebSocket client subscribed to the plant's channels receives them as it runs."""
    import asyncio

    from websockets.asyncio.client import connect

    from hdpt.io.live import LiveView

    inputs = load_inputs(VEH, cycle="ftp75")
    view = LiveView(tuple(inputs.vehicle.gearbox.clutches), port=0, extra_channels=H.can_topics())
    subscribed = threading.Event()
    got: dict[str, list[dict]] = {}
    wanted = ("/engine", "/realtime", "/can/tx/EEC1", "/can/rx/TSC1")

    async def client() -> None:
        async with connect(f"ws://127.0.0.1:{view.port}", subprotocols=["foxglove.sdk.v1"], proxy=None) as ws:
            ids: dict[int, str] = {}
            t_end = time.monotonic() + 60
            while len(ids) < len(wanted) and time.monotonic() < t_end:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
                if msg.get("op") == "advertise":
                    ids.update({c["id"]: c["topic"] for c in msg["channels"] if c["topic"] in wanted})
            subs = [{"id": i, "channelId": cid} for i, cid in enumerate(ids)]
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            by_sub = {s["id"]: ids[s["channelId"]] for s in subs}
            await asyncio.sleep(0.3)
            subscribed.set()
            while time.monotonic() < t_end and not all(len(got.get(t, [])) >= 20 for t in wanted):
                frame = await asyncio.wait_for(ws.recv(), 10)
                if isinstance(frame, bytes) and frame[0] == 0x01:
                    sub = int.from_bytes(frame[1:5], "little")
                    got.setdefault(by_sub[sub], []).append(json.loads(frame[13:]))

    th = threading.Thread(target=lambda: asyncio.run(client()), daemon=True)
    th.start()
    assert subscribed.wait(30)
    chan = f"live-{os.getpid()}-{random.random()}"
    ecu = threading.Thread(target=H.run_ecu, args=(inputs, H.EcuOptions(interface="virtual", channel=chan, idle_exit_s=1.0)), daemon=True)
    ecu.start()
    try:
        # one process: the plant must not spin (it would hold the GIL the controller's thread needs)
        opts = H.HilOptions(interface="virtual", channel=chan, realtime=4.0, duration_s=3.0, live=view, spin=False, watchdog_ticks=100)
        H.run_hil(inputs, opts, out_dir=tmp_path)
    finally:
        th.join(timeout=30)
        view.close()
        ecu.join(timeout=30)
    for topic in wanted:
        assert len(got.get(topic, [])) >= 20, (topic, {k: len(v) for k, v in got.items()})
    assert got["/engine"][-1]["t_s"] > got["/engine"][0]["t_s"] and "spd_engine_radps" in got["/engine"][0]
    assert "EngSpeed" in got["/can/tx/EEC1"][0] and "EngRqedTorque_TorqueLimit" in got["/can/rx/TSC1"][0]


def _flaky_ecu(chan: str, inputs, silent_ticks: tuple[int, int]) -> None:
    """hdpt's reference controller on a virtual bus that says nothing for a stretch of ticks, then goes on."""
    from hdpt.plant import compile_for

    compiled, _ = compile_for(inputs, None, log_rate_hz=0.0)
    ecu = H.ReferenceEcu(compiled, J.J1939(H.reference_torque_nm(inputs)), 0.01)
    bus = can.Bus(interface="virtual", channel=chan)
    t_last = time.monotonic()
    while time.monotonic() - t_last < 2.0:
        msg = bus.recv(0.1)
        if msg is None:
            continue
        t_last = time.monotonic()
        frames = ecu.on_frame(msg, ecu.ticks * 0.01)
        if not silent_ticks[0] <= ecu.ticks < silent_ticks[1]:
            for f in frames:
                bus.send(f)
    bus.shutdown()


def test_on_watchdog_continue_holds_the_safe_state_until_the_controller_is_back(tmp_path):
    inputs = load_inputs(VEH, cycle="ftp75")
    chan = f"flaky-{os.getpid()}-{random.random()}"
    th = threading.Thread(target=_flaky_ecu, args=(chan, inputs, (500, 515)), daemon=True)  # 0.15 s silent from t ≈ 5 s
    th.start()
    opts = H.HilOptions(interface="virtual", channel=chan, lockstep=True, realtime=None, duration_s=12.0, on_watchdog="continue", lockstep_timeout_s=0.1)
    out = H.run_hil(inputs, opts, out_dir=tmp_path, log_rate_hz=50)
    th.join(timeout=30)
    h = out.summary["hil"]
    assert h["watchdog_trips"] == 1 and h["ticks"] == 1200
    assert h["frames_ignored"] == {}  # the counter skipped over the silence, but after a timeout a new sequence begins
    assert out.mcap_path is not None
    topics = _topics(out.mcap_path)
    texts = [(e["level"], e["message"]) for e in topics["/events"] if e["name"] == "hil"]
    assert [lvl for lvl, _ in texts] == [3, 2] and "safe state" in texts[0][1] and "back" in texts[1][1]
    safe = [r for r in topics["/realtime"] if r["safe_state"] == 1]
    assert 1 <= len(safe) <= 20 and 4.9 < safe[0]["t_s"] < 5.3
    engine = [r for r in topics["/engine"] if safe[0]["t_s"] <= r["t_s"] <= safe[-1]["t_s"]]
    before = [r for r in topics["/engine"] if r["t_s"] < safe[0]["t_s"]][-1]
    # standing at idle (FTP-75's first 20 s): the safe request is the idle governor's, from where the controller left
    # it (bumpless), never above the governor's limit, and the engine stays at idle
    gov_max = H.compile_for(inputs, None)[0].params.ctl.gov_max_nm
    idle = H.compile_for(inputs, None)[0].params.eng.spd_idle_radps
    assert engine and all(r["trq_command_nm"] <= gov_max + 1e-6 for r in engine)
    assert all(abs(r["spd_engine_radps"] / idle - 1) < 0.03 for r in engine)
    assert engine[0]["trq_command_nm"] > 0.8 * before["trq_command_nm"]


def test_hdpt_ecu_runs_a_speed_throttle_schedule_as_the_kernel_does(tmp_path):
    """The reference controller on the bus with the derived-style speed–throttle lines (the other schedule kind the
    lockstep FTP-75 test does not use): 60 s of FTP-75 (six shifts) against the same schedule fused in the kernel."""
    from dataclasses import replace

    from hdpt.sim.layout import A
    from hdpt.sim.run import simulate

    inputs = load_inputs(VEH, cycle="ftp75", schedule="hd16t_speed_throttle")
    chan = f"st-{os.getpid()}-{random.random()}"
    ecu = threading.Thread(target=H.run_ecu, args=(inputs, H.EcuOptions(interface="virtual", channel=chan, idle_exit_s=1.0)), daemon=True)
    ecu.start()
    out = H.run_hil(inputs, H.HilOptions(interface="virtual", channel=chan, lockstep=True, realtime=None, duration_s=60.0), out_dir=tmp_path, log_rate_hz=10)
    ecu.join(timeout=30)
    c, _ = H.compile_for(inputs, None, log_rate_hz=0.0)
    fused = simulate(replace(c, n_steps=60_000)).acc  # hdpt run's kernel on the same 60 s
    s = out.summary
    assert s["schedule"] == "hd16t_speed_throttle" and fused[A.shifts] >= 6
    assert abs(s["shift_count"] - fused[A.shifts]) <= 1
    assert abs(s["fuel_kg"] / fused[A.fuel_kg] - 1) < 0.005


@pytest.mark.skipif(not os.environ.get("HDPT_MCAP_CHECK"), reason="set HDPT_MCAP_CHECK to the checker folder")
def test_the_hil_log_passes_the_independent_checker(tmp_path):
    """The plant's channels, the CAN traffic each way (raw and decoded) and /realtime, as Foxglove's reader sees them."""
    s = _virtual_run(tmp_path, hostile=True)
    assert s["hil"]["ticks"] == 2000
    log = next(tmp_path.glob("*.mcap"))
    res = subprocess.run(["node", str(Path(os.environ["HDPT_MCAP_CHECK"]) / "check.mjs"), str(log), "--json"], capture_output=True, text=True)
    r = json.loads(res.stdout)
    assert r["ok"] and not r["errors"] and not r["warnings"], (r["errors"][:3], r["warnings"][:3])
    topics = {c["topic"] for c in r["channels"]} if "channels" in r else None
    if topics is not None:
        assert {"/can/tx", "/can/rx", "/can/tx/EEC1", "/can/rx/TSC1", "/realtime", "/engine"} <= topics


def test_one_out_of_sequence_tsc1_does_not_stop_a_lockstep_run(tmp_path):
    """A TSC1 from the controller's address with a good checksum but a counter out of sequence (a duplicate, or a
    forgery): it and the controller's next frame are refused for their counters, the lockstep wait still ends,
    and the run goes on to its end."""
    inputs = load_inputs(VEH, cycle="ftp75")
    chan = f"ctr-{os.getpid()}-{random.random()}"
    ecu = threading.Thread(target=H.run_ecu, args=(inputs, H.EcuOptions(interface="virtual", channel=chan, idle_exit_s=1.0)), daemon=True)
    ecu.start()

    def forge() -> None:
        bus = can.Bus(interface="virtual", channel=chan)
        tsc1 = J.make_can_id(3, 0, J.CONTROLLER_SA, J.ENGINE_SA)
        n = 0
        while n < 1:  # wait for the run to be under way, then one frame
            m = bus.recv(5.0)
            if m is not None and J.parse_can_id(m.arbitration_id).pgn == 0xF002:
                n += 1
        time.sleep(0.5)
        body = bytes([0xFD, 0xFF, 0xFF, 125 + 20, 0xFF, 0xFF, 0xFF])
        counter = 3
        bus.send(can.Message(arbitration_id=tsc1, data=body + bytes([(J.tsc1_checksum(tsc1, body, counter) << 4) | counter])))
        bus.shutdown()

    threading.Thread(target=forge, daemon=True).start()
    out = H.run_hil(
        inputs,
        H.HilOptions(interface="virtual", channel=chan, lockstep=True, realtime=None, duration_s=10.0, lockstep_timeout_s=1.0),
        out_dir=tmp_path,
        log_rate_hz=10,
    )
    ecu.join(timeout=30)
    h = out.summary["hil"]
    assert h["ticks"] == 1000 and h["watchdog_trips"] == 0
    assert 1 <= h["frames_ignored"].get("bad_counter", 0) <= 2
