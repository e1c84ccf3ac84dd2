"""The kernel compiled ahead of time, and the choice between it and numba's JIT at every call.

``pip install .`` compiles the compiled entry points that Python calls (the kernel's segment loop,
the plant's measurement, the controller's step, the log encoder, the log scanner, ...) into
extension modules, ``hdpt._native*`` (``hdpt._aot_build``, run by setup.py; numba's ahead-of-time
compiler, for the generic CPU of the platform). A command it serves starts without importing
numba or loading a JIT cache: ``hdpt run`` on a cached JIT kernel spends about a second on those.

``call(fn, *args)`` runs the extension's function of that name when the extension was built from
these very sources (``hdpt._jit_cache.source_hash``, also compiled into the extension) and the
arguments have exactly the types it was compiled for (``fingerprint``; the extension's functions
do not check their arguments themselves). Otherwise, or without an extension (a checkout, a
failed build, ``HDPT_JIT=1``), it calls ``fn``, numba's JIT dispatcher, through
``hdpt._jit_cache.call_rebuilding``. Both run the same code: a test compares them bit for bit.
"""

from __future__ import annotations

import importlib
import json
import os
import threading
from pathlib import Path
from typing import Any, Callable

import numpy as np

from hdpt._jit_cache import call_rebuilding, source_hash

_PKG = Path(__file__).resolve().parent
STAMP_FILE = _PKG / "_native.json"

# the functions the extensions hold: name -> (module, attribute, extension); hdpt._aot_build gives each
# its argument types. The segment loop and the plant's measurement, which inline the same phases, are
# each compiled into an extension of their own: numba's ahead-of-time compiler fails to type the second
# function of one extension that inlines the driver phase (numba 0.68)
EXPORTS: dict[str, tuple[str, str, str]] = {
    "run_segment": ("hdpt.sim.kernel", "run_segment", "_native_kernel"),
    "plant_measure": ("hdpt.sim.kernel", "plant_measure", "_native_plant"),
    "emit_shift_quality": ("hdpt.sim.kernel", "emit_shift_quality", "_native"),
    "controller_step": ("hdpt.sim.control", "controller_step", "_native"),
    "torques": ("hdpt.model.torque_converter", "torques", "_native"),
    "encode_rows": ("hdpt.io.encode", "encode_rows", "_native"),
    "scan_chunk": ("hdpt.io.decode", "scan_chunk", "_native"),
}
EXTENSIONS = tuple(dict.fromkeys(e for _, _, e in EXPORTS.values()))

CALLS = {"native": 0, "jit": 0}  # how many calls each way, in this process (tests check a run's)
_ON_FIRST_JIT: list[Callable[[str], None]] = []  # at most one: told at the next call the JIT serves (hdpt.cli)


def on_first_jit(callback: Callable[[str], None]) -> None:
    """Have ``callback(why)`` called once, at the next call the JIT serves (the CLI says so when the
    JIT's cache is empty: that run compiles for about a minute). Replaces a callback not yet called."""
    _ON_FIRST_JIT[:] = [callback]


def stamp_of(source: str) -> int:
    """The source hash as the integer the extension returns from its ``stamp()``."""
    return int(source, 16) % (1 << 62)


def fingerprint(v: Any) -> Any:
    """What numba's type of ``v`` depends on, computed without numba: for an array its dtype, rank,
    C-contiguity, writability and alignment; a tuple's class and members; a scalar's kind."""
    if isinstance(v, np.ndarray):
        f = v.flags
        return ("a", v.dtype.str, v.ndim, bool(f.c_contiguous), bool(f.writeable), bool(f.aligned))
    if isinstance(v, tuple):
        return (type(v).__name__, tuple(fingerprint(e) for e in v))
    if isinstance(v, (bool, np.bool_)):
        return "b1"
    if type(v) in (float, np.float64):
        return "f8"
    if type(v) in (int, np.int64):
        return "i8"
    return type(v).__qualname__


