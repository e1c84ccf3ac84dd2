"""The time-stepping kernel: numba functions over flat SI arrays, no allocation in the loop.

A step is a fixed sequence of phases, each a small inlined function that can be called (and is
tested) on its own::

    driver → engine control → converter → road load → shift → clutches → drive → engine → lock-up
    → accumulate → log

State lives in arrays the caller owns, so a run can be split into segments (progress, streaming
logs) and resumed exactly: ``x`` (float64 continuous state), ``s`` (int64 discrete state),
``acc`` (float64 accumulators) and ``w`` (float64, the step's quantities: one log row, written by
the phases as they compute them). Their layouts are declared once, in ``hdpt.sim.layout``.

Stepping is fixed (every step ``dt_s``) or adaptive: under ``P.adaptive`` the kernel takes long
steps of ``coarse_steps`` × ``dt_s`` while nothing fast is happening (gear locked, no shift, no
window open, pistons at rest, converter away from lock-up, no pedal hand-over just now) and the
fine step otherwise; on long steps the stiff parts are integrated implicitly (engine speed against
the converter and the governor, linearly implicit; torque lag, exactly). See MODEL notes in the
README ("Adaptive stepping").

Faults are returned as status codes; the Python side (run.py) turns them into exceptions with the
time and the state.
"""

import math

import numpy as np

from hdpt._jit import compiled, inlined, released
from hdpt.model.driver import FOOT_BRAKE, pedals
from hdpt.model.engine import accessory_torque, curves, fuel_rate, torque_step
from hdpt.model.engine_control import torque_command
from hdpt.model.gearbox import (
    CL_STROKE,
    PROFILE_LINE,
    SHIFT_TYPE_NAMES,  # noqa: F401  (re-exported: the names of EV_SHIFT_QUALITY's type column)
    ST_COAST_DOWN,
    ST_COAST_UP,
    ST_POWER_ON_DOWN,
    ST_POWER_ON_UP,
    capacity_in_nm,
    clamp_force,
    contact_fraction,
    piston_step,
    profile_pressure,
    slip_factor,
    through,
)
from hdpt.model.interp import at, segment_hint
from hdpt.model.shift_controller import target_gear
from hdpt.model.torque_converter import torques, torques_pump_slope, turbine_torque_slope
from hdpt.model.vehicle import advance, road_load
from hdpt.sim.layout import (
    A_NEG_MIN0,
    A_NEG_N0,
    A_TGEAR0,
    LOG,
    LOGC,
    LS_AUX,
    LS_BRAKE,
    LS_CLUTCH,
    LS_CONV,
    LS_FINAL,
    LS_GEAR,
    LS_ROLL,
    SC,
    XC,
    A,
    M,
    S,
    X,
)
from hdpt.units import KMH, RPM

PHASE_IN_GEAR, PHASE_RELEASE, PHASE_APPLY = 0, 1, 2
N_X, N_XC, N_S, N_SC, N_LOG, N_LOGC = len(X), len(XC), len(S), len(SC), len(LOG), len(LOGC)
LOSS_RTOL = 1e-9  # a loss counts as negative below −LOSS_RTOL × the powers it is the difference of

# --- events: time, code, then up to EV_COLS − 2 values
EV_SHIFT_START, EV_SHIFT_END, EV_LOCKUP_ON, EV_LOCKUP_OFF, EV_BREAKAWAY, EV_MAP_OUT, EV_SHIFT_QUALITY = 1, 2, 3, 4, 5, 6, 7
EV_COLS = 10
# EV_SHIFT_QUALITY values: from gear, to gear, shift type, duration (command to lock) s, torque-interruption
# s, slip energy J, largest |Δa| from before the shift m/s², peak |jerk| m/s³
FF_SPAN_S = 1.0  # the driver reads the trace's acceleration over this span around the preview time
SQ_TAIL_S = 0.3  # the quality window runs on this long after lock (the lock's torque step shows there)
ACC_FILTER_HZ = 4.0  # acceleration seen through the driveline's first torsional mode (estimate, 2–5 Hz)
ACC_FILTER_TAU_S = 1.0 / (2.0 * math.pi * ACC_FILTER_HZ)

# --- adaptive stepping: what keeps the fine step on
FINE_HOLD_S = 0.2  # after a lock-up change or a breakaway
HANDOVER_HOLD_S = 0.1  # after a pedal hand-over (the released pedal returns, the other starts to move)
SQ_TAIL_BUSY_S = 0.06  # of the quality window after lock: 1.5 filter time constants, past the jerk's peak
LOCKUP_NEAR = 0.05  # converter speed ratio this close below the lock-up ratio (lock-up allowed in the gear)
NEWTON_ITERATIONS = 4  # the engine-speed solve on a long step (converges in 2–3 from the old speed)
LAUNCH_MPS = 0.5  # vehicle slower than this but moving, or stopped with the trace moving off

# --- status codes
OK, FAULT_NAN, FAULT_STALL, FAULT_UNSTABLE, FAULT_MAP, FAULT_SHIFT = 0, 1, 2, 3, 4, 5
SHIFT_TIMEOUT_S = 10.0  # a shift (or a slipping gear) that has not locked by then will not: a fault, not a silent run


# ============================================================================== small helpers
@compiled
def _event(ev, s, t, code, a, b):
    n = s[S.n_events]
    if n < ev.shape[0]:
        ev[n, 0] = t
        ev[n, 1] = code
        ev[n, 2] = a
        ev[n, 3] = b
        for j in range(4, EV_COLS):
            ev[n, j] = 0.0
        s[S.n_events] = n + 1
    else:
        s[S.events_dropped] += 1


@compiled
def emit_shift_quality(ev, x, s, t):
    """Close the pending shift's quality window: one EV_SHIFT_QUALITY row."""
    n = s[S.n_events]
    if n < ev.shape[0]:
        ev[n, 0] = t
        ev[n, 1] = EV_SHIFT_QUALITY
        ev[n, 2] = s[S.sq_from] + 1
        ev[n, 3] = s[S.sq_to] + 1
        ev[n, 4] = s[S.shift_type]
        ev[n, 5] = x[X.sq_duration_s]
        ev[n, 6] = x[X.sq_open_s]
        ev[n, 7] = x[X.sq_slip_j]
        ev[n, 8] = x[X.sq_dacc_max]
        ev[n, 9] = x[X.sq_jerk_max]
        s[S.n_events] = n + 1
    else:
        s[S.events_dropped] += 1
    s[S.sq_active] = 0
    x[X.sq_tail_s] = -1.0


@inlined
def check_loss(acc, term, p_loss_w, scale_w):
    """Count a dissipative term's step as negative if it is below round-off of the powers it nets."""
    if p_loss_w < -LOSS_RTOL * scale_w:
        acc[A_NEG_N0 + term] += 1.0
        if p_loss_w < acc[A_NEG_MIN0 + term]:
            acc[A_NEG_MIN0 + term] = p_loss_w


@inlined
def gear_capacity(mask, gear, w, ncl):
    """Capacity of a gear referred to the input: the weakest of its clutches (from this step's ``w``)."""
    out = np.inf
    for c in range(ncl):
        cap = w[N_LOG + N_LOGC * c + LOGC.trq_capacity_in_nm]
        if mask[gear, c] == 1 and cap < out:
            out = cap
    return out


