"""The files of one run: planned before it simulates, each committed complete or not at all.

``RunFiles`` checks the output folder and both targets up front (so a bad ``--out`` fails before
any simulation), streams the MCAP log into a temporary file, and on success renames the log
first and then the summary, so that a summary always implies its log. On a numerical fault the
log up to the fault is kept as ``<stem>.fault.mcap``; on any other error nothing is left under a
final name.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO

from hdpt.errors import OutputError
from hdpt.io import atomic
from hdpt.io.events import FATAL

if TYPE_CHECKING:
    from hdpt.io.mcap_log import RunLog

LOG_BYTES_PER_ROW = 265  # measured: 24.6 MB for FTP-75's 93,700 rows at 50 Hz (zstd)


class RunFiles:
    def __init__(self, out_dir: str | Path | None, stem: str, *, write_log: bool, log_rows: int, timeseries: str | None = None) -> None:
        self.summary_path: Path | None = None
        self.mcap_path: Path | None = None
        self.timeseries_path: Path | None = None
        self.timeseries_format = timeseries
        self._tmp_log: Path | None = None
        self._stream: BinaryIO | None = None
        self.log: RunLog | None = None
        self.stem = stem
        if out_dir is None:
            return
        if not str(out_dir).strip():
            from hdpt.errors import UsageError

            raise UsageError("--out is empty: give an output folder")
        out = Path(out_dir)
        atomic.check_writable(out, needed_bytes=int(log_rows * LOG_BYTES_PER_ROW * 1.2) + 1_000_000)
        self.summary_path = out / f"{stem}.summary.json"
        if write_log:
            self.mcap_path = out / f"{stem}.mcap"
        if timeseries:
            self.timeseries_path = out / f"{stem}.timeseries.{timeseries}"
        for final in (self.summary_path, self.mcap_path, self.timeseries_path):
            if final is not None:
                atomic.check_target(final)  # before simulating: a folder in the way is found now

    def open_log(self, **run_log_args: Any) -> RunLog | None:
        """Start the MCAP log (``RunLog``'s arguments) if this run writes one."""
        if self.mcap_path is None:
            return None
        self._tmp_log = atomic.temp_path(self.mcap_path)
        self._stream = self._tmp_log.open("wb")
        from hdpt.io.mcap_log import RunLog

        self.log = RunLog(self._stream, **run_log_args)
        return self.log

    def keep_fault_log(self, time_s: float, message: str) -> Path | None:
        """End the log with the fault and keep it as ``<stem>.fault.mcap``; returns its path. An ``OSError``
        (the disk full) leaves nothing under that name."""
        if self.log is None or self.mcap_path is None or self._tmp_log is None:
            return None
        self.log.event(time_s, FATAL, message, "hdpt")
        self.log.finish({"fault": message})
        self._close(strict=True)
        fault_path = self.mcap_path.with_name(f"{self.stem}.fault.mcap")
        atomic.commit(self._tmp_log, fault_path)
        self._tmp_log = None
        return fault_path

    def commit(self, summary: dict, log_metadata: dict[str, str], timeseries: Any = None, clutches: tuple[str, ...] = ()) -> None:
        """Finish the log, write the time series and the summary, and rename them into place (the summary last)."""
        tmp_summary = atomic.temp_path(self.summary_path) if self.summary_path is not None else None
        try:
            for final in (self.summary_path, self.mcap_path, self.timeseries_path):
                if final is not None:
                    atomic.check_target(final)  # still usable (checked again: a run takes a while)
            if self.log is not None:
                self.log.finish(log_metadata)
                self._close(strict=True)
            if self.timeseries_path is not None and timeseries is not None and self.timeseries_format:
                from hdpt.io.tables import timeseries_table, write_timeseries

                write_timeseries(timeseries_table(timeseries, clutches), self.timeseries_path, self.timeseries_format)
            if tmp_summary is not None:
                tmp_summary.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
            if self.mcap_path is not None and self._tmp_log is not None:
                atomic.commit(self._tmp_log, self.mcap_path)
                self._tmp_log = None
            if self.summary_path is not None and tmp_summary is not None:
                atomic.commit(tmp_summary, self.summary_path)
                tmp_summary = None
        except OSError as exc:
            raise OutputError(f"cannot write the outputs in {(self.summary_path or Path('.')).parent}: {exc.strerror or exc}") from None
        finally:
            if tmp_summary is not None:
                atomic.discard(tmp_summary)

    def discard(self) -> None:
        """Remove whatever is not committed (never raises)."""
        self._close()
        if self._tmp_log is not None:
            atomic.discard(self._tmp_log)
            self._tmp_log = None

    def _close(self, strict: bool = False) -> None:
        """Close the log's stream. ``strict``: its last write failing (a full disk, a file-size limit) raises,
        so that a log cut short is never committed; otherwise (discarding) it is ignored."""
        if self._stream is not None:
            stream, self._stream = self._stream, None
            try:
                stream.close()
            except OSError:
                if strict:
                    raise
