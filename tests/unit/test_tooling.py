"""The installed numba and mcap lie within the bounds that pyproject.toml declares, and the private
internals hdpt relies on are still there in them: numba's ``_nrt=False`` option of ``njit`` and
its cache index layout (hdpt/_jit_cache.py), the mcap Writer's chunk builder and statistics that
``hdpt.io.mcap_writer.FastWriter`` appends to. A new release that breaks one of them fails here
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

    from hdpt.io.mcap_writer import FastWriter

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


def test_mcap_compresses_chunks_at_hdpts_zstd_level():
    """mcap.writer compresses through its module attribute ``zstandard``, which hdpt.io.mcap_writer
    wraps to set the level: the chunks of a written file are level-1 frames that mcap reads back."""
    import mcap.writer
    import zstandard
    from mcap.reader import make_reader
    from mcap.writer import CompressionType

    from hdpt.io.mcap_writer import ZSTD_LEVEL, FastWriter, _ZstdAtLevel

    assert isinstance(mcap.writer.zstandard, _ZstdAtLevel), "mcap.writer has no module attribute zstandard any more"
    calls = []
    real = mcap.writer.zstandard._module
    mcap.writer.zstandard._module = type("Spy", (), {"compress": staticmethod(lambda d, level: calls.append(level) or real.compress(d, level=level))})
    try:
        out = io.BytesIO()
        w = FastWriter(out, compression=CompressionType.ZSTD)
        w.start(profile="", library="test")
        sid = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
        cid = w.register_channel(topic="/t", message_encoding="json", schema_id=sid)
        for k in range(50):
            w.add_message(cid, log_time=k, data=b'{"x":%d}' % k, publish_time=k)
        w.finish()
    finally:
        mcap.writer.zstandard._module = real
    assert calls == [ZSTD_LEVEL] == [1]
    assert [m.data for _, _, m in make_reader(io.BytesIO(out.getvalue())).iter_messages()] == [b'{"x":%d}' % k for k in range(50)]
    assert zstandard.compress(b"x" * 1000, level=1) == real.compress(b"x" * 1000, level=ZSTD_LEVEL)


def test_fastwriter_bulk_path_writes_what_the_library_writes(monkeypatch):
    """The same messages through the library's add_message and through FastWriter.add_records
    give the same file, byte for byte: chunk, message indexes, statistics and summary."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    from hdpt.io.mcap_writer import FastWriter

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


def test_a_chunk_compressed_ahead_is_the_chunk_the_library_writes(monkeypatch):
    """FastWriter.add_chunk takes a block compressed on another thread (compress_chunk): the file is
    byte for byte the library's, with the pending message as a chunk of its own before it, and the
    writer's thread compresses only that pending chunk (mutation: ignoring the block compressed ahead
    compresses twice)."""
    import mcap.writer
    from mcap.writer import CompressionType, Writer

    from hdpt.io.mcap_writer import FastWriter, compress_chunk

    n = 60
    times = 2_000_000_000 + 10_000_000 * np.arange(n + 1, dtype=np.int64)

    def write(bulk: bool) -> tuple[bytes, int]:
        out = io.BytesIO()
        w = (FastWriter if bulk else Writer)(out, compression=CompressionType.ZSTD)
        w.start(profile="", library="test")
        sid = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
        cid = w.register_channel(topic="/t", message_encoding="json", schema_id=sid)
        w.add_message(cid, log_time=int(times[0]), data=b'{"first":1}', publish_time=int(times[0]))
        cids = np.full(n, cid, np.int64)
        block, offsets = _records(cids, times[1:])
        calls = []
        real = mcap.writer.zstandard._module
        spy = type("Spy", (), {"compress": staticmethod(lambda d, level: calls.append(len(d)) or real.compress(d, level=level))})
        if bulk:
            packed = compress_chunk(block)
            with monkeypatch.context() as m:
                m.setattr(mcap.writer.zstandard, "_module", spy)
                w.add_chunk(block, offsets, times[1:], cids, packed)
        else:
            w.flush()
            with monkeypatch.context() as m:
                m.setattr(mcap.writer.zstandard, "_module", spy)
                for seq, t in enumerate(times[1:].tolist()):
                    w.add_message(cid, log_time=t, data=b'{"x":%d}' % seq, publish_time=t, sequence=seq)
                w.flush()
        w.finish()
        return out.getvalue(), len(calls)

    (library, _), (bulk, compressed_on_writer) = write(False), write(True)
    assert bulk == library
    assert compressed_on_writer == 1  # the pending first message's chunk; the block's came compressed


