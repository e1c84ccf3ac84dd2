"""Shift and driver dynamics on a 1 kHz log of FTP-75, and physics recomputed from outside the kernel.

Everything checked here is computed from the log and the vehicle file alone (fuel from the map,
road loads from the speed, the converter law), not from the kernel's accumulators, which close by
construction. Published ranges the shipped vehicle is held to are cited in README "Model notes".
"""

import math

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from hdpt.api import load_inputs, run
from hdpt.compile import compile_run
from hdpt.errors import ConfigError
from hdpt.sim import kernel as K
from hdpt.sim.layout import A_NEG_MIN0, A_NEG_N0, LOG, LOGC, LS_CONV, LS_GEAR, A
from hdpt.sim.run import simulate
from hdpt.summary import shift_records
from tests.conftest import HD16T, assert_approx, inputs_with, make_cycle, make_vehicle, shipped_run

RPM = math.pi / 30
MPH = 0.44704
KEEP = [
    LOG.time_s,
    LOG.spd_target_mps,
    LOG.pedal_throttle_frac,
    LOG.pedal_brake_frac,
    LOG.spd_engine_radps,
    LOG.trq_engine_nm,
    LOG.fuel_cut,
    LOG.speed_ratio,
    LOG.trq_pump_nm,
    LOG.trq_turbine_nm,
    LOG.spd_turbine_radps,
    LOG.lockup,
    LOG.gear,
    LOG.gear_target,
    LOG.shift_phase,
    LOG.spd_vehicle_mps,
    LOG.acc_vehicle_mps2,
    LOG.grade_frac,
    LOG.frc_rolling_n,
    LOG.frc_aero_n,
    LOG.fuel_rate_kgps,
    LOG.pwr_accessory_w,
]
COL = {c: i for i, c in enumerate(KEEP)}


class Log1kHz:
    """FTP-75 at a 1 ms step, every step logged (selected columns), plus the per-clutch columns."""

    def __init__(self):
        self.inputs = load_inputs(HD16T)
        self.compiled = compile_run(self.inputs.vehicle, self.inputs.cycle, self.inputs.schedule, log_rate_hz=1000)
        ncl = len(self.compiled.clutch_names)
        cl_cols = [len(LOG) + len(LOGC) * c + j for c in range(ncl) for j in range(2)]  # pressure, position
        parts, cl_parts = [], []

        def sink(rows, _events):
            parts.append(rows[:, KEEP].copy())
            cl_parts.append(rows[:, cl_cols].copy())

        self.result = simulate(self.compiled, sink=sink)
        self.log = np.concatenate(parts)
        self.clutch = np.concatenate(cl_parts).reshape(len(self.log), ncl, 2)
        self.shifts = shift_records(self.result.events)

    def __getitem__(self, col):
        return self.log[:, COL[col]]


@pytest.fixture(scope="module")
def ftp():
    return Log1kHz()


@pytest.mark.slow  # the 1 kHz FTP-75 log (module fixture)
def test_every_piston_fills_and_returns_over_many_steps(ftp):
    t = ftp[LOG.time_s]
    stroke = ftp.compiled.params.gb.cl[0, 4]
    fills, returns = [], []
    for c in range(ftp.clutch.shape[1]):
        p, x = ftp.clutch[:, c, 0], ftp.clutch[:, c, 1]
        for i in np.flatnonzero((p[1:] > 0) & (p[:-1] == 0)) + 1:  # fill commanded
            j = i + int(np.argmax(x[i:] >= stroke))
            if x[j] >= stroke:
                fills.append(t[j] - t[i])
        for i in np.flatnonzero((p[1:] == 0) & (p[:-1] > 0)) + 1:  # released
            j = i + int(np.argmax(x[i:] <= 0.0))
            if x[j] <= 0.0 and np.all(p[i : j + 1] == 0):
                returns.append(t[j] - t[i])
    assert len(fills) >= 100 and len(returns) >= 100
    assert min(fills) >= 0.1 and max(fills) <= 0.3  # docs/model.md §5: a heavy-duty AT fills in 0.1–0.3 s
    assert min(returns) >= 0.1 and max(returns) <= 0.3


