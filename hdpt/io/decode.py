"""Reading an hdpt MCAP log back fast: the numbers of every message, compiled.

Decoding 750,000 JSON messages (a 50 Hz FTP-75 log) with the mcap reader and ``json.loads`` takes
tens of seconds here. hdpt's own logs have a fixed layout per channel (the same keys in the same
order in every message, numbers only), so ``read_numbers`` walks each decompressed chunk in numba
and collects, per message, its log time and the numbers of its JSON text in order; the field
names come from one message per channel. Logs without a summary section, or channels whose
messages do not all have the same number of values, fall back to ``json.loads``.
"""

from __future__ import annotations

import json
import struct
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from hdpt import _aot
from hdpt._jit import released

_POW10 = np.array([10.0**k for k in range(-30, 31)])
_READ_AHEAD = 4  # chunks read and decoded ahead of the one being collected


@released
def scan_chunk(buf, wanted, values, n_values, msg_chan, msg_time, msg_first, msg_byte, n_msgs):
    """Message records of one decompressed chunk: for each on a ``wanted`` channel, its channel, log time,
    index of its first value and byte offset of its JSON text, and its JSON numbers appended to ``values``. Returns (n_values, n_msgs),
    or (-1, -1) when the arrays are too small."""
    pos = np.int64(0)
    n = buf.shape[0]
    while pos + 9 <= n:
        op = buf[pos]
        length = np.int64(0)
        for i in range(8):
            length |= np.int64(buf[pos + 1 + i]) << (8 * i)
        body = pos + 9
        end = body + length
        if end > n:
            break
        if op == 0x05 and length >= 22:
            ch = np.int64(buf[body]) | (np.int64(buf[body + 1]) << 8)
            if ch < wanted.shape[0] and wanted[ch]:
                if n_msgs >= msg_chan.shape[0]:
                    return -1, -1
                t = np.int64(0)
                for i in range(8):
                    t |= np.int64(buf[body + 6 + i]) << (8 * i)
                msg_chan[n_msgs] = ch
                msg_time[n_msgs] = t
                msg_first[n_msgs] = n_values
                msg_byte[n_msgs] = body + 22
                n_msgs += 1
                p = body + 22
                in_str = False
                while p < end:
                    c = buf[p]
                    if in_str:
                        if c == 92:  # backslash: skip the escaped byte
                            p += 1
                        elif c == 34:
                            in_str = False
                        p += 1
                    elif c == 34:
                        in_str = True
                        p += 1
                    elif c == 45 or (48 <= c <= 57):
                        neg = c == 45
                        if neg:
                            p += 1
                        mant = np.int64(0)
                        exp = 0
                        nd = 0  # significant digits kept: 18 fit an int64; later ones only scale
                        while p < end and 48 <= buf[p] <= 57:
                            if nd < 18:
                                mant = mant * 10 + (buf[p] - 48)
                                if mant > 0:
                                    nd += 1
                            else:
                                exp += 1
                            p += 1
                        if p < end and buf[p] == 46:
                            p += 1
                            while p < end and 48 <= buf[p] <= 57:
                                if nd < 18:
                                    mant = mant * 10 + (buf[p] - 48)
                                    exp -= 1
                                    if mant > 0:
                                        nd += 1
                                p += 1
                        if p < end and (buf[p] == 101 or buf[p] == 69):
                            p += 1
                            eneg = False
                            if p < end and buf[p] == 45:
                                eneg = True
                                p += 1
                            elif p < end and buf[p] == 43:
                                p += 1
                            e = 0
                            while p < end and 48 <= buf[p] <= 57:
                                if e < 100000:  # beyond this every value is 0 or inf anyway
                                    e = e * 10 + (buf[p] - 48)
                                p += 1
                            exp += -e if eneg else e
                        if n_values >= values.shape[0]:
                            return -1, -1
                        v = float(mant)
                        if exp > 400:
                            v = v * 1e300 * 1e300 if mant > 0 else 0.0  # inf (or 0 for 0e400)
                            exp = 0
                        elif exp < -400:
                            v = 0.0
                            exp = 0
                        while exp < -30:
                            v *= 1e-30
                            exp += 30
                        while exp > 30:
                            v *= 1e30
                            exp -= 30
                        v = v * _POW10[exp + 30] if exp >= 0 else v / _POW10[30 - exp]
                        values[n_values] = -v if neg else v
                        n_values += 1
                    else:
                        p += 1
        pos = end
    return n_values, n_msgs


def _first_json(raw: bytes, start: int, end: int) -> dict:
    """The JSON text of a message that starts at ``start`` (it ends where its record does: ``raw_decode`` stops there)."""
    doc, _ = json.JSONDecoder().raw_decode(raw[start:end].decode("utf-8", "replace"))
    return doc


def _flat_keys(doc: dict, prefix: str = "") -> list[str]:
    out: list[str] = []
    for k, v in doc.items():
        if isinstance(v, dict):
            out += _flat_keys(v, f"{prefix}{k}.")
        elif isinstance(v, int | float) and not isinstance(v, bool):
            out.append(f"{prefix}{k}")
        else:
            raise ValueError("not a numbers-only message")
    return out


def _read_record(fh, start: int, length: int) -> bytes:
    fh.seek(start)
    return fh.read(length)


