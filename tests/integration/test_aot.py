"""The kernel compiled ahead of time (hdpt/_aot.py, hdpt/_aot_build.py) and numba imported only when
the JIT is needed (hdpt/_jit.py).

The extension tests run the installed hdpt in subprocesses started outside the checkout, so they see
what ``pip install .`` built (CI) or what ``python -m hdpt._aot_build hdpt`` built in place (an editable
install). Without an extension they are skipped, unless HDPT_EXPECT_AOT=1 (set by .ci/run): then a
missing or unusable extension fails them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hdpt import _aot

ROOT = Path(__file__).resolve().parents[2]
VEHICLE = str(ROOT / "vehicles/hd16t.yaml")


def _child(code: str, cwd: Path, **env: str) -> dict:
    """Run ``code`` in a fresh interpreter outside the checkout; it prints one JSON object last."""
    full = {k: v for k, v in os.environ.items() if k not in ("HDPT_JIT", "PYTHONPATH")} | env
    r = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=full, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


_STATUS = """
import json, hdpt, hdpt._aot as a
print(json.dumps({"status": a.status(), "file": hdpt.__file__}))
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> dict:
    """The installed hdpt's extension status; skips (or fails under HDPT_EXPECT_AOT=1) without one."""
    st = _child(_STATUS, tmp_path_factory.mktemp("status"))
    if st["status"]:
        if os.environ.get("HDPT_EXPECT_AOT") == "1":
            pytest.fail(f"HDPT_EXPECT_AOT=1 but the installed hdpt ({st['file']}) runs no ahead-of-time kernel: {st['status']}")
        pytest.skip(f"no usable ahead-of-time kernel in the installed hdpt: {st['status']}")
    return st


_RUN = """
import json, sys
from hdpt import _aot, cli
try:
    cli.main(sys.argv[1:] if len(sys.argv) > 1 else {args!r}, standalone_mode=False)
except SystemExit:
    pass
print(json.dumps({{"numba": "numba" in sys.modules, "calls": _aot.CALLS, "status": _aot.status()}}))
"""


def test_a_run_and_a_plot_use_only_the_ahead_of_time_kernel_and_never_import_numba(installed, tmp_path):
    out = tmp_path / "aot"
    run = _child(_RUN.format(args=["run", VEHICLE, "--cycle", "nycc", "--out", str(out)]), tmp_path)
    assert run["status"] == "" and not run["numba"], run
    assert run["calls"]["jit"] == 0 and run["calls"]["native"] >= 3, run
    log = next(out.glob("*.mcap"))
    plot = _child(_RUN.format(args=["plot", str(log), "--out", str(tmp_path / "png")]), tmp_path)
    assert not plot["numba"] and plot["calls"]["jit"] == 0 and plot["calls"]["native"] >= 2, plot


def test_the_ahead_of_time_kernel_gives_the_jit_s_results_bit_for_bit(installed, tmp_path):
    """The same shipped runs, fixed and adaptive, once each way: summaries and MCAP logs identical."""
    for extra in ([], ["--stepping", "adaptive", "--schedule", str(ROOT / "schedules/hd16t_speed_throttle.yaml")]):
        logs = {}
        for way, env in (("aot", {}), ("jit", {"HDPT_JIT": "1"})):
            out = tmp_path / f"{way}{len(extra)}"
            r = _child(_RUN.format(args=["run", VEHICLE, "--cycle", "nycc", "--out", str(out), *extra]), tmp_path, **env)
            assert (r["calls"]["jit"] == 0) == (way == "aot"), r
            logs[way] = {p.name: p.read_bytes() for p in sorted(out.iterdir())}
        assert logs["aot"].keys() == logs["jit"].keys()
        for name, data in logs["aot"].items():
            assert data == logs["jit"][name], f"{name} differs between the ahead-of-time and the JIT kernel ({extra})"


_PLANT = """
import json, sys
import numpy as np
from hdpt import _aot
from hdpt.plant import Plant, ReferenceController
p = Plant.from_files({vehicle!r}, cycle="nycc")
ctl = ReferenceController(p)
ms = []
for _ in range(300):
    m = p.measure_array()
    ms.append(m.copy())
    t, g, gear = ctl.update_array(m)
    p.set_requests(t, gear, g)
    p.step()
print(json.dumps({{"m": np.array(ms).tolist(), "numba": "numba" in sys.modules, "calls": _aot.CALLS}}))
"""


def test_the_plant_and_the_controller_run_ahead_of_time_as_they_run_in_the_jit(installed, tmp_path):
    aot = _child(_PLANT.format(vehicle=VEHICLE), tmp_path)
    jit = _child(_PLANT.format(vehicle=VEHICLE), tmp_path, HDPT_JIT="1")
    assert aot["calls"]["jit"] == 0 and not aot["numba"], aot["calls"]
    assert jit["calls"]["native"] == 0
    assert np.array_equal(np.array(aot["m"]), np.array(jit["m"]), equal_nan=True)