@inlined
def shift_type(gear, target, throttle, power_on_min_pedal):
    up = target > gear
    if throttle >= power_on_min_pedal:
        return ST_POWER_ON_UP if up else ST_POWER_ON_DOWN
    return ST_COAST_UP if up else ST_COAST_DOWN


@inlined
def wanted_gear(P, gear, v_mps, pedal, w_t, w_e, time_in_gear_s, f_road_n, t_s):
    """The schedule's gear (0-based) for the vehicle at ``v_mps`` in ``gear`` at ``t_s``: the shift controller's one
    question, asked by the kernel (phase 5), by the step choice (``shift_ahead``) and by
    ``hdpt.sim.control`` outside the kernel."""
    sch = P.sch
    gb = P.gb
    eng = P.eng
    veh = P.veh
    return target_gear(
        sch,
        sch.up_radps,
        sch.down_radps,
        sch.line_pedal,
        sch.line_up_mps,
        sch.line_down_mps,
        sch.line_len,
        sch.seq_t_s,
        sch.seq_gear,
        t_s,
        gear,
        v_mps,
        pedal,
        w_t,
        w_e,
        time_in_gear_s,
        v_mps * veh.final_ratio / veh.wheel_radius_m,
        gb.ratio,
        gb.efficiency,
        eng.spd_axis_radps,
        eng.trq_full_nm,
        veh.final_ratio * veh.final_eff / veh.wheel_radius_m,
        f_road_n,
    )


@inlined
def _wheel_speed_factor(P, gear):
    """Input-shaft speed per vehicle speed in ``gear``, rad/s per m/s."""
    return P.gb.ratio[gear] * P.veh.final_ratio / P.veh.wheel_radius_m


# ============================================================================== phases
@inlined
def phase_driver(P, x, s, acc, w, t, dt):
    """1. Driver: trace look-ups (now, preview, feed-forward span), pedals. Returns (sin θ, cos θ)."""
    cyc_t = P.cyc_t_s
    cyc_v = P.cyc_v_mps
    ic, fc = segment_hint(cyc_t, t, s[S.cyc_hint])
    s[S.cyc_hint] = ic
    v_tgt = at(cyc_v, ic, fc)
    tp = t + P.drv.preview_s
    ip, fp = segment_hint(cyc_t, tp, s[S.pv_hint])
    s[S.pv_hint] = ip
    v_pv = at(cyc_v, ip, fp)
    # the trace's acceleration at the preview time, as a central difference over FF_SPAN_S: it
    # moves continuously (a 1 Hz trace's own slope jumps every second, and the pedal with it)
    i_lo, f_lo = segment_hint(cyc_t, tp - 0.5 * FF_SPAN_S, s[S.ff_hint_lo])
    i_hi, f_hi = segment_hint(cyc_t, tp + 0.5 * FF_SPAN_S, s[S.ff_hint_hi])
    s[S.ff_hint_lo] = i_lo
    s[S.ff_hint_hi] = i_hi
    a_pv = (at(cyc_v, i_hi, f_hi) - at(cyc_v, i_lo, f_lo)) / FF_SPAN_S
    v = x[X.spd_vehicle]
    foot_before = s[S.foot]
    thr, brk, x[X.int_driver], s[S.foot] = pedals(P.drv, v_pv, a_pv, v, x[X.int_driver], s[S.foot], x[X.pedal_throttle], x[X.pedal_brake], dt)
    x[X.pedal_throttle] = thr
    x[X.pedal_brake] = brk
    if s[S.foot] != foot_before:
        acc[A.handovers] += 1.0
        x[X.fine_until] = max(x[X.fine_until], t + HANDOVER_HOLD_S)
    brake_on = 1 if brk > 0.0 else 0
    if brake_on != s[S.brake_on]:
        acc[A.brake_toggles] += 1.0
        s[S.brake_on] = brake_on
    w[LOG.spd_target_mps] = v_tgt
    w[LOG.spd_error_mps] = v_tgt - v
    w[LOG.grade_frac] = at(P.cyc_grade, ic, fc)
    return at(P.cyc_sin, ic, fc), at(P.cyc_cos, ic, fc)


@inlined
def grade_at(P, s, t):
    """(sin θ, cos θ) of the trace's grade at ``t`` (the driver phase's second result, once more)."""
    ic, fc = segment_hint(P.cyc_t_s, t, s[S.cyc_hint])
    return at(P.cyc_sin, ic, fc), at(P.cyc_cos, ic, fc)


@inlined
def phase_engine_control(P, x, s, w, dt, coarse):
    """2. Engine control: curves, throttle table and idle governor, fuel. Returns (T_e, T_mot, τ, T_aux, governing).

    On a long step T_e is the mean over the step of the lagged torque (eq 29 solved exactly for the
    step's command), which drives the engine and burns the fuel; on a fine step, its present value.
    """
    eng = P.eng
    w_e = x[X.spd_engine]
    t_full, t_mot, tau, p_aux, s[S.h_eng] = curves(eng.spd_axis_radps, eng.trq_full_nm, eng.trq_motor_nm, eng.tau_s, eng.aux_pwr_w, w_e, s[S.h_eng])
    t_aux = accessory_torque(p_aux, w_e, eng.spd_idle_radps)
    if P.external == 1:  # the controller is outside (hdpt.plant): its requests, within what the engine can give
        t_cmd = min(max(x[X.req_trq_nm], t_mot), t_full)
        t_gov = min(x[X.req_trq_governor_nm], t_full)
    else:
        t_cmd, t_gov, x[X.int_governor] = torque_command(P.ctl, x[X.pedal_throttle], w_e, t_full, t_mot, x[X.int_governor], dt)
    # eq 29's lag models boost build-up; the idle governor's small torque needs no boost, so it
    # acts at once [extension, docs/model.md §2]: the actual torque never falls below it
    t_e = x[X.trq_engine]
    if coarse and (t_cmd > t_e or eng.lag_on_decrease == 1):
        r = tau / dt
        t_e = t_cmd + (t_e - t_cmd) * r * (1.0 - math.exp(-1.0 / r))
    elif coarse:
        t_e = t_cmd  # an immediate decrease
    governing = t_gov > 0.0 and t_e < t_gov
    if governing:
        t_e = t_gov
    # fuel follows the actual torque: cut when it is at (or below) motoring above idle; with
    # the default immediate torque decrease this is exactly "the command is at motoring"
    fuel_cut = t_e <= t_mot and w_e > eng.spd_idle_radps
    mdot = 0.0
    outside = False
    if not fuel_cut:
        mdot, outside, s[S.h_fmn], s[S.h_fmt] = fuel_rate(
            eng.fm_spd_radps, eng.fm_trq_nm, eng.fm_fuel_kgps, eng.fm_tol_spd_radps, eng.fm_tol_trq_nm, w_e, t_e, t_mot, s[S.h_fmn], s[S.h_fmt]
        )
    w[LOG.trq_engine_nm] = t_e
    w[LOG.trq_command_nm] = t_cmd
    w[LOG.trq_full_load_nm] = t_full
    w[LOG.fuel_cut] = 1.0 if fuel_cut else 0.0
    w[LOG.fuel_rate_kgps] = mdot
    w[LOG.fuel_map_outside] = 1.0 if outside else 0.0
    return t_e, t_mot, tau, t_aux, governing


