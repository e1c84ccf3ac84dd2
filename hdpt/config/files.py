"""Finding configuration files: a path, or the stem of a file in the user's project or shipped with hdpt.

The shipped vehicles, cycles, schedules and schemas are package data (``hdpt/data/``, read through
importlib.resources), so ``hdpt run hd16t --cycle ftp75`` works from any folder after ``pip install``.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from importlib import resources
from pathlib import Path

from hdpt.errors import UsageError

# what the loaders looked at while ``recording_reads`` is on — the input cache's dependencies (hdpt.io.input_cache):
# (path as named, made absolute; the file it resolves to, or None where there was none; its size; its SHA-256)
# for every file read, every path named on the way to one (a csv: key, a symbolic link) and every place a stem
# was looked for in vain (size -1, no hash)
Dependency = tuple[str, "str | None", int, "str | None"]
_READS: ContextVar[list[Dependency] | None] = ContextVar("hdpt_config_reads", default=None)


@contextmanager
def recording_reads() -> Iterator[list[Dependency]]:
    """Record what the configuration loaders read in this block."""
    reads: list[Dependency] = []
    token = _READS.set(reads)
    try:
        yield reads
    finally:
        _READS.reset(token)


def note_read(path: Path, data: bytes) -> None:
    """A file read whole: ``data`` are its bytes."""
    reads = _READS.get()
    if reads is not None:
        reads.append((str(Path(path).absolute()), os.path.realpath(path), len(data), hashlib.sha256(data).hexdigest()))


def note_named(path: Path) -> None:
    """A path named on the way to a file (``csv:`` before it is resolved): where it leads must not change."""
    reads = _READS.get()
    if reads is not None:
        reads.append((str(Path(path).absolute()), os.path.realpath(path), -1, None))


def _note_absent(path: Path) -> None:
    reads = _READS.get()
    if reads is not None:
        reads.append((str(Path(path).absolute()), None, -1, None))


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
        try:
            found = c.is_file()
        except OSError as exc:  # a folder on the way that may not be searched
            raise UsageError(f"cannot look for {kind} {ref!r} in {c.parent}: {exc.strerror or exc}") from None
        if found:
            return c
        _note_absent(c)  # a file put here later would be found first: the input cache must see it
    known = sorted({q.stem for c in candidates if c.parent.is_dir() for q in c.parent.glob("*.yaml")})
    raise UsageError(f"unknown {kind} {ref!r}: not a path and no {folder}/{ref}.yaml" + (f" (known: {', '.join(known)})" if known else ""))
