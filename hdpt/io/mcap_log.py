"""The MCAP run log, written the way Foxglove reads best.

One JSON channel per subsystem with a JSON Schema in Foxglove's subset (objects, numbers,
integers; no unions, ``$ref`` or nulls), log times in nanoseconds since the Unix epoch (the run's
wall-clock start plus simulated time), zstd chunks (level 1, ``hdpt.io.mcap_writer.ZSTD_LEVEL``) with summary and indexes (the ``mcap`` writer's
defaults otherwise), shift and fault events on ``/events`` as ``foxglove.Log``, and the resolved
configuration attached and summarised in metadata.

The mcap library itself is imported when the first log is opened (``hdpt.io.mcap_writer``), not
with this module: a run without a log never imports it.
"""

from __future__ import annotations

import json
import os
import struct
from concurrent.futures import ThreadPoolExecutor
from typing import Any, BinaryIO, Sequence

import numpy as np

from hdpt import __version__, _aot
from hdpt.io.encode import HEADER_BYTES, KIND_INTEGER, KIND_NUMBER, KIND_TIME, encode_rows
from hdpt.sim.layout import LOG, LOGC, channel_columns, topics

ENCODE_THREADS_MIN_BATCHES = 4  # blocks of at least this many batches are encoded on threads (RunLog._write_block)
_POOL: list[ThreadPoolExecutor] = []


def _encoder_pool() -> ThreadPoolExecutor:
    if not _POOL:
        _POOL.append(ThreadPoolExecutor(max_workers=2, thread_name_prefix="hdpt-log-encode"))
    return _POOL[0]


os.register_at_fork(after_in_child=_POOL.clear)  # a forked worker (the study pool) starts its own threads


# channel -> [(field name in the message, log column, json type, description)], from the log's layout
CHANNELS: dict[str, list[tuple[str, int, str, str]]] = {
    topic: [(m.json_name, int(m), m.kind, m.description) for m in channel_columns(topic)] for topic in topics()
}
CLUTCH_FIELDS = [(m.name, m.kind, m.description) for m in LOGC]

LOG_SCHEMA = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
            "description": "Timestamp of log message",
        },
        "level": {
            "title": "foxglove.LogLevel",
            "description": "Log level",
            "oneOf": [
                {"title": "UNKNOWN", "const": 0},
                {"title": "DEBUG", "const": 1},
                {"title": "INFO", "const": 2},
                {"title": "WARNING", "const": 3},
                {"title": "ERROR", "const": 4},
                {"title": "FATAL", "const": 5},
            ],
        },
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
}
_MESSAGE_HEADER = struct.Struct("<BQHIQQ")  # MCAP Message record: opcode, length, channel id, sequence, log and publish time


def channel_schema(topic: str, clutches: tuple[str, ...]) -> dict:
    props: dict[str, Any] = {"t_s": {"type": "number", "description": "Simulated time since the cycle start, s"}}
    for name, _, typ, desc in CHANNELS[topic]:
        props[name] = {"type": typ, "description": desc}
    if topic == "/gearbox":
        props["clutches"] = {
            "type": "object",
            "description": "Per-clutch piston and friction state",
            "properties": {c: {"type": "object", "properties": {f: {"type": t, "description": d} for f, t, d in CLUTCH_FIELDS}} for c in clutches},
        }
    return {"title": f"hdpt{topic.replace('/', '.')}", "type": "object", "properties": props}


def _layout(clutches: tuple[str, ...]):
    """Literal JSON pieces and number slots of every channel, as flat arrays for ``encode_rows``."""
    lits: list[bytes] = []
    cols: list[int] = []
    kinds: list[int] = []
    first = [0]
    for topic in CHANNELS:
        pieces = ['{"t_s":']
        cols.append(LOG.time_s)
        kinds.append(KIND_TIME)
        for name, col, typ, _ in CHANNELS[topic]:
            pieces.append(f',"{name}":')
            cols.append(col)
            kinds.append(KIND_INTEGER if typ == "integer" else KIND_NUMBER)
        tail = "}"
        if topic == "/gearbox":
            for ci, c in enumerate(clutches):
                for j, (f, _, _) in enumerate(CLUTCH_FIELDS):
                    opener = (',"clutches":{' if ci == 0 else "},") + f'"{c}":{{' if j == 0 else ","
                    pieces.append(f'{opener}"{f}":')
                    cols.append(len(LOG) + len(LOGC) * ci + j)
                    kinds.append(KIND_NUMBER)
            tail = "}}}" if clutches else "}"
        pieces.append(tail)
        lits.extend(p.encode() for p in pieces)
        first.append(len(cols))
    lit_off = np.cumsum([0] + [len(b) for b in lits]).astype(np.int64)
    return (np.array(first, np.int64), np.array(cols, np.int64), np.array(kinds, np.int64), np.frombuffer(b"".join(lits), np.uint8).copy(), lit_off)