@inlined
def phase_converter(P, x, s, w):
    """3. Converter: pump and turbine torques (zero while locked up). Returns (T_p, T_t)."""
    tc = P.tc
    w_t = x[X.spd_turbine]
    if s[S.lockup] == 1:
        t_p = 0.0
        t_t = 0.0
        sr = 1.0
    else:
        t_p, t_t, sr, s[S.h_tc] = torques(tc.ratio_axis, tc.torque_ratio, tc.capacity_nms2, tc.has_overrun, x[X.spd_engine], w_t, s[S.h_tc])
    w[LOG.speed_ratio] = sr
    w[LOG.trq_pump_nm] = t_p
    w[LOG.trq_turbine_nm] = t_t
    w[LOG.lockup] = float(s[S.lockup])
    return t_p, t_t


@inlined
def phase_road_load(P, x, s, w, sin_th, cos_th):
    """4. Road load: grade, rolling, aero and the brake force (with hill hold). Returns the four forces."""
    veh = P.veh
    f_grade, f_roll, f_aero = road_load(veh, x[X.spd_vehicle], sin_th, cos_th)
    f_brake = x[X.pedal_brake] * veh.brake_max_n
    if s[S.hill_hold] == 1:
        # hill hold: the brake holds the stopped vehicle on the grade until the drive force does
        f_need = 1.2 * abs(f_grade)
        if f_need > veh.brake_max_n:
            f_need = veh.brake_max_n
        if f_need > f_brake:
            f_brake = f_need
    w[LOG.frc_grade_n] = f_grade
    w[LOG.frc_rolling_n] = f_roll
    w[LOG.frc_aero_n] = f_aero
    w[LOG.frc_brake_n] = f_brake
    return f_grade, f_roll, f_aero, f_brake


@inlined
def phase_shift(P, x, s, acc, w, ev, t, dt, coarse, f_road):
    """5. Shift controller and state machine: start a shift, or switch a coast shift to power-on.

    Shifts start on fine steps only: a long step that would command one ends as it is and asks
    for a fine step, on which the controller decides again (a delay within the long step).
    """
    gb = P.gb
    mask = gb.clutch_mask
    ncl = gb.cl.shape[0]
    gear = s[S.gear]
    thr = x[X.pedal_throttle]
    tgt = gear
    if s[S.phase] == PHASE_IN_GEAR and P.external == 1:
        tgt = s[S.req_gear]  # the external controller's request: any valid gear, else hold
        if tgt < 0 or tgt >= gb.ratio.shape[0]:
            tgt = gear
    elif s[S.phase] == PHASE_IN_GEAR:
        tgt = wanted_gear(P, gear, x[X.spd_vehicle], thr, x[X.spd_turbine], x[X.spd_engine], x[X.time_in_gear], f_road, t)
    if s[S.phase] == PHASE_IN_GEAR:
        if tgt != gear and coarse:
            x[X.fine_until] = t + dt + 0.5 * P.dt_s
        elif tgt != gear:
            if s[S.sq_active] == 1:
                emit_shift_quality(ev, x, s, t)  # the previous shift's window ends early
            s[S.target] = tgt
            s[S.phase] = PHASE_RELEASE
            s[S.shift_type] = shift_type(gear, tgt, thr, gb.power_on_min_pedal)
            s[S.sq_active] = 1
            s[S.sq_from] = gear
            s[S.sq_to] = tgt
            x[X.sq_acc0] = x[X.acc_filt2]
            x[X.sq_open_s] = 0.0
            x[X.sq_slip_j] = 0.0
            x[X.sq_dacc_max] = 0.0
            x[X.sq_jerk_max] = 0.0
            x[X.sq_tail_s] = -1.0
            x[X.time_in_phase] = 0.0
            x[X.time_shift_start] = t
            for c in range(ncl):
                if mask[gear, c] == 1 and mask[tgt, c] == 0:
                    s[N_S + N_SC * c + SC.cmd] = 0
            if s[S.lockup] == 1:
                s[S.lockup] = 0
                _event(ev, s, t, EV_LOCKUP_OFF, gear + 1, 0.0)
            acc[A.shifts] += 1.0
            _event(ev, s, t, EV_SHIFT_START, gear + 1, tgt + 1)
    if s[S.phase] != PHASE_IN_GEAR and thr >= gb.power_on_min_pedal and (s[S.shift_type] == ST_COAST_UP or s[S.shift_type] == ST_COAST_DOWN):
        # change of mind: the driver presses the accelerator during a coast shift. Like a real
        # controller, switch the on-coming clutch to the power-on profile (same time since its
        # fill), whose pressure can hold the engine's torque; the coast profile may never lock
        s[S.shift_type] = ST_POWER_ON_UP if s[S.shift_type] == ST_COAST_UP else ST_POWER_ON_DOWN
        for c in range(ncl):
            if s[N_S + N_SC * c + SC.cmd] == 1 and s[N_S + N_SC * c + SC.profile] != PROFILE_LINE:
                s[N_S + N_SC * c + SC.profile] = s[S.shift_type]


@inlined
def phase_clutches(P, x, s, w, dt, m):
    """6. Clutches: pressures, pistons (over the ``m`` fine steps of this step), capacities; the release phase hands over to the apply phase.

    A fine step takes a shift profile's pressure at its start; a step of several fine steps at the mean
    of its fine steps' start times (a profile's ramps move the capacity within a busy step).

    Returns (locked, capacity): whether a gear holds this step and the capacity of the gear that
    carries the torque (the old one while it still holds, else the target).
    """
    gb = P.gb
    cl = gb.cl
    mask = gb.clutch_mask
    ncl = cl.shape[0]
    t_mid = 0.5 * (dt - P.dt_s)  # the mean of the times at which its fine steps would take the pressure
    for c in range(ncl):
        pc = 0.0
        j = N_X + N_XC * c + XC.piston_pos
        if s[N_S + N_SC * c + SC.cmd] == 1:
            prof = s[N_S + N_SC * c + SC.profile]
            pc = (
                gb.line_pressure_pa
                if prof == PROFILE_LINE
                else profile_pressure(gb.prof_time_s, gb.prof_pressure_pa, gb.prof_len, prof, x[j + XC.time_since_fill] + t_mid)
            )
            x[j + XC.time_since_fill] += dt
        pos0 = x[j]
        x[j] = piston_step(cl, c, pc, pos0, m)
        cap = capacity_in_nm(cl, c, clamp_force(cl, c, pc, x[j]))
        if m > 1 and cap > 0.0:
            cap *= contact_fraction(cl, c, pc, pos0, x[j], m)  # a bite within the step counts from the touch
        w[N_LOG + N_LOGC * c + LOGC.pressure_pa] = pc
        w[N_LOG + N_LOGC * c + LOGC.piston_pos_m] = x[j]
        w[N_LOG + N_LOGC * c + LOGC.trq_capacity_in_nm] = cap
    gear = s[S.gear]
    tgt = s[S.target]
    if s[S.phase] == PHASE_RELEASE:
        released = True
        for c in range(ncl):
            if mask[gear, c] == 1 and mask[tgt, c] == 0 and w[N_LOG + N_LOGC * c + LOGC.trq_capacity_in_nm] > 0.0:
                released = False
        if released:
            x[X.time_in_phase] += dt
            if x[X.time_in_phase] >= gb.apply_delay_s:
                for c in range(ncl):
                    if mask[tgt, c] == 1 and s[N_S + N_SC * c + SC.cmd] == 0:
                        s[N_S + N_SC * c + SC.cmd] = 1
                        s[N_S + N_SC * c + SC.profile] = s[S.shift_type]
                        x[N_X + N_XC * c + XC.time_since_fill] = 0.0
                s[S.phase] = PHASE_APPLY
    phase = s[S.phase]
    locked = phase == PHASE_IN_GEAR
    if phase == PHASE_RELEASE and gear_capacity(mask, gear, w, ncl) > 0.0:
        locked = True  # the off-going clutches still hold the old gear
    w[LOG.gear] = gear + 1
    w[LOG.gear_target] = tgt + 1
    w[LOG.shift_phase] = phase
    w[LOG.shift_type] = s[S.shift_type] if phase != PHASE_IN_GEAR else -1
    return locked, gear_capacity(mask, gear if locked else tgt, w, ncl)