# ----------------------------------------------------------------------------- without an extension


def test_fingerprints_tell_apart_what_numba_types_apart():
    a = np.zeros(4)
    ro = np.zeros(4)
    ro.flags.writeable = False
    fp = _aot.fingerprint
    assert fp(a) == fp(np.ones(9))  # shape and values do not matter
    for other in (a[::2], ro, a.astype(np.float32), a.reshape(2, 2), a.astype(np.int64)):
        assert fp(other) != fp(a)
    assert fp(1.5) == fp(np.float64(2.0)) != fp(np.float32(1.5))
    assert fp(3) == fp(np.int64(3)) != fp(np.int32(3))
    assert fp(True) != fp(1)
    assert fp((1.0, a)) != fp((1, a))


def test_arguments_of_other_types_or_other_sources_go_to_the_jit(monkeypatch):
    """With a stamp file for other sources, or arguments of other types, ``native`` serves nothing."""
    from hdpt.sim import kernel as K

    nat = _aot._Native()
    monkeypatch.setattr(_aot, "_NATIVE", nat)
    monkeypatch.setattr(_aot, "source_hash", lambda: "0" * 16)
    assert _aot.status() != ""
    assert _aot.native("torques", (np.zeros(2),)) is None
    nat2 = _aot._Native()
    nat2.loaded = True
    nat2.types = {"torques": _aot._tuples(json.loads(json.dumps(_aot.fingerprint_args((np.zeros(2), 1.0)))))}  # as _native.json holds it
    monkeypatch.setattr(_aot, "_NATIVE", nat2)
    monkeypatch.setattr(nat2, "function", lambda name: K.torques)
    assert _aot.native("torques", (np.zeros(2), 1.0)) is K.torques
    assert _aot.native("torques", (np.zeros(2)[::1].astype(np.float32), 1.0)) is None
    assert _aot.native("torques", (np.zeros(2), 1)) is None


def test_a_call_site_checks_its_fixed_objects_once_and_again_when_one_is_replaced(monkeypatch):
    """``Site`` asks ``native`` once per set of fixed objects: not at every call, and again for a new object."""
    asked: list[tuple] = []

    def native(name, args):
        asked.append(args)
        return (lambda *a: ("native", a[1].dtype.str)) if args[1].dtype == np.float64 else None

    monkeypatch.setattr(_aot, "native", native)
    monkeypatch.setattr(_aot, "call", lambda fn, *a: ("jit", a[1].dtype.str))
    site = _aot.Site(lambda P, x, k: None, fixed=(0, 1))
    P, x = (np.zeros(2),), np.zeros(3)
    assert [site(P, x, k) for k in range(5)] == [("native", "<f8")] * 5 and len(asked) == 1
    x32 = x.astype(np.float32)  # a replaced array (plant.x = ...): checked again, and its calls go to the JIT
    assert site(P, x32, 0) == ("jit", "<f4") and site(P, x32, 1) == ("jit", "<f4") and len(asked) == 2
    assert site((np.zeros(2),), x32, 0) == ("jit", "<f4") and len(asked) == 3  # another parameter tuple too
    site(P, x, 0)
    assert len(asked) == 4
    x.flags.writeable = False  # changed in place: checked again (numba types a read-only array apart)
    site(P, x, 0)
    site(P, x, 0)
    assert len(asked) == 5 and asked[-1][1] is x


_LAZY = """
import json, sys
import hdpt.sim.kernel as K, hdpt.model.driver as D
before = "numba" in sys.modules
kinds = [type(K.phase_driver).__name__, type(K.__dict__["pedals"]).__name__]
K.phase_driver.py_func  # the plain function: no numba
still = "numba" in sys.modules
from hdpt._jit import materialize
materialize()
after = [type(K.phase_driver).__name__, type(K.__dict__["pedals"]).__name__, type(D.pedals).__name__]
print(json.dumps({"before": before, "still": still, "kinds": kinds, "after": after}))
"""


def test_numba_is_imported_only_when_compiled_code_is_needed_and_then_every_module_sees_dispatchers(tmp_path):
    r = _child(_LAZY, tmp_path, HDPT_JIT="1", PYTHONPATH=str(ROOT))
    assert r["before"] is False and r["still"] is False, r
    assert r["kinds"] == ["Deferred", "Deferred"]
    assert r["after"] == ["CPUDispatcher"] * 3, r


