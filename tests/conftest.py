"""Shared helpers: the shipped files, and small in-memory variants of them for tests."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from hdpt.api import RunInputs, load_inputs
from hdpt.config import Cycle, Schedule, Vehicle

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