@inlined
def drive_locked(P, x, s, ev, t, dt, g_cap, t_e, t_t, t_aux, f_grade, f_roll, f_aero, f_brake):
    """7a. Drive with a gear holding: one rigid mass (turbine, and engine when locked up, on the wheels).

    Returns (v_new, ω_t new, friction, acceleration, T_in, T_go, F_w, ratio, T_stage). A torque above
    the gear's capacity breaks it loose (the gear slips until it holds again).
    """
    veh = P.veh
    gear = s[S.gear]
    locked_up = s[S.lockup] == 1
    v = x[X.spd_vehicle]
    r = veh.wheel_radius_m
    i_f = veh.final_ratio
    j1 = P.tc.turbine_inertia_kgm2
    je = P.eng.inertia_kgm2
    ratio = P.gb.ratio[gear]
    w_out = v * i_f / r
    m_v = veh.mass_kg + veh.wheel_inertia_kgm2 / (r * r)
    g_sp = ratio * i_f / r
    t_drive = t_e - t_aux if locked_up else t_t
    m_eff = m_v + j1 * g_sp * g_sp
    if locked_up:
        m_eff += je * g_sp * g_sp
    t_go = through(t_drive, w_out, ratio, P.gb.efficiency[gear])
    f_w = through(t_go, w_out, i_f, veh.final_eff) / r
    v_new, fric = advance(v, f_w - f_grade - f_aero, f_roll + f_brake, m_eff, dt)
    acc_v = (v_new - v) / dt
    t_in = t_drive - (j1 + (je if locked_up else 0.0)) * g_sp * acc_v
    if s[S.phase] == PHASE_IN_GEAR and abs(t_in) > g_cap:
        s[S.phase] = PHASE_APPLY  # the gear breaks loose: slip until it holds again
        s[S.target] = gear
        x[X.time_shift_start] = t
        x[X.fine_until] = max(x[X.fine_until], t + FINE_HOLD_S)
        if locked_up:
            s[S.lockup] = 0
            _event(ev, s, t, EV_LOCKUP_OFF, gear + 1, 0.0)
        _event(ev, s, t, EV_BREAKAWAY, gear + 1, t_in)
    return v_new, g_sp * v_new, fric, acc_v, t_in, t_go, f_w, ratio, t_drive


@inlined
def drive_slipping(P, x, s, ev, t, dt, g_cap, t_t, f_grade, f_roll, f_aero, f_brake, implicit):
    """7b. Drive through the slipping on-coming clutches; lock when the slip crosses zero and the gear can hold.

    The turbine's speed is explicit Euler on the fine step; with ``implicit`` (adaptive stepping's busy
    steps, several fine steps long) its converter torque is linearised about the step's start and taken
    at the step's end (linearly implicit Euler), which keeps the free turbine's stiff mode, the one
    that limits the explicit step (``step_limits``), accurate on a step of several milliseconds.

    Returns (v_new, ω_t new, friction, acceleration, T_in, T_go, F_w, ratio, T_stage, slip, P_clutch,
    E_clutch, E_snap, mid-step speed before the snap, T_t applied over the step).
    """
    veh = P.veh
    gb = P.gb
    tgt = s[S.target]
    v = x[X.spd_vehicle]
    w_t = x[X.spd_turbine]
    r = veh.wheel_radius_m
    i_f = veh.final_ratio
    j1 = P.tc.turbine_inertia_kgm2
    ratio = gb.ratio[tgt]
    w_out = v * i_f / r
    m_v = veh.mass_kg + veh.wheel_inertia_kgm2 / (r * r)
    g_sp = ratio * i_f / r
    slip = w_t - g_sp * v
    t_cl = 0.0
    if g_cap > 0.0:
        t_cl = g_cap * slip_factor(gb.cos_c3, gb.cos_c4_per_radps, slip)
        if slip < 0.0:
            t_cl = -t_cl
        elif slip == 0.0:
            t_cl = t_t
    p_clutch = t_cl * slip
    t_go = through(t_cl, w_out, ratio, gb.efficiency[tgt])
    f_w = through(t_go, w_out, i_f, veh.final_eff) / r
    v_new, fric = advance(v, f_w - f_grade - f_aero, f_roll + f_brake, m_v, dt)
    w_t_new = w_t + (t_t - t_cl) / j1 * dt
    if implicit and s[S.lockup] == 0:
        tc = P.tc
        d_tt = turbine_torque_slope(tc.ratio_axis, tc.torque_ratio, tc.capacity_nms2, tc.has_overrun, x[X.spd_engine], w_t)
        if d_tt < 0.0:  # only where the converter damps the turbine (never amplify a step)
            w_t_new = w_t + (t_t - t_cl) / j1 * dt / (1.0 - d_tt * dt / j1)
            t_t = t_cl + j1 * (w_t_new - w_t) / dt  # the turbine torque this step applied, for the energy audit
    acc_v = (v_new - v) / dt
    v_mid = 0.5 * (v + v_new)
    w_t_mid = 0.5 * (w_t + w_t_new)
    e_clutch = t_cl * (w_t_mid - g_sp * v_mid) * dt
    e_snap = 0.0
    if g_cap == 0.0:
        x[X.sq_open_s] += dt  # the torque path is open: no drive reaches the wheels
    slip_new = w_t_new - g_sp * v_new
    if g_cap > 0.0 and (slip * slip_new <= 0.0 or abs(slip_new) <= gb.lock_slip_radps):
        # would the gear hold if it were locked? (static capacity, no coS)
        m_eff = m_v + j1 * g_sp * g_sp
        t_go_l = through(t_t, w_out, ratio, gb.efficiency[tgt])
        f_w_l = through(t_go_l, w_out, i_f, veh.final_eff) / r
        v_l, fric_l = advance(v, f_w_l - f_grade - f_aero, f_roll + f_brake, m_eff, dt)
        t_need = t_t - j1 * g_sp * (v_l - v) / dt
        if abs(t_need) <= g_cap:
            # lock: the end state snaps to a common speed conserving momentum
            v_lock = (m_v * v_new + j1 * g_sp * w_t_new) / m_eff
            dv = w_t_new / g_sp - v_new  # the kinetic energy lost in the snap, >= 0 in this form
            e_snap = 0.5 * m_v * j1 * g_sp * g_sp / m_eff * dv * dv
            v_new = v_lock
            w_t_new = g_sp * v_lock
            _event(ev, s, t, EV_SHIFT_END, tgt + 1, t - x[X.time_shift_start])
            s[S.gear] = tgt
            s[S.phase] = PHASE_IN_GEAR
            x[X.time_in_gear] = 0.0
            for c in range(gb.cl.shape[0]):
                if gb.clutch_mask[tgt, c] == 1:
                    s[N_S + N_SC * c + SC.profile] = PROFILE_LINE  # the shift is done: line pressure
            if s[S.sq_active] == 1:
                x[X.sq_duration_s] = t + dt - x[X.time_shift_start]
                x[X.sq_tail_s] = SQ_TAIL_S
    return v_new, w_t_new, fric, acc_v, t_cl, t_go, f_w, ratio, t_cl, slip, p_clutch, e_clutch, e_snap, v_mid, t_t


