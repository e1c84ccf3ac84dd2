"""Shared helpers: the shipped files, and small in-memory variants of them for tests."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from hdpt.api import RunInputs, load_inputs
from hdpt.spec import Cycle, Schedule, Vehicle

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


def make_cycle(time_s, speed_mps, name="test", grade_frac=None) -> Cycle:
    return Cycle(schema_version=1, name=name, time_s=list(time_s), speed_mps=list(speed_mps),
                 grade_frac=None if grade_frac is None else list(grade_frac))


def inputs_with(vehicle: Vehicle | None = None, cycle: Cycle | None = None, schedule: Schedule | None = None) -> RunInputs:
    base = load_inputs(HD16T)
    return RunInputs(vehicle or base.vehicle, cycle or base.cycle, schedule or base.schedule,
                     base.vehicle_path, base.cycle_path, base.schedule_path)


@pytest.fixture(scope="session")
def hd16t_inputs() -> RunInputs:
    return load_inputs(HD16T)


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
        raise AssertionError(f"{bad.size} of {a.size} values outside the tolerance; the first, at index {i}: "
                             f"{a.flat[i]!r} != {e.flat[i]!r} ± {tol.flat[i]!r}")
