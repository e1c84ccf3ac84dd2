"""Shared helpers: the shipped files, and small in-memory variants of them for tests."""

from __future__ import annotations

import copy
import dataclasses
import functools
import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from hdpt.api import RunInputs, RunOutput, load_inputs, run
from hdpt.config import Cycle, Schedule, Vehicle

# the suite's runs write no input-cache entries into the user's cache folder (hdpt.io.input_cache); the tests of
# the cache turn it on in a folder of their own (tests/integration/test_input_cache.py)
os.environ.setdefault("HDPT_INPUT_CACHE", "0")

ROOT = Path(__file__).resolve().parents[1]
VEHICLES = sorted((ROOT / "vehicles").glob("*.yaml"))
CYCLES = sorted((ROOT / "cycles").glob("*.yaml"))
SCHEDULES = sorted((ROOT / "schedules").glob("*.yaml"))
HD16T = ROOT / "vehicles" / "hd16t.yaml"


def vehicle_dict(path: Path = HD16T) -> dict:
    return copy.deepcopy(yaml.safe_load(path.read_text()))


def make_vehicle(changes=None, path: Path = HD16T) -> Vehicle:
    d = vehicle_dict(path)
    if changes:
        changes(d)
    return Vehicle.model_validate(d, context={"base_dir": path.parent})


def stalling_engine(d: dict) -> None:
    """Change a vehicle dict so that its engine stalls at idle: no idle governor, a converter five times as stiff."""
    d["engine_controller"]["idle_governor"] = {"kp_nm_per_rpm": 0.0, "ki_nm_per_rpm_s": 0.0, "max_torque_nm": 1.0}
    d["engine"].pop("accessory_load")  # a 1 N·m governor could not carry it: validation refuses that
    d["torque_converter"]["input_torque_at_reference_nm"] = [x * 5 for x in d["torque_converter"]["input_torque_at_reference_nm"]]


def make_cycle(time_s, speed_mps, name="test", grade_frac=None) -> Cycle:
    return Cycle(schema_version=1, name=name, time_s=list(time_s), speed_mps=list(speed_mps), grade_frac=None if grade_frac is None else list(grade_frac))


def inputs_with(vehicle: Vehicle | None = None, cycle: Cycle | None = None, schedule: Schedule | None = None) -> RunInputs:
    base = load_inputs(HD16T)
    return RunInputs(vehicle or base.vehicle, cycle or base.cycle, schedule or base.schedule, base.vehicle_path, base.cycle_path, base.schedule_path)


@pytest.fixture(scope="session")
def hd16t_inputs() -> RunInputs:
    return load_inputs(HD16T)


class Forbidden(Exception):
    """Raised by a function that forbid() replaced."""


@pytest.fixture
def forbid(monkeypatch):
    """``calls = forbid(module, "name")``: during the test, calling ``module.name`` records the call in
    ``calls`` and raises Forbidden, so a test can assert that a step (simulating, deriving) never
    started. A test that relies on it should have a sibling showing the guarded name is the one the
    command calls (see test_the_guards_see_a_run), or the guard could silently guard nothing."""

    def install(module, name: str) -> list:
        calls: list = []

        def refuse(*args, **kwargs):
            calls.append((args, kwargs))
            raise Forbidden(f"{module.__name__}.{name} was called")

        monkeypatch.setattr(module, name, refuse)
        return calls

    return install


# ----------------------------------------------------------------------------- runs shared between tests


def shipped_case(*files: Path, slow_cycles=("long_haul_truck",)):
    """A pytest.param of shipped files (vehicle, cycle[, schedule]) for a test that calls shipped_run():
    tests of one vehicle × cycle go to one xdist worker (one group each, so the groups still spread
    over the workers), where the run they share is simulated once. The long-haul runs are slow."""
    vehicle, cycle = files[:2]
    marks = [pytest.mark.xdist_group(f"shipped-{vehicle.stem}-{cycle.stem}")]
    if cycle.stem in slow_cycles:
        marks.append(pytest.mark.slow)
    return pytest.param(*files, id="-".join(f.stem for f in files), marks=marks)


@functools.lru_cache(maxsize=None)
def _shipped_inputs(vehicle: Path, cycle: Path | None, schedule: Path | None) -> RunInputs:
    return load_inputs(vehicle, cycle=cycle, schedule=schedule)


@functools.lru_cache(maxsize=None)
def _shipped_run(vehicle: Path, cycle: Path, schedule: Path, alpha_deg: float | None, dt_s: float, stepping: str) -> RunOutput:
    return run(_shipped_inputs(vehicle, cycle, schedule), alpha_deg=alpha_deg, dt_s=dt_s, write_log=False, stepping=stepping)


def shipped_run(
    vehicle: Path = HD16T,
    cycle: Path | None = None,
    schedule: Path | None = None,
    *,
    alpha_deg: float | None = None,
    dt_s: float = 1e-3,
    stepping: str = "fixed",
) -> RunOutput:
    """``run(load_inputs(vehicle, cycle, schedule), alpha_deg=..., dt_s=..., write_log=False)`` of files on
    disk, simulated once per test process: the golden tests, the energy audit and the physics tests
    ask for the same runs. The cycle and schedule default to the vehicle's. Each call gets its own
    copy of the summary; the SimResult is shared and must not be changed."""
    inputs = _shipped_inputs(vehicle, cycle, schedule)
    out = _shipped_run(inputs.vehicle_path.resolve(), inputs.cycle_path.resolve(), inputs.schedule_path.resolve(), alpha_deg, dt_s, stepping)
    return dataclasses.replace(out, summary=copy.deepcopy(out.summary))


# ----------------------------------------------------------------------------- comparing long logs


def assert_approx(actual, expected, *, rel: float | None = None, abs: float | None = None) -> None:
    """``assert actual == pytest.approx(expected, rel=rel, abs=abs)``, vectorised for long arrays.

    pytest.approx compares element by element in Python: tens of seconds on a 1.9-million-row log.
    Same tolerance as pytest.approx: max(rel·|expected|, abs), rel 1e-6 and abs 1e-12 by default,
    abs alone when only abs is given; equal values (infinities too) pass, NaN never does."""
    a = np.asarray(actual, dtype=float)
    e = np.asarray(expected, dtype=float)
    assert e.ndim == 0 or a.shape == e.shape, f"shapes differ: {a.shape} != {e.shape}"
    e = np.broadcast_to(e, a.shape)
    if rel is None and abs is not None:
        tol = np.full(a.shape, abs)
    else:
        tol = np.maximum((1e-6 if rel is None else rel) * np.abs(e), 1e-12 if abs is None else abs)
    with np.errstate(invalid="ignore"):
        ok = (a == e) | (np.abs(a - e) <= tol)
    if not ok.all():
        bad = np.flatnonzero(~ok)
        i = bad[0]
        raise AssertionError(f"{bad.size} of {a.size} values outside the tolerance; the first, at index {i}: {a.flat[i]!r} != {e.flat[i]!r} ± {tol.flat[i]!r}")


def pytest_collection_modifyitems(config, items):
    """``--dist loadgroup``: a test without an xdist_group goes with its file (as ``--dist loadfile``
    would send it, so a module's fixtures are built once); the tests of a shipped_case() go with the
    others of the same vehicle × cycle, to the worker that simulates their shared run."""
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            group = item.nodeid if item.get_closest_marker("start_first") else item.nodeid.split("::")[0]
            item.add_marker(pytest.mark.xdist_group(group))
    # the longest tests first, each in its own group: they run beside the rest instead of after it
    items.sort(key=lambda item: 0 if item.get_closest_marker("start_first") else 1)