def _scan_record(rec: bytes, wanted: np.ndarray):
    """One Chunk record decompressed and scanned: (raw bytes, values, channels, times, first value, JSON
    offset per message), or None for a compression this reader does not know or arrays too small."""
    import zstandard

    body = memoryview(rec)[9:]
    (usize,) = struct.unpack_from("<Q", body, 16)
    (clen,) = struct.unpack_from("<I", body, 28)
    comp = bytes(body[32 : 32 + clen]).decode()
    (rlen,) = struct.unpack_from("<Q", body, 32 + clen)
    data = body[40 + clen : 40 + clen + rlen]
    if comp == "zstd":  # a decompressor per call: one may not be shared by threads
        raw = zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=usize)
    elif comp == "":
        raw = bytes(data)
    else:
        return None
    buf = np.frombuffer(raw, np.uint8)
    cap_msgs = max(1, len(raw) // 23)
    values = np.empty(max(1, len(raw) // 2))
    mc, mt, mf, mb = (np.empty(cap_msgs, np.int64) for _ in range(4))
    nv, nm = _aot.call(scan_chunk, buf, wanted, values, 0, mc, mt, mf, mb, 0)
    if nv < 0:
        return None
    return raw, values[:nv].copy(), mc[:nm], mt[:nm], mf[:nm], mb[:nm]


def read_numbers(path: Path, topics: tuple[str, ...]) -> tuple[dict[str, dict[str, np.ndarray]], dict] | None:
    """{topic: {field: values}} (nested fields dotted) and the JSON attachments, or None where the fast
    path does not apply (no summary, or messages of a topic that differ in layout)."""
    from mcap.reader import make_reader

    with Path(path).open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        if summary is None or not summary.chunk_indexes:
            return None
        ids = {cid: ch.topic for cid, ch in summary.channels.items() if ch.topic in topics}
        wanted = np.zeros(max(summary.channels) + 1 if summary.channels else 1, np.bool_)
        for cid in ids:
            wanted[cid] = True
        stats = summary.statistics
        n_msgs_total = sum(stats.channel_message_counts.get(c, 0) for c in ids) if stats else 0
        vals_parts, chan_parts, time_parts, first_parts = [], [], [], []
        offset = 0
        samples: dict[int, dict] = {}
        # the compiled scanner loaded here, once, before the threads use it: the ahead-of-time one, or
        # numba's (hdpt._aot.call, which also rebuilds a damaged JIT cache)
        _aot.call(scan_chunk, np.frombuffer(b"", np.uint8), wanted, np.empty(1), 0, *(np.empty(1, np.int64) for _ in range(4)), 0)
        with ThreadPoolExecutor(max_workers=2, thread_name_prefix="hdpt-log-decode") as pool:
            # decompression and the scan run without the GIL: two chunks at a time on two cores, a few
            # chunks read ahead (not the whole file)
            ahead: deque[Future] = deque()
            for i, ci in enumerate(summary.chunk_indexes):
                ahead.append(pool.submit(_scan_record, _read_record(fh, ci.chunk_start_offset, ci.chunk_length), wanted))
                if len(ahead) < _READ_AHEAD and i + 1 < len(summary.chunk_indexes):
                    continue
                while ahead and (len(ahead) >= _READ_AHEAD or i + 1 == len(summary.chunk_indexes)):
                    scanned = ahead.popleft().result()
                    if scanned is None:
                        for f in ahead:
                            f.cancel()
                        return None
                    raw, values, mc, mt, mf, mb = scanned
                    nm = len(mc)
                    for k in range(nm if len(samples) < len(ids) else 0):  # the first message of each channel gives the field names
                        cid = int(mc[k])
                        if cid not in samples:
                            end = mb[k + 1] - 31 if k + 1 < nm else len(raw)
                            samples[cid] = _first_json(raw, int(mb[k]), int(end))
                        if len(samples) == len(ids):
                            break
                    vals_parts.append(values)
                    chan_parts.append(mc)
                    time_parts.append(mt)
                    first_parts.append(mf + offset)
                    offset += len(values)
        attachments = {a.name: json.loads(a.data) for a in reader.iter_attachments() if a.media_type == "application/json"}
    values = np.concatenate(vals_parts) if vals_parts else np.empty(0)
    chans = np.concatenate(chan_parts) if chan_parts else np.empty(0, np.int64)
    times = np.concatenate(time_parts) if time_parts else np.empty(0, np.int64)
    firsts = np.concatenate(first_parts) if first_parts else np.empty(0, np.int64)
    if stats and len(chans) != n_msgs_total:
        return None
    counts = np.diff(np.append(firsts, len(values)))  # values per message (messages are in file order here)
    order = np.argsort(times, kind="stable")
    chans, firsts, counts = chans[order], firsts[order], counts[order]
    out: dict[str, dict[str, np.ndarray]] = {t: {} for t in topics}
    for cid, topic in ids.items():
        if cid not in samples:
            continue
        try:
            keys = _flat_keys(samples[cid])
        except ValueError:
            return None
        mine = chans == cid
        starts = firsts[mine]
        if not len(starts):
            continue
        if np.any(counts[mine] != len(keys)):
            return None  # not one layout throughout: the slow path decides
        idx = starts[:, None] + np.arange(len(keys))[None, :]
        table = values[idx]
        for j, key in enumerate(keys):
            out[topic][key] = table[:, j]
    return out, attachments
