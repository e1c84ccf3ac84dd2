"""Tables for analysis: a run's time series and a batch's rows, as Parquet (pyarrow) and CSV.

Column names carry the unit (``spd_engine_radps``), as everywhere in hdpt; in Parquet each
field's metadata also holds ``unit`` and ``description``, so pandas or polars users can read them
back (``pq.read_schema(path).field("fuel_rate_kgps").metadata``).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hdpt import stop
from hdpt.io import atomic
from hdpt.sim.layout import LOG, LOGC, log_columns, topics

FORMATS = ("parquet", "csv")


def _pa():
    import pyarrow as pa
    import pyarrow.parquet as pq

    return pa, pq


def timeseries_table(log: np.ndarray, clutches: Sequence[str]):
    """The log array of a run as a pyarrow Table: one named column per log column, flags and gears as
    integers, the unit and description of each in its field metadata."""
    pa, _ = _pa()
    cols = log_columns(tuple(clutches))
    meta = [(m.kind, m.description) for m in LOG] + [(m.kind, m.description) for _c in clutches for m in LOGC]
    if log.ndim != 2 or log.shape[1] != len(cols):
        raise ValueError(f"a log of {len(cols)} columns was expected, got shape {log.shape}")
    arrays, fields = [], []
    for k, ((name, unit), (kind, desc)) in enumerate(zip(cols, meta)):
        col = log[:, k]
        if kind == "integer":
            missing = ~np.isfinite(col)  # a field the log does not have: null, not a cast of NaN
            arr = pa.array(np.where(missing, 0.0, np.rint(np.where(missing, 0.0, col))).astype(np.int64), mask=missing)
        else:
            arr = pa.array(np.ascontiguousarray(col, dtype=np.float64))
        arrays.append(arr)
        fields.append(pa.field(name, arr.type, metadata={"unit": unit, "description": desc}))
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields, metadata={"source": "hdpt log", "time_column": "time_s"}))


def write_timeseries(table, path: Path, fmt: str) -> Path:
    """``table`` as ``path`` (Parquet with zstd, or CSV), written atomically."""
    pa, pq = _pa()
    if fmt not in FORMATS:
        raise ValueError(f"format {fmt!r} is not one of {', '.join(FORMATS)}")
    atomic.check_target(path)
    tmp = atomic.temp_path(path)
    try:
        if fmt == "parquet":
            pq.write_table(table, tmp, compression="zstd")
        else:
            import pyarrow.csv as pacsv

            pacsv.write_csv(table, tmp)
        atomic.commit(tmp, path)
    finally:
        atomic.discard(tmp)
    return path


def _column_type(values: list[Any]):
    pa, _ = _pa()
    present = [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    if present and all(isinstance(v, bool) for v in present):
        return pa.bool_()
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.int64()
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in present):
        return pa.float64()
    return pa.string()


def rows_table(rows: list[dict[str, Any]], first: Iterable[str] = ()):
    """Rows of dicts as a typed pyarrow Table: the ``first`` columns, then every other key in first-seen order."""
    pa, _ = _pa()
    names: list[str] = list(first)
    seen = set(names)
    for r in rows:
        for k in r:
            if k not in seen:
                seen.add(k)
                names.append(k)
    arrays, fields = [], []
    for n in names:
        vals = [r.get(n) for r in rows]
        t = _column_type(vals)
        if t == pa.string():
            vals = [None if v is None else str(v) for v in vals]
        elif t == pa.float64():
            vals = [None if v is None else float(v) for v in vals]
        arr = pa.array(vals, type=t)
        arrays.append(arr)
        fields.append(pa.field(n, t))
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


def write_table(rows: list[dict[str, Any]], stem: Path, first: Iterable[str] = ()) -> list[Path]:
    """``stem.parquet`` and ``stem.csv`` of the rows (same columns, same order), each written atomically."""
    table = rows_table(rows, first)
    pq_path = stem.with_name(stem.name + ".parquet")
    csv_path = stem.with_name(stem.name + ".csv")
    write_timeseries(table, pq_path, "parquet")
    atomic.check_target(csv_path)
    tmp = atomic.temp_path(csv_path)
    try:
        with tmp.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(table.column_names)
            for r in rows:
                w.writerow(["" if r.get(n) is None else r.get(n) for n in table.column_names])
        atomic.commit(tmp, csv_path)
    finally:
        atomic.discard(tmp)
    return [pq_path, csv_path]


def read_log(path: Path, topics=("/driver", "/engine", "/vehicle", "/fuel", "/gearbox")) -> tuple[dict, dict]:
    """Columns per topic ({topic: {field: array}}) and the JSON attachments of an hdpt log."""
    from mcap.reader import make_reader

    from hdpt.io.decode import read_numbers

    fast = read_numbers(Path(path), tuple(topics))
    if fast is not None:
        return fast

    cols: dict[str, dict[str, list]] = {t: {} for t in topics}
    with Path(path).open("rb") as fh:
        reader = make_reader(fh)
        for n, (_, channel, msg) in enumerate(reader.iter_messages(topics=list(topics))):
            if n % 100_000 == 0:
                stop.check()  # a SIGTERM ends a long read like Ctrl-C
            d = json.loads(msg.data)
            tgt = cols[channel.topic]
            for k, v in d.items():
                if isinstance(v, dict):
                    for c, inner in v.items():
                        for f, x in inner.items():
                            tgt.setdefault(f"{k}.{c}.{f}", []).append(x)
                else:
                    tgt.setdefault(k, []).append(v)
        attachments = {a.name: json.loads(a.data) for a in reader.iter_attachments() if a.media_type == "application/json"}
    return {t: {k: np.asarray(v) for k, v in d.items()} for t, d in cols.items()}, attachments


def log_from_mcap(path: Path) -> tuple[np.ndarray, tuple[str, ...], dict]:
    """An hdpt run's MCAP log back as the log array (the columns of ``log_columns``), its clutch names and
    the JSON attachments. Values are those of the log: 7 significant digits, times to the microsecond."""
    cols, att = read_log(path, tuple(topics()))
    clutches = tuple(att.get("vehicle.json", {}).get("gearbox", {}).get("clutches", {}))
    t = cols["/vehicle"].get("t_s")
    if t is None or not len(t):
        raise ValueError(f"{path}: no /vehicle messages — is this an hdpt log?")
    names = log_columns(clutches)
    out = np.empty((len(t), len(names)))
    for k, m in enumerate(LOG):
        src = cols[m.topic] if m.topic else None
        if m == LOG.time_s:
            out[:, k] = t
        elif src is None or m.json_name not in src or len(src[m.json_name]) != len(t):
            out[:, k] = np.nan
        else:
            out[:, k] = src[m.json_name]
    g = cols["/gearbox"]
    for i, c in enumerate(clutches):
        for j, mc in enumerate(LOGC):
            v = g.get(f"clutches.{c}.{mc.json_name}")
            out[:, len(LOG) + i * len(LOGC) + j] = v if v is not None and len(v) == len(t) else np.nan
    return out, clutches, att