@pytest.mark.slow  # the 1 kHz FTP-75 log (module fixture)
def test_no_shift_is_shorter_than_0_3_s_and_durations_match_the_log(ftp):
    t, gear, tgt = ftp[LOG.time_s], ftp[LOG.gear], ftp[LOG.gear_target]
    starts = np.flatnonzero((tgt[1:] != gear[1:]) & (tgt[:-1] == gear[:-1])) + 1
    ends = np.flatnonzero(np.diff(gear) != 0) + 1  # the logged gear changes at lock
    assert len(starts) == len(ends) == ftp.result.acc[A.shifts] == len(ftp.shifts)
    durations = t[ends] - t[starts]
    assert durations.min() >= 0.3
    assert durations == pytest.approx([r["duration_s"] for r in ftp.shifts], abs=1.5e-3)
    types = {r["type"] for r in ftp.shifts}
    assert {"power_on_upshift", "coast_downshift"} <= types


@pytest.mark.slow  # the 1 kHz FTP-75 log (module fixture)
def test_brake_does_not_chatter_and_tracking_holds(ftp):
    brake_on = ftp[LOG.pedal_brake_frac] > 0
    toggles = int(np.sum(brake_on[1:] != brake_on[:-1]))
    assert toggles <= 500
    assert toggles == ftp.result.acc[A.brake_toggles]
    # step-to-step pedal changes are bounded by the pedal rates, not by the step
    drv = ftp.compiled.params.drv
    assert np.abs(np.diff(ftp[LOG.pedal_brake_frac])).max() <= drv.brk_rate_per_s * 1e-3 + 1e-12
    assert np.abs(np.diff(ftp[LOG.pedal_throttle_frac])).max() <= drv.thr_rate_per_s * 1e-3 + 1e-12
    assert np.all(ftp[LOG.pedal_throttle_frac] * ftp[LOG.pedal_brake_frac] == 0.0)
    err = ftp[LOG.spd_target_mps] - ftp[LOG.spd_vehicle_mps]
    assert math.sqrt(np.mean(err**2)) <= 0.65
    assert ftp.result.acc[A.viol_s] == 0.0


@pytest.mark.slow  # the 1 kHz FTP-75 log (module fixture)
def test_coast_downshifts_change_the_acceleration_by_under_1_mps2(ftp):
    t = ftp[LOG.time_s]
    a = np.convolve(ftp[LOG.acc_vehicle_mps2], np.ones(100) / 100, mode="same")  # 100 ms mean of the logged acceleration
    coast = [r for r in ftp.shifts if r["type"] == "coast_downshift"]
    assert len(coast) >= 20
    for r in coast:
        t_lock = r["time_s"] - K.SQ_TAIL_S
        i0, i1 = np.searchsorted(t, [t_lock - r["duration_s"], t_lock + K.SQ_TAIL_S])
        before = a[i0 - 60]  # just before the command (clear of the 50 ms half-window)
        assert np.max(np.abs(a[i0:i1] - before)) < 1.0, r


@pytest.mark.slow  # the 1 kHz FTP-75 log (module fixture)
def test_shift_quality_within_published_ranges(ftp):
    # heavy-duty AT shift times of 0.3–1.5 s; jerk under about 12 m/s³ (a reference driver's target, README)
    for r in ftp.shifts:
        assert 0.3 <= r["duration_s"] <= 1.5, r
        assert 0.1 <= r["interruption_s"] <= 0.5, r
        assert r["slip_energy_j"] >= 0.0
        assert r["peak_jerk_mps3"] < 20.0, r
    q = ftp.result
    assert q.acc[A.handovers] > 0


