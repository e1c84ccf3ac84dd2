"""The input cache: a run's validated and compiled inputs, kept for the next run of unchanged files.

Loading a vehicle, cycle and schedule imports the pydantic models (0.15–0.25 s of a 0.7 s
``hdpt run`` here) and validates every file; compiling them gives the kernel's flat arrays. The same
files with the same options always give the same arrays, so ``hdpt run`` keeps them, with the few
facts the summary and log quote (``hdpt.api.RunFacts``), in ``$HDPT_CACHE_DIR/inputs/`` (default
``~/.cache/hdpt/inputs/``): one entry per command, named by a hash of the working folder, the file
references as given, the options that change the arrays, hdpt's sources and the versions of the
libraries that read and validate the files.

An entry is used only if every file the loaders read still has the bytes it had (SHA-256) and every
place where a stem was looked for in vain still holds no file (one put there later would be found
first). Anything else — an edited file, a new file that shadows a shipped one, a damaged or
unreadable entry — loads and validates afresh and rewrites the entry. Only valid inputs are kept; a
file with an error is reported from the file every time. ``HDPT_INPUT_CACHE=0`` turns the cache off.

The entries are pickles written by hdpt itself into the user's own cache folder (as numba's cache
is); the folder keeps the ``MAX_ENTRIES`` most recently written.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import pickle
import tempfile
from pathlib import Path
from typing import Any

from hdpt import _jit_cache

MAX_ENTRIES = 256
FORMAT = 1  # the entry's layout; a change makes every old entry a miss
# the libraries whose versions can change what a file validates or compiles to (found without importing them)
_LIBRARIES = ("pydantic", "pydantic_core", "yaml", "numpy")


def enabled() -> bool:
    return os.environ.get("HDPT_INPUT_CACHE", "1") != "0"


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


def key(request: dict[str, Any]) -> str:
    """The entry's name: the request (references as given, options) in this folder, with these sources."""
    blob = json.dumps(
        {"request": request, "cwd": os.getcwd(), "format": FORMAT, "src": _jit_cache.package_hash(), "libs": _library_stamp()},
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


def _unchanged(deps: list[tuple[str, str | None]]) -> bool:
    for path, digest in deps:
        if digest is None:
            if os.path.isfile(path):
                return False
            continue
        try:
            with open(path, "rb") as fh:
                if hashlib.sha256(fh.read()).hexdigest() != digest:
                    return False
        except OSError:
            return False
    return True


def load(name: str) -> Any | None:
    """The value kept under ``name`` if its files are unchanged, else None (never an error)."""
    if not enabled():
        return None
    try:
        entry = pickle.loads((folder() / f"{name}.pkl").read_bytes())
        if entry["format"] != FORMAT or not _unchanged(entry["deps"]):
            return None
        return entry["value"]
    except Exception:  # noqa: BLE001 - a missing, truncated or foreign entry is a miss, whatever it raises
        return None


def store(name: str, deps: list[tuple[str, str | None]], value: Any) -> None:
    """Keep ``value`` under ``name`` (written whole or not at all; a cache that cannot be written is skipped)."""
    if not enabled():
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
    entries = list(d.glob("*.pkl"))
    if len(entries) <= MAX_ENTRIES:
        return
    by_age = sorted(entries, key=lambda p: p.stat().st_mtime_ns)
    for p in by_age[: len(entries) - MAX_ENTRIES]:
        p.unlink(missing_ok=True)
