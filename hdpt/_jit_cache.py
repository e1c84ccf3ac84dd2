"""Where numba keeps compiled kernels.

numba's on-disk cache checks only the source file of the function it caches, so a kernel that
inlines component functions from other modules would be reused after those modules changed.
hdpt therefore keeps its cache in a folder named by a hash of all compiled sources
(``~/.cache/hdpt/numba-<hash>``, or ``$HDPT_CACHE_DIR``): any change compiles afresh, and the
first run after an install or upgrade pays the compile time once (see bench/bench_run.py).
Set NUMBA_CACHE_DIR yourself to override.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

_PKG = Path(__file__).resolve().parent
_COMPILED = ["model", "sim", "io/encode.py"]


def source_hash() -> str:
    h = hashlib.sha256()
    for entry in _COMPILED:
        p = _PKG / entry
        for f in sorted(p.rglob("*.py")) if p.is_dir() else [p]:
            h.update(f.relative_to(_PKG).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def configure() -> None:
    if "NUMBA_CACHE_DIR" in os.environ:
        return
    base = Path(os.environ.get("HDPT_CACHE_DIR") or Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "hdpt")
    target = base / f"numba-{source_hash()}"
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError:
        return  # numba falls back to its own locations
    os.environ["NUMBA_CACHE_DIR"] = str(target)
