"""A live view of a running simulation in Foxglove, served by the foxglove-sdk WebSocket server.

``LiveView`` advertises the MCAP log's channels (hdpt.io.mcap_log) with the same topics, schema
names, JSON Schemas and message encoding (json), plus ``/events`` as ``foxglove.Log`` and any extra
channels the caller names; ``publish_row`` sends one kernel log row as the very JSON text the log
would hold (the same compiled encoder), so a Foxglove layout made on a log works live.

The server has a context of its own (``foxglove.Context``): the live channels go to its clients
and to no other sink (not to an MCAP file the SDK might write elsewhere in the process). Nothing
is encoded for a channel no client subscribes to: with no client connected ``publish_row`` costs
one subscriber check per channel.

The server speaks the SDK's subprotocol, ``foxglove.sdk.v1`` (foxglove-sdk 0.30 accepts no other):
the Foxglove app connects to it; viewers that offer only ``foxglove.websocket.v1`` cannot.
"""

from __future__ import annotations

import json
from types import TracebackType

import foxglove
import numpy as np
from foxglove.websocket import WebSocketServer

from hdpt import _aot
from hdpt.errors import UsageError
from hdpt.io.encode import HEADER_BYTES, encode_rows
from hdpt.io.mcap_log import LOG_SCHEMA, _layout, channel_schema
from hdpt.sim.layout import LOG, log_width, topics

EVENTS_TOPIC = "/events"
_TIME_COL = int(LOG.time_s)  # a plain int: numba types an IntEnum member through Python, 60 µs a call


def _schema_name(topic: str, schema: dict) -> str:
    """The schema's title, else the log's naming (``/realtime`` -> ``hdpt.realtime``)."""
    title = schema.get("title")
    return title if isinstance(title, str) and title else f"hdpt{topic.replace('/', '.')}"


