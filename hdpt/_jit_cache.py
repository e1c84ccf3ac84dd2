"""Where numba keeps hdpt's compiled kernels.

numba's on-disk cache checks only the source file of the function it caches, so a kernel that
inlines component functions from other modules would be reused after those modules changed.
hdpt therefore keeps the cache of its own functions in a folder named by a hash of all compiled
sources (``~/.cache/hdpt/numba-<hash>``, or ``$HDPT_CACHE_DIR``): any change compiles afresh,
and the first run after an install or upgrade pays the compile time once (bench/bench_run.py).

The folder is chosen by a cache locator that hdpt adds in front of numba's own (``install``,
called by ``hdpt._jit`` before any function is decorated). It answers only for functions of
``hdpt.*`` modules, sets no environment variable and changes no numba setting, so it works
whichever was imported first and leaves other libraries' caches alone. The locator API is
numba's private ``numba.core.caching``; the numba bounds in pyproject.toml are tested, and
without the API numba simply caches next to the sources (``__pycache__``) as it does by default.
Set NUMBA_CACHE_DIR yourself to use numba's own choice instead.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pickle
import shutil
import sys
import tempfile
import threading
from pathlib import Path

_PKG = Path(__file__).resolve().parent
# every source whose code or constants the compiled functions hold (tests/unit/test_tooling.py checks the imports)
_COMPILED = ["_jit.py", "units.py", "model", "sim", "io/encode.py", "io/decode.py"]


def source_hash() -> str:
    h = hashlib.sha256()
    for entry in _COMPILED:
        p = _PKG / entry
        for f in sorted(p.rglob("*.py")) if p.is_dir() else [p]:
            h.update(f.relative_to(_PKG).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def package_hash() -> str:
    """A hash of every source file of the package: what a derived schedule may depend on."""
    h = hashlib.sha256()
    for f in sorted(_PKG.rglob("*.py")):
        h.update(f.relative_to(_PKG).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def cache_dir() -> Path:
    """The folder of this source tree's compiled code (not created here)."""
    base = Path(os.environ.get("HDPT_CACHE_DIR") or Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "hdpt")
    return base / f"numba-{source_hash()}"


def looks_cold() -> bool:
    """Whether this tree's JIT cache holds no compiled function yet (a JIT run would compile first)."""
    try:
        return not any((_folder or cache_dir()).rglob("*.nbi"))
    except OSError:
        return True


_folder: Path | None = None


def _prepared_folder() -> Path | None:
    """``cache_dir()``, created and cleared of damaged index files, once per process (None: unusable)."""
    global _folder
    if _folder is None:
        # an unusable $HDPT_CACHE_DIR falls back to a temporary folder keyed the same way: never to
        # numba's own place beside the sources, which is not keyed on the inlined modules (stale code)
        fallback = Path(tempfile.gettempdir()) / f"hdpt-cache-{os.getuid() if hasattr(os, 'getuid') else 0}" / cache_dir().name
        for target in (cache_dir(), fallback):
            try:
                target.mkdir(parents=True, exist_ok=True)
                probe = target / f".probe-{os.getpid()}"
                probe.write_bytes(b"")
                probe.unlink()
                for index in _damaged(target):
                    # a corrupt index (a crash or a full disk while numba wrote it) would fail every
                    # later run: drop that function's cache files, numba compiles just it afresh
                    for f in index.parent.glob(index.name[: -len(".nbi")] + ".*"):
                        f.unlink(missing_ok=True)
            except (OSError, ValueError):
                continue
            _folder = target
            break
    return _folder


def active_folder() -> Path | None:
    """The folder hdpt's functions are cached in this process, if hdpt chose it."""
    return _folder


def install() -> bool:
    """Put hdpt's cache locator first in numba's list (once). False if numba lacks the API."""
    if "NUMBA_CACHE_DIR" in os.environ:
        return False
    try:
        from numba.core import caching

        impl = caching.CacheImpl
        base = caching.UserProvidedCacheLocator
        mixin = caching._SourceFileBackedLocatorMixin
    except (ImportError, AttributeError):  # pragma: no cover - a numba without the private API
        return False
    if any(getattr(c, "hdpt_locator", False) for c in impl._locator_classes):
        return True

    class HdptCacheLocator(base):  # type: ignore[misc, valid-type]
        hdpt_locator = True

        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = os.path.join(str(_folder), self.get_suitable_cache_subpath(py_file))

        @classmethod
        def from_function(cls, py_func, py_file):
            if not str(getattr(py_func, "__module__", "")).startswith("hdpt.") or _prepared_folder() is None:
                return None
            return mixin.from_function.__func__(cls, py_func, py_file)  # type: ignore[attr-defined]  # the mixin's, not base's

    impl._locator_classes.insert(0, HdptCacheLocator)
    return True


