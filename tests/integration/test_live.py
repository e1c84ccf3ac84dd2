"""The live view (hdpt.io.live) through a real WebSocket client speaking Foxglove's protocol.

The expected channels and messages come from an MCAP log that ``RunLog`` writes of the same rows
and events: the live view must advertise the log's topics with the same schemas and send the same
JSON text, so that a Foxglove layout made on a log works live.
"""

from __future__ import annotations

import asyncio
import inspect
import io
import json
import struct

import numpy as np
import pytest
from mcap.reader import make_reader
from websockets.asyncio.client import connect

from hdpt.errors import UsageError
from hdpt.io.events import INFO, WARNING
from hdpt.io.live import LiveView
from hdpt.io.mcap_log import RunLog
from hdpt.sim.layout import LOG, LOGC, log_width

CLUTCHES = ("C1", "C2", "B3")
START_NS = 1_700_000_000_123_456_789
REALTIME_SCHEMA = {
    "title": "hdpt.realtime",
    "type": "object",
    "properties": {"lag_s": {"type": "number", "description": "Wall clock behind simulated time, s"}},
}
EXTRA = {"/realtime": REALTIME_SCHEMA}
SUBSCRIBE = ("/gearbox", "/engine", "/kernel", "/events", "/realtime")  # /engine repeats a /vehicle column; /gearbox has the clutches
SUBPROTOCOL = "foxglove.sdk.v1"  # foxglove-sdk 0.30 accepts only its own name for protocol v1 (not foxglove.websocket.v1)
PROBES, CHECKED = 200, 100  # rows at most to wait for the subscription (10 s), then rows whose every message must arrive
CONNECT_KW = {"proxy": None} if "proxy" in inspect.signature(connect).parameters else {}  # never through an HTTP proxy of the environment


def make_rows(n: int) -> np.ndarray:
    """Log rows with varied finite values: integers in the integer columns, a 20 ms time base."""
    rng = np.random.default_rng(7)
    rows = rng.normal(0.0, 1.0, (n, log_width(len(CLUTCHES)))) * np.logspace(-3, 5, log_width(len(CLUTCHES)))
    for m in LOG:
        if m.kind == "integer":
            rows[:, m] = rng.integers(-1, 9, n)
    rows[:, LOG.time_s] = 12.0 + 0.02 * np.arange(n)
    return rows


def level_of(k: int) -> int:
    return WARNING if k % 3 == 1 else INFO


def ns_of(t_s: float) -> int:
    return START_NS + int(round(t_s * 1e9))


def mcap_reference(rows: np.ndarray) -> tuple[dict[str, tuple[str, str]], dict[str, dict[int, bytes]]]:
    """The log RunLog writes of these rows (an event at every row, INFO or WARNING): topic -> (schema name, schema text), and topic -> {log time: payload}."""
    buf = io.BytesIO()
    log = RunLog(buf, start_ns=START_NS, clutches=CLUTCHES, config={}, run_metadata={})
    log.write_rows(rows, [(float(t), level_of(i), f"event {i}", "hdpt") for i, t in enumerate(rows[:, LOG.time_s])])
    log.finish()
    buf.seek(0)
    reader = make_reader(buf)
    summary = reader.get_summary()
    assert summary is not None
    channels = {ch.topic: (summary.schemas[ch.schema_id].name, summary.schemas[ch.schema_id].data.decode()) for ch in summary.channels.values()}
    assert all(ch.message_encoding == "json" for ch in summary.channels.values())
    messages: dict[str, dict[int, bytes]] = {t: {} for t in channels}
    for _, channel, msg in reader.iter_messages():
        messages[channel.topic][msg.log_time] = msg.data
    return channels, messages


def parse_message_data(frame: bytes) -> tuple[int, int, bytes]:
    """Binary opcode 0x01: subscription id (u32 LE), log time (u64 LE), payload."""
    assert frame[0] == 0x01, f"binary opcode {frame[0]:#x}, expected message data 0x01"
    sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
    return sub_id, log_time, frame[13:]


async def recv_json(ws, timeout: float = 5.0) -> dict:
    while True:
        frame = await asyncio.wait_for(ws.recv(), timeout)
        if isinstance(frame, str):
            return json.loads(frame)


