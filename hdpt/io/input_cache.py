"""The input cache: a run's validated and compiled inputs, kept for the next run of unchanged files.

Loading a vehicle, cycle and schedule imports the pydantic models (0.15–0.25 s of a 0.7 s
``hdpt run`` here) and validates every file; compiling them gives the kernel's flat arrays. The same
files with the same options always give the same arrays, so ``hdpt run`` keeps them, with the few
facts the summary and log quote (``hdpt.api.RunFacts``), in ``$HDPT_CACHE_DIR/inputs/`` (default
``~/.cache/hdpt/inputs/``): one entry per command, named by a hash of the working folder, the file
references as given, the options that change the arrays, hdpt's sources and the versions of the
libraries that read and validate the files.

An entry is used only if every file the loaders read still has the size and bytes it had (SHA-256),
every path named on the way to one (a ``csv:`` key, a file's folder, a symbolic link) still leads to the
same file, and every place where a stem was looked for in vain still holds no file (one put there later
would be found first); ``hdpt.config.files.recording_reads`` records these while the files load. Anything
else — an edited file, a repointed link, a new file that shadows a shipped one, a file that is no longer a
regular file, a damaged or unreadable entry — loads and validates afresh and rewrites the entry. Only
valid inputs are kept; a file with an error is reported from the file every time. ``HDPT_INPUT_CACHE=0``
(or false, no, off) turns the cache off.

The entries are pickles written by hdpt itself into the user's own cache folder (as numba's cache
is); the folder keeps the newest ``MAX_ENTRIES``, at most ``MAX_TOTAL_BYTES`` in all.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import pickle
import stat
import tempfile
import time
from pathlib import Path
from typing import Any

from hdpt import _jit_cache

MAX_ENTRIES = 256
MAX_TOTAL_BYTES = 512 * 2**20  # a long cycle's entry is about 19 MB (its arrays at 0.1 s), a shipped cycle's 0.05–0.5 MB
MAX_ENTRY_BYTES = 1 << 30  # nothing larger is read back
FORMAT = 2  # the entry's layout; a change makes every old entry a miss
# the libraries whose versions can change what a file validates or compiles to (found without importing them)
_LIBRARIES = ("pydantic", "pydantic_core", "yaml", "numpy")


def enabled() -> bool:
    """On unless ``HDPT_INPUT_CACHE`` is 0, false, no or off."""
    return os.environ.get("HDPT_INPUT_CACHE", "1").strip().lower() not in ("0", "false", "no", "off")


def folder() -> Path:
    base = os.environ.get("HDPT_CACHE_DIR") or str(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "hdpt")
    return Path(base) / "inputs"


def _library_stamp() -> list[tuple[str, str, int, int]]:
    """Each library's package file with its size and modification time: an upgrade rewrites it."""
    out = []
    for name in _LIBRARIES:
        spec = importlib.util.find_spec(name)
        origin = spec.origin if spec is not None and spec.origin else ""
        try:
            st = os.stat(origin)
            out.append((name, origin, st.st_size, st.st_mtime_ns))
        except OSError:
            out.append((name, origin, -1, -1))
    return out


def key(request: dict[str, Any]) -> str | None:
    """The entry's name: the request (references as given, options) in this folder, with these sources; None
    where there is no working folder (deleted under the process): nothing is cached then."""
    try:
        cwd = os.getcwd()
    except OSError:
        return None
    blob = json.dumps(
        {"request": request, "cwd": cwd, "format": FORMAT, "src": _jit_cache.package_hash(), "libs": _library_stamp()},
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


def _read_regular(path: str, size: int | None = None) -> bytes | None:
    """The bytes of a regular file (of exactly ``size`` bytes, if given; at most MAX_ENTRY_BYTES), else None:
    never blocks on a fifo or a device, never reads a file larger than expected."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError:
        return None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_size > MAX_ENTRY_BYTES or (size is not None and st.st_size != size):
            return None
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(st.st_size + 1)
        return data if len(data) == st.st_size else None
    except OSError:
        return None
    finally:
        os.close(fd)


def _unchanged(deps: list[tuple[str, str | None, int, str | None]]) -> bool:
    """Whether every dependency is as recorded (``hdpt.config.files.recording_reads``): each path still leads
    to the same file (or to none), and each file read still has the same size and bytes."""
    for path, real, size, digest in deps:
        if real is None:
            if os.path.isfile(path):  # resolve_file's own test: a file there now would be found first
                return False
            continue
        if os.path.realpath(path) != real:
            return False
        if digest is not None:
            data = _read_regular(real, size)
            if data is None or hashlib.sha256(data).hexdigest() != digest:
                return False
    return True


def load(name: str | None) -> Any | None:
    """The value kept under ``name`` if its files are unchanged, else None (never an error)."""
    if name is None or not enabled():
        return None
    try:
        data = _read_regular(str(folder() / f"{name}.pkl"))
        if data is None:
            return None
        entry = pickle.loads(data)
        if entry["format"] != FORMAT or not _unchanged(entry["deps"]):
            return None
        return entry["value"]
    except Exception:  # noqa: BLE001 - a truncated or foreign entry is a miss, whatever it raises
        return None


def store(name: str | None, deps: list, value: Any) -> None:
    """Keep ``value`` under ``name`` (written whole or not at all; a cache that cannot be written is skipped)."""
    if name is None or not enabled():
        return
    d = folder()
    tmp = None
    try:
        d.mkdir(parents=True, exist_ok=True)
        data = pickle.dumps({"format": FORMAT, "deps": deps, "value": value}, protocol=pickle.HIGHEST_PROTOCOL)
        fd, tmp = tempfile.mkstemp(dir=d, prefix=f".{name}-", suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, d / f"{name}.pkl")
        tmp = None
        _prune(d)
    except (OSError, pickle.PicklingError):
        pass
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass


def _prune(d: Path) -> None:
    """Keep the newest entries, at most MAX_ENTRIES and MAX_TOTAL_BYTES; drop temporary files an interrupted
    write left (a killed process) once they are an hour old."""
    now = time.time()
    entries = []
    for p in d.iterdir():
        try:
            st = p.stat()
        except OSError:
            continue
        if p.name.endswith(".tmp") and now - st.st_mtime > 3600:
            _unlink(p)
        elif p.suffix == ".pkl":
            entries.append((st.st_mtime_ns, st.st_size, p))
    entries.sort(reverse=True)
    total = 0
    for i, (_, size, p) in enumerate(entries):
        total += size
        if i >= MAX_ENTRIES or total > MAX_TOTAL_BYTES:
            _unlink(p)


def _unlink(p: Path) -> None:
    try:
        p.unlink(missing_ok=True)
    except OSError:  # not ours to remove (a folder of that name): the others are pruned all the same
        pass
