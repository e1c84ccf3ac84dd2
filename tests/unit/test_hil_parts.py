"""The pieces of `hdpt hil` on their own: the merged log writer, the plant's J1939 view, echo filtering."""

from __future__ import annotations

import io
import json
import threading

import can
import numpy as np
import pytest
from mcap.reader import make_reader

from hdpt import hil as H
from hdpt.can import j1939 as J
from hdpt.io.events import INFO
from hdpt.io.mcap_log import RunLog
from hdpt.plant import Plant
from hdpt.sim.layout import LOG, M, log_width


def test_rows_events_and_can_messages_are_written_in_time_order():
    buf = io.BytesIO()
    log = RunLog(buf, start_ns=10**18, clutches=("A",), config={}, run_metadata={})
    raw = log.add_channel("/can/tx", H.RAW_SCHEMA)
    rows = np.zeros((5, log_width(1)))
    rows[:, LOG.time_s] = [0.0, 0.02, 0.04, 0.06, 0.08]
    msgs = [(t, raw, json.dumps({"t_s": t}).encode()) for t in (0.01, 0.02, 0.03, 0.05, 0.07, 0.09)]
    log.write_rows(rows, [(0.045, INFO, "shift", "gearbox")], msgs)
    log.write_rows(rows[:0], (), [(0.10, raw, b'{"t_s":0.1}'), (0.095, raw, b'{"t_s":0.095}')])  # a late message: kept monotonic
    log.finish()
    buf.seek(0)
    seen: dict[str, list[int]] = {}
    order = []
    for _, ch, m in make_reader(buf).iter_messages(log_time_order=False):
        seen.setdefault(ch.topic, []).append(m.log_time)
        order.append(m.log_time)
    assert order == sorted(order)  # the whole file in time order: no chunk overlaps another
    assert len(seen["/can/tx"]) == 8 and len(seen["/engine"]) == 5 and len(seen["/events"]) == 1
    for topic, times in seen.items():
        assert times == sorted(times), topic
    assert seen["/events"][0] == 10**18 + 45_000_000


def test_the_plant_broadcasts_its_measurement_in_j1939():
    plant = Plant.from_files("vehicles/hd16t.yaml", cycle="ftp75")
    m = plant.measure_array()
    sig = H.plant_signals(plant, m, 123.0, True, 0x5A)
    assert sig.spd_engine_radps == m[M.spd_engine] and sig.gear_current == 1 and sig.gear_selected == 1
    assert sig.trq_driver_demand_nm == 123.0 and sig.controlling_sa == 0x5A and sig.torque_mode == 1
    assert H.plant_signals(plant, m, 0.0, False, 0x5A).controlling_sa == J.ENGINE_SA  # safe state: the engine's own
    codec, rx = J.J1939(1574.0), J.J1939(1574.0)
    for f in codec.plant_frames(sig, 0.0):
        assert rx.decode(f, 0.0) is not None
    got = rx.plant(0.0)
    assert got.spd_engine_radps == pytest.approx(sig.spd_engine_radps, abs=0.0131)  # 0.125 rpm
    assert got.pedal_frac == pytest.approx(sig.pedal_frac, abs=0.002) and got.gear_current == 1


def test_own_frames_are_told_from_the_other_sides():
    codec = J.J1939(1574.0)
    sig = J.PlantSignals(*([None] * 19))
    eec1 = codec.frame("EEC1", sig, 0.0)
    tsc1 = codec.frame("TSC1", J.Requests(100.0, 2), 0.0)
    assert H._own(eec1, J.PLANT_MESSAGES, {0x00, 0x03})
    assert not H._own(tsc1, J.PLANT_MESSAGES, {0x00, 0x03})
    assert H._own(tsc1, J.CONTROLLER_MESSAGES, {0x5A}) and not H._own(tsc1, J.CONTROLLER_MESSAGES, {0x27})
    assert not H._own(can.Message(arbitration_id=0x100, is_extended_id=False), J.PLANT_MESSAGES, {0x00})


def test_logged_signals_leave_out_the_not_available_ones():
    codec = J.J1939(1574.0)
    tsc1 = codec.frame("TSC1", J.Requests(100.0, 2), 0.0)
    values = H._decode_values("TSC1", tsc1)
    assert values is not None
    assert values["EngRqedTorque_TorqueLimit"] + values["EngRqedTorqueFrac"] == pytest.approx(100 * 100 / 1574.0, abs=0.0625)  # 0.125 % steps
    assert "EngRqedSpeed_SpeedLimit" not in values  # sent as not available in torque control
    assert values["EngOverrideCtrlMode"] == 2
    assert H._decode_values("", tsc1) is None


class _Live:
    def __init__(self) -> None:
        self.got: list[tuple[str, dict]] = []

    def publish(self, topic: str, message: dict, t_ns: int) -> None:
        self.got.append((topic, message))


class _Channels:
    def add_channel(self, topic: str, schema: dict) -> int:
        return len(topic)


