"""The compiled reader of hdpt's MCAP logs on hostile numbers: no hang, no overflow, the right values."""

from __future__ import annotations

import struct
import time

import numpy as np

from hdpt.io.decode import scan_chunk


def _record(channel: int, log_time: int, data: bytes) -> bytes:
    body = struct.pack("<HIQQ", channel, 0, log_time, log_time) + data
    return struct.pack("<BQ", 0x05, len(body)) + body


def _scan(data: bytes):
    buf = np.frombuffer(_record(1, 7, data), np.uint8)
    wanted = np.array([False, True])
    values = np.empty(64)
    mc, mt, mf, mb = (np.empty(8, np.int64) for _ in range(4))
    nv, nm = scan_chunk(buf, wanted, values, 0, mc, mt, mf, mb, 0)
    return values[:nv], nm, mt[:nm]


def test_ordinary_numbers_and_keys_with_digits():
    vals, nm, times = _scan(b'{"t_s":12.5,"clutches":{"C1":{"pressure_pa":-1.5e5}},"gear":3}')
    assert nm == 1 and times[0] == 7
    assert vals.tolist() == [12.5, -150000.0, 3.0]


def test_hostile_numbers_end_at_once_with_inf_zero_or_the_rounded_value():
    t0 = time.monotonic()
    vals, nm, _ = _scan(b'{"a":1e99999999999999999,"b":-0.000123456789012345678901,"c":12345678901234567890123,"d":1e-99999,"e":5e}')
    assert time.monotonic() - t0 < 2.0
    assert vals[0] == np.inf and vals[3] == 0.0 and vals[4] == 5.0
    assert vals[1] == -0.00012345678901234568 or abs(vals[1] / -0.000123456789012345678901 - 1) < 1e-15
    assert abs(vals[2] / 12345678901234567890123 - 1) < 1e-15