@inlined
def engine_speed_implicit(P, x, s, dt, t_e, t_aux, governing):
    """8a. Long steps, converter open: the engine speed at the step's end by backward Euler.

    J_e·(ω − ω_e)/dt = T_e − T_p(ω, ω_t) − T_aux(ω) (and the governor's proportional term while it
    governs), solved by Newton's method with ω_t held: the pump load rises with ω, so the solve is
    monotone and stable for any step. Returns (ω_e new, T_t at it): the turbine torque that drives
    the vehicle over the step.
    """
    eng = P.eng
    tc = P.tc
    je = eng.inertia_kgm2
    w_e = x[X.spd_engine]
    w_t = x[X.spd_turbine]
    w_floor = 0.5 * eng.spd_idle_radps
    p_aux = t_aux * (w_e if w_e > w_floor else w_floor)
    kp = P.ctl.gov_kp_nms if governing else 0.0
    w = w_e
    t_t = 0.0
    for _it in range(NEWTON_ITERATIONS):
        t_p, t_t, d_tp = torques_pump_slope(tc.ratio_axis, tc.torque_ratio, tc.capacity_nms2, tc.has_overrun, w, w_t, s[S.h_tc])
        wa = w if w > w_floor else w_floor
        g = je * (w - w_e) / dt - (t_e - kp * (w - w_e) - t_p - p_aux / wa)
        dg = je / dt + kp + d_tp - (p_aux / (wa * wa) if w > w_floor else 0.0)
        if dg <= 0.0:
            break
        step = g / dg
        w -= step
        if abs(step) <= 1e-9 * (1.0 + abs(w)):
            break
    _, t_t, _, _ = torques(tc.ratio_axis, tc.torque_ratio, tc.capacity_nms2, tc.has_overrun, w, w_t, s[S.h_tc])
    return w, t_t


@inlined
def phase_engine(P, x, s, dt, coarse, locked_up, w_t_new, w_e_implicit, t_e, t_cmd, t_p, t_mot, tau, t_aux, t_full):
    """8. Engine speed and torque lag. Returns (ω_e new, T_e new).

    Fine steps: explicit Euler (as the step limits of hdpt.sim.params assume). Long steps: the
    engine speed from ``engine_speed_implicit`` (8a), and the torque lag exactly, so any step is stable.
    """
    eng = P.eng
    w_e = x[X.spd_engine]
    je = eng.inertia_kgm2
    if locked_up:
        w_e_new = w_t_new
    elif coarse:
        w_e_new = w_e_implicit
    else:
        w_e_new = w_e + (t_e - t_p - t_aux) / je * dt
    if coarse:  # from the torque at the step's start (``t_e`` is the step's mean, phase 2)
        t_start = x[X.trq_engine]
        if t_cmd < t_start and eng.lag_on_decrease == 0:
            t_e_new = t_cmd
        else:
            t_e_new = t_start + (t_cmd - t_start) * (1.0 - math.exp(-dt / tau))
    else:
        t_e_new = torque_step(t_e, t_cmd, tau, dt, eng.lag_on_decrease)
    if t_e_new > t_full:
        t_e_new = t_full
    if t_e_new < t_mot:
        t_e_new = t_mot
    return w_e_new, t_e_new


@inlined
def phase_lockup(P, x, s, ev, t, sr, v_new, w_t_new, w_e_new):
    """9. Lock-up clutch [extension]: engage in allowed gears above the speed ratio, release below.

    Returns (v_new, ω_t new, ω_e new, E_snap): engagement snaps engine and vehicle to a common speed.
    """
    tc = P.tc
    gl = s[S.gear]
    e_snap = 0.0
    if P.lockup_enabled == 1 and s[S.phase] == PHASE_IN_GEAR:
        if s[S.lockup] == 0 and tc.lockup_gear_mask[gl] == 1 and sr >= tc.lockup_min_ratio and w_e_new >= tc.lockup_min_spd_radps:
            veh = P.veh
            g_l = _wheel_speed_factor(P, gl)
            je = P.eng.inertia_kgm2
            m_nl = veh.mass_kg + veh.wheel_inertia_kgm2 / (veh.wheel_radius_m * veh.wheel_radius_m) + tc.turbine_inertia_kgm2 * g_l * g_l
            m_l = m_nl + je * g_l * g_l
            v_lock = (m_nl * v_new + je * g_l * w_e_new) / m_l
            dv = w_e_new / g_l - v_new
            e_snap = 0.5 * m_nl * je * g_l * g_l / m_l * dv * dv
            v_new = v_lock
            w_t_new = g_l * v_lock
            w_e_new = w_t_new
            s[S.lockup] = 1
            x[X.fine_until] = max(x[X.fine_until], t + FINE_HOLD_S)
            _event(ev, s, t, EV_LOCKUP_ON, gl + 1, 0.0)
        elif s[S.lockup] == 1 and w_e_new < tc.lockup_min_spd_radps:
            s[S.lockup] = 0
            x[X.fine_until] = max(x[X.fine_until], t + FINE_HOLD_S)
            _event(ev, s, t, EV_LOCKUP_OFF, gl + 1, 0.0)
    return v_new, w_t_new, w_e_new, e_snap


@inlined
def phase_hill_hold(P, s, v_new, f_w, f_grade):
    """10. Hill hold for the next step: stopped (or rolling back) with the brake pressed, or held and
    not yet driven up the grade."""
    pressed = s[S.brake_on] == 1 or s[S.foot] == FOOT_BRAKE
    if P.drv.hill_hold == 1 and v_new <= 0.0 and (pressed or (s[S.hill_hold] == 1 and f_w < f_grade)):
        s[S.hill_hold] = 1
    else:
        s[S.hill_hold] = 0