def test_a_chunk_compressed_ahead_is_not_used_when_other_records_precede_it():
    """Schemas and channels still in the chunk builder (no message yet) go into the block's chunk, so
    its data is no longer the block compressed ahead: it is compressed as usual. Given a wrong
    compressed block on purpose, the file must still read back whole (mutation: using what was
    compressed ahead without comparing the data fails it)."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType

    from hdpt.io.mcap_writer import FastWriter

    out = io.BytesIO()
    w = FastWriter(out, compression=CompressionType.ZSTD)
    w.start(profile="", library="test")
    sid = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
    cid = w.register_channel(topic="/t", message_encoding="json", schema_id=sid)
    times = 10**9 + np.arange(5, dtype=np.int64)
    block, offsets = _records(np.full(5, cid), times)
    w.add_chunk(block, offsets, times, np.full(5, cid, np.int64), b"not the block compressed")
    w.finish()
    got = [m.data for _, _, m in make_reader(io.BytesIO(out.getvalue())).iter_messages()]
    assert got == [b'{"x":%d}' % k for k in range(5)]


# ----------------------------------------------------------------------------- hdpt.units

PAIRS = [
    ("rpm_to_radps", "radps_to_rpm", "RPM"),
    ("mph_to_mps", "mps_to_mph", "MPH"),
    ("kmh_to_mps", "mps_to_kmh", "KMH"),
    ("bar_to_pa", "pa_to_bar", "BAR"),
    ("kw_to_w", "w_to_kw", "KW"),
    ("kwh_to_j", "j_to_kwh", "KWH"),
    ("pct_to_frac", "frac_to_pct", "PERCENT"),
    ("deg_to_rad", "rad_to_deg", "DEGREE"),
    ("per_h_to_per_s", "per_s_to_per_h", None),
    ("ms_to_s", "s_to_ms", "MS"),
    ("km_to_m", "m_to_km", "KM"),
    ("g_to_kg", "kg_to_g", "GRAM"),
    ("g_per_kwh_to_kg_per_j", "kg_per_j_to_g_per_kwh", "G_PER_KWH"),
]


@pytest.mark.parametrize("to_si, from_si, unit", PAIRS, ids=[p[0] for p in PAIRS])
def test_units_round_trip_and_agree_with_the_constant(to_si, from_si, unit):
    from hdpt import units

    f, g = getattr(units, to_si), getattr(units, from_si)
    xs = np.array([-1234.5, -1.0, 0.0, 1e-9, 0.3, 1.0, 7.25, 600.0, 2100.0, 1e6])
    assert g(f(xs)) == pytest.approx(xs, rel=1e-15, abs=0.0)
    assert f(g(xs)) == pytest.approx(xs, rel=1e-15, abs=0.0)
    assert [f(float(x)) for x in xs] == f(xs).tolist()  # floats and arrays alike
    if unit is not None:
        assert f(xs) == pytest.approx(xs * getattr(units, unit), rel=1e-15, abs=0.0)


def test_units_known_values():
    import math

    from hdpt import units as u

    assert u.mph_to_mps(1.0) == 0.44704 == u.MPH  # exact by definition
    assert u.mph_to_mps(60.0) == pytest.approx(26.8224, rel=1e-15)
    assert u.kmh_to_mps(36.0) == 10.0 and u.mps_to_kmh(10.0) == 36.0
    assert u.MPH * u.HOUR / u.KM == pytest.approx(u.KM_PER_MILE, rel=1e-15)  # 1 mph = 1.609344 km/h
    assert u.rpm_to_radps(60.0) == pytest.approx(2 * math.pi, rel=1e-15)  # one revolution per second
    assert u.radps_to_rpm(math.pi) == pytest.approx(30.0, rel=1e-15)
    assert u.bar_to_pa(13.0) == 1.3e6 and u.pa_to_bar(2.5e5) == 2.5
    assert u.kw_to_w(290.0) == 290e3 and u.w_to_kw(1500.0) == 1.5
    assert u.j_to_kwh(3.6e6) == 1.0 and u.j_to_kj(2500.0) == 2.5
    assert u.pct_to_frac(50.0) == 0.5 and u.frac_to_pct(0.25) == 25.0
    assert u.deg_to_rad(65.0) == math.radians(65.0) and u.rad_to_deg(1.0) == math.degrees(1.0)
    assert u.deg_to_rad(180.0) == pytest.approx(math.pi, rel=1e-15)
    assert u.per_s_to_per_h(0.01) == pytest.approx(36.0, rel=1e-15)  # fuel 0.01 kg/s = 36 kg/h
    assert u.s_to_ms(1e-3) == 1.0 and u.ms_to_s(5.0) == 0.005
    assert u.m_to_km(1609.344) == u.KM_PER_MILE and u.km_to_miles(u.KM_PER_MILE) == 1.0
    assert u.l_to_us_gallons(u.L_PER_US_GALLON) == 1.0
    assert u.kg_to_g(1.5) == 1500.0 and u.g_to_kg(832.0) == 0.832
    # BSFC: 200 g/kWh is 200 g per 3.6 MJ
    assert u.g_per_kwh_to_kg_per_j(200.0) == pytest.approx(0.2 / 3.6e6, rel=1e-15)


def test_units_match_the_constants_of_hdpt_compile():
    """hdpt.compile (being rewritten) still defines its own; until it imports them, they must agree exactly."""
    from hdpt import compile as c
    from hdpt import units as u

    assert (c.RPM, c.MPH, c.BAR) == (u.RPM, u.MPH, u.BAR)


def test_hdpt_functions_cache_in_hdpts_own_folder_and_no_environment_is_set():
    """The cache locator (hdpt._jit_cache.install) answers for hdpt's functions only, sets no env."""
    import os

    from hdpt import _jit_cache
    from hdpt.sim import kernel as K

    if "NUMBA_CACHE_DIR" in os.environ:
        pytest.skip("NUMBA_CACHE_DIR set: numba's own choice is used")
    cache_path = str(K.run_segment._cache._cache_path)  # numba imported, hdpt's functions made dispatchers (hdpt._jit)
    folder = _jit_cache.active_folder()
    assert folder is not None and folder.name == f"numba-{_jit_cache.source_hash()}"
    assert cache_path.startswith(str(folder))
    assert "NUMBA_CACHE_DIR" not in os.environ

    from numba import njit

    def foreign(x):
        return x + 1

    foreign.__module__ = "somebody_else"
    f = njit(cache=True)(foreign)
    assert not str(f._cache._cache_path).startswith(str(folder))  # another library's function: numba's own place


