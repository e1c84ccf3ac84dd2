"""The mcap library's writer as hdpt's run log uses it: chunks at zstd level 1 and a bulk path for
pre-encoded messages (``FastWriter``).

Imported by ``hdpt.io.mcap_log`` when a log is first written, so a run without a log (``--no-log``)
does not import mcap at all.
"""

from __future__ import annotations

import threading
from typing import Any

import mcap.writer as _mcap_writer
import numpy as np
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

__all__ = ["ZSTD_LEVEL", "CompressionType", "FastWriter", "compress_chunk"]

ZSTD_LEVEL = 1
_AHEAD = threading.local()  # the chunk FastWriter.add_chunk is writing on this thread: (its data, compressed)


class _ZstdAtLevel:
    """What ``mcap.writer`` sees as its ``zstandard`` module: the same, with ``compress`` at ``ZSTD_LEVEL``.

    mcap 1.x compresses each chunk with ``zstandard.compress(data)``, zstd's default level 3. On hdpt's
    JSON chunks level 1 is both faster and smaller (the 50 Hz FTP-75 log's 154 MB of chunks: 0.42 s and
    9.98 MB against 0.84 s and 11.68 MB here). A module attribute of mcap's is private: if a release
    drops it, nothing is replaced and chunks are compressed at mcap's own level
    (tests/unit/test_tooling.py checks it in the installed mcap).
    """

    def __init__(self, module: Any):
        self._module = module

    def compress(self, data: bytes) -> bytes:
        ahead = getattr(_AHEAD, "chunk", None)  # FastWriter.add_chunk: this chunk's data, compressed by another thread
        if ahead is not None:
            _AHEAD.chunk = None
            raw, packed = ahead
            if raw == data:
                return packed
        return self._module.compress(data, level=ZSTD_LEVEL)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._module, name)


if getattr(_mcap_writer, "zstandard", None) is not None and not isinstance(_mcap_writer.zstandard, _ZstdAtLevel):
    _mcap_writer.zstandard = _ZstdAtLevel(_mcap_writer.zstandard)  # type: ignore[assignment]


class _BlockMessageIndex(MessageIndex):
    """A MessageIndex whose entries arrive as numpy blocks and are written in one piece."""

    def __init__(self, channel_id: int):
        super().__init__(channel_id=channel_id, records=[])
        self.blocks: list[np.ndarray] = []

    def write(self, stream):
        parts = list(self.blocks)
        if self.records:  # entries the library's own add_message appended (an event on this channel)
            parts.append(np.array(self.records, np.uint64).reshape(-1, 2))
        entries = np.concatenate(parts) if parts else np.zeros((0, 2), np.uint64)
        if len(parts) > 1:
            entries = entries[np.argsort(entries[:, 0], kind="stable")]
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(entries.shape[0] * 16)
        stream.write(entries.astype("<u8").tobytes())
        stream.finish_record()


def compress_chunk(data: bytes) -> bytes | None:
    """A chunk's records compressed as the writer would (zstd at ``ZSTD_LEVEL``), for
    ``FastWriter.add_chunk``; runs without the GIL, so on any thread. None without zstandard."""
    module = getattr(_mcap_writer, "zstandard", None)
    if isinstance(module, _ZstdAtLevel):
        module = module._module
    return None if module is None else module.compress(data, level=ZSTD_LEVEL)


class FastWriter(Writer):
    """``mcap.writer.Writer`` with a bulk path for pre-encoded Message records.

    ``add_message`` builds a record object per message through several Python layers (about 7 µs
    each), and a 50 Hz log of FTP-75 has 560,000 messages. ``add_records`` appends a block of
    Message records encoded by ``hdpt.io.encode`` to the writer's current chunk and updates its
    message indexes and statistics, so chunking, compression, CRCs, indexes and the summary stay
    the library's own (mcap 1.x). Without those internals it falls back to ``add_message``.
    """

    def _internals(self):
        return getattr(self, "_Writer__chunk_builder", None), getattr(self, "_Writer__statistics", None)

    def add_records(self, block: bytes, offsets: np.ndarray, times_ns: np.ndarray, channel_ids: np.ndarray) -> None:
        """block: concatenated records; offsets/times/channel ids: one entry per message, in order."""
        if len(offsets) == 0:
            return
        cb, stats = self._internals()
        if cb is None or stats is None or not hasattr(self, "_Writer__maybe_finalize_chunk"):
            ends = np.append(offsets[1:], len(block))
            for off, end, t, cid in zip(offsets.tolist(), ends.tolist(), times_ns.tolist(), channel_ids.tolist()):
                seq = int.from_bytes(block[off + 11 : off + 15], "little")
                self.add_message(cid, log_time=t, data=block[off + 31 : end], publish_time=t, sequence=seq)
            return
        buf = cb.record_writer._buffer
        base = buf.tell()
        buf.write(block)
        t0, t1 = int(times_ns.min()), int(times_ns.max())
        n = len(offsets)
        if stats.message_count == 0 or t0 < stats.message_start_time:
            stats.message_start_time = t0
        stats.message_end_time = max(stats.message_end_time, t1)
        stats.message_count += n
        if cb.num_messages == 0 or t0 < cb.message_start_time:
            cb.message_start_time = t0
        cb.message_end_time = max(cb.message_end_time, t1)
        cb.num_messages += n
        # the message index entries, channel by channel (one sort and one table; each channel's rows a slice of it)
        order = np.argsort(channel_ids, kind="stable")
        by_channel = channel_ids[order]
        entries = np.empty((n, 2), np.uint64)
        entries[:, 0] = times_ns[order]
        entries[:, 1] = offsets[order] + base
        cids, starts, counts = np.unique(by_channel, return_index=True, return_counts=True)
        for cid, i0, count in zip(cids.tolist(), starts.tolist(), counts.tolist()):
            stats.channel_message_counts[cid] += count
            idx = cb.message_indices.get(cid)
            if idx is None:
                idx = cb.message_indices[cid] = _BlockMessageIndex(cid)
            block_entries = entries[i0 : i0 + count]
            if isinstance(idx, _BlockMessageIndex):
                idx.blocks.append(block_entries)
            else:  # the library's own index, begun by add_message in this chunk
                idx.records.extend((int(a), int(b)) for a, b in block_entries.tolist())
        self._Writer__maybe_finalize_chunk()

    def add_chunk(self, block: bytes, offsets: np.ndarray, times_ns: np.ndarray, channel_ids: np.ndarray, compressed: bytes | None) -> None:
        """Records (as for ``add_records``) that make one chunk of their own, already compressed by
        ``compress_chunk`` on another thread: the writer's thread then only appends and indexes them, so
        compression runs beside it (on two cores, the encoder threads compress while the writer writes).

        The chunk is the library's own: its ``__finalize_chunk`` writes the chunk, its CRC and indexes
        and, when it asks for the data compressed, gets ``compressed`` if the data is exactly ``block``
        (``_ZstdAtLevel.compress``). What the chunk builder holds already goes first, as a chunk of its
        own. If the data differs (schema or channel records still pending before the block) or the
        internals are missing, the data is compressed as usual: the file is the same, only slower to write.
        """
        finalize = getattr(self, "_Writer__finalize_chunk", None)
        if finalize is None or compressed is None:
            self.add_records(block, offsets, times_ns, channel_ids)
            return
        finalize()
        _AHEAD.chunk = (block, compressed)
        try:
            self.add_records(block, offsets, times_ns, channel_ids)
            finalize()
        finally:
            _AHEAD.chunk = None