async def live_session(view: LiveView, rows: np.ndarray, expected_channels: dict, expected: dict[str, dict[int, bytes]]) -> None:
    async with connect(f"ws://127.0.0.1:{view.port}", subprotocols=[SUBPROTOCOL], open_timeout=5, close_timeout=2, **CONNECT_KW) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        info = await recv_json(ws)
        assert info["op"] == "serverInfo" and info["name"] == "hdpt-test"

        # advertise ops (one or several) until every channel is known
        advertised: dict[str, dict] = {}
        want = set(expected_channels) | set(EXTRA)
        while set(advertised) != want:
            op = await recv_json(ws)
            if op["op"] == "advertise":
                for ch in op["channels"]:
                    assert ch["topic"] not in advertised, f"{ch['topic']} advertised twice"
                    advertised[ch["topic"]] = ch
            assert set(advertised) <= want, f"unexpected topics {set(advertised) - want}"
        for topic, ch in advertised.items():
            assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema", topic
            if topic in EXTRA:
                assert ch["schemaName"] == EXTRA[topic]["title"] and json.loads(ch["schema"]) == EXTRA[topic]
            else:
                assert (ch["schemaName"], ch["schema"]) == expected_channels[topic], topic  # the log's schema, to the byte

        subs = {100 + i: topic for i, topic in enumerate(SUBSCRIBE)}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sid, "channelId": advertised[t]["id"]} for sid, t in subs.items()]}))

        got: dict[str, list[tuple[int, bytes]]] = {t: [] for t in SUBSCRIBE}

        async def drain(timeout: float) -> None:
            try:
                while True:
                    frame = await asyncio.wait_for(ws.recv(), timeout)
                    if isinstance(frame, bytes):
                        sid, log_time, payload = parse_message_data(frame)
                        got[subs[sid]].append((log_time, payload))
            except TimeoutError:
                pass

        def publish(k: int) -> None:
            t = float(rows[k, LOG.time_s])
            view.publish_row(rows[k], ns_of(t))
            view.event(ns_of(t), level_of(k), f"event {k}")
            view.publish("/realtime", {"lag_s": k / 1000}, ns_of(t))

        # the server applies the subscription on its own thread: publish until every channel has delivered
        k = 0
        while not all(got.values()):
            assert k < PROBES, f"no message after {k} rows on {[t for t, v in got.items() if not v]}"
            publish(k)
            k += 1
            await drain(0.05)
        await drain(0.1)
        for lists in got.values():
            lists.clear()

        # from now on every message must arrive, in order, as the log has it
        sent = range(k, k + CHECKED)  # CHECKED × 5 messages stay within the server's backlog of 1024 a client
        for j in sent:
            publish(j)
        while sum(len(v) for v in got.values()) < len(sent) * len(SUBSCRIBE):
            before = sum(len(v) for v in got.values())
            await drain(0.5)
            assert sum(len(v) for v in got.values()) > before, f"messages stopped coming: { ({t: len(v) for t, v in got.items()}) }"
        for topic in SUBSCRIBE:
            times = [ns_of(float(rows[j, LOG.time_s])) for j in sent]
            assert [lt for lt, _ in got[topic]] == times, topic
            for j, (lt, payload) in zip(sent, got[topic]):
                if topic == "/realtime":
                    assert json.loads(payload) == {"lag_s": j / 1000}
                else:
                    assert payload == expected[topic][lt], f"{topic} at row {j}: {payload[:80]!r} != {expected[topic][lt][:80]!r}"
        # the clutches reach the live /gearbox as they reach the log
        assert set(json.loads(got["/gearbox"][0][1])["clutches"]) == set(CLUTCHES)
        assert set(json.loads(got["/gearbox"][0][1])["clutches"]["B3"]) == {m.name for m in LOGC}

        # a subscribed channel checks its rows as the log does
        bad = rows[0].copy()
        bad[LOG.spd_engine_radps] = np.nan
        with pytest.raises(ValueError, match="non-finite"):
            view.publish_row(bad, START_NS)


def test_live_view_serves_the_logs_channels_and_messages():
    rows = make_rows(PROBES + CHECKED)
    expected_channels, expected = mcap_reference(rows)
    with LiveView(CLUTCHES, port=0, name="hdpt-test", extra_channels=EXTRA) as view:
        assert view.port > 0
        # no client: nothing is encoded (a row the log would refuse passes unnoticed), but the row's shape is checked
        bad = rows[0].copy()
        bad[LOG.spd_engine_radps] = np.inf
        view.publish_row(bad, START_NS)
        with pytest.raises(ValueError, match="columns"):
            view.publish_row(rows[0, :-1], START_NS)
        with pytest.raises(ValueError, match="not advertised"):
            view.publish("/nowhere", {}, START_NS)
        asyncio.run(asyncio.wait_for(live_session(view, rows, expected_channels, expected), 60))
    view.close()  # idempotent
    view.publish_row(rows[0], START_NS)  # after close: nothing to send to


def test_port_in_use_and_bad_port_are_usage_errors():
    with LiveView(CLUTCHES, port=0) as first:
        with pytest.raises(UsageError, match=f"127.0.0.1:{first.port}") as exc:
            LiveView(CLUTCHES, port=first.port)
        assert exc.value.exit_code == 2 and "in use" in str(exc.value)
    with pytest.raises(UsageError, match="70000"):
        LiveView(CLUTCHES, port=70000)
    with pytest.raises(ValueError, match="/engine"):
        LiveView(CLUTCHES, port=0, extra_channels={"/engine": REALTIME_SCHEMA})
