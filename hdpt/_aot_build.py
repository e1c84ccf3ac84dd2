"""Compile hdpt's compiled entry points ahead of time into ``hdpt._native*`` (see ``hdpt._aot``).

setup.py runs ``build(folder)`` while it builds the package; by hand, for a checkout:

    python -m hdpt._aot_build hdpt      # writes hdpt/_native*.so and hdpt/_native.json

Each function is compiled for the argument types hdpt calls it with, taken from arguments built
here the way the callers build them (``samples``), for the generic CPU of the platform (the
extension may run on another machine of the same kind) and without numba's reference-counting
runtime (the kernel allocates nothing). The extension's functions release the GIL, as their JIT
versions do. ``_native.json`` records the sources' hash, the numpy it was built against and the
argument fingerprints; ``hdpt._aot`` uses the extension only where all three match.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from hdpt import _aot
from hdpt._jit import ERROR_MODEL
from hdpt._jit_cache import source_hash

DATA = Path(__file__).resolve().parent / "data"
_ROOT = Path(__file__).resolve().parents[1]  # the folder holding this hdpt package


def samples() -> dict[str, tuple]:
    """Arguments of every exported function, of the types the callers pass (a run, a log, a plot, a plant)."""
    from hdpt.compile import compile_run
    from hdpt.config import load_cycle, load_schedule, load_vehicle
    from hdpt.sim.kernel import EV_COLS
    from hdpt.sim.layout import CTL, SC, XC, M, S, X, acc_size, log_width

    vehicle, cycle = load_vehicle(DATA / "vehicles/hd16t.yaml"), load_cycle(DATA / "cycles/nycc.yaml")
    c = compile_run(vehicle, cycle, load_schedule(DATA / "schedules/baseline_engine_speed.yaml"))
    P = c.params
    ncl = len(c.clutch_names)
    x = np.zeros(len(X) + len(XC) * ncl)  # as hdpt.sim.run.initial_state makes them
    s = np.zeros(len(S) + len(SC) * ncl, dtype=np.int64)
    acc = np.zeros(acc_size(c.gear_count))
    ncols = log_width(ncl)
    w = np.zeros(ncols)
    ev = np.zeros((16, EV_COLS))
    log = np.empty((0, ncols))
    rows = np.zeros((2, ncols))
    i64 = np.zeros(4, np.int64)
    u8 = np.zeros(64, np.uint8)
    return {
        "run_segment": (P, x, s, acc, 0, 1, log, ev, w),
        "emit_shift_quality": (ev, x, s, float(P.t0_s + c.n_steps * P.dt_s)),
        "plant_measure": (P, x, s, acc, w, np.zeros(len(M)), 0),
        "controller_step": (P, np.zeros(len(CTL)), np.zeros(len(M)), 0.01),
        "torques": (P.tc.ratio_axis, P.tc.torque_ratio, P.tc.capacity_nms2, P.tc.has_overrun, P.eng.spd_idle_radps, x[X.spd_turbine], 0),
        # hdpt.io.mcap_log.RunLog._encode_batch and hdpt.io.live: the layout arrays of mcap_log._layout
        "encode_rows": (rows, 0, 0, 0, i64.copy(), i64.copy(), i64.copy(), i64.copy(), u8.copy(), i64.copy(), u8.copy(), i64.copy(), i64.copy()),
        # hdpt.io.decode: the chunk's bytes are read-only (np.frombuffer of bytes)
        "scan_chunk": (np.frombuffer(b"\0", np.uint8), np.zeros(2, np.bool_), np.empty(1), 0, i64.copy(), i64.copy(), i64.copy(), i64.copy(), 0),
    }


def _release_gil_flags() -> Any:
    """numba's ahead-of-time compiler builds its functions' Python wrappers with the GIL held; its
    compile flags are a private class, so the wrappers are asked to release it by a subclass for the
    build's duration (without it the extension still works, holding the GIL). The same subclass sets
    the division-by-zero model of the JIT's dispatchers (``hdpt._jit.ERROR_MODEL``)."""
    from numba.pycc import compiler

    base = compiler.Flags

    class ReleasingFlags(base):  # type: ignore[misc, valid-type]
        def __init__(self, *a: Any, **k: Any) -> None:
            super().__init__(*a, **k)
            self.release_gil = True
            self.error_model = ERROR_MODEL  # as the JIT's dispatchers (hdpt._jit)

    compiler.Flags = ReleasingFlags  # type: ignore[misc]
    return base