def fingerprint_args(args: tuple) -> tuple:
    """The fingerprints of a whole argument list (``_native.json`` stores them as JSON lists)."""
    return tuple(fingerprint(a) for a in args)


def _tuples(v: Any) -> Any:
    """JSON's lists back into the tuples ``fingerprint`` makes."""
    return tuple(_tuples(e) for e in v) if isinstance(v, list) else v


class _Native:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.loaded = False
        self.stamp = -1
        self.modules: dict[str, Any] = {}
        self.functions: dict[str, Any] = {}
        self.types: dict[str, tuple] = {}
        self.why = ""
        self.files: dict[str, Any] = {}  # extension -> [size, sha256] as built
        self.verdicts: dict[tuple[str, int, int], tuple[Any, bool]] = {}  # (name, position, id) -> (tuple, matches)

    def load(self) -> None:
        with self.lock:
            if self.loaded:
                return
            self.stamp, self.types, self.why = _load_stamp()
            if self.stamp >= 0:
                self.files = json.loads(STAMP_FILE.read_text()).get("files", {})
            self.loaded = True

    def function(self, name: str) -> Any:
        """The extension's function ``name`` (its extension imported and checked on first use), or None."""
        f = self.functions.get(name)
        if f is None:
            with self.lock:
                ext = EXPORTS[name][2]
                mod = self.modules.get(ext)
                if mod is None:
                    try:
                        _check_file(ext, self.files.get(ext))  # a truncated library would kill the process in dlopen
                        mod = importlib.import_module(f"hdpt.{ext}")
                        if mod.stamp() != self.stamp:
                            raise ImportError("its stamp does not match its sources")
                    except Exception as exc:  # noqa: BLE001 — anything wrong with an extension means: use the JIT
                        self.types = {k: v for k, v in self.types.items() if EXPORTS[k][2] != ext}
                        self.why = f"the ahead-of-time extension hdpt.{ext} cannot be used ({type(exc).__name__}: {exc})"
                        return None
                    self.modules[ext] = mod
                f = self.functions[name] = getattr(mod, name)
        return f

    def serves(self, name: str, args: tuple) -> bool:
        """Whether ``args`` have the types the extension's ``name`` was built for. A tuple argument (the
        parameters, a hundred arrays) is compared once per object: a call per 10 ms tick of hdpt.plant
        costs a few microseconds here, not the hundred a fresh walk of the parameters takes."""
        want = self.types.get(name)
        if want is None or len(want) != len(args):
            return False
        for i, (a, w) in enumerate(zip(args, want)):
            if isinstance(a, tuple):
                key = (name, i, id(a))
                hit = self.verdicts.get(key)
                if hit is None or hit[0] is not a:
                    if len(self.verdicts) > 256:
                        self.verdicts.clear()
                    hit = self.verdicts[key] = (a, fingerprint(a) == w)
                if not hit[1]:
                    return False
                # (the arrays inside are taken as they were: changing one's dtype or shape in place is not supported)
            elif fingerprint(a) != w:
                return False
        return True


_NATIVE = _Native()


def extension_path(ext: str) -> Path | None:
    """The built file of extension ``ext`` in the package folder, if there is one."""
    found = [p for p in _PKG.glob(f"{ext}.*") if p.suffix in (".so", ".pyd")]
    return found[0] if len(found) == 1 else None


def _check_file(ext: str, want: Any) -> None:
    """Refuse an extension file that is not the one built (size and SHA-256 in ``_native.json``)."""
    import hashlib

    path = extension_path(ext)
    if path is None or not isinstance(want, list) or len(want) != 2:
        raise ImportError("its file is missing or not recorded")
    data = path.read_bytes()
    if len(data) != want[0] or hashlib.sha256(data).hexdigest() != want[1]:
        raise ImportError(f"{path.name} is not the file that was built (damaged or replaced)")


