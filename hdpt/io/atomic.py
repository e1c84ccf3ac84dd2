"""Write outputs under a temporary name and rename them into place only when complete."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from hdpt.errors import UsageError


def check_writable(out_dir: Path) -> None:
    """Fail before simulating if the output directory cannot be created or written."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot create output directory {out_dir}: {exc.strerror or exc}") from None
    if not out_dir.is_dir():
        raise UsageError(f"output path {out_dir} exists and is not a directory")
    try:
        fd, probe = tempfile.mkstemp(prefix=".hdpt-probe-", dir=out_dir)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UsageError(f"output directory {out_dir} is not writable: {exc.strerror or exc}") from None


def temp_path(final: Path) -> Path:
    return final.with_name(f".{final.name}.partial-{os.getpid()}")


def commit(tmp: Path, final: Path) -> None:
    os.replace(tmp, final)


def discard(*paths: Path) -> None:
    for p in paths:
        try:
            p.unlink()
        except FileNotFoundError:
            pass