@inlined
def phase_accumulate(
    P,
    x,
    s,
    acc,
    w,
    ev,
    t,
    dt,
    k_filt,
    m,
    gear,
    locked_up,
    t_p,
    t_t,
    t_aux,
    v_mid,
    w_t_mid,
    w_e_mid,
    fric,
    acc_v,
    t_go,
    f_w,
    ratio_used,
    t_stage,
    p_clutch,
    e_clutch,
    e_snap,
    outside,
):
    """11. Energies, losses and their signs, tracking, the fuel map's edges, shift quality.

    Energies use the mid-step speeds of the drive (before a lock snap, whose loss is booked as
    ``e_snap``), signs are checked on the instantaneous powers at the step's start (the constitutive
    laws). ``k_filt`` is the acceleration filter's gain per fine step, ``m`` the fine steps this step
    spans. Returns 1 on a strict-map fault.
    """
    veh = P.veh
    r = veh.wheel_radius_m
    i_f = veh.final_ratio
    v = x[X.spd_vehicle]
    w_e = x[X.spd_engine]
    w_t = x[X.spd_turbine]
    t_e = w[LOG.trq_engine_nm]
    f_roll = w[LOG.frc_rolling_n]
    f_brake = w[LOG.frc_brake_n]
    f_aero = w[LOG.frc_aero_n]
    f_grade = w[LOG.frc_grade_n]
    w_out = v * i_f / r
    p_eng = t_e * w_e_mid
    if p_eng >= 0.0:
        acc[A.e_engine_pos] += p_eng * dt
    else:
        acc[A.e_engine_neg] += p_eng * dt
    p_conv = 0.0
    if not locked_up:
        p_conv = t_p * w_e_mid - t_t * w_t_mid
        # the sign is the converter law's at the step's start (on a long step ``t_p`` and ``t_t`` are the
        # loads the step actually applied, which the bookkeeping needs; on a fine step they are the same)
        tp0 = w[LOG.trq_pump_nm]
        tt0 = w[LOG.trq_turbine_nm]
        check_loss(acc, LS_CONV, tp0 * w_e - tt0 * w_t, abs(tp0 * w_e) + abs(tt0 * w_t))
    w[LOG.pwr_converter_loss_w] = p_conv
    acc[A.e_converter] += p_conv * dt
    p_stage_in = t_stage * ratio_used * w_out  # ratio stage: input power at the clutch's driven side
    p_stage_out = t_go * w_out
    p_wheel = f_w * v
    acc[A.e_gearbox] += (t_stage * ratio_used - t_go) * (i_f / r) * v_mid * dt
    acc[A.e_final_drive] += (t_go * i_f / r - f_w) * v_mid * dt
    check_loss(acc, LS_GEAR, p_stage_in - p_stage_out, abs(p_stage_in) + abs(p_stage_out))
    check_loss(acc, LS_FINAL, p_stage_out - p_wheel, abs(p_stage_out) + abs(p_wheel))
    check_loss(acc, LS_CLUTCH, p_clutch, abs(p_clutch))
    acc[A.e_clutch] += e_clutch + e_snap
    fric_total = f_roll + f_brake
    e_fric = fric * v_mid * dt
    if fric_total > 0.0:
        acc[A.e_rolling] += e_fric * f_roll / fric_total
        acc[A.e_brake] += e_fric * f_brake / fric_total
        check_loss(acc, LS_ROLL, fric * v_mid * f_roll / fric_total, 0.0)
        check_loss(acc, LS_BRAKE, fric * v_mid * f_brake / fric_total, 0.0)
    acc[A.e_accessory] += t_aux * w_e_mid * dt
    check_loss(acc, LS_AUX, t_aux * w_e, 0.0)
    acc[A.e_aero] += f_aero * v_mid * dt
    acc[A.e_grade] += f_grade * v_mid * dt
    acc[A.fuel_kg] += w[LOG.fuel_rate_kgps] * dt
    err = w[LOG.spd_error_mps]
    acc[A.err_sq] += err * err * dt
    if abs(err) > acc[A.err_max]:
        acc[A.err_max] = abs(err)
    acc[A.time_s] += dt
    n_env = P.env_lo_mps.shape[0]
    ie = int((t - P.env_t0_s) / P.env_dt_s)
    if ie < 0:
        ie = 0
    if ie > n_env - 2:
        ie = n_env - 2
    fe = (t - P.env_t0_s) / P.env_dt_s - ie
    if fe > 1.0:
        fe = 1.0
    lo = P.env_lo_mps[ie] + fe * (P.env_lo_mps[ie + 1] - P.env_lo_mps[ie])
    hi = P.env_hi_mps[ie] + fe * (P.env_hi_mps[ie + 1] - P.env_hi_mps[ie])
    if v < lo or v > hi:
        acc[A.viol_s] += dt
    fault = 0
    if outside:
        fm_spd = P.eng.fm_spd_radps
        fm_trq = P.eng.fm_trq_nm
        acc[A.out_s] += dt
        dev = max(t_e - fm_trq[fm_trq.shape[0] - 1], fm_spd[0] - w_e, w_e - fm_spd[fm_spd.shape[0] - 1])
        if dev > acc[A.out_worst]:
            acc[A.out_worst] = dev
            acc[A.out_w] = w_e
            acc[A.out_t] = t_e
        if s[S.outside] == 0:
            _event(ev, s, t, EV_MAP_OUT, w_e, t_e)
        if P.strict_map == 1:
            fault = 1
    s[S.outside] = 1 if outside else 0
    acc[A_TGEAR0 + gear] += dt
    x[X.time_in_gear] += dt
    x[X.dist] += v_mid * dt
    w[LOG.acc_vehicle_mps2] = acc_v
    w[LOG.frc_tractive_n] = f_w
    w[LOG.trq_gearbox_out_nm] = t_go
    # shift quality: acceleration through the driveline filter, jerk, and the pending window
    af2_old = x[X.acc_filt2]
    jerk_peak = 0.0
    if m == 1:
        x[X.acc_filt1] += k_filt * (acc_v - x[X.acc_filt1])
        x[X.acc_filt2] += k_filt * (x[X.acc_filt1] - x[X.acc_filt2])
    else:  # exactly what m fine steps of the two stages give with the step's acceleration held
        a_m = (1.0 - k_filt) ** m
        e1 = x[X.acc_filt1] - acc_v
        e2 = x[X.acc_filt2] - acc_v
        if s[S.sq_active] == 1:
            jerk_peak = held_filter_peak_jerk(e1, e2, k_filt, m, dt / m)
        x[X.acc_filt2] = acc_v + a_m * (e2 + m * k_filt * e1)
        x[X.acc_filt1] = acc_v + a_m * e1
    jerk = (x[X.acc_filt2] - af2_old) / dt
    w[LOG.acc_filtered_mps2] = x[X.acc_filt2]
    w[LOG.jerk_mps3] = jerk
    if s[S.sq_active] == 1:
        x[X.sq_slip_j] += e_clutch + e_snap
        da = abs(x[X.acc_filt2] - x[X.sq_acc0])
        if da > x[X.sq_dacc_max]:
            x[X.sq_dacc_max] = da
        if m > 1:
            jerk = jerk_peak  # the peak is the fine steps', as on the fixed step
        if abs(jerk) > x[X.sq_jerk_max]:
            x[X.sq_jerk_max] = abs(jerk)
        if x[X.sq_tail_s] >= 0.0:
            x[X.sq_tail_s] -= dt
            if x[X.sq_tail_s] < 0.5 * dt:
                emit_shift_quality(ev, x, s, t + dt)
    return fault