@pytest.mark.parametrize("extended", [True, False])
def test_the_log_text_of_a_frame_is_the_json_the_live_view_gets(extended):
    """CanLog formats frames as JSON text directly (no live view) and builds dicts for the live view: the same messages."""
    codec = J.J1939(1574.0)
    msgs = [codec.frame("TSC1", J.Requests(100.0, 2), 0.0), codec.frame("EEC1", J.PlantSignals(*([1.0] * 19)), 0.0)]
    if not extended:
        msgs.append(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01\x02"))
    texts, live = H.CanLog(_Channels()), H.CanLog(None, _Live())  # type: ignore[arg-type]
    for t_s, msg in zip((0.1 + 0.2, 1e-7, 12345.678901234), msgs):
        name = H._name_of(msg) if msg.is_extended_id else ""
        values = H._decode_values(name, msg)
        if values is not None:
            values["NotFinite"] = float("inf")  # left out both ways
        texts.frame(t_s, "tx", msg, values, name)
        live.frame(t_s, "tx", msg, values, name)
    logged = [json.loads(data) for _, _, data in texts.take()]
    assert logged == [m for _, m in live.live.got] and len(logged) == 2 * 2 + (0 if extended else 1)
    assert all("NotFinite" not in m for m in logged) and logged[0]["t_s"] == 0.3


@pytest.mark.parametrize("t_s", [np.float64(1.25), float("nan"), float("inf"), 7])
def test_odd_times_and_values_are_logged_as_json_writes_them(t_s):
    """A time or value that is not a finite Python float takes json's own path: valid JSON, as before."""
    codec = J.J1939(1574.0)
    msg = codec.frame("TSC1", J.Requests(100.0, 2), 0.0)
    log = H.CanLog(_Channels())  # type: ignore[arg-type]
    log.frame(t_s, "tx", msg, {"I": 3, "B": True, "F": np.float64(0.5), "G": 2.5}, "TSC1")  # type: ignore[dict-item]
    raw, values = (data for _, _, data in log.take())
    assert json.loads(raw) == json.loads(json.dumps(H._raw_json(t_s, msg, "TSC1")))
    assert values == json.dumps({"t_s": round(t_s, 6), "I": 3, "B": True, "F": 0.5, "G": 2.5}, separators=(",", ":")).encode()


def test_bad_bus_and_options_are_usage_errors():
    from hdpt.errors import UsageError

    with pytest.raises(UsageError, match="unknown CAN interface"):
        H.open_bus("no_such_bus")
    with pytest.raises(UsageError, match="udp_multicast"):
        H.open_bus("virtual", port=4000)
    with pytest.raises(UsageError, match="cannot open"):
        H.open_bus("socketcan", "can_does_not_exist")


def test_events_written_both_ways_in_one_chunk_are_all_indexed():
    """An event through the library's add_message, then events inside a merged block, on the same channel and
    chunk: the chunk's message index holds both (a reader through the index finds every one, in time order)."""
    buf = io.BytesIO()
    log = RunLog(buf, start_ns=10**18, clutches=("A",), config={}, run_metadata={})
    raw = log.add_channel("/can/rx", H.RAW_SCHEMA)
    log.event(0.001, INFO, "first", "hdpt")
    rows = np.zeros((2, log_width(1)))
    rows[:, LOG.time_s] = [0.01, 0.03]
    log.write_rows(rows, [(0.02, INFO, "second", "hil")], [(0.015, raw, b'{"t_s":0.015}')])
    log.event(0.04, INFO, "third", "hdpt")
    log.finish()
    buf.seek(0)
    got = [json.loads(m.data)["message"] for _, ch, m in make_reader(buf).iter_messages(topics=["/events"], log_time_order=True)]
    assert got == ["first", "second", "third"]


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("realtime", float("nan"), "--realtime"),
        ("realtime", 0.0, "--realtime"),
        ("tick_s", float("inf"), "--tick-ms"),
        ("tick_s", -0.01, "--tick-ms"),
        ("watchdog_ticks", 0, "--watchdog-ticks"),
        ("lockstep_timeout_s", float("nan"), "--lockstep-timeout-s"),
        ("connect_timeout_s", float("nan"), "--connect-timeout-s"),
        ("connect_timeout_s", -1.0, "--connect-timeout-s"),
        ("duration_s", float("inf"), "--duration-s"),
        ("duration_s", 0.0, "--duration-s"),
        ("ref_torque_nm", -5.0, "--ref-torque-nm"),
        ("ref_torque_nm", float("nan"), "--ref-torque-nm"),
        ("bus_port", 70000, "--bus-port"),
        ("bus_port", 0, "--bus-port"),
        ("controller_sa", 254, "--controller-sa"),
        ("on_watchdog", "explode", "--on-watchdog"),
    ],
)
def test_every_hil_option_is_checked_before_anything_runs(field, value, match):
    from dataclasses import replace

    from hdpt.errors import UsageError

    with pytest.raises(UsageError, match=match):
        H.check_hil_options(replace(H.HilOptions(), **{field: value}), 50.0)
    with pytest.raises(UsageError, match="log-rate"):
        H.check_hil_options(H.HilOptions(), 1e-300)
    H.check_hil_options(H.HilOptions(), 50.0)  # the defaults pass


