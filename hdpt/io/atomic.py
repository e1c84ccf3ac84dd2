"""Write outputs under a temporary name and rename them into place only when complete."""

from __future__ import annotations

import csv
import json
import os
import shutil
import stat
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path

from hdpt.errors import OutputError

CREATED_DIRS: list[Path] = []  # folders check_writable made, deepest first per call, in the TRACK["pid"] process
TRACK: dict[str, int | None] = {"pid": None}  # the command line's process, for its one command (not the Python API, not workers)


def remove_created_dirs() -> None:
    """Remove the folders ``check_writable`` made that are still empty (a command that failed before
    writing anything leaves no empty output folders behind)."""
    while CREATED_DIRS:
        try:
            CREATED_DIRS.pop(0).rmdir()
        except OSError:  # not empty (something was written) or gone: keep it
            pass


def check_writable(out_dir: Path, needed_bytes: int = 0) -> None:
    """Fail before simulating if the output directory cannot be created, written, or holds too little space."""
    missing = []
    for d in (out_dir, *out_dir.parents):
        if d.exists() or d.is_symlink():
            break
        missing.append(d)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        if TRACK["pid"] == os.getpid():
            CREATED_DIRS.extend(missing)
    except FileExistsError:
        raise OutputError(f"output path {out_dir} exists and is not a directory") from None
    except OSError as exc:
        raise OutputError(f"cannot create output directory {out_dir}: {exc.strerror or exc}") from None
    if not out_dir.is_dir():
        raise OutputError(f"output path {out_dir} exists and is not a directory")
    try:
        fd, probe = tempfile.mkstemp(prefix=".hdpt-probe-", dir=out_dir)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"output directory {out_dir} is not writable: {exc.strerror or exc}") from None
    if needed_bytes:
        free = shutil.disk_usage(out_dir).free
        if free < needed_bytes:
            raise OutputError(
                f"output directory {out_dir} has {free / 1e6:.0f} MB free; this run needs about "
                f"{needed_bytes / 1e6:.0f} MB (lower --log-rate-hz or use --no-log)"
            )


def temp_path(final: Path) -> Path:
    return final.with_name(f".{final.name}.partial-{os.getpid()}")


def check_target(final: Path) -> None:
    """An output may replace a regular file, never a folder, a device, a fifo or a socket."""
    try:
        st = os.stat(final)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise OutputError(f"cannot use output {final}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise OutputError(f"output {final} exists and is not a regular file; it is not replaced")


def commit(tmp: Path, final: Path) -> None:
    check_target(final)
    os.replace(tmp, final)


def discard(*paths: Path) -> None:
    """Remove temporary files; never raises (it runs while another error is on its way out)."""
    for p in paths:
        try:
            p.unlink()
        except OSError:
            pass


def write_text(path: Path, text: str) -> None:
    """``path`` holds ``text`` completely, or is left as it was."""
    check_target(path)
    tmp = temp_path(path)
    try:
        tmp.write_text(text)
        commit(tmp, path)
    finally:
        discard(tmp)


def write_texts(items: Sequence[tuple[Path, str]]) -> None:
    """Several files, all or none. Each text goes to a temporary file beside its target first; only when
    all are written are they put in place, each target's old file (or symlink) moved aside first, and
    if putting one in place fails, the old ones are moved back, themselves (inode, mode, link), and the
    new ones removed. A full disk half-way changes nothing."""
    tmps: list[Path] = []
    moved: list[tuple[Path, Path | None]] = []  # (target, its old file moved aside, or None: it had none)
    try:
        for path, text in items:
            check_target(path)
            tmps.append(temp_path(path))
            tmps[-1].write_text(text)
        try:
            for (path, _), tmp in zip(items, tmps):
                check_target(path)
                aside = path.with_name(f".{path.name}.replaced-{os.getpid()}") if os.path.lexists(path) else None
                if aside is not None:
                    os.replace(path, aside)
                moved.append((path, aside))
                os.replace(tmp, path)
        except BaseException:
            for path, aside in reversed(moved):
                try:
                    if aside is not None:
                        os.replace(aside, path)
                    elif os.path.lexists(path):
                        path.unlink()
                except OSError:
                    pass
            raise
        discard(*(aside for _, aside in moved if aside is not None))
    finally:
        discard(*tmps)


def write_json(path: Path, obj: dict) -> None:
    """A JSON document (no NaN or infinity), written atomically."""
    write_text(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")


def write_csv(path: Path, rows: Iterable[dict]) -> None:
    """Rows of dicts with the first row's keys as the header, written atomically."""
    rows = list(rows)
    check_target(path)
    tmp = temp_path(path)
    try:
        with tmp.open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else [])
            w.writeheader()
            w.writerows(rows)
        commit(tmp, path)
    finally:
        discard(tmp)
