"""Finding configuration files: a path, or the stem of a file in the user's project or shipped with hdpt.

The shipped vehicles, cycles, schedules and schemas are package data (``hdpt/data/``, read through
importlib.resources), so ``hdpt run hd16t --cycle ftp75`` works from any folder after ``pip install``.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from importlib import resources
from pathlib import Path

from hdpt.errors import UsageError

# the files the loaders read, and the places a stem was looked for in vain, while ``recording_reads`` is on:
# (absolute path, SHA-256 of its bytes, or None for a place that held no file) — the input cache's dependencies
_READS: ContextVar[list[tuple[str, str | None]] | None] = ContextVar("hdpt_config_reads", default=None)


@contextmanager
def recording_reads() -> Iterator[list[tuple[str, str | None]]]:
    """Record every file the configuration loaders read in this block (``hdpt.io.input_cache``)."""
    reads: list[tuple[str, str | None]] = []
    token = _READS.set(reads)
    try:
        yield reads
    finally:
        _READS.reset(token)


def note_read(path: Path, data: bytes) -> None:
    reads = _READS.get()
    if reads is not None:
        reads.append((str(Path(path).absolute()), hashlib.sha256(data).hexdigest()))


def _note_absent(path: Path) -> None:
    reads = _READS.get()
    if reads is not None:
        reads.append((str(Path(path).absolute()), None))


FOLDERS = {"cycle": "cycles", "schedule": "schedules", "vehicle": "vehicles", "schema": "schemas"}


def shipped_dir(kind: str) -> Path:
    """The folder of the shipped files of one kind (``vehicles``, ``cycles``, ``schedules``, ``schemas``)."""
    return Path(str(resources.files("hdpt") / "data" / FOLDERS[kind]))


def shipped_stems(kind: str) -> list[str]:
    return sorted(p.stem for p in shipped_dir(kind).glob("*.yaml"))


def resolve_file(ref: str | Path, kind: str, near: Path | None = None) -> Path:
    """A path, or a stem: ``us06`` -> ``cycles/us06.yaml`` of the project ``near`` lives in (the
    folder above ``near``'s), of the current folder, or shipped with hdpt, the first that exists."""
    p = Path(ref)
    if p.suffix in (".yaml", ".yml") or len(p.parts) > 1:
        return p
    folder = FOLDERS[kind]
    projects = ([near.parent.parent] if near is not None else []) + [Path.cwd()]
    candidates = [d / folder / f"{ref}.yaml" for d in projects] + [shipped_dir(kind) / f"{ref}.yaml"]
    for c in candidates:
        if c.is_file():
            return c
        _note_absent(c)  # a file put here later would be found first: the input cache must see it
    known = sorted({q.stem for c in candidates if c.parent.is_dir() for q in c.parent.glob("*.yaml")})
    raise UsageError(f"unknown {kind} {ref!r}: not a path and no {folder}/{ref}.yaml" + (f" (known: {', '.join(known)})" if known else ""))