@inlined
def phase_commit(P, x, s, t, v_new, w_t_new, w_e_new, t_e_new):
    """12. The new state, and the checks that stop a run: NaN, a shift that never locks, stall, run-away."""
    eng = P.eng
    x[X.spd_vehicle] = v_new
    x[X.spd_turbine] = w_t_new
    x[X.spd_engine] = w_e_new
    x[X.trq_engine] = t_e_new
    if not (np.isfinite(v_new) and np.isfinite(w_e_new) and np.isfinite(w_t_new) and np.isfinite(t_e_new)):
        return FAULT_NAN
    if s[S.phase] != PHASE_IN_GEAR and t - x[X.time_shift_start] > SHIFT_TIMEOUT_S:
        return FAULT_SHIFT
    if w_e_new < eng.spd_stall_radps:
        return FAULT_STALL
    if w_e_new > 1.5 * eng.spd_max_radps or abs(v_new) > 120.0 or abs(w_t_new) > 3.0 * eng.spd_max_radps:
        return FAULT_UNSTABLE
    return OK


@compiled
def held_filter_peak_jerk(e1, e2, k, m, dt_fine):
    """The largest |jerk| of the fine steps within a step of ``m`` fine steps with the acceleration
    held, from the two filter stages' errors ``e1``, ``e2`` against it at the step's start (gain ``k``
    per fine step), m/s³. Fine step j moves the second stage by D_j = k·Aʲ·(e1·(A − j·k) − e2), A = 1 − k:
    the largest of its ends and its one extremum in between (the shift-quality peak jerk is the fine
    steps', so a busy step reports the same figure rather than its mean)."""
    a = 1.0 - k
    c0 = e1 * a - e2
    c1 = k * e1
    best = abs(c0)
    d_last = a ** (m - 1) * (c0 - c1 * (m - 1))
    if abs(d_last) > best:
        best = abs(d_last)
    if c1 != 0.0:
        j = c0 / c1 - 1.0 / math.log(a)
        if 0.0 < j < m - 1:
            d = a**j * (c0 - c1 * j)
            if abs(d) > best:
                best = abs(d)
    return k * best / dt_fine


@inlined
def steps_to_take(P, x, s, w, k, k1, t):
    """Adaptive stepping: how many fine steps the next step spans: ``coarse_steps`` (a long step,
    implicit numerics) when everything is ``quiet``, else ``busy_steps`` (explicit, as the fine step).

    Steps stay on the grid of their length (so segment boundaries and the log grid fall on step
    starts whatever the log rate); fixed stepping always takes one fine step.
    """
    if P.adaptive == 0 or P.coarse_steps <= 1:
        return 1
    n = P.coarse_steps if quiet(P, x, s, w, t) else P.busy_steps
    n = n - k % n  # on the grid of the step's length
    if n > k1 - k:
        n = k1 - k
    return n


@inlined
def quiet(P, x, s, w, t):
    """Adaptive stepping: may the next step be a long one? No while a shift runs or the first
    ``SQ_TAIL_BUSY_S`` of its quality window after lock, a piston moves, the converter is near
    lock-up, a pedal hand-over or lock-up change has just happened, the vehicle is launching, or the
    shift controller would command a shift within the long step."""
    m = P.coarse_steps
    if s[S.phase] != PHASE_IN_GEAR or t < x[X.fine_until]:
        return False
    if s[S.sq_active] == 1 and (x[X.sq_tail_s] < 0.0 or x[X.sq_tail_s] > SQ_TAIL_S - SQ_TAIL_BUSY_S):
        return False  # the lock's torque step is still going through the acceleration filter
    v = x[X.spd_vehicle]
    if v < LAUNCH_MPS and w[LOG.spd_target_mps] > v:
        return False  # launching: the brake lets go, the converter takes the load, the vehicle breaks away
    tc = P.tc
    gear = s[S.gear]
    if (
        P.lockup_enabled == 1
        and s[S.lockup] == 0
        and tc.lockup_gear_mask[gear] == 1
        and w[LOG.speed_ratio] > tc.lockup_min_ratio - LOCKUP_NEAR
        and x[X.spd_engine] > tc.lockup_min_spd_radps * (1.0 - LOCKUP_NEAR)
    ):
        return False  # about to lock up
    cl = P.gb.cl
    for c in range(cl.shape[0]):
        pos = x[N_X + N_XC * c + XC.piston_pos]
        if s[N_S + N_SC * c + SC.cmd] == 1:
            if pos < cl[c, CL_STROKE]:  # still filling
                return False
        elif pos > 0.0:  # still returning
            return False
    return not shift_ahead(P, x, s, w, m * P.dt_s, t)


@inlined
def shift_ahead(P, x, s, w, horizon_s, t):
    """Would the shift controller command a shift within ``horizon_s``? Asked with the speeds
    extrapolated by the last step's acceleration, so that a shift starts on the fine step where its
    line is crossed rather than up to one long step late."""
    v = x[X.spd_vehicle]
    v_p = v + 1.5 * w[LOG.acc_vehicle_mps2] * horizon_s
    if v_p < 0.0:
        v_p = 0.0
    scale = v_p / v if v > 0.1 else 1.0
    gear = s[S.gear]
    f_road = w[LOG.frc_grade_n] + w[LOG.frc_rolling_n] + w[LOG.frc_aero_n]
    w_t, w_e = x[X.spd_turbine] * scale, x[X.spd_engine] * scale
    tgt = wanted_gear(P, gear, v_p, x[X.pedal_throttle], w_t, w_e, x[X.time_in_gear] + horizon_s, f_road, t + horizon_s)
    return tgt != gear


@inlined
def write_log_rows(log, row, x, s, acc, w, width, to_log, m, every, t, dt, t_aux, dt_fine, k):
    """Write a log row for each log-grid point in this step's span (held values on a long step).

    The quantities no later phase reads are filled in here, only when a row is due: the state at
    the step's start (``x`` is committed after this), the distance and fuel after it.
    """
    if to_log >= m:
        return row, to_log - m
    w_e = x[X.spd_engine]
    w[LOG.pedal_throttle_frac] = x[X.pedal_throttle]
    w[LOG.pedal_brake_frac] = x[X.pedal_brake]
    w[LOG.foot_on_brake] = 1.0 if s[S.foot] == FOOT_BRAKE else 0.0
    w[LOG.spd_vehicle_mps] = x[X.spd_vehicle]
    w[LOG.spd_vehicle_kph] = x[X.spd_vehicle] / KMH
    w[LOG.spd_engine_radps] = w_e
    w[LOG.spd_engine_rpm] = w_e / RPM
    w[LOG.pwr_engine_w] = w[LOG.trq_engine_nm] * w_e
    w[LOG.pwr_accessory_w] = t_aux * w_e
    w[LOG.spd_turbine_radps] = x[X.spd_turbine]
    w[LOG.dist_m] = x[X.dist]
    w[LOG.fuel_kg] = acc[A.fuel_kg]
    w[LOG.step_s] = dt
    while to_log < m:
        lr = log[row]
        for j in range(width):
            lr[j] = w[j]
        lr[LOG.time_s] = t + to_log * dt_fine
        row += 1
        to_log += every
    return row, to_log - m


