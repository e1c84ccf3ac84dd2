"""Each kernel phase on its own (hdpt.sim.kernel), against figures computed by hand from the parameters.

The phases are numba functions; called from Python they compile standalone (cached like the rest).
The state comes from ``initial_state`` of a short run of the shipped 16 t truck, then set by hand.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hdpt.compile import compile_run
from hdpt.model.gearbox import CL_AREA, CL_DECAY, CL_PRELOAD, CL_SPRING, CL_STROKE
from hdpt.sim import kernel as K
from hdpt.sim.layout import LOG, LOGC, SC, XC, A, S, X, log_width
from hdpt.sim.run import EVENT_CAPACITY, initial_state
from tests.conftest import inputs_with, make_cycle, make_vehicle

pytestmark = pytest.mark.xdist_group("kernel_phases")  # one worker compiles the phases once


def setup(cycle=None, adaptive=False, grade=None):
    inp = inputs_with(cycle=cycle or make_cycle([0, 10, 30, 40], [0, 10, 10, 0], grade_frac=grade))
    c = compile_run(inp.vehicle, inp.cycle, inp.schedule, dt_s=1e-3, log_rate_hz=0, adaptive=adaptive)
    x, s, acc = initial_state(c)
    w = np.zeros(log_width(len(c.clutch_names)))
    ev = np.zeros((EVENT_CAPACITY, K.EV_COLS))
    return c, c.params, x, s, acc, w, ev


def test_driver_reads_the_trace_and_moves_the_pedals_at_their_rates():
    c, P, x, s, acc, w, ev = setup()
    x[X.spd_vehicle] = 4.0
    s[S.foot] = 0
    x[X.pedal_brake] = 0.0
    sin_th, cos_th = K.phase_driver(P, x, s, acc, w, 5.0, 1e-3)
    assert w[LOG.spd_target_mps] == pytest.approx(5.0)  # halfway along 0 → 10 m/s over 10 s
    assert w[LOG.spd_error_mps] == pytest.approx(1.0)
    assert (sin_th, cos_th) == (0.0, 1.0)
    assert 0.0 < x[X.pedal_throttle] <= P.drv.thr_rate_per_s * 1e-3 + 1e-15  # from 0, one step at the rate limit
    assert x[X.pedal_brake] == 0.0


def test_engine_control_follows_the_throttle_table_and_the_fuel_map():
    c, P, x, s, acc, w, ev = setup()
    eng, ctl = P.eng, P.ctl
    i, j = 5, 4  # a node of the fuel map: bilinear interpolation returns the grid value
    x[X.spd_engine] = eng.fm_spd_radps[i]
    x[X.trq_engine] = eng.fm_trq_nm[j]
    x[X.pedal_throttle] = 0.5
    t_e, t_mot, tau, t_aux, governing = K.phase_engine_control(P, x, s, w, 1e-3, False)
    w_e = eng.fm_spd_radps[i]
    t_full = np.interp(w_e, eng.spd_axis_radps, eng.trq_full_nm)
    t_req = ctl.tan_alpha_nms * (ctl.spd_idle_radps + (ctl.spd_max_radps - ctl.spd_idle_radps) * 0.5 - w_e)  # eq 26
    assert w[LOG.trq_command_nm] == pytest.approx(min(max(t_req, t_mot), t_full), rel=1e-12)
    assert w[LOG.fuel_rate_kgps] == pytest.approx(eng.fm_fuel_kgps[i, j], rel=1e-12)
    assert t_aux == pytest.approx(np.interp(w_e, eng.spd_axis_radps, eng.aux_pwr_w) / w_e, rel=1e-12)
    assert not governing and t_e == eng.fm_trq_nm[j]
    # a long step: the torque that acts is the mean of eq 29's exponential approach over the step
    t_cmd = w[LOG.trq_command_nm]
    t_mean, *_ = K.phase_engine_control(P, x, s, w, 0.05, True)
    if t_cmd > eng.fm_trq_nm[j]:
        r = tau / 0.05
        assert t_mean == pytest.approx(t_cmd + (eng.fm_trq_nm[j] - t_cmd) * r * (1 - math.exp(-1 / r)), rel=1e-12)
    else:
        assert t_mean == pytest.approx(t_cmd, rel=1e-12)  # decreases are immediate


def test_converter_torques_are_the_table_law_and_zero_when_locked_up():
    c, P, x, s, acc, w, ev = setup()
    tc = P.tc
    k = 3  # speed ratio on a table node
    x[X.spd_engine] = 150.0
    x[X.spd_turbine] = tc.ratio_axis[k] * 150.0
    t_p, t_t = K.phase_converter(P, x, s, w)
    assert t_p == pytest.approx(tc.capacity_nms2[k] * 150.0**2, rel=1e-9)  # T_p = C(ν)·ω_p²
    assert t_t == pytest.approx(tc.torque_ratio[k] * t_p, rel=1e-9)  # T_t = K(ν)·T_p
    s[S.lockup] = 1
    assert K.phase_converter(P, x, s, w) == (0.0, 0.0) and w[LOG.speed_ratio] == 1.0


def test_road_load_is_grade_rolling_aero_and_the_brake():
    c, P, x, s, acc, w, ev = setup(grade=[0.05, 0.05, 0.05, 0.05])
    veh = P.veh
    x[X.spd_vehicle] = 20.0
    x[X.pedal_brake] = 0.25
    s[S.hill_hold] = 0
    th = math.atan(0.05)
    f_grade, f_roll, f_aero, f_brake = K.phase_road_load(P, x, s, w, math.sin(th), math.cos(th))
    mg = veh.mass_kg * veh.gravity_mps2
    assert f_grade == pytest.approx(mg * math.sin(th)) and f_roll == pytest.approx(mg * veh.crr * math.cos(th))
    assert f_aero == pytest.approx(0.5 * veh.rho_air * veh.cda_m2 * 400.0)
    assert f_brake == pytest.approx(0.25 * veh.brake_max_n)
    x[X.pedal_brake] = 0.0
    s[S.hill_hold] = 1  # held at rest on the grade: the brake carries 1.2 × the grade force
    assert K.phase_road_load(P, x, s, w, math.sin(th), math.cos(th))[3] == pytest.approx(1.2 * mg * math.sin(th))


def test_shift_starts_on_a_fine_step_and_is_postponed_on_a_long_one():
    c, P, x, s, acc, w, ev = setup()
    up = P.sch.up_radps[0]
    x[X.spd_vehicle] = 10.0
    x[X.spd_turbine] = x[X.spd_engine] = up * 1.05  # above the 1→2 line (turbine-speed signal)
    x[X.time_in_gear] = 10.0
    x[X.pedal_throttle] = 0.5
    K.phase_shift(P, x, s, acc, w, ev, 20.0, 0.05, True, 1000.0)  # a long step: not here
    assert s[S.phase] == K.PHASE_IN_GEAR and x[X.fine_until] > 20.0 and acc[A.shifts] == 0
    K.phase_shift(P, x, s, acc, w, ev, 20.05, 1e-3, False, 1000.0)
    assert s[S.phase] == K.PHASE_RELEASE and s[S.target] == 1 and acc[A.shifts] == 1
    assert s[S.shift_type] == 0  # power-on upshift at half pedal
    off = [cl for cl in range(len(c.clutch_names)) if P.gb.clutch_mask[0, cl] == 1 and P.gb.clutch_mask[1, cl] == 0]
    assert off and all(s[len(S) + len(SC) * cl + SC.cmd] == 0 for cl in off)
    assert ev[int(s[S.n_events]) - 1, 1] == K.EV_SHIFT_START


def test_clutch_piston_steps_exactly_towards_its_equilibrium():
    c, P, x, s, acc, w, ev = setup()
    cl = P.gb.cl
    j = next(i for i in range(len(c.clutch_names)) if P.gb.clutch_mask[0, i] == 0)  # a released clutch
    s[len(S) + len(SC) * j + SC.cmd] = 1
    s[len(S) + len(SC) * j + SC.profile] = -1  # line pressure
    x[len(X) + len(XC) * j + XC.piston_pos] = 0.0
    K.phase_clutches(P, x, s, w, 1e-3, 1)
    p = P.gb.line_pressure_pa
    x_eq = (p * cl[j, CL_AREA] - cl[j, CL_PRELOAD]) / cl[j, CL_SPRING]
    expect = min(x_eq + (0.0 - x_eq) * cl[j, CL_DECAY], cl[j, CL_STROKE])
    assert x[len(X) + len(XC) * j + XC.piston_pos] == pytest.approx(expect, rel=1e-12)
    assert w[len(LOG) + len(LOGC) * j + LOGC.pressure_pa] == p
    assert w[len(LOG) + len(LOGC) * j + LOGC.trq_capacity_in_nm] == 0.0  # not yet at the plates


def test_drive_locked_accelerates_one_rigid_mass():
    c, P, x, s, acc, w, ev = setup()
    veh, gb = P.veh, P.gb
    x[X.spd_vehicle] = 5.0
    t_t = 800.0
    v_new, w_t_new, fric, acc_v, t_in, t_go, f_w, ratio, t_stage = K.drive_locked(P, x, s, ev, 1.0, 1e-3, 1e9, 0.0, t_t, 0.0, 100.0, 900.0, 200.0, 0.0)
    r = veh.wheel_radius_m
    g = gb.ratio[0] * veh.final_ratio / r
    m_eff = veh.mass_kg + veh.wheel_inertia_kgm2 / r**2 + P.tc.turbine_inertia_kgm2 * g * g
    f_wheel = t_t * gb.ratio[0] * gb.efficiency[0] * veh.final_ratio * veh.final_eff / r
    assert f_w == pytest.approx(f_wheel, rel=1e-12)
    assert acc_v == pytest.approx((f_wheel - 100.0 - 200.0 - 900.0) / m_eff, rel=1e-9)
    assert w_t_new == pytest.approx(g * v_new, rel=1e-12) and s[S.phase] == K.PHASE_IN_GEAR


def test_engine_speed_explicit_on_fine_steps_and_backward_euler_on_long_ones():
    c, P, x, s, acc, w, ev = setup()
    eng, tc = P.eng, P.tc
    x[X.spd_engine], x[X.spd_turbine] = 120.0, 30.0
    x[X.trq_engine] = 500.0
    w_e_new, t_e_new = K.phase_engine(P, x, s, 1e-3, False, False, 30.0, 0.0, 500.0, 600.0, 400.0, -50.0, 0.2, 20.0, 2000.0)
    assert w_e_new == pytest.approx(120.0 + (500.0 - 400.0 - 20.0) / eng.inertia_kgm2 * 1e-3, rel=1e-12)
    assert t_e_new == pytest.approx(500.0 + (600.0 - 500.0) * 1e-3 / 0.2, rel=1e-12)  # eq 29, one Euler step
    w_imp, t_t = K.engine_speed_implicit(P, x, s, 0.05, 500.0, 20.0, False)
    t_p, t_t2, _, _ = K.torques(tc.ratio_axis, tc.torque_ratio, tc.capacity_nms2, tc.has_overrun, w_imp, 30.0, 0)
    residual = eng.inertia_kgm2 * (w_imp - 120.0) / 0.05 - (500.0 - t_p - 20.0 * 120.0 / w_imp)
    assert abs(residual) < 1e-6 * 500.0 and t_t == pytest.approx(t_t2)
    _, t_e_long = K.phase_engine(P, x, s, 0.05, True, False, 30.0, w_imp, 500.0, 600.0, 400.0, -50.0, 0.2, 20.0, 2000.0)
    assert t_e_long == pytest.approx(600.0 - 100.0 * math.exp(-0.05 / 0.2), rel=1e-12)  # the lag, exactly


def test_lockup_engagement_conserves_momentum():
    veh = make_vehicle(lambda d: d["torque_converter"].update(lockup={"gears": [3, 4], "min_speed_ratio": 0.85, "min_engine_speed_rpm": 1000.0}))
    inp = inputs_with(vehicle=veh)
    c = compile_run(inp.vehicle, inp.cycle, inp.schedule, dt_s=1e-3, log_rate_hz=0)
    P = c.params
    x, s, acc = initial_state(c)
    ev = np.zeros((EVENT_CAPACITY, K.EV_COLS))
    assert P.lockup_enabled == 1
    gear = int(np.flatnonzero(P.tc.lockup_gear_mask)[0])
    s[S.gear] = s[S.target] = gear
    veh = P.veh
    g = P.gb.ratio[gear] * veh.final_ratio / veh.wheel_radius_m
    v, w_e = 10.0, 1.02 * g * 10.0
    w_e = max(w_e, P.tc.lockup_min_spd_radps * 1.01)
    v_new, w_t_new, w_e_new, e_snap = K.phase_lockup(P, x, s, ev, 1.0, 0.99, v, g * v, w_e)
    m_nl = veh.mass_kg + veh.wheel_inertia_kgm2 / veh.wheel_radius_m**2 + P.tc.turbine_inertia_kgm2 * g * g
    m_l = m_nl + P.eng.inertia_kgm2 * g * g
    assert s[S.lockup] == 1 and v_new == pytest.approx((m_nl * v + P.eng.inertia_kgm2 * g * w_e) / m_l, rel=1e-12)
    assert w_e_new == w_t_new == pytest.approx(g * v_new, rel=1e-12)
    ke = 0.5 * m_nl * v**2 + 0.5 * P.eng.inertia_kgm2 * w_e**2 - 0.5 * m_l * v_new**2
    assert e_snap == pytest.approx(ke, rel=1e-6) and e_snap > 0  # the snap's kinetic-energy loss


def test_accumulate_integrates_fuel_and_the_tracking_error():
    c, P, x, s, acc, w, ev = setup()
    w[LOG.fuel_rate_kgps] = 0.002
    w[LOG.spd_error_mps] = 0.5
    x[X.spd_vehicle] = 3.0
    fault = K.phase_accumulate(
        P,
        x,
        s,
        acc,
        w,
        ev,
        t=1.0,
        dt=0.01,
        k_filt=0.2,
        m=1,
        gear=0,
        locked_up=False,
        t_p=0.0,
        t_t=0.0,
        t_aux=0.0,
        v_mid=3.0,
        w_t_mid=0.0,
        w_e_mid=0.0,
        fric=0.0,
        acc_v=0.0,
        t_go=0.0,
        f_w=0.0,
        ratio_used=1.0,
        t_stage=0.0,
        p_clutch=0.0,
        e_clutch=0.0,
        e_snap=0.0,
        outside=False,
    )
    assert fault == 0
    assert acc[A.fuel_kg] == pytest.approx(2e-5) and acc[A.err_sq] == pytest.approx(0.25 * 0.01) and acc[A.time_s] == 0.01
    assert x[X.dist] == pytest.approx(0.03)


def test_commit_stops_on_nan_and_on_a_stall():
    c, P, x, s, acc, w, ev = setup()
    assert K.phase_commit(P, x, s, 1.0, 1.0, 10.0, 100.0, 200.0) == K.OK
    assert K.phase_commit(P, x, s, 1.0, math.nan, 10.0, 100.0, 200.0) == K.FAULT_NAN
    assert K.phase_commit(P, x, s, 1.0, 1.0, 10.0, 0.5 * P.eng.spd_stall_radps, 200.0) == K.FAULT_STALL


def test_steps_to_take_is_one_unless_adaptive_and_quiet():
    c, P, x, s, acc, w, ev = setup()
    assert K.steps_to_take(P, x, s, w, 0, 10_000, 5.0) == 1  # fixed stepping
    c, P, x, s, acc, w, ev = setup(adaptive=True)
    x[X.spd_vehicle] = 8.0
    w[LOG.spd_target_mps] = 8.0
    x[X.fine_until] = 0.0
    m = P.coarse_steps
    assert K.steps_to_take(P, x, s, w, 5 * m, 10 * m, 5.0) == m  # quiet: one long step
    assert K.steps_to_take(P, x, s, w, 5 * m + 3, 10 * m, 5.0) == m - 3  # back onto the long-step grid
    s[S.phase] = K.PHASE_APPLY
    b = P.busy_steps
    assert b == 5  # 5 ms busy steps at the 1 ms fine step (compile.DT_BUSY_S)
    assert K.steps_to_take(P, x, s, w, 5 * m, 10 * m, 5.0) == b  # a shift runs: busy steps
    assert K.steps_to_take(P, x, s, w, 5 * m + 1, 10 * m, 5.0) == b - 1  # back onto the busy grid
    assert K.steps_to_take(P, x, s, w, 10 * m - 1, 10 * m, 5.0) == 1  # never past the segment's end
    s[S.phase] = K.PHASE_IN_GEAR
    s[S.sq_active] = 1  # the shift has locked; its quality window runs on
    x[X.sq_tail_s] = K.SQ_TAIL_S
    assert K.steps_to_take(P, x, s, w, 5 * m, 10 * m, 5.0) == b  # the lock's torque step in the filter
    x[X.sq_tail_s] = K.SQ_TAIL_S - K.SQ_TAIL_BUSY_S - 1e-3
    assert K.steps_to_take(P, x, s, w, 5 * m, 10 * m, 5.0) == m  # past it: long steps, the window still open


def test_the_acceleration_filter_on_a_long_step_equals_its_fine_steps():
    """A step of m fine steps updates the two filter stages exactly as m fine steps with the
    step's acceleration held (so a long step neither lags nor leads the fixed step's filter)."""

    def accumulate(P, x, s, acc, w, ev, dt, m, acc_v):
        kw = dict(t=1.0, gear=0, locked_up=False, t_p=0.0, t_t=0.0, t_aux=0.0, v_mid=3.0, w_t_mid=0.0, w_e_mid=0.0, fric=0.0)
        kw.update(t_go=0.0, f_w=0.0, ratio_used=1.0, t_stage=0.0, p_clutch=0.0, e_clutch=0.0, e_snap=0.0, outside=False)
        return K.phase_accumulate(P, x, s, acc, w, ev, dt=dt, k_filt=0.02, m=m, acc_v=acc_v, **kw)

    c, P, x, s, acc, w, ev = setup()
    x[X.spd_vehicle] = 3.0
    x[X.acc_filt1], x[X.acc_filt2] = 0.4, -0.3
    y = x.copy()
    for _ in range(7):
        accumulate(P, y, s, acc, w, ev, 1e-3, 1, -1.2)
    accumulate(P, x, s, acc, w, ev, 7e-3, 7, -1.2)
    assert x[X.acc_filt1] == pytest.approx(y[X.acc_filt1], rel=1e-12)
    assert x[X.acc_filt2] == pytest.approx(y[X.acc_filt2], rel=1e-12)
    assert w[LOG.jerk_mps3] == pytest.approx((y[X.acc_filt2] - (-0.3)) / 7e-3, rel=1e-10)  # the step's mean jerk


def test_busy_steps_keep_within_the_explicit_stability_limits():
    from hdpt.compile import DT_BUSY_S, busy_steps

    c, P, x, s, acc, w, ev = setup(adaptive=True)
    assert P.busy_steps == round(DT_BUSY_S / P.dt_s) and setup()[1].busy_steps == 1  # fixed stepping: one
    stiff = P._replace(tc=P.tc._replace(turbine_inertia_kgm2=P.tc.turbine_inertia_kgm2 / 10))  # free turbine limit 0.7 ms
    assert busy_steps(stiff) == 1
    assert busy_steps(P._replace(dt_s=2.5e-4)) == 20


def test_the_peak_jerk_of_a_busy_step_is_its_fine_steps_peak():
    """``held_filter_peak_jerk`` gives the largest fine-step jerk within a step of m fine steps with the
    acceleration held, as m fine steps of the two filter stages would show it (mutation: dropping the
    interior extremum, or using the step's mean jerk, fails it)."""
    k, dt = 1e-3 / (K.ACC_FILTER_TAU_S + 1e-3), 1e-3
    rng = np.random.default_rng(7)
    for _ in range(300):
        e1, e2 = rng.normal(size=2)
        m = int(rng.integers(2, 80))
        a1, a2, best = e1, e2, 0.0
        for _j in range(m):  # the kernel's fine step, the held acceleration being 0
            a1n = a1 - k * a1
            a2n = a2 + k * (a1n - a2)
            best = max(best, abs(a2n - a2) / dt)
            a1, a2 = a1n, a2n
        assert K.held_filter_peak_jerk(e1, e2, k, m, dt) == pytest.approx(best, rel=1e-3)
    # a case with its peak inside the step: both stages equally far off, the second one lagging the first
    e1, e2, m = 1.0, 1.0, 80
    d = [k * (1 - k) ** j * (e1 * (1 - k - j * k) - e2) for j in range(m)]
    assert 0 < int(np.argmax(np.abs(d))) < m - 1
    assert K.held_filter_peak_jerk(e1, e2, k, m, dt) == pytest.approx(max(abs(v) for v in d) / dt, rel=1e-3)