def _damaged(folder: Path) -> list[Path]:
    """Numba index files below ``folder`` that do not start as numba expects (its version pickle,
    then data). The data pickle itself is left to numba: it holds the types of the signatures,
    whose unpickling imports the modules that define them (hdpt's own, mid-import here). A damaged
    payload is caught when numba reads it (``call_rebuilding``, and the CLI's retry)."""
    bad = []
    for f in folder.rglob("*.nbi"):
        try:
            with f.open("rb") as fh:
                version = pickle.load(fh)
                if not isinstance(version, str) or not fh.read(1):
                    bad.append(f)
        except Exception:  # noqa: BLE001 — any failure means numba would fail on it too
            bad.append(f)
    return bad


# what numba raises when a cache file it reads is damaged: anything out of its unpickling, so
# any exception whose traceback passes through numba's caching module counts
CACHE_ERRORS = (pickle.UnpicklingError, EOFError, UnicodeDecodeError, ValueError, TypeError, AttributeError, KeyError, IndexError)


def from_damaged_cache(exc: BaseException) -> bool:
    """Whether ``exc`` came out of numba's cache loading (a damaged cache file)."""
    if isinstance(exc, (pickle.UnpicklingError, EOFError, UnicodeDecodeError)):
        return True
    tb = exc.__traceback__
    while tb is not None:
        if tb.tb_frame.f_code.co_filename.replace("\\", "/").endswith("numba/core/caching.py"):
            return True
        tb = tb.tb_next
    return False


_BLAS_PROBE = "scipy.linalg.cython_blas"


@contextlib.contextmanager
def _without_blas_probe():
    """numba's first compile or cache load sets up its CPU target, and the numpy support it loads
    then probes for a BLAS by importing scipy.linalg: half a second of a warm ``hdpt run`` here,
    for routines (np.dot, np.linalg) no hdpt kernel calls. While the probe's module is marked
    missing in ``sys.modules`` the probe finds no BLAS at once; numba then computes a vector np.dot
    with a loop, and anything that needs BLAS asks again when it is compiled, after this block.
    Nothing is marked once numba's numpy support or scipy.linalg is loaded. The mark is
    process-wide: another thread of the caller's that imports scipy.linalg during hdpt's first
    compiled call (a fraction of a second) gets an ImportError; import it before, or after."""
    if "numba.np.arraymath" in sys.modules or "scipy.linalg" in sys.modules or _BLAS_PROBE in sys.modules:
        yield
        return
    sys.modules[_BLAS_PROBE] = None  # type: ignore[assignment]  # an import of a None entry fails at once
    try:
        yield
    finally:
        if sys.modules.get(_BLAS_PROBE, 0) is None:
            del sys.modules[_BLAS_PROBE]


_REBUILD_LOCK = threading.Lock()
_REBUILDS = [0]  # how many times this process has cleared a damaged cache


def call_rebuilding(fn, *args):
    """``fn(*args)`` for a cached numba function; if its cache files are damaged, delete the cache
    and call again, so numba compiles afresh instead of failing on every later run. Threads that
    meet the damage at once (the log's two encoders) clear it once: the first deletes the folder,
    the others wait for it and call again on the fresh cache."""
    seen = _REBUILDS[0]
    try:
        with _without_blas_probe():
            return fn(*args)
    except CACHE_ERRORS as exc:
        folder = active_folder()
        if folder is None or not from_damaged_cache(exc):
            raise
        with _REBUILD_LOCK:
            if _REBUILDS[0] == seen:
                shutil.rmtree(folder, ignore_errors=True)
                folder.mkdir(parents=True, exist_ok=True)
                _REBUILDS[0] += 1
            return fn(*args)