class LiveView:
    """Serves a running simulation's channels to Foxglove (foxglove-sdk WebSocket server).

    ``clutches`` names the gearbox's clutches in log order (as for ``RunLog``); ``port=0`` picks a
    free port (see ``port``); ``extra_channels`` maps further topics (``/realtime``, CAN channels)
    to their JSON Schemas (objects). A port in use or a host that cannot be bound raises
    ``UsageError``. Use as a context manager, or call ``close``.
    """

    def __init__(
        self,
        clutches: tuple[str, ...],
        *,
        host: str = "127.0.0.1",
        port: int = 8765,
        name: str = "hdpt",
        extra_channels: dict[str, dict] | None = None,
    ) -> None:
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise UsageError(f"live view: port {port!r} on {host} is not a TCP port (0–65535; 0 picks a free one)")
        if not isinstance(host, str) or not host.strip():
            raise UsageError(f"live view: host {host!r} is empty: give an address to listen on, such as 127.0.0.1 or 0.0.0.0")
        self.clutches = tuple(clutches)
        self.width = log_width(len(self.clutches))
        self._context = foxglove.Context()
        schemas: dict[str, dict] = {t: channel_schema(t, self.clutches) for t in topics()}
        schemas[EVENTS_TOPIC] = LOG_SCHEMA
        for topic, schema in (extra_channels or {}).items():
            if topic in schemas:
                raise ValueError(f"extra live channel {topic!r} is one of the log's own topics")
            if not isinstance(schema, dict) or schema.get("type") != "object":
                raise ValueError(f"extra live channel {topic!r}: the JSON Schema must be an object schema ({{'type': 'object', ...}})")
            schemas[topic] = schema
        self._channels: dict[str, foxglove.Channel] = {
            topic: foxglove.Channel(
                topic,
                schema=foxglove.Schema(name=_schema_name(topic, schema), encoding="jsonschema", data=json.dumps(schema).encode()),
                message_encoding="json",
                context=self._context,
            )
            for topic, schema in schemas.items()
        }
        # the log's channels in the encoder's order (topics()), for publish_row
        self._row_channels = [self._channels[t] for t in topics()]
        self._events = self._channels[EVENTS_TOPIC]
        self._layout = _layout(self.clutches)
        first, cols, _, _, lit_off = self._layout
        n = len(self._row_channels)
        self._buf = np.empty(int(n * HEADER_BYTES + lit_off[-1] + 24 * len(cols)), np.uint8)
        self._rec_off = np.empty(n, np.int64)
        self._rec_ns = np.empty(1, np.int64)
        self._ids = np.arange(n, dtype=np.int64)
        # compile (or load) the encoder now, not when the first client subscribes mid-run
        self._encode(np.zeros((1, self.width)))
        try:
            self._server: WebSocketServer | None = foxglove.start_server(name=name, host=host, port=port, context=self._context)
        except RuntimeError as exc:
            for ch in self._channels.values():
                ch.close()
            reason = str(exc).removeprefix("FoxgloveError: ")
            hint = " (another hdpt or Foxglove server on that port? choose another port, or 0 for a free one)" if "in use" in reason else ""
            raise UsageError(f"live view: cannot listen on {host}:{port}: {reason}{hint}") from None
        self._port = int(self._server.port)
        self.host = host

    @property
    def port(self) -> int:
        """The port the server listens on (the one picked when ``port=0`` was asked)."""
        return self._port

    def _encode(self, rows: np.ndarray) -> int:
        """Encode rows (1 × width) into ``self._buf`` as the log's records; returns bytes used."""
        first, cols, kinds, lit, lit_off = self._layout
        used, bad = _aot.call(encode_rows, rows, _TIME_COL, 0, 0, self._ids, first, cols, kinds, lit, lit_off, self._buf, self._rec_off, self._rec_ns)
        if bad:
            raise ValueError(f"{bad} non-finite values in the live log row at t = {rows[0, LOG.time_s]:.3f} s")
        return int(used)

    def publish_row(self, row: np.ndarray, log_time_ns: int) -> None:
        """Publish one kernel log row (the layout ``RunLog.write_rows`` takes) as one message per log
        topic, with the same JSON text the MCAP log holds, at ``log_time_ns`` (ns since the Unix epoch).

        Only subscribed channels are encoded and sent. A non-finite value raises ``ValueError`` (as the log does).
        """
        if np.shape(row) != (self.width,):
            raise ValueError(f"a live log row has {self.width} columns for {len(self.clutches)} clutches, not shape {np.shape(row)}")
        wanted = [ch.has_sinks() for ch in self._row_channels]
        if not any(wanted):
            return
        r = np.asarray(row, dtype=np.float64)
        used = self._encode(np.ascontiguousarray(r.reshape(1, -1)))
        data = self._buf[:used].tobytes()
        ends = [*self._rec_off[1:].tolist(), used]
        t = int(log_time_ns)
        for ch, want, off, end in zip(self._row_channels, wanted, self._rec_off.tolist(), ends):
            if want:
                ch.log(data[off + HEADER_BYTES : end], log_time=t)

    def publish(self, topic: str, message: dict, log_time_ns: int) -> None:
        """Publish a JSON message on any advertised topic (an extra channel, or one of the log's)."""
        ch = self._channels.get(topic)
        if ch is None:
            raise ValueError(f"live topic {topic!r} is not advertised (advertised: {', '.join(self._channels)})")
        if ch.has_sinks():
            ch.log(json.dumps(message, allow_nan=False).encode(), log_time=int(log_time_ns))

    def event(self, log_time_ns: int, level: int, text: str, name: str = "hdpt") -> None:
        """Publish a ``foxglove.Log`` message on ``/events`` (levels as ``hdpt.io.mcap_log``: INFO 2, WARNING 3, FATAL 5)."""
        if not self._events.has_sinks():
            return
        ns = int(log_time_ns)
        msg = {"timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}, "level": int(level), "message": text, "name": name, "file": "", "line": 0}
        self._events.log(json.dumps(msg).encode(), log_time=ns)

    def close(self) -> None:
        """Stop the server and close the channels (clients see them go). Safe to call again."""
        server, self._server = self._server, None
        if server is None:
            return
        server.stop()
        for ch in self._channels.values():
            ch.close()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()