def test_the_cli_says_once_on_a_terminal_that_the_jit_is_compiling(monkeypatch, capsys):
    """``hdpt`` registers ``_say_compiling`` for the next JIT call; it speaks on a terminal with a cold cache only."""
    from hdpt import _jit_cache, cli

    calls = []
    monkeypatch.setattr(_aot, "_ON_FIRST_JIT", [])
    monkeypatch.setattr(_aot, "call_rebuilding", lambda fn, *a: calls.append(a) or 0)
    monkeypatch.setattr(_aot, "native", lambda name, args: None)
    told = []
    _aot.on_first_jit(told.append)
    _aot.on_first_jit(told.append)  # replaces, never stacks
    _aot.call(_aot.call, 1)
    _aot.call(_aot.call, 2)
    assert len(told) == 1 and len(calls) == 2

    class Tty:
        def __init__(self, tty):
            self.tty = tty

        def isatty(self):
            return self.tty

    for tty, cold, says in ((True, True, True), (False, True, False), (True, False, False)):
        monkeypatch.setattr(cli.sys, "stderr", Tty(tty))
        monkeypatch.setattr(_jit_cache, "looks_cold", lambda cold=cold: cold)
        monkeypatch.setattr(cli.click, "echo", lambda msg, err=False: print(msg))
        cli._say_compiling("no ahead-of-time kernel is installed")
        out = capsys.readouterr().out
        assert ("compiling the kernel with numba's JIT" in out) == says, (tty, cold, out)


def test_every_source_the_compiled_code_imports_is_in_the_hash_that_retires_a_build():
    """An edit to a module whose constants the kernel holds (hdpt.units) must retire the extension and
    the JIT cache: every module a compiled function's module imports, transitively, is hashed."""
    import ast

    from hdpt import _jit_cache

    pkg = _jit_cache._PKG
    covered = {f.resolve() for e in _jit_cache._COMPILED for f in ((pkg / e).rglob("*.py") if (pkg / e).is_dir() else [pkg / e])}
    runtime_only = {"hdpt._aot", "hdpt._jit_cache"}  # called around the compiled code, never compiled into it
    todo = [f for f in sorted(covered) if any(d in f.read_text() for d in ("@inlined", "@compiled", "@released"))]
    assert len(todo) >= 10, todo
    seen = set()
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [f"hdpt.{a.name}" for a in node.names] if node.module == "hdpt" else [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for name in names:
                if not name.startswith("hdpt.") or name in runtime_only or name == "hdpt.__version__":
                    continue
                target = pkg.parent.joinpath(*name.split("."))
                target = (target / "__init__.py" if target.is_dir() else target.with_suffix(".py")).resolve()
                assert target in covered, f"{f.name} imports {name}, which the source hash does not cover"
                todo.append(target)


def test_a_malformed_stamp_or_a_damaged_extension_file_means_the_jit(tmp_path, monkeypatch):
    """No traceback and no dlopen of a file that is not the one built: the JIT serves instead."""
    stamp = tmp_path / "_native.json"
    monkeypatch.setattr(_aot, "STAMP_FILE", stamp)
    monkeypatch.setattr(_aot, "_PKG", tmp_path)
    monkeypatch.setattr(_aot, "source_hash", lambda: "ab" * 8)
    monkeypatch.setenv("HDPT_JIT", "")
    good = [["a", "<f8", 1, True, True, True]]
    for types in (5, [1], {"run_segment": 5, "bogus": []}, {"run_segment": 1.5}):
        stamp.write_text(json.dumps({"source_hash": "ab" * 8, "numpy": np.__version__, "types": types, "files": {}}))
        nat = _aot._Native()
        monkeypatch.setattr(_aot, "_NATIVE", nat)
        assert _aot.native("run_segment", (np.zeros(3),)) is None  # no exception
    lib = tmp_path / "_native_kernel.cpython-311-x86_64-linux-gnu.so"
    lib.write_bytes(b"\x7fELF truncated")
    files = {"_native_kernel": [999, "0" * 64]}
    stamp.write_text(json.dumps({"source_hash": "ab" * 8, "numpy": np.__version__, "types": {"run_segment": good}, "files": files}))
    nat = _aot._Native()
    monkeypatch.setattr(_aot, "_NATIVE", nat)
    monkeypatch.setattr(_aot.importlib, "import_module", lambda name: pytest.fail(f"{name} was loaded"))
    assert _aot.native("run_segment", (np.zeros(3),)) is None
    assert "not the file that was built" in _aot.status()
    for value, jit in (("1", True), ("yes", True), ("0", False), ("false", False), (" ", False)):
        monkeypatch.setenv("HDPT_JIT", value)
        assert (_aot._load_stamp()[2] == "HDPT_JIT is set") == jit, value


def test_the_reference_controller_refuses_a_measurement_of_the_wrong_length_and_converts_other_dtypes():
    from hdpt.errors import UsageError
    from hdpt.plant import Plant, ReferenceController

    p = Plant.from_files(VEHICLE, cycle="nycc")
    m = p.measure_array().copy()
    want = ReferenceController(p).update_array(m)  # a fresh controller each time: the same state
    for other in (m.astype(">f8"), m[::-1].copy()[::-1], np.repeat(m, 2)[::2], list(m)):
        assert ReferenceController(p).update_array(other) == want
    c = ReferenceController(p)
    for bad in (np.zeros(2), m[None, :], "abc", None):
        with pytest.raises(UsageError):
            c.update_array(bad)
