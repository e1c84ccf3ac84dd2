"""The optimiser's search box (hdpt.study.optimize.Space): every point is a valid schedule."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hdpt.compile import schedule_params
from hdpt.config import Schedule, load_schedule, resolve_file
from hdpt.errors import UsageError
from hdpt.study import optimize as opt
from tests.conftest import make_vehicle

VEH = make_vehicle()
SPACE = opt.Space.of(VEH)
BOUNDS = SPACE.bounds


def test_the_box_has_alpha_and_four_numbers_per_gear_pair():
    assert len(BOUNDS) == 1 + 4 * (len(VEH.gearbox.gears) - 1) == 13
    assert all(lo < hi for lo, hi in BOUNDS)
    # the upshift speeds a pair can use: from the next gear's idle (×1.1) to this gear's rated speed
    assert all(lo < hi for lo, hi in zip(SPACE.lo_mph, SPACE.hi_mph))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=13, max_size=13))
def test_every_point_of_the_box_is_a_valid_ordered_schedule(u):
    x = np.array([lo + f * (hi - lo) for f, (lo, hi) in zip(u, BOUNDS)])
    sched = SPACE.schedule(x, "p", opt.OptimizeSettings())
    Schedule.model_validate(sched.model_dump())  # validates as a file would
    schedule_params(sched, VEH)  # and compiles for the vehicle
    lines = sched.speed_throttle.lines
    for a, b in zip(lines, lines[1:]):
        assert b.upshift_speed_mph[0] >= a.upshift_speed_mph[0] + opt.LINE_GAP_MPH - 1e-3
        assert b.upshift_speed_mph[1] >= a.upshift_speed_mph[1] + opt.LINE_GAP_MPH - 1e-3
    for ln in lines:
        assert ln.upshift_speed_mph[1] >= ln.upshift_speed_mph[0]  # later upshifts at full pedal
        assert all(opt.MIN_DOWNSHIFT_MPH - 1e-9 <= d < u for d, u in zip(ln.downshift_speed_mph, ln.upshift_speed_mph))


def test_encode_finds_the_point_of_a_schedule_inside_the_box():
    sched = load_schedule(resolve_file("hd16t_speed_throttle", "schedule"))
    x = SPACE.encode(40.0, sched)
    back = SPACE.schedule(x, "b", opt.OptimizeSettings())
    for ln, got in zip(sched.speed_throttle.lines, back.speed_throttle.lines):
        want_up = np.interp([0, 100], ln.pedal_pct, ln.upshift_speed_mph)
        k = ln.from_gear - 1
        lo, hi = SPACE.lo_mph[k], SPACE.hi_mph[k]
        assert got.upshift_speed_mph == pytest.approx(np.clip(want_up, lo, hi), abs=0.01)
        assert got.downshift_speed_mph == pytest.approx(np.array(got.upshift_speed_mph) - 3.0, abs=0.01)  # 3 mph hysteresis kept
    with pytest.raises(UsageError, match="speed_throttle"):
        SPACE.encode(40.0, load_schedule(resolve_file("baseline_engine_speed", "schedule")))


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"budget": 5}, "--budget"),
        ({"seed": -1}, "--seed"),
        ({"popsize": 1}, "--popsize"),
        ({"shift_cap": 0.5}, "--shift-cap"),
        ({"quality_weight": float("nan")}, "--quality-weight"),
    ],
)
def test_bad_settings_are_refused(kwargs, needle):
    with pytest.raises(UsageError, match=needle):
        opt.OptimizeSettings(**kwargs).check()


def test_weights_are_one_per_cycle_and_normalised():
    assert opt.parse_weights(None, 3) == pytest.approx([1 / 3] * 3)
    assert opt.parse_weights("2,1,1", 3) == pytest.approx([0.5, 0.25, 0.25])
    for bad in ("1,1", "1,x,1", "0,0,0", "1,-1,1", "1,inf,1"):
        with pytest.raises(UsageError, match="--weights"):
            opt.parse_weights(bad, 3)


def test_an_interrupted_search_says_how_much_of_the_budget_it_had_spent():
    from types import SimpleNamespace

    from hdpt.errors import Interrupted

    class Quadratic:
        settings = opt.OptimizeSettings(budget=40, popsize=5)
        space = SimpleNamespace(bounds=[(0.0, 1.0), (0.0, 1.0)])

        def __call__(self, x):
            return float(np.sum(np.asarray(x) ** 2))

    calls = [0]

    def map_fn(fn, xs):
        calls[0] += 1
        if calls[0] == 2:  # Ctrl-C during the second generation
            raise Interrupted("interrupted: 3 of 10 simulations of this stage had finished")
        return [fn(x) for x in xs]

    with pytest.raises(Interrupted, match=r"after 10 of the budget's 40 evaluations \(this generation's 10 unfinished\); nothing was written"):
        opt.optimize(Quadratic(), None, map_fn)