def _load_stamp() -> tuple[int, dict[str, tuple], str]:
    """(stamp, {name: argument fingerprint}, "") or (-1, {}, why the extensions are not used)."""
    if os.environ.get("HDPT_JIT", "").strip().lower() not in ("", "0", "false", "no", "off"):
        return -1, {}, "HDPT_JIT is set"
    if not STAMP_FILE.is_file():
        return -1, {}, "no ahead-of-time kernel is installed (a checkout, or the build was skipped)"
    try:
        meta = json.loads(STAMP_FILE.read_text())
        src = source_hash()
        if meta.get("source_hash") != src:
            return -1, {}, "the ahead-of-time kernel was built from other sources"
        if str(meta.get("numpy", "")).split(".")[0] != np.__version__.split(".")[0]:
            return -1, {}, f"the ahead-of-time kernel was built against numpy {meta.get('numpy')}"
        types, files = meta["types"], meta["files"]
        if not isinstance(types, dict) or not isinstance(files, dict):
            raise ValueError("its types and files are not tables")
        # an unknown name or a malformed entry is dropped (that function then runs on the JIT)
        table = {k: _tuples(v) for k, v in types.items() if k in EXPORTS and isinstance(v, list)}
        return stamp_of(src), table, ""
    except Exception as exc:  # noqa: BLE001 — a damaged stamp file means: use the JIT
        return -1, {}, f"the ahead-of-time kernel's stamp file cannot be read ({type(exc).__name__}: {exc})"


def status() -> str:
    """'' when the ahead-of-time kernel is in use, else why not."""
    _NATIVE.load()
    return _NATIVE.why


def native(name: str, args: tuple) -> Any:
    """The extension's function ``name`` if it serves ``args``, else None."""
    if not _NATIVE.loaded:
        _NATIVE.load()
    return _NATIVE.function(name) if _NATIVE.serves(name, args) else None


class Site:
    """``call(fn, ...)`` for a call site that passes the same objects at the ``fixed`` positions every time and,
    at the others, values whose types the site guarantees (a fresh ``np.empty`` of one dtype and rank, a Python
    int): whether the extension serves the arguments is decided once per set of fixed objects, and again when
    one of those arrays changed what numba types it by (dtype, rank, writability, contiguity) in place.
    hdpt.plant's ticks call the kernel three times every 10 ms; checking the arguments whole took 7 µs a call."""

    def __init__(self, fn: Any, fixed: tuple[int, ...]) -> None:
        self.fn = fn
        self.fixed = fixed
        self.objects: tuple = ()
        self.states: list[tuple] = []
        self.native: Any = None

    @staticmethod
    def _states(objects: tuple) -> list[tuple]:
        return [(a.dtype, a.ndim, a.flags.writeable, a.flags.c_contiguous) for a in objects if isinstance(a, np.ndarray)]

    def __call__(self, *args: Any) -> Any:
        objects = self.objects
        if (
            not objects
            or any(args[i] is not o for i, o in zip(self.fixed, objects))
            or self._states(objects) != self.states  # an array's flags or dtype changed in place
        ):
            self.native = native(self.fn.__name__, args)
            self.objects = tuple(args[i] for i in self.fixed)
            self.states = self._states(self.objects)
        if self.native is not None:
            CALLS["native"] += 1
            return self.native(*args)
        return call(self.fn, *args)


def call(fn: Any, *args: Any) -> Any:
    """``fn(*args)``: by the ahead-of-time kernel where it serves these arguments, else by numba's JIT."""
    f = native(fn.__name__, args)
    if f is not None:
        CALLS["native"] += 1
        return f(*args)
    CALLS["jit"] += 1
    while _ON_FIRST_JIT:
        _ON_FIRST_JIT.pop()(_NATIVE.why or f"{fn.__name__} was called with arguments of other types than the ahead-of-time kernel's")
    return call_rebuilding(fn, *args)
