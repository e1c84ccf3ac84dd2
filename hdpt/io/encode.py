"""Compiled encoding of log rows into MCAP Message records with JSON payloads.

Formatting 4 million floats in Python costs more than the whole simulation, so each row's
messages are written here, in numba, straight into a byte buffer: the record header of the MCAP
spec (opcode 0x05, length, channel id, sequence, log time, publish time) followed by the JSON
text. Numbers are written with 7 significant digits, integers as integers, times to the microsecond.
"""

from __future__ import annotations

import math

import numpy as np

from hdpt._jit import inlined, released

_POW10 = np.array([float(f"1e{k}") for k in range(-310, 310)])  # _POW10[k + 310] = 10**k (inf above 1e308)
_POW10_OFFSET = 310

KIND_NUMBER = 0
KIND_INTEGER = 1
KIND_TIME = 2  # seconds with microsecond resolution: 7 significant digits would repeat times beyond 1000 s
HEADER_BYTES = 31  # 1 opcode + 8 length + 2 channel + 4 sequence + 8 log time + 8 publish time


@inlined
def _put_u64(buf, pos, v):
    for i in range(8):
        buf[pos + i] = (v >> (8 * i)) & 0xFF


@inlined
def _put_int(buf, pos, v):
    if v < 0:
        buf[pos] = 45  # '-'
        pos += 1
        v = -v
    if v == 0:
        buf[pos] = 48
        return pos + 1
    n = 0
    tmp = v
    while tmp > 0:
        tmp //= 10
        n += 1
    for i in range(n - 1, -1, -1):
        buf[pos + i] = 48 + v % 10
        v //= 10
    return pos + n


@inlined
def put_time(buf, pos, x):
    """Write seconds as a JSON number to the microsecond (trailing zeros dropped)."""
    us = np.int64(np.round(x * 1e6))
    if us < 0:
        buf[pos] = 45
        pos += 1
        us = -us
    pos = _put_int(buf, pos, us // 1_000_000)
    frac = us % 1_000_000
    if frac == 0:
        return pos
    nd = 6
    while frac % 10 == 0:
        frac //= 10
        nd -= 1
    buf[pos] = 46  # '.'
    pos += 1
    for i in range(nd - 1, -1, -1):
        buf[pos + i] = 48 + frac % 10
        frac //= 10
    return pos + nd


@inlined
def put_number(buf, pos, x):
    """Write a finite float as a JSON number with 7 significant digits; returns the new position."""
    if abs(x) < 1e-300:  # zero, and subnormals far below any physical value here
        buf[pos] = 48
        return pos + 1
    if x < 0.0:
        buf[pos] = 45
        pos += 1
        x = -x
    # decimal exponent from the binary one, corrected against the table of powers of ten
    e = int(math.floor((math.frexp(x)[1] - 1) * 0.30102999566398120))
    if x >= _POW10[e + 1 + _POW10_OFFSET]:
        e += 1
    elif x < _POW10[e + _POW10_OFFSET]:
        e -= 1
    m = int(np.round(x / _POW10[e - 6 + _POW10_OFFSET]))
    if m >= 10_000_000:
        m //= 10
        e += 1
    elif m < 1_000_000:
        m *= 10
        e -= 1
    nd = 7  # significant digits left after stripping trailing zeros
    while nd > 1 and m % 10 == 0:
        m //= 10
        nd -= 1
    if -5 <= e < 15:
        if e < 0:
            buf[pos] = 48
            buf[pos + 1] = 46
            pos += 2
            for _ in range(-e - 1):
                buf[pos] = 48
                pos += 1
            return _put_digits(buf, pos, m, nd)
        if nd <= e + 1:
            pos = _put_digits(buf, pos, m, nd)
            for _ in range(e + 1 - nd):
                buf[pos] = 48
                pos += 1
            return pos
        return _put_digits_point(buf, pos, m, nd, e + 1)
    pos = _put_digits_point(buf, pos, m, nd, 1)
    buf[pos] = 101  # 'e'
    return _put_int(buf, pos + 1, e)


@inlined
def _put_literal(buf, pos, lit, lit_off, li):
    """Copy literal ``li`` (``lit[lit_off[li]:lit_off[li + 1]]``) to ``buf`` at ``pos``; returns the new position.

    The indices are unsigned: with signed ones numba guards every access for a negative index
    (Python's wraparound), which keeps LLVM from turning the loop into a block copy. A quarter of
    the encoder's time (0.30 → 0.22 s for the 50 Hz FTP-75 log's 154 MB on one thread here).
    """
    a0 = np.uint64(lit_off[li])
    n = np.uint64(lit_off[li + 1]) - a0
    p0 = np.uint64(pos)
    for b in range(n):
        buf[p0 + b] = lit[a0 + b]
    return pos + np.int64(n)


@inlined
def _put_digits_point(buf, pos, v, n, whole):
    """Write v as exactly n digits with a decimal point after the first ``whole`` of them (none if
    ``whole >= n``); returns the new position. Divides by the constant 10 only."""
    end = pos + n + (1 if whole < n else 0)
    p = np.uint64(end)
    frac = n - whole
    for i in range(n):
        if i == frac and frac > 0:
            p -= np.uint64(1)
            buf[p] = 46  # '.'
        p -= np.uint64(1)
        buf[p] = 48 + v % 10
        v //= 10
    return end


@inlined
def _put_digits(buf, pos, v, n):
    """Write v as exactly n digits (leading zeros kept)."""
    for i in range(n - 1, -1, -1):
        buf[pos + i] = 48 + v % 10
        v //= 10
    return pos + n


@released
def encode_rows(rows, time_col, start_ns, seq0, channel_ids, ch_first, cols, kinds, lit, lit_off, buf, rec_off, rec_ns):
    """Encode every row as one Message record per channel.

    Channel k's JSON is lit[k0] num lit[k0+1] num ... lit[k1] with slots k0..k1-1 = ch_first[k]..
    ch_first[k+1]-1 (slot j takes rows[:, cols[j]] formatted by kinds[j], after literal j+k).
    Returns (bytes written, count of non-finite values met); on a non-finite value the caller
    must not write the buffer.
    """
    pos = 0
    nch = channel_ids.shape[0]
    bad = 0
    for r in range(rows.shape[0]):
        ns = start_ns + np.int64(np.round(rows[r, time_col] * 1e9))
        for k in range(nch):
            start = pos
            rec_off[r * nch + k] = start
            rec_ns[r] = ns
            buf[pos] = 0x05
            cid = channel_ids[k]
            buf[pos + 9] = cid & 0xFF
            buf[pos + 10] = (cid >> 8) & 0xFF
            seq = seq0 + r
            for i in range(4):
                buf[pos + 11 + i] = (seq >> (8 * i)) & 0xFF
            _put_u64(buf, pos + 15, ns)
            _put_u64(buf, pos + 23, ns)
            pos += HEADER_BYTES
            for j in range(ch_first[k], ch_first[k + 1]):
                pos = _put_literal(buf, pos, lit, lit_off, j + k)
                v = rows[r, cols[j]]
                if not np.isfinite(v):
                    bad += 1
                    v = 0.0
                if kinds[j] == KIND_INTEGER:
                    pos = _put_int(buf, pos, np.int64(np.round(v)))
                elif kinds[j] == KIND_TIME:
                    pos = put_time(buf, pos, v)
                else:
                    pos = put_number(buf, pos, v)
            pos = _put_literal(buf, pos, lit, lit_off, ch_first[k + 1] + k)
            _put_u64(buf, start + 1, pos - start - 9)
    return pos, bad