@pytest.mark.parametrize(
    ("t", "text"),
    [(0.0, b"0"), (150000.12, b"150000.12"), (1000.0005, b"1000.0005"), (83041.98, b"83041.98"), (0.02, b"0.02"), (-1.5, b"-1.5")],
)
def test_log_times_are_written_to_the_microsecond(t, text):
    """7 significant digits would repeat log times beyond 1000 s at 50 Hz: the time column keeps µs."""
    from hdpt.io.encode import put_time

    buf = np.zeros(64, np.uint8)
    n = put_time(buf, 0, t)
    assert bytes(buf[:n]) == text


def test_threads_that_meet_a_damaged_cache_at_once_clear_it_once(tmp_path, monkeypatch):
    """Two threads (the log's encoders) find the cache damaged together: one folder deletion, both retry."""
    import threading

    from hdpt import _jit_cache

    folder = tmp_path / "numba-x"
    folder.mkdir()
    (folder / "damaged.nbi").write_bytes(b"junk")
    monkeypatch.setattr(_jit_cache, "active_folder", lambda: folder)
    monkeypatch.setattr(_jit_cache, "from_damaged_cache", lambda exc: True)
    removed = []
    real_rmtree = _jit_cache.shutil.rmtree
    monkeypatch.setattr(_jit_cache.shutil, "rmtree", lambda p, **k: (removed.append(p), real_rmtree(p, **k)))
    both_failed = threading.Barrier(2)
    calls: list[str] = []

    def fn(name):
        calls.append(name)
        if calls.count(name) == 1:  # each thread's first call meets the damage, and they meet it together
            both_failed.wait(timeout=10)
            raise EOFError("a truncated index")
        return name

    out: dict[str, str] = {}
    threads = [threading.Thread(target=lambda n=n: out.__setitem__(n, _jit_cache.call_rebuilding(fn, n))) for n in ("a", "b")]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=20)
    assert out == {"a": "a", "b": "b"} and removed == [folder] and folder.is_dir() and not any(folder.iterdir())


def test_only_entry_points_take_the_whole_simparams_without_being_inlined():
    """A compiled function that takes ``P`` (SimParams) and is called from the kernel must be ``inlined``: a call
    passes every member of ``P`` as an argument (each array as its pointer, shape and strides), about 300 ns,
    which made adaptive stepping a fifth slower while three helpers were ``compiled`` (CHANGELOG 0.5.0). Only the
    entry points Python calls (``hdpt._aot.EXPORTS``) may take ``P`` as compiled functions of their own."""
    import inspect

    import hdpt.sim.control  # noqa: F401  (registers its compiled functions)
    import hdpt.sim.kernel  # noqa: F401
    from hdpt import _aot, _jit

    entry = {(mod, attr) for mod, attr, _ in _aot.EXPORTS.values()}
    offenders = [
        f"{d.__module__}.{d.__name__}"
        for d in _jit._REGISTRY
        if d.kind != "inlined" and next(iter(inspect.signature(d.py_func).parameters), None) == "P" and (d.__module__, d.__name__) not in entry
    ]
    assert offenders == []
