"""The DP over gear sequences (hdpt.study.optimal): against brute force, and its quasi-static model by hand."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from hdpt.study import optimal as O
from tests.conftest import make_cycle, make_vehicle


def _costs(fuel, up_ok=None, down_ok=None, dt=1.0):
    K, G = fuel.shape
    z = np.zeros((K, G))
    f = np.zeros((K, G), dtype=bool)
    return O.Costs(
        np.arange(K) * dt,
        dt,
        z[:, 0],
        z[:, 0],
        fuel,
        z.copy(),
        f,
        f.copy(),
        z,
        z,
        z,
        np.ones((K, G), dtype=bool) if up_ok is None else up_ok,
        np.ones((K, G), dtype=bool) if down_ok is None else down_ok,
    )


def _brute(fuel, rules, up_ok, down_ok, start=1):
    """Every sequence of gears, checked rule by rule: the least objective and its sequences."""
    K, G = fuel.shape
    D = math.ceil(rules.min_time_in_gear_s / rules.dt_s - 1e-9)
    best = math.inf
    for seq in itertools.product(range(1, G + 1), repeat=K):
        if seq[0] != start:
            continue
        ok, since, cost = True, D, fuel[0, seq[0] - 1] * rules.dt_s  # the start gear is free to shift
        for k in range(1, K):
            if seq[k] != seq[k - 1]:
                jump = abs(seq[k] - seq[k - 1])
                up = seq[k] > seq[k - 1]
                if since < D or (jump > 1 and not rules.allow_skips) or (up and not up_ok[k, seq[k] - 1]) or (not up and not down_ok[k, seq[k] - 1]):
                    ok = False
                    break
                cost += rules.shift_cost_g * 1e-3
                since = 1
            else:
                since = min(since + 1, D) if D else 0
            cost += fuel[k, seq[k] - 1] * rules.dt_s
        if ok and cost < best:
            best = cost
    return best


@pytest.mark.parametrize("seed", range(12))
def test_dp_equals_brute_force_on_small_cases(seed):
    rng = np.random.default_rng(seed)
    K, G = 7, 3
    fuel = rng.uniform(0.5e-3, 3e-3, size=(K, G))
    fuel[rng.uniform(size=(K, G)) < 0.15] = np.inf  # some gears cannot drive some intervals
    fuel[:, 0] = np.where(np.isfinite(fuel[:, 0]), fuel[:, 0], 2e-3)  # first gear always can: a solution exists
    up_ok = rng.uniform(size=(K, G)) > 0.2
    down_ok = rng.uniform(size=(K, G)) > 0.2
    rules = O.GearRules(min_time_in_gear_s=float(rng.integers(0, 3)), shift_cost_g=float(rng.uniform(0, 2)), allow_skips=bool(seed % 2), standstill_gear=0)
    sol = O.solve(_costs(fuel, up_ok, down_ok), rules)
    want = _brute(fuel, rules, up_ok, down_ok)
    assert sol.cost_kg == pytest.approx(want, rel=1e-12)
    # the sequence it returns obeys the rules and costs what it says
    assert sol.gears[0] == 1
    assert sol.fuel_kg + sol.shift_count * rules.shift_cost_g * 1e-3 == pytest.approx(sol.cost_kg, rel=1e-12)


def test_dp_by_hand_a_shift_pays_only_when_it_saves_more_than_it_costs():
    # gear 2 saves 0.4 g/s for 3 s = 1.2 g against gear 1
    fuel = np.array([[1.0, 9.0], [1.0, 0.6], [1.0, 0.6], [1.0, 0.6]]) * 1e-3
    cheap = O.solve(_costs(fuel), O.GearRules(min_time_in_gear_s=0, shift_cost_g=1.0, standstill_gear=0))
    assert cheap.gears.tolist() == [1, 2, 2, 2] and cheap.cost_kg == pytest.approx((1.0 + 1.8 + 1.0) * 1e-3)
    dear = O.solve(_costs(fuel), O.GearRules(min_time_in_gear_s=0, shift_cost_g=1.3, standstill_gear=0))
    assert dear.gears.tolist() == [1, 1, 1, 1] and dear.shift_count == 0
    # a minimum time in gear of 2 s: the shift comes one interval later
    late = O.solve(_costs(fuel), O.GearRules(min_time_in_gear_s=2, shift_cost_g=0.0, standstill_gear=0))
    assert late.gears.tolist() == [1, 2, 2, 2]  # the start gear counts as settled
    fuel2 = np.array([[1.0, 9.0], [1.0, 0.6], [0.1, 9.0], [1.0, 0.6], [1.0, 0.6]]) * 1e-3
    hold = O.solve(_costs(fuel2), O.GearRules(min_time_in_gear_s=2, shift_cost_g=0.0, standstill_gear=0))
    assert hold.gears.tolist() in ([1, 1, 1, 2, 2], [1, 2, 2, 2, 2])  # no 1→2→1 within 2 s
    assert np.count_nonzero(np.diff(hold.gears)) <= 1


def test_quasi_static_cost_of_a_steady_cruise_by_hand():
    """At a steady speed on a level road the wheel force is rolling + aero; the cost in top gear is
    the fuel map at the converter's steady point, found here independently by bisection."""
    v = make_vehicle()
    vmps = 20.0
    cyc = make_cycle([0, 10, 20], [vmps, vmps, vmps])
    rules = O.GearRules(standstill_gear=0)
    co = O.quasi_static_costs(v, cyc, rules)
    b = v.body
    f_road = b.mass_kg * b.gravity_mps2 * b.rolling_resistance_coefficient + 0.5 * b.air_density_kg_per_m3 * b.drag_area_m2 * vmps**2
    i_f = v.final_drive.planetary_ratio * v.final_drive.side_ratio
    g = v.gearbox.gears[-1]
    t_t = f_road * b.wheel_radius_m / (i_f * v.final_drive.efficiency) / (g.ratio * g.efficiency)
    w_t = vmps / b.wheel_radius_m * i_f * g.ratio
    from hdpt.compile import converter_params, engine_params

    tc, eng = converter_params(v), engine_params(v)

    def turbine_torque(w_e):
        nu = w_t / w_e
        return np.interp(nu, tc.ratio_axis, tc.torque_ratio) * np.interp(nu, tc.ratio_axis, tc.capacity_nms2) * w_e**2

    lo, hi = w_t * 1.0001, eng.spd_max_radps
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if turbine_torque(mid) < t_t else (lo, mid)
    w_e = 0.5 * (lo + hi)
    nu = w_t / w_e
    t_e = np.interp(nu, tc.ratio_axis, tc.capacity_nms2) * w_e**2 + v.engine.accessory_load.power_kw[0] * 1e3 / w_e
    want = float(O.engine_fuel_kgps(eng, np.array([w_e]), np.array([t_e]))[0])
    assert co.spd_engine_radps[0, -1] == pytest.approx(w_e, rel=2e-3)
    assert co.fuel_kgps[0, -1] == pytest.approx(want, rel=3e-3)
    assert not co.short[0, -1] and co.penalty_kgps[0, -1] == 0.0