def test_the_bus_reader_survives_what_the_bus_cannot_read(monkeypatch):
    """A stray datagram makes python-can's recv raise: counted, skipped, and the drain goes on."""
    msgs = [can.Message(arbitration_id=1, data=bytes(8)), "boom", can.Message(arbitration_id=2, data=bytes(8)), None]

    class Bus:
        def recv(self, timeout):
            m = msgs.pop(0)
            if m == "boom":
                raise can.CanOperationError("could not unpack received message")
            return m

    before = H.UNREADABLE[0]
    got = H._drain(Bus())  # type: ignore[arg-type]
    assert [m.arbitration_id for m in got] == [1, 2] and H.UNREADABLE[0] == before + 1


def test_fd_frames_a_driver_that_fails_anyhow_and_address_clashes_are_refused(monkeypatch):
    from hdpt.errors import UsageError

    codec = J.J1939(1574.0)
    fd = can.Message(arbitration_id=J.make_can_id(3, 0, 0x5A, 0), is_fd=True, data=bytes(8))
    assert codec.decode(fd, 0.0) is None and codec.stats["fd_frame"] == 1

    def broken(*a, **k):
        raise NameError("name 'canGetNumberOfChannels' is not defined")  # python-can's kvaser without its library

    monkeypatch.setattr(can, "Bus", broken)
    with pytest.raises(UsageError, match="cannot open the CAN bus.*NameError"):
        H.open_bus("kvaser", "0")
    from dataclasses import replace

    for sa in (0x00, 0x03):
        with pytest.raises(UsageError, match="plant's own address"):
            H.check_hil_options(replace(H.HilOptions(), controller_sa=sa), 50.0)


def test_a_block_encoded_on_threads_is_the_file_written_row_block_by_row_block(monkeypatch):
    """RunLog encodes and compresses a block of many chunks on two threads ahead of the writer, with the
    events spliced in among the rows; the file must be byte for byte the one the same rows make on
    this thread (mutation: a batch's sequence number or order off by one fails it), and the event must
    sit between the rows before and after its time."""
    from hdpt.io import mcap_log

    rng = np.random.default_rng(3)
    rows = rng.normal(size=(3000, log_width(1)))
    rows[:, LOG.time_s] = np.arange(3000) * 0.02

    def write(threads: bool) -> bytes:
        monkeypatch.setattr(mcap_log, "ENCODE_THREADS_MIN_BATCHES", 4 if threads else 10**9)
        calls = []
        real = mcap_log.RunLog._encode_chunk
        monkeypatch.setattr(mcap_log.RunLog, "_encode_chunk", lambda self, *a: calls.append(threading.current_thread().name) or real(self, *a))
        buf = io.BytesIO()
        log = RunLog(buf, start_ns=10**18, clutches=("A",), config={}, run_metadata={}, chunk_bytes=64 * 1024)
        log.write_rows(rows, [(12.345, INFO, "shift", "gearbox")])
        log.finish()
        n_chunks = -(-3000 // log.batch_rows)
        assert n_chunks >= 8
        assert sum(n.startswith("hdpt-log-encode") for n in calls) == (n_chunks if threads else 0) and len(calls) == n_chunks
        return buf.getvalue()

    data = write(True)
    assert data == write(False)
    order = [(ch.topic, m.log_time) for _, ch, m in make_reader(io.BytesIO(data)).iter_messages(log_time_order=False)]
    at = [i for i, (topic, _) in enumerate(order) if topic == "/events"]
    assert len(at) == 1
    t_event = order[at[0]][1]
    assert t_event == 10**18 + 12_345_000_000
    assert all(t < t_event for _, t in order[: at[0]]) and all(t > t_event for _, t in order[at[0] + 1 :])
    assert _indexed_messages(data) == 3000 * len(log_channels_of(data)) + 1


def log_channels_of(data: bytes) -> set[int]:
    return {ch.id for ch in make_reader(io.BytesIO(data)).get_summary().channels.values() if ch.topic != "/events"}


def _indexed_messages(data: bytes) -> int:
    """Every message index entry of every chunk points at a Message record of its channel and log time
    (what a reader seeking through the indexes relies on); returns the count of entries."""
    import struct

    import zstandard
    from mcap.records import Chunk, MessageIndex
    from mcap.stream_reader import StreamReader

    n = 0
    chunk = b""
    for record in StreamReader(io.BytesIO(data), skip_magic=False, emit_chunks=True).records:
        if isinstance(record, Chunk):
            chunk = zstandard.ZstdDecompressor().decompress(record.data, max_output_size=record.uncompressed_size)
        elif isinstance(record, MessageIndex):
            for t, off in record.records:
                opcode, _, cid, _, log_time = struct.unpack_from("<BQHIQ", chunk, off)
                assert (opcode, cid, log_time) == (0x05, record.channel_id, t)
                n += 1
    return n