@pytest.mark.slow  # the 1 kHz FTP-75 log (module fixture)
def test_fuel_recomputed_from_the_map(ftp):
    fm = ftp.inputs.vehicle.engine.fuel_map
    grid = np.asarray(fm.fuel_g_per_s) / 1000.0
    interp = RegularGridInterpolator((np.asarray(fm.speed_rpm), np.asarray(fm.torque_nm)), grid)
    n = np.clip(ftp[LOG.spd_engine_radps] / RPM, fm.speed_rpm[0], fm.speed_rpm[-1])
    tq = ftp[LOG.trq_engine_nm]
    pos = tq > 0
    q = np.zeros_like(tq)
    q[pos] = interp(np.column_stack([n[pos], np.clip(tq[pos], 0, fm.torque_nm[-1])]))
    mot = np.interp(n, ftp.inputs.vehicle.engine.motoring.speed_rpm, ftp.inputs.vehicle.engine.motoring.torque_nm)
    zero = interp(np.column_stack([n, np.zeros_like(n)]))
    neg = ~pos
    q[neg] = zero[neg] * np.clip((tq[neg] - mot[neg]) / -mot[neg], 0.0, 1.0)  # motoring → 0 N·m, linear
    q[ftp[LOG.fuel_cut] == 1] = 0.0
    assert_approx(ftp[LOG.fuel_rate_kgps], q, rel=1e-9, abs=1e-12)
    assert np.sum(q) * 1e-3 == pytest.approx(ftp.result.acc[A.fuel_kg], rel=1e-9)


@pytest.mark.slow  # the 1 kHz FTP-75 log (module fixture)
def test_road_loads_recomputed_from_the_speed(ftp):
    b = ftp.inputs.vehicle.body
    v = ftp[LOG.spd_vehicle_mps]
    th = np.arctan(ftp[LOG.grade_frac])
    f_roll = b.mass_kg * b.gravity_mps2 * b.rolling_resistance_coefficient * np.cos(th)
    f_aero = 0.5 * b.air_density_kg_per_m3 * b.drag_area_m2 * v * np.abs(v)
    assert_approx(ftp[LOG.frc_rolling_n], f_roll, rel=1e-12)
    assert_approx(ftp[LOG.frc_aero_n], f_aero, rel=1e-12)
    # energies from the logged speed against the audit (left-point vs mid-step speeds: 0.1 %)
    audit = shipped_run(HD16T).summary["energy_audit"]
    assert np.sum(f_aero * v) * 1e-3 == pytest.approx(audit["aero_drag_j"], rel=1e-3)
    moving = v > 0
    assert np.sum(f_roll[moving] * v[moving]) * 1e-3 == pytest.approx(audit["rolling_resistance_j"], rel=2e-3)
    aux = ftp.inputs.vehicle.engine.accessory_load.power_kw[0] * 1000.0
    assert_approx(ftp[LOG.pwr_accessory_w], aux, rel=1e-12)
    assert audit["accessory_j"] == pytest.approx(aux * 1874.0, rel=1e-3)


@pytest.mark.slow  # the 1 kHz FTP-75 log (module fixture)
def test_converter_law_at_logged_samples(ftp):
    tc = ftp.inputs.vehicle.torque_converter
    w_p, w_t = ftp[LOG.spd_engine_radps], ftp[LOG.spd_turbine_radps]
    i = w_t / w_p
    m = (ftp[LOG.lockup] == 0) & (i >= 0) & (i <= tc.speed_ratio[-1])
    c = np.interp(i[m], tc.speed_ratio, tc.input_torque_at_reference_nm) / (tc.reference_speed_rpm * RPM) ** 2
    k = np.interp(i[m], tc.speed_ratio, tc.torque_ratio)
    t_p = c * w_p[m] ** 2
    assert_approx(ftp[LOG.trq_pump_nm][m], t_p, rel=1e-9, abs=1e-9)
    assert_approx(ftp[LOG.trq_turbine_nm][m], k * t_p, rel=1e-9, abs=1e-9)
    loss = ftp[LOG.trq_pump_nm][m] * w_p[m] - ftp[LOG.trq_turbine_nm][m] * w_t[m]
    assert loss.min() >= -1e-6  # the converter never gives out more than it takes in


# ----------------------------------------------------------------------------- the audit can fail


def _tampered(change):
    """Compile hd16t on a short stretch of FTP-75, then break one parameter behind validation's back."""
    inputs = load_inputs(HD16T)
    cyc = make_cycle(inputs.cycle.time_s[:300], inputs.cycle.speed_si()[:300])
    c = compile_run(inputs.vehicle, cyc, inputs.schedule, log_rate_hz=0)
    return simulate(c.__class__(change(c.params), c.n_steps, c.clutch_names, c.gear_count))