def test_standstill_gear_and_overspeed_are_kept_out():
    v = make_vehicle()
    cyc = make_cycle([0, 5, 10, 40, 45], [0, 0, 3, 28, 28])  # 28 m/s: 1st gear would overspeed
    co = O.quasi_static_costs(v, cyc, O.GearRules())
    assert np.isinf(co.penalty_kgps[0, 1:]).all() and co.penalty_kgps[0, 0] == 0.0  # standing: 1st only
    assert co.overspeed[-1, 0] and not co.overspeed[-1, -1]
    sol = O.optimal_gears(v, cyc, O.GearRules())
    assert sol.gears[0] == 1 and sol.gears[-1] > 1 and sol.overspeed_s == 0.0


def test_bad_rules_are_refused():
    from hdpt.errors import UsageError

    for rules in (O.GearRules(min_time_in_gear_s=-1), O.GearRules(shift_cost_g=math.nan), O.GearRules(standstill_gear=9), O.GearRules(dt_s=0.0)):
        with pytest.raises(UsageError):
            rules.check(4)


def test_a_problem_too_large_for_memory_is_refused_before_any_work():
    from hdpt.errors import UsageError

    v = make_vehicle()
    cyc = make_cycle([0, 900_000], [10.0, 10.0])  # 250 h at 1 s intervals, 61 time-in-gear states
    with pytest.raises(UsageError, match="MiB"):
        O.optimal_gears(v, cyc, O.GearRules(min_time_in_gear_s=60))