@released  # the GIL is free while it runs: a log writer thread works beside it (sim.run.simulate)
def run_segment(P, x, s, acc, k0, k1, log, ev, w):
    """Advance fine steps k0 ≤ k < k1 (fewer, longer steps under adaptive stepping).

    Logs the step quantities at every ``log_every``-th fine step (rows from ``log[0]``). ``w`` is the
    step record (one log row wide), so the kernel allocates nothing at all.

    Returns a status code; on a fault ``s[S.fault_step]`` holds the step and ``x`` the state after it.
    """
    dt_fine = P.dt_s
    every = P.log_every
    width = w.shape[0]
    row = 0
    to_log = (every - k0 % every) % every  # steps until the next logged step (k % every == 0)
    # one first-order stage of the shift-quality acceleration filter, per step length
    k_filt = dt_fine / (ACC_FILTER_TAU_S + dt_fine)
    steps = 0
    k = k0
    while k < k1:
        t = P.t0_s + k * dt_fine
        m = steps_to_take(P, x, s, w, k, k1, t)
        coarse = m > P.busy_steps  # a long step: implicit numerics
        dt = m * dt_fine
        steps += 1
        gear = s[S.gear]
        if s[S.driver_done] == 1:  # hdpt.plant ran this step's driver before its controller acted
            s[S.driver_done] = 0
            sin_th, cos_th = grade_at(P, s, t)
        else:
            sin_th, cos_th = phase_driver(P, x, s, acc, w, t, dt)
        t_e, t_mot, tau, t_aux, governing = phase_engine_control(P, x, s, w, dt, coarse)
        phase_converter(P, x, s, w)
        f_grade, f_roll, f_aero, f_brake = phase_road_load(P, x, s, w, sin_th, cos_th)
        lockup_before = s[S.lockup]
        phase_shift(P, x, s, acc, w, ev, t, dt, coarse, f_grade + f_roll + f_aero)
        if s[S.lockup] != lockup_before:
            phase_converter(P, x, s, w)  # the shift released the lock-up clutch
        t_p = w[LOG.trq_pump_nm]
        t_t = w[LOG.trq_turbine_nm]
        locked_up = s[S.lockup] == 1
        locked, g_cap = phase_clutches(P, x, s, w, dt, m)
        p_clutch = 0.0
        e_clutch = 0.0
        e_snap = 0.0
        slip = 0.0
        w_e_implicit = 0.0
        if coarse and not locked_up:
            w_e_implicit, t_t_end = engine_speed_implicit(P, x, s, dt, t_e, t_aux, governing)
            t_t = 0.5 * (t_t + t_t_end)  # the turbine drives the vehicle with the step's mean torque
        if locked:
            v_new, w_t_new, fric, acc_v, t_in, t_go, f_w, ratio_used, t_stage = drive_locked(
                P, x, s, ev, t, dt, g_cap, t_e, t_t, t_aux, f_grade, f_roll, f_aero, f_brake
            )
            v_mid = 0.5 * (x[X.spd_vehicle] + v_new)
        else:
            v_new, w_t_new, fric, acc_v, t_in, t_go, f_w, ratio_used, t_stage, slip, p_clutch, e_clutch, e_snap, v_mid, t_t = drive_slipping(
                P, x, s, ev, t, dt, g_cap, t_t, f_grade, f_roll, f_aero, f_brake, m > 1
            )
        w_t_mid = 0.5 * (x[X.spd_turbine] + w_t_new)
        w[LOG.trq_gearbox_in_nm] = t_in
        w[LOG.spd_slip_radps] = slip
        w_e_new, t_e_new = phase_engine(
            P, x, s, dt, coarse, locked_up, w_t_new, w_e_implicit, t_e, w[LOG.trq_command_nm], t_p, t_mot, tau, t_aux, w[LOG.trq_full_load_nm]
        )
        w_e_mid = 0.5 * (x[X.spd_engine] + w_e_new)
        if coarse and not locked_up:
            # the load the engine actually met over the long step (pump, and the governor's
            # correction), so that the energy audit closes: J_e·Δω = (T_e − T_p − T_aux)·dt
            t_p = t_e - t_aux - P.eng.inertia_kgm2 * (w_e_new - x[X.spd_engine]) / dt
        v_new, w_t_new, w_e_new, e_lock = phase_lockup(P, x, s, ev, t, w[LOG.speed_ratio], v_new, w_t_new, w_e_new)
        e_snap += e_lock
        phase_hill_hold(P, s, v_new, f_w, f_grade)
        strict_fault = phase_accumulate(
            P,
            x,
            s,
            acc,
            w,
            ev,
            t,
            dt,
            k_filt,
            m,
            gear,
            locked_up,
            t_p,
            t_t,
            t_aux,
            v_mid,
            w_t_mid,
            w_e_mid,
            fric,
            acc_v,
            t_go,
            f_w,
            ratio_used,
            t_stage,
            p_clutch,
            e_clutch,
            e_snap,
            w[LOG.fuel_map_outside] == 1.0,
        )
        row, to_log = write_log_rows(log, row, x, s, acc, w, width, to_log, m, every, t, dt, t_aux, dt_fine, k)
        if strict_fault == 1:
            s[S.fault_step] = k
            s[S.steps] += steps
            return FAULT_MAP
        status = phase_commit(P, x, s, t, v_new, w_t_new, w_e_new, t_e_new)
        k += m
        if status != OK:
            s[S.fault_step] = k - 1
            s[S.steps] += steps
            return status
    s[S.steps] += steps
    return OK


@compiled
def plant_measure(P, x, s, acc, w, m, k):
    """The plant's measurements for an external controller at the start of fine step ``k`` (hdpt.plant).

    Runs the step's driver phase first (so the controller sees the pedals it acts on, as the fused
    kernel's controller does) and marks it done for ``run_segment``; the rest is the state at the
    step's start. Writes the ``M`` layout into ``m``.
    """
    t = P.t0_s + k * P.dt_s
    if s[S.driver_done] == 0:
        phase_driver(P, x, s, acc, w, t, P.dt_s)
        s[S.driver_done] = 1
    eng = P.eng
    veh = P.veh
    w_e = x[X.spd_engine]
    t_full, t_mot, _, _, s[S.h_eng] = curves(eng.spd_axis_radps, eng.trq_full_nm, eng.trq_motor_nm, eng.tau_s, eng.aux_pwr_w, w_e, s[S.h_eng])
    sin_th, cos_th = grade_at(P, s, t)
    f_grade, f_roll, f_aero = road_load(veh, x[X.spd_vehicle], sin_th, cos_th)
    m[M.time_s] = t
    m[M.pedal_throttle] = x[X.pedal_throttle]
    m[M.pedal_brake] = x[X.pedal_brake]
    m[M.spd_engine] = w_e
    m[M.trq_engine] = x[X.trq_engine]
    m[M.trq_full_load] = t_full
    m[M.trq_motoring] = t_mot
    m[M.spd_turbine] = x[X.spd_turbine]
    m[M.spd_output] = x[X.spd_vehicle] * veh.final_ratio / veh.wheel_radius_m
    m[M.spd_vehicle] = x[X.spd_vehicle]
    m[M.gear] = s[S.gear] + 1
    m[M.gear_target] = s[S.target] + 1
    m[M.shift_in_process] = 1.0 if s[S.phase] != PHASE_IN_GEAR else 0.0
    m[M.lockup] = float(s[S.lockup])
    m[M.frc_road] = f_grade + f_roll + f_aero
    m[M.grade] = w[LOG.grade_frac]