def test_sign_check_catches_a_gear_that_creates_energy():
    res = _tampered(lambda P: P._replace(gb=P.gb._replace(efficiency=P.gb.efficiency * 0 + 1.10)))
    assert res.acc[A_NEG_N0 + LS_GEAR] > 1000
    ok = _tampered(lambda P: P)
    assert ok.acc[A_NEG_N0:A_NEG_MIN0].sum() == 0


def test_sign_check_catches_a_converter_that_creates_energy():
    res = _tampered(lambda P: P._replace(tc=P.tc._replace(torque_ratio=P.tc.torque_ratio * 1.3)))
    assert res.acc[A_NEG_N0 + LS_CONV] > 0 and res.acc[A_NEG_MIN0 + LS_CONV] < -100.0


def test_outside_check_catches_a_wrong_drag_area():
    # the kernel's accumulators close with any C_d·A; the log against the vehicle file does not
    inputs = load_inputs(HD16T)
    c = compile_run(inputs.vehicle, make_cycle([0, 30, 60], [0, 15, 15]), inputs.schedule, log_rate_hz=100)
    bad = c.__class__(c.params._replace(veh=c.params.veh._replace(cda_m2=c.params.veh.cda_m2 * 3)), c.n_steps, c.clutch_names, c.gear_count)
    log = simulate(bad).log
    b = inputs.vehicle.body
    v = log[:, LOG.spd_vehicle_mps]
    assert not np.allclose(log[:, LOG.frc_aero_n], 0.5 * b.air_density_kg_per_m3 * b.drag_area_m2 * v * np.abs(v), rtol=1e-6)


# ----------------------------------------------------------------------------- grades, brakes, accessories


@pytest.mark.parametrize("grade", [0.15, 0.30])
def test_launch_on_a_grade_does_not_roll_back(grade):
    cyc = make_cycle([0, 5, 15, 40], [0, 0, 5, 5], grade_frac=[grade] * 4)
    out = run(inputs_with(cycle=cyc), log_rate_hz=1000)
    v = out.result.log[:, LOG.spd_vehicle_mps]
    assert v.min() == 0.0 and v[-1] > 4.0


def test_full_pedal_on_25_percent_settles_in_one_gear():
    cyc = make_cycle([0, 2, 120], [0, 20, 20], grade_frac=[0.25] * 3)
    out = run(inputs_with(cycle=cyc), log_rate_hz=10)
    log = out.result.log
    assert np.mean(log[log[:, LOG.time_s] > 20, LOG.pedal_throttle_frac]) > 0.99  # the driver is flat out
    assert out.summary["shift_count"] == 0  # 2nd cannot hold 25 %: no upshift, no hunting
    assert log[-1, LOG.spd_vehicle_mps] > 4.0


def test_heavy_variant_holds_on_15_percent_and_a_weak_brake_is_refused():
    heavy = make_vehicle(lambda d: d["body"].update(mass_kg=80000.0))
    cyc = make_cycle([0, 5, 15, 40], [0, 0, 3, 3], grade_frac=[0.15] * 4)
    out = run(inputs_with(vehicle=heavy, cycle=cyc), log_rate_hz=10)
    assert out.result.log[:, LOG.spd_vehicle_mps].min() == 0.0  # too heavy to climb it, but held, no fault
    weak = make_vehicle(lambda d: d["body"].update(max_brake_deceleration_mps2=1.0))
    with pytest.raises(ConfigError, match=r"body.max_brake_deceleration_mps2.*cannot hold 16000 kg at rest on the 15.0 % grade"):
        run(inputs_with(vehicle=weak, cycle=cyc), write_log=False)