def compile_extension(ext: str, work: str | Path) -> None:
    """Compile one extension module (``hdpt._aot.EXTENSIONS``) into ``work``; ``build`` runs each in a process of its own."""
    import warnings

    from numba import typeof, types

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numba.pycc's pending-deprecation notice
        from numba.pycc import CC, compiler

    args = samples()
    base = _release_gil_flags()
    try:
        cc = CC(ext)
        cc.output_dir = str(work)
        cc.use_nrt = False
        cc.target_cpu = ""  # numba's default: the generic CPU of the platform
        cc.export("stamp", types.int64())(_stamp_function(_aot.stamp_of(source_hash())))
        for name, (module, attr, e) in _aot.EXPORTS.items():
            if e == ext:
                fn = getattr(importlib.import_module(module), attr)
                cc.export(name, (*(typeof(v) for v in args[name]),))(fn.py_func)
        cc.compile()
    finally:
        compiler.Flags = base  # type: ignore[misc]


def build(folder: str | Path, jobs: int | None = None) -> list[Path]:
    """Compile the extensions into ``folder`` (the package's folder), ``jobs`` at a time (default: one
    per core, at most two: the kernel's takes most of the time); returns their paths."""
    import numba

    folder = Path(folder)
    src = source_hash()
    fps = {name: _aot.fingerprint_args(a) for name, a in samples().items()}
    work = Path(tempfile.mkdtemp(prefix="hdpt-aot-"))
    jobs = jobs or max(1, min(2, os.cpu_count() or 1))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_ROOT), env.get("PYTHONPATH", "")) if p)  # this very hdpt
    code = "import sys; from hdpt._aot_build import compile_extension; compile_extension(sys.argv[1], sys.argv[2])"
    try:
        waiting = list(_aot.EXTENSIONS)  # the kernel's first: it takes longest
        running: list[tuple[str, subprocess.Popen]] = []
        while waiting or running:
            while waiting and len(running) < jobs:
                ext = waiting.pop(0)
                running.append((ext, subprocess.Popen([sys.executable, "-c", code, ext, str(work)], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)))
            ext, proc = running.pop(0)
            out, _ = proc.communicate()
            if proc.returncode != 0:
                for _, other in running:
                    other.kill()
                tail = out.decode(errors="replace").strip().splitlines()[-12:]
                raise RuntimeError(f"compiling hdpt.{ext} failed (exit {proc.returncode}):\n" + "\n".join(tail))
        built = [p for ext in _aot.EXTENSIONS for p in work.glob(f"{ext}.*") if p.suffix in (".so", ".pyd")]
        for old in folder.glob("_native*"):
            old.unlink()
        for p in built:
            shutil.copy2(p, folder / p.name)
        files = {p.name.split(".")[0]: [p.stat().st_size, hashlib.sha256(p.read_bytes()).hexdigest()] for p in built}
        meta = {"source_hash": src, "numpy": np.__version__, "numba": numba.__version__, "types": fps, "files": files}
        (folder / _aot.STAMP_FILE.name).write_text(json.dumps(meta, indent=1) + "\n")  # last: the extensions are in place
        return [folder / p.name for p in built]
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _stamp_function(stamp: int) -> Any:
    ns: dict[str, Any] = {}
    exec(f"def stamp():\n    return {stamp}\n", ns)  # a constant compiled into the extension
    return ns["stamp"]


if __name__ == "__main__":
    t0 = time.perf_counter()
    paths = build(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parent)
    print(f"{', '.join(p.name for p in paths)} ({time.perf_counter() - t0:.1f} s)")
