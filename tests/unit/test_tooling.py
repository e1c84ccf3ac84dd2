"""The installed numba and mcap lie within the bounds that pyproject.toml declares, and the private
internals hdpt relies on are still there in them: numba's ``_nrt=False`` option of ``njit`` and
its cache index layout (hdpt/_jit_cache.py), the mcap Writer's chunk builder and statistics that
``hdpt.io.mcap_log.FastWriter`` appends to. A new release that breaks one of them fails here
by name, before it shows up as a slower run (FastWriter falls back to ``add_message``) or a
compile error in the kernel."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import textwrap
import tomllib
from collections import defaultdict
from importlib.metadata import version

import numpy as np
import pytest
from packaging.requirements import Requirement  # a dependency of pytest
from packaging.utils import canonicalize_name
from packaging.version import Version

from tests.conftest import ROOT


def _requirement(name: str) -> Requirement:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    (req,) = [r for r in map(Requirement, deps) if canonicalize_name(r.name) == name]
    return req


# ----------------------------------------------------------------------------- declared bounds


@pytest.mark.parametrize("name", ["numba", "mcap"])
def test_installed_version_within_declared_bounds(name):
    req = _requirement(name)
    assert any(s.operator in ("<", "<=", "==", "~=") for s in req.specifier), f"pyproject.toml gives {name} no upper bound"
    installed = Version(version(name))
    assert req.specifier.contains(installed, prereleases=True), f"{name} {installed} is installed, outside the tested range {req.specifier} of pyproject.toml"


# ----------------------------------------------------------------------------- numba internals


def test_numba_njit_accepts_nrt_false_and_honours_it():
    import numba

    @numba.njit(_nrt=False)
    def add_one(x):
        return x + 1

    assert add_one(41) == 42
    assert add_one.targetoptions.get("_nrt") is False

    # the flag takes effect: without the runtime an allocating function cannot compile
    @numba.njit(_nrt=False)
    def allocates(n):
        return np.zeros(n)

    with pytest.raises(numba.core.errors.TypingError):
        allocates(3)


def test_numba_cache_index_starts_with_a_version_pickle(tmp_path):
    """hdpt._jit_cache._damaged recognises a sound index (``*.nbi``) by its first pickle, numba's
    version string, followed by more data; a truncated one must be recognised as damaged."""
    from hdpt._jit_cache import _damaged

    mod = tmp_path / "cached_mod.py"
    mod.write_text(
        textwrap.dedent("""
        from numba import njit

        @njit(cache=True, _nrt=False)
        def f(x):
            return 2.0 * x
    """)
    )
    cache = tmp_path / "numba-cache"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(tmp_path)}
    code = "import cached_mod; assert cached_mod.f(1.5) == 3.0"
    r = subprocess.run([sys.executable, "-c", code], env=env, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    indexes = list(cache.rglob("*.nbi"))
    assert indexes, f"numba wrote no index file under {cache}"
    assert _damaged(cache) == []
    idx = indexes[0]
    idx.write_bytes(idx.read_bytes()[:3])
    assert _damaged(cache) == [idx]


# ----------------------------------------------------------------------------- mcap internals


def _records(channel_ids, times_ns):
    """Message records as the MCAP spec lays them out (what hdpt.io.encode writes), by mcap itself."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import Message

    rb = RecordBuilder()
    offsets = []
    for seq, (cid, t) in enumerate(zip(channel_ids, times_ns)):
        offsets.append(rb.count)
        Message(channel_id=int(cid), log_time=int(t), publish_time=int(t), sequence=seq, data=b'{"x":%d}' % seq).write(rb)
    return rb.end(), np.array(offsets, np.int64)


def test_mcap_message_record_layout_matches_hdpt_encoder():
    from hdpt.io.encode import HEADER_BYTES

    block, offsets = _records([3], [123])
    assert block[0] == 0x05  # Opcode.MESSAGE
    assert int.from_bytes(block[1:9], "little") == len(block) - 9
    assert int.from_bytes(block[9:11], "little") == 3
    assert int.from_bytes(block[11:15], "little") == 0  # the sequence FastWriter's fallback reads
    assert int.from_bytes(block[15:23], "little") == int.from_bytes(block[23:31], "little") == 123
    assert block[HEADER_BYTES:] == b'{"x":0}'


def test_mcap_writer_internals_fastwriter_relies_on():
    from mcap.writer import CompressionType

    from hdpt.io.mcap_log import FastWriter

    w = FastWriter(io.BytesIO(), compression=CompressionType.ZSTD)
    w.start(profile="", library="test")
    cb, stats = w._internals()
    assert cb is not None, "mcap.writer.Writer has no __chunk_builder any more"
    assert stats is not None, "mcap.writer.Writer has no __statistics any more"
    assert callable(getattr(w, "_Writer__maybe_finalize_chunk", None)), "mcap.writer.Writer has no __maybe_finalize_chunk any more"
    buf = cb.record_writer._buffer
    assert callable(buf.tell) and callable(buf.write)
    assert cb.count == buf.tell()  # the chunk size the writer compares with chunk_size is the buffer position
    for attr in ("num_messages", "message_start_time", "message_end_time"):
        assert isinstance(getattr(cb, attr), int), attr
    assert isinstance(cb.message_indices, dict)
    for attr in ("message_count", "message_start_time", "message_end_time"):
        assert isinstance(getattr(stats, attr), int), attr
    assert isinstance(stats.channel_message_counts, defaultdict)  # FastWriter adds to unseen channel ids


def test_fastwriter_bulk_path_writes_what_the_library_writes(monkeypatch):
    """The same messages through the library's add_message and through FastWriter.add_records
    give the same file, byte for byte: chunk, message indexes, statistics and summary."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    from hdpt.io.mcap_log import FastWriter

    n = 40
    times = 1_000_000_000 + 20_000_000 * np.arange(n, dtype=np.int64)

    def write(cls, bulk):
        out = io.BytesIO()
        w = cls(out, compression=CompressionType.ZSTD)
        w.start(profile="", library="test")
        sid = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
        ids = [w.register_channel(topic=f"/t{k}", message_encoding="json", schema_id=sid) for k in range(2)]
        cids = np.array(ids)[np.tile([0, 1], n // 2)]  # channels in ascending order of first use, as add_records indexes them
        if bulk:
            block, offsets = _records(cids, times)
            with monkeypatch.context() as m:  # the fallback would hide missing internals: forbid it
                m.setattr(w, "add_message", lambda *a, **k: pytest.fail("FastWriter fell back to add_message"))
                w.add_records(block, offsets, times, cids)
        else:
            for seq, (cid, t) in enumerate(zip(cids.tolist(), times.tolist())):
                w.add_message(cid, log_time=t, data=b'{"x":%d}' % seq, publish_time=t, sequence=seq)
        w.finish()
        return out.getvalue(), cids

    (library, cids), (bulk, _) = write(Writer, False), write(FastWriter, True)
    assert bulk == library
    reader = make_reader(io.BytesIO(bulk))
    got = [(ch.id, m.log_time, m.sequence, m.data) for _, ch, m in reader.iter_messages()]
    assert got == [(int(c), int(t), k, b'{"x":%d}' % k) for k, (c, t) in enumerate(zip(cids, times))]
    assert reader.get_summary().statistics.message_count == n