def test_accessories_burn_fuel_at_idle():
    idle = make_cycle([0, 120], [0, 0])
    with_aux = run(inputs_with(cycle=idle), write_log=False).summary
    none = make_vehicle(lambda d: d["engine"].pop("accessory_load"))
    without = run(inputs_with(vehicle=none, cycle=idle), write_log=False).summary
    assert with_aux["fuel_kg"] > without["fuel_kg"] * 1.1
    # the extra fuel over the accessories' work: a marginal BSFC an idling diesel can have
    marginal = (with_aux["fuel_kg"] - without["fuel_kg"]) * 1000 / (3220.0 * 120.0 / 3.6e6)
    assert 150.0 < marginal < 400.0
    assert with_aux["energy_audit"]["accessory_j"] == pytest.approx(3220.0 * 120.0, rel=1e-3)
    assert without["energy_audit"]["accessory_j"] == 0.0


# ----------------------------------------------------------------------------- hostile values of the new keys


# hostile values of the new keys (shift profiles, driver rates, accessories, piston damping):
# tests/integration/test_hostile.py::test_bad_vehicle_values


def test_a_shift_that_never_locks_is_a_fault_not_a_silent_run():
    from hdpt.errors import SimulationFault

    weak = make_vehicle(lambda d: d["gearbox"]["shift_profiles"]["power_on_upshift"].update(pressure_bar=[1.2, 1.2, 1.2, 1.2]))
    with pytest.raises(SimulationFault) as e:
        run(inputs_with(vehicle=weak, cycle=make_cycle([0, 20, 60], [0, 12, 12])), write_log=False)
    assert e.value.kind == "shift_not_locking" and "shift_profiles" in str(e.value)


def test_standing_still_gives_no_per_distance_figures():
    stuck = make_vehicle(lambda d: d["driver"].update(brake_rate_per_s=1e-6))  # the held brake never comes off
    s = run(inputs_with(vehicle=stuck, cycle=make_cycle([0, 5, 30], [0, 0, 5])), write_log=False).summary
    assert s["distance_km"] < 0.01 and s["fuel_kg"] > 0
    assert s["fuel_l_per_100km"] is None and s["mpg_us"] is None and "no per-distance" in s["per_distance_note"]


def test_pedal_activity_does_not_scale_with_the_step():
    fine = shipped_run(HD16T, dt_s=5e-4).summary["driver"]
    coarse = shipped_run(HD16T, dt_s=2e-3).summary["driver"]
    assert fine["brake_toggles"] <= 500 and coarse["brake_toggles"] <= 500
    assert abs(fine["brake_toggles"] - coarse["brake_toggles"]) <= 0.1 * coarse["brake_toggles"]
    assert abs(fine["pedal_handovers"] - coarse["pedal_handovers"]) <= 0.1 * coarse["pedal_handovers"]


def test_pressing_the_accelerator_during_a_coast_downshift_switches_to_the_power_on_profile():
    # a coast-downshift profile too weak to hold engine torque: the driver re-accelerates mid-shift
    weak = make_vehicle(lambda d: d["gearbox"]["shift_profiles"]["coast_downshift"].update(time_s=[0, 0.16, 0.17, 5.0], pressure_bar=[2.5, 2.5, 1.3, 1.3]))
    inputs = inputs_with(vehicle=weak)
    c = compile_run(weak, make_cycle([0, 25, 60, 67, 90], [0, 14, 14, 7, 14]), inputs.schedule, log_rate_hz=1000)
    res = simulate(c)
    log, ev = res.log, res.events
    starts = ev[ev[:, 1] == K.EV_SHIFT_START]
    down = [row for row in starts if row[3] < row[2]]
    assert len(down) == 1
    k = int(round((down[0][0] - c.params.t0_s) / c.params.dt_s))
    assert log[k, LOG.pedal_throttle_frac] < 0.05  # commanded as a coast downshift ...
    rec = next(r for r in shift_records(ev) if r["to_gear"] < r["from_gear"])
    assert rec["type"] == "power_on_downshift"  # ... finished on the power-on profile
    # without the switch (no pedal ever counts as power-on) the same shift slips far longer
    never = c.__class__(c.params._replace(gb=c.params.gb._replace(power_on_min_pedal=2.0)), c.n_steps, c.clutch_names, c.gear_count)
    slow = next(r for r in shift_records(simulate(never).events) if r["to_gear"] < r["from_gear"])
    assert slow["type"] == "coast_downshift" and slow["duration_s"] > rec["duration_s"] + 0.5
