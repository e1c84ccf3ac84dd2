"""Golden results: the summary of every shipped vehicle × cycle × schedule, compared with tolerance.

A change that moves any result fails here. If the move is intended, regenerate the files with

    HDPT_UPDATE_GOLDEN=1 python -m pytest tests/regression

and add a CHANGELOG.md entry saying what moved and why.
"""

import json
import math
import os
from pathlib import Path

import pytest

from tests.conftest import CYCLES, SCHEDULES, VEHICLES, shipped_case, shipped_run

GOLDEN = Path(__file__).parent / "golden"
UPDATE = os.environ.get("HDPT_UPDATE_GOLDEN") == "1"
RTOL = 1e-6  # the kernel is deterministic; this allows only round-off across platforms
KEYS = (
    "fuel_kg",
    "fuel_l_per_100km",
    "distance_km",
    "target_distance_km",
    "shift_count",
    "time_in_gear_s",
    "speed_error_rms_mps",
    "speed_error_max_mps",
    "trace_violation_s",
    "fuel_map_outside_s",
    "avg_bsfc_g_per_kwh",
    "energy_audit",
    "driver",
    "shift_quality",
    "loss_sign_check",
)
ENERGY_ABS_J = 1e-3  # energy terms near zero (grade on flat cycles, the residual) compared absolutely

CASES = [(v, c, s) for v in VEHICLES for c in CYCLES for s in SCHEDULES]
# adaptive stepping (its results differ from the fixed step's by design): each vehicle with its own schedule
ADAPTIVE_CASES = [(v, c) for v in VEHICLES for c in CYCLES]


def _select(summary: dict) -> dict:
    out = {k: summary[k] for k in KEYS}
    out["energy_audit"] = {k: v for k, v in summary["energy_audit"].items() if k not in ("residual_j", "residual_frac")}
    return out


def _close(a, b, path=""):
    if a is None or b is None:
        assert a is None and b is None, f"{path}: {a!r} != golden {b!r}"
    elif isinstance(a, dict):
        assert set(a) == set(b), f"{path}: keys differ"
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, str):
        assert a == b, f"{path}: {a!r} != golden {b!r}"
    elif isinstance(a, int) and not isinstance(a, bool):
        assert a == b, f"{path}: {a} != {b}"
    else:
        tol = max(RTOL * max(abs(a), abs(b)), ENERGY_ABS_J if path.startswith(".energy_audit") else 1e-12)
        assert math.isclose(a, b, rel_tol=0, abs_tol=tol), f"{path}: {a!r} != golden {b!r}"


def _check_golden(got: dict, path: Path) -> None:
    if UPDATE:
        path.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
        return
    assert path.exists(), f"no golden file {path.name}: run with HDPT_UPDATE_GOLDEN=1 and add a CHANGELOG entry"
    _close(got, json.loads(path.read_text()))


# the runs with the vehicle's own schedule are shared with the energy audit (tests/integration/test_physics.py)
@pytest.mark.parametrize("vehicle, cycle, schedule", [shipped_case(*case) for case in CASES])
def test_golden_summary(vehicle, cycle, schedule):
    out = shipped_run(vehicle, cycle, schedule)
    _check_golden(_select(out.summary), GOLDEN / f"{vehicle.stem}-{cycle.stem}-{schedule.stem}.json")


@pytest.mark.parametrize("vehicle, cycle", [shipped_case(*case) for case in ADAPTIVE_CASES])
def test_golden_summary_adaptive(vehicle, cycle):
    out = shipped_run(vehicle, cycle, stepping="adaptive")
    _check_golden(_select(out.summary) | {"stepping": out.summary["stepping"]}, GOLDEN / f"{vehicle.stem}-{cycle.stem}-adaptive.json")


def test_no_stale_golden_files():
    expected = {f"{v.stem}-{c.stem}-{s.stem}.json" for v, c, s in CASES} | {f"{v.stem}-{c.stem}-adaptive.json" for v, c in ADAPTIVE_CASES}
    assert {p.name for p in GOLDEN.glob("*.json")} <= expected