def channel_metadata(topic: str, clutches: tuple[str, ...], run_metadata: dict[str, str]) -> dict[str, str]:
    """A plant channel's metadata: its rate and the unit of every field (JSON), beside the schema's descriptions."""
    units = {m.json_name: m.unit for m in channel_columns(topic)}
    if topic == LOGC.pressure_pa.topic:
        units |= {f"clutches.{c}.{m.json_name}": m.unit for c in clutches for m in LOGC}
    return {"rate_hz": run_metadata.get("log_rate_hz", ""), "units": json.dumps(units, ensure_ascii=False)}


def _message_header(channel_id: int, seq: int, ns: int, n_data: int) -> bytes:
    """The header of an MCAP Message record (``HEADER_BYTES``) whose data is ``n_data`` bytes, stamped ``ns``."""
    return _MESSAGE_HEADER.pack(0x05, HEADER_BYTES - 9 + n_data, channel_id, seq, ns, ns)


def _log_json(ns: int, level: int, message: str, name: str) -> bytes:
    """An event as a foxglove.Log message (``LOG_SCHEMA``), stamped ``ns``."""
    msg = {"timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}, "level": level, "message": message, "name": name, "file": "", "line": 0}
    return json.dumps(msg).encode()


class RunLog:
    """Streams one run into an MCAP file. Use ``write_rows`` per kernel segment, then ``finish``."""

    def __init__(
        self,
        stream: BinaryIO,
        *,
        start_ns: int,
        clutches: tuple[str, ...],
        config: dict[str, dict],
        run_metadata: dict[str, str],
        chunk_bytes: int = 1024 * 1024,
    ):
        self.stream = stream
        self.start_ns = int(start_ns)
        self.clutches = clutches
        from hdpt.io.mcap_writer import CompressionType, FastWriter

        self.w = FastWriter(stream, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
        self.w.start(profile="", library=f"hdpt {__version__}")
        ids = []
        for topic in CHANNELS:
            sid = self.w.register_schema(
                name=f"hdpt{topic.replace('/', '.')}",
                encoding="jsonschema",
                data=json.dumps(channel_schema(topic, clutches)).encode(),
            )
            ids.append(self.w.register_channel(topic=topic, message_encoding="json", schema_id=sid, metadata=channel_metadata(topic, clutches, run_metadata)))
        self.channel_ids = np.array(ids, np.int64)
        self.layout = _layout(clutches)
        # a row's records: the headers and keys, and its numbers at most 24 bytes each (about 9 as JSON)
        fixed_bytes, n_numbers = int(len(ids) * HEADER_BYTES + self.layout[4][-1]), len(self.layout[1])
        self.max_row_bytes = fixed_bytes + 24 * n_numbers
        self.batch_rows = max(1, chunk_bytes // (fixed_bytes + 9 * n_numbers))  # rows to a chunk of about chunk_bytes
        sid = self.w.register_schema(name="foxglove.Log", encoding="jsonschema", data=json.dumps(LOG_SCHEMA).encode())
        self.events_channel = self.w.register_channel(topic="/events", message_encoding="json", schema_id=sid)
        self.w.add_metadata("run_config", run_metadata)
        for name, doc in config.items():
            self.w.add_attachment(
                create_time=self.start_ns,
                log_time=self.start_ns,
                name=f"{name}.json",
                media_type="application/json",
                data=json.dumps(doc, indent=1, allow_nan=False).encode(),
            )
        self.seq = 0
        self.last_ns = self.start_ns
        self._channel_ns: dict[int, int] = {}  # the last log time of each further channel (kept monotonic)

    def _ns(self, t_s: float) -> int:
        return self.start_ns + int(round(t_s * 1e9))

    def event(self, t_s: float, level: int, message: str, name: str = "hdpt") -> None:
        ns = max(self._ns(t_s), self.last_ns)
        self.w.add_message(self.events_channel, log_time=ns, data=_log_json(ns, level, message, name), publish_time=ns)
        self.last_ns = ns

    def add_channel(self, topic: str, schema: dict) -> int:
        """A further JSON channel (e.g. the CAN traffic of ``hdpt hil``); its messages go through ``write_rows``."""
        sid = self.w.register_schema(name=schema.get("title", f"hdpt{topic.replace('/', '.')}"), encoding="jsonschema", data=json.dumps(schema).encode())
        return self.w.register_channel(topic=topic, message_encoding="json", schema_id=sid)

    def write_rows(self, rows: np.ndarray, events: Sequence[tuple[float, int, str, str]] = (), messages: Sequence[tuple[float, int, bytes]] = ()) -> None:
        """Write log rows (time order), the events among them, and the further channels' messages (time, channel
        id, JSON bytes), all interleaved by time."""
        if messages:
            self._write_merged(rows, events, messages)
            return
        if rows.shape[0] == 0:
            for ev in sorted(events, key=lambda e: e[0]):
                self.event(*ev)
            return
        self._write_block(rows, self._event_records(rows, events))

    def _event_records(self, rows: np.ndarray, events: Sequence[tuple[float, int, str, str]]) -> list[tuple[int, int, bytes]]:
        """The events among ``rows`` as (index of the row they precede, log time, Message record):
        an event goes before the rows at or after its time, its log time kept from going back."""
        evs = sorted(events, key=lambda e: e[0])
        if not evs:
            return []
        row_ns = self.start_ns + np.round(rows[:, LOG.time_s] * 1e9).astype(np.int64)
        cuts = np.searchsorted(row_ns, np.array([self._ns(e[0]) for e in evs], np.int64), side="left").tolist()
        out = []
        last = self.last_ns
        for (t_s, level, text, name), cut in zip(evs, cuts):
            ns = max(self._ns(t_s), last, int(row_ns[cut - 1]) if cut > 0 else 0)
            data = _log_json(ns, level, text, name)
            out.append((cut, ns, _message_header(self.events_channel, 0, ns, len(data)) + data))
            last = ns
        return out

    def _write_merged(self, rows: np.ndarray, events: Sequence[tuple[float, int, str, str]], messages: Sequence[tuple[float, int, bytes]]) -> None:
        """Rows, events and messages as one block of records in time order (one encode call for the rows,
        however many messages fall among them: ``hdpt hil`` logs several CAN frames per row, every 10 ms)."""
        # events and messages first, each channel's log times kept monotonic
        ns_of: list[int] = []
        cid_of: list[int] = []
        data_of: list[bytes] = []
        last = self._channel_ns
        event_records = [(t_s, self.events_channel, _log_json(self._ns(t_s), level, text, name)) for t_s, level, text, name in events]
        for t_s, cid, data in (*event_records, *messages):
            ns = max(self._ns(t_s), last.get(cid, 0))
            last[cid] = ns
            ns_of.append(ns)
            cid_of.append(cid)
            data_of.append(data)
        n_msg = len(ns_of)
        if rows.shape[0]:
            block, offsets, times, cids = self._encode_batch(np.ascontiguousarray(rows), self.seq)
            self.seq += rows.shape[0]
        else:
            block, offsets, times, cids = b"", np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64)
        if n_msg + len(offsets) == 0:
            return
        # one stable sort: by time, messages before the rows of the same time, each kind in its given order
        all_ns = np.concatenate([np.array(ns_of, np.int64), times])
        order = np.lexsort((np.repeat(np.array([0, 1], np.int8), [n_msg, len(offsets)]), all_ns))
        ends = np.append(offsets[1:], len(block)).tolist()
        row_off, row_cid = offsets.tolist(), cids.tolist()
        view = memoryview(block)
        pieces: list[bytes | memoryview] = []
        offs, chs = [], []
        at = 0
        for i in order.tolist():
            offs.append(at)
            if i >= n_msg:  # an encoded row record, whole
                j = i - n_msg
                pieces.append(view[row_off[j] : ends[j]])
                chs.append(row_cid[j])
                at += ends[j] - row_off[j]
            else:  # a message: its record header (the sequence number in the final order), then its data
                data, cid, ns = data_of[i], cid_of[i], ns_of[i]
                pieces.append(_message_header(cid, self.seq, ns, len(data)))
                pieces.append(data)
                chs.append(cid)
                at += HEADER_BYTES + len(data)
                self.seq += 1
        tms = all_ns[order]
        self.w.add_records(b"".join(pieces), np.array(offs, np.int64), tms, np.array(chs, np.int64))
        self.last_ns = max(self.last_ns, int(tms.max()))

    def _encode_batch(self, rows: np.ndarray, seq0: int) -> tuple[bytes, np.ndarray, np.ndarray, np.ndarray]:
        """One batch of rows as Message records (bytes, offsets, log times, channel ids); runs without the GIL."""
        first, cols, kinds, lit, lit_off = self.layout
        nch = len(self.channel_ids)
        n = rows.shape[0]
        buf = np.empty(self.max_row_bytes * n, np.uint8)
        rec_off = np.empty(n * nch, np.int64)
        rec_ns = np.empty(n, np.int64)
        args = (rows, int(LOG.time_s), self.start_ns, seq0, self.channel_ids, first, cols, kinds, lit, lit_off, buf, rec_off, rec_ns)
        used, bad = _aot.call(encode_rows, *args)
        if bad:
            raise ValueError(f"{bad} non-finite values in log rows near t = {rows[0, LOG.time_s]:.3f} s")
        return buf[:used].tobytes(), rec_off, np.repeat(rec_ns, nch), np.tile(self.channel_ids, n)

    def _encode_chunk(
        self, rows: np.ndarray, seq0: int, events: Sequence[tuple[int, int, bytes]]
    ) -> tuple[bytes, np.ndarray, np.ndarray, np.ndarray, bytes | None]:
        """A batch of rows, with the events among them (``_event_records``, row indices within the
        batch) spliced in, as records, and, for a whole chunk's worth (``batch_rows``), those records
        compressed (``compress_chunk``; else None). Runs without the GIL but for the splicing."""
        from hdpt.io.mcap_writer import compress_chunk

        block, offsets, times, cids = self._encode_batch(rows, seq0)
        if events:
            nch = len(self.channel_ids)
            row_at = np.append(offsets[::nch], len(block))  # where each row's records begin, and the end
            view = memoryview(block)
            parts: list[bytes | memoryview] = []
            at, shift = 0, 0
            shifted = offsets.copy()
            where, ev_off, ev_ns = [], [], []
            for cut, ns, record in events:
                p = int(row_at[cut])
                parts += [view[at:p], record]
                at = p
                where.append(cut * nch)
                ev_off.append(p + shift)
                ev_ns.append(ns)
                shifted[cut * nch :] += len(record)
                shift += len(record)
            parts.append(view[at:])
            block = b"".join(parts)
            offsets = np.insert(shifted, where, ev_off)
            times = np.insert(times, where, ev_ns)
            cids = np.insert(cids, where, self.events_channel)
        return block, offsets, times, cids, compress_chunk(block) if rows.shape[0] == self.batch_rows else None

    def _write_block(self, rows: np.ndarray, events: Sequence[tuple[int, int, bytes]] = ()) -> None:
        """Rows (and the events among them, ``_event_records``) in chunks of about ``chunk_bytes``. The
        chunks of a block of many are encoded and compressed by two threads ahead of the writer, which
        meanwhile appends them and writes their indexes (the encoder and zstd both run without the
        GIL): a 50 Hz FTP-75 log's encoding and compression overlap the kernel on two cores. Small
        blocks stay on this thread."""
        batch = self.batch_rows
        starts = list(range(0, rows.shape[0], batch))
        by_batch: list[list[tuple[int, int, bytes]]] = [[] for _ in starts]
        for cut, ns, record in events:
            i = min(cut // batch, len(starts) - 1)
            by_batch[i].append((cut - starts[i], ns, record))
        jobs = [(np.ascontiguousarray(rows[b0 : b0 + batch]), self.seq + b0, evs) for b0, evs in zip(starts, by_batch)]
        if len(jobs) >= ENCODE_THREADS_MIN_BATCHES:
            results = _encoder_pool().map(lambda job: self._encode_chunk(*job), jobs)
        else:
            results = (self._encode_chunk(*job) for job in jobs)
        for (sub, _, _), (block, offsets, times_ns, channel_ids, compressed) in zip(jobs, results):
            if compressed is None:  # less than a chunk (a block's last rows, hdpt hil's tick): into the current chunk
                self.w.add_records(block, offsets, times_ns, channel_ids)
            else:
                self.w.add_chunk(block, offsets, times_ns, channel_ids, compressed)
            self.seq += sub.shape[0]
            self.last_ns = max(self.last_ns, int(times_ns.max()))

    def finish(self, summary_metadata: dict[str, str] | None = None) -> None:
        if summary_metadata:
            self.w.add_metadata("run_summary", summary_metadata)
        self.w.finish()
