"""The time-stepping kernel: one numba function over flat SI arrays, no allocation in the loop.

Each step runs the phases in a fixed order:
driver → engine control → converter → clutches and shift → road load → integrate → accumulate.

State lives in three arrays the caller owns, so a run can be split into segments (progress,
streaming logs) and resumed exactly: ``x`` (float64 continuous state), ``s`` (int64 discrete
state) and ``acc`` (float64 accumulators). Faults are returned as status codes; the Python side
(run.py) turns them into exceptions with the time and the state.
"""

from collections import namedtuple

import numpy as np
from numba import njit

from hdpt.model.driver import pedals
from hdpt.model.engine import curves, fuel_rate, torque_step
from hdpt.model.engine_control import torque_command
from hdpt.model.gearbox import (
    capacity_in_nm,
    clamp_force,
    piston_step,
    profile_pressure,
    slip_factor,
    through,
)
from hdpt.model.interp import at, segment_hint
from hdpt.model.shift_controller import target_gear
from hdpt.model.torque_converter import torques
from hdpt.model.vehicle import advance, road_load

SimParams = namedtuple(
    "SimParams",
    [
        "eng", "ctl", "tc", "gb", "veh", "drv", "sch",
        "cyc_t_s", "cyc_v_mps", "cyc_grade", "cyc_sin", "cyc_cos",
        "env_t0_s", "env_dt_s", "env_lo_mps", "env_hi_mps",  # ±2 mph / ±1 s trace tolerance band
        "dt_s", "t0_s", "log_every", "lockup_enabled",
        "strict_map",  # 1: leaving the fuel map's grid is a fault, not a reported clamp
    ],
)

# --- continuous state x
X_WE, X_TE, X_WT, X_V, X_DIST, X_IGOV, X_ITHR, X_IBRK, X_TGEAR, X_TPHASE, X_TSHIFT = range(11)
X_CL0 = 11  # per clutch: position, velocity, time since apply command
X_PER_CL = 3

# --- discrete state s
(S_GEAR, S_TARGET, S_PHASE, S_LOCKUP, S_CYC_HINT, S_PV_HINT, S_NEV, S_EVDROP, S_FAULT_STEP, S_OUTSIDE,
 S_H_ENG, S_H_FMN, S_H_FMT, S_H_TC) = range(14)  # S_H_*: table indices of the previous step
S_CMD0 = 14  # per clutch: 1 commanded to apply, 0 released

PHASE_IN_GEAR, PHASE_RELEASE, PHASE_APPLY = 0, 1, 2

# --- accumulators acc
(A_FUEL_KG, A_E_ENG_POS, A_E_ENG_NEG, A_E_CONV, A_E_GEAR, A_E_CLUTCH, A_E_BRAKE, A_E_ROLL, A_E_AERO,
 A_E_GRADE, A_ERR_SQ, A_ERR_MAX, A_VIOL_S, A_N, A_SHIFTS, A_OUT_S, A_OUT_WORST, A_OUT_W, A_OUT_T) = range(19)
A_TGEAR0 = 19  # time in each gear

# --- events
EV_SHIFT_START, EV_SHIFT_END, EV_LOCKUP_ON, EV_LOCKUP_OFF, EV_BREAKAWAY, EV_MAP_OUT = 1, 2, 3, 4, 5, 6
EV_COLS = 4  # time, code, a, b

# --- status codes
OK, FAULT_NAN, FAULT_STALL, FAULT_UNSTABLE, FAULT_MAP = 0, 1, 2, 3, 4

LOG_FIELDS = (
    "time_s",
    # driver
    "spd_target_mps", "pedal_throttle_frac", "pedal_brake_frac", "spd_error_mps",
    # engine
    "spd_engine_radps", "trq_engine_nm", "trq_command_nm", "trq_full_load_nm", "pwr_engine_w", "fuel_cut",
    # converter
    "speed_ratio", "trq_pump_nm", "trq_turbine_nm", "spd_turbine_radps", "pwr_converter_loss_w", "lockup",
    # gearbox
    "gear", "gear_target", "shift_phase", "trq_gearbox_in_nm", "spd_slip_radps", "trq_gearbox_out_nm",
    # vehicle
    "spd_vehicle_mps", "acc_vehicle_mps2", "dist_m", "grade_frac", "frc_tractive_n", "frc_brake_n",
    "frc_rolling_n", "frc_aero_n", "frc_grade_n",
    # fuel
    "fuel_rate_kgps", "fuel_kg", "fuel_map_outside",
)
L = {name: i for i, name in enumerate(LOG_FIELDS)}
L_CL0 = len(LOG_FIELDS)  # per clutch: pressure_pa, piston_pos_m, trq_capacity_in_nm
L_PER_CL = 3

(L_T, L_VT, L_THR, L_BRK, L_ERR, L_WE, L_TE, L_TC, L_TFULL, L_PE, L_CUT, L_SR, L_TP, L_TT, L_WT, L_PCONV,
 L_LOCK, L_GEAR, L_TGT, L_PHASE, L_TIN, L_SLIP, L_TOUT, L_V, L_A, L_DIST, L_GRADE, L_FTR, L_FBRK, L_FRR,
 L_FAERO, L_FG, L_FUELR, L_FUEL, L_OUT) = range(len(LOG_FIELDS))


@njit(cache=True, _nrt=False)
def _event(ev, s, t, code, a, b):
    n = s[S_NEV]
    if n < ev.shape[0]:
        ev[n, 0] = t
        ev[n, 1] = code
        ev[n, 2] = a
        ev[n, 3] = b
        s[S_NEV] = n + 1
    else:
        s[S_EVDROP] += 1


@njit(cache=True, _nrt=False)
def _gear_capacity(mask, gear, cap):
    """Capacity of a gear referred to the input: the weakest of its clutches."""
    out = np.inf
    for c in range(cap.shape[0]):
        if mask[gear, c] == 1 and cap[c] < out:
            out = cap[c]
    return out


@njit(cache=True, _nrt=False)
def run_segment(P, x, s, acc, k0, k1, log, ev, scratch):
    """Advance steps k0 ≤ k < k1. Logs every ``log_every``-th step (rows from ``log[0]``).

    ``scratch`` is a (2, n_clutches) work array, so the kernel allocates nothing at all.

    Returns a status code; on a fault ``s[S_FAULT_STEP]`` holds the step and ``x`` the state
    after it.
    """
    eng, ctl, tc, gb, veh, drv, sch = P.eng, P.ctl, P.tc, P.gb, P.veh, P.drv, P.sch
    dt = P.dt_s
    ncl = gb.cl.shape[0]
    r = veh.wheel_radius_m
    i_f = veh.final_ratio
    m_v = veh.mass_kg + veh.wheel_inertia_kgm2 / (r * r)
    j1 = tc.turbine_inertia_kgm2
    je = eng.inertia_kgm2
    # arrays used in the loop are bound once here (keeps reference counting out of the loop)
    cyc_t = P.cyc_t_s
    cyc_v = P.cyc_v_mps
    cyc_grade = P.cyc_grade
    cyc_sin = P.cyc_sin
    cyc_cos = P.cyc_cos
    env_lo = P.env_lo_mps
    env_hi = P.env_hi_mps
    fm_spd = eng.fm_spd_radps
    fm_trq = eng.fm_trq_nm
    mask = gb.clutch_mask
    gear_eff = gb.efficiency
    gear_ratio = gb.ratio
    lockup_mask = tc.lockup_gear_mask
    cl = gb.cl
    e_axis = eng.spd_axis_radps
    e_full = eng.trq_full_nm
    e_motor = eng.trq_motor_nm
    e_tau = eng.tau_s
    fm_q = eng.fm_fuel_kgps
    tc_i = tc.ratio_axis
    tc_k = tc.torque_ratio
    tc_c = tc.capacity_nms2
    tc_ovr = tc.has_overrun
    sh_up = sch.up_radps
    sh_down = sch.down_radps
    sh_pedal = sch.line_pedal
    sh_lup = sch.line_up_mps
    sh_ldown = sch.line_down_mps
    sh_len = sch.line_len
    prof_t = gb.prof_time_s
    prof_p = gb.prof_pressure_pa
    prof_len = gb.prof_len
    c3 = gb.cos_c3
    c4 = gb.cos_c4_per_radps
    t_end_cyc = cyc_t[cyc_t.shape[0] - 1]
    cap = scratch[0]  # per clutch: capacity referred to the input
    press = scratch[1]  # per clutch: control pressure
    n_env = P.env_lo_mps.shape[0]
    row = 0
    every = P.log_every
    to_log = (every - k0 % every) % every  # steps until the next logged step (k % every == 0)
    for k in range(k0, k1):
        t = P.t0_s + k * dt
        v = x[X_V]
        w_e = x[X_WE]
        w_t = x[X_WT]
        gear = s[S_GEAR]

        # ---------------------------------------------------------------- 1. driver
        ic, fc = segment_hint(cyc_t, t, s[S_CYC_HINT])
        s[S_CYC_HINT] = ic
        v_tgt = at(cyc_v, ic, fc)
        grade = at(cyc_grade, ic, fc)
        sin_th = at(cyc_sin, ic, fc)
        cos_th = at(cyc_cos, ic, fc)
        tp = t + drv.preview_s
        ip, fp = segment_hint(cyc_t, tp, s[S_PV_HINT])
        s[S_PV_HINT] = ip
        v_pv = at(cyc_v, ip, fp)
        a_pv = 0.0
        if tp < t_end_cyc:
            a_pv = (cyc_v[ip + 1] - cyc_v[ip]) / (cyc_t[ip + 1] - cyc_t[ip])
        thr, brk, x[X_ITHR], x[X_IBRK] = pedals(drv, v_pv, a_pv, v, x[X_ITHR], x[X_IBRK], dt)

        # ---------------------------------------------------------------- 2. engine control
        t_full, t_mot, tau, s[S_H_ENG] = curves(e_axis, e_full, e_motor, e_tau, w_e, s[S_H_ENG])
        t_cmd, t_gov, x[X_IGOV] = torque_command(ctl, thr, w_e, t_full, t_mot, x[X_IGOV], dt)
        # eq 29's lag models boost build-up; the idle governor's small torque needs no boost, so it
        # acts at once [extension, MODEL.md §2]: the actual torque never falls below it
        t_e = x[X_TE]
        if t_gov > 0.0 and t_e < t_gov:
            t_e = t_gov
        # fuel follows the actual torque: cut when it is at (or below) motoring above idle; with
        # the default immediate torque decrease this is exactly "the command is at motoring"
        fuel_cut = t_e <= t_mot and w_e > eng.spd_idle_radps
        mdot = 0.0
        outside = False
        if not fuel_cut:
            mdot, outside, s[S_H_FMN], s[S_H_FMT] = fuel_rate(fm_spd, fm_trq, fm_q, eng.fm_tol_spd_radps, eng.fm_tol_trq_nm, w_e, t_e, t_mot, s[S_H_FMN], s[S_H_FMT])

        # ---------------------------------------------------------------- 3. converter
        locked_up = s[S_LOCKUP] == 1
        if locked_up:
            t_p = 0.0
            t_t = 0.0
            sr = 1.0
        else:
            t_p, t_t, sr, s[S_H_TC] = torques(tc_i, tc_k, tc_c, tc_ovr, w_e, w_t, s[S_H_TC])

        # ---------------------------------------------------------------- 4. clutches and shift
        w_out = v * i_f / r  # gearbox output speed
        if s[S_PHASE] == PHASE_IN_GEAR:
            tgt = target_gear(sch, sh_up, sh_down, sh_pedal, sh_lup, sh_ldown, sh_len, gear, v, thr, w_t, w_e, x[X_TGEAR], w_out, gear_ratio)
            if tgt != gear:
                s[S_TARGET] = tgt
                s[S_PHASE] = PHASE_RELEASE
                x[X_TPHASE] = 0.0
                x[X_TSHIFT] = t
                for c in range(ncl):
                    if mask[gear, c] == 1 and mask[tgt, c] == 0:
                        s[S_CMD0 + c] = 0
                if locked_up:
                    s[S_LOCKUP] = 0
                    locked_up = False
                    _event(ev, s, t, EV_LOCKUP_OFF, gear + 1, 0.0)
                    t_p, t_t, sr, s[S_H_TC] = torques(tc_i, tc_k, tc_c, tc_ovr, w_e, w_t, s[S_H_TC])
                acc[A_SHIFTS] += 1.0
                _event(ev, s, t, EV_SHIFT_START, gear + 1, tgt + 1)
        tgt = s[S_TARGET]
        for c in range(ncl):
            pc = 0.0
            j = X_CL0 + X_PER_CL * c
            if s[S_CMD0 + c] == 1:
                pc = profile_pressure(prof_t, prof_p, prof_len, c, x[j + 2])
                x[j + 2] += dt
            x[j], x[j + 1] = piston_step(cl, c, pc, x[j], x[j + 1], dt)
            press[c] = pc
            cap[c] = capacity_in_nm(cl, c, clamp_force(cl, c, pc, x[j]))
        if s[S_PHASE] == PHASE_RELEASE:
            released = True
            for c in range(ncl):
                if mask[gear, c] == 1 and mask[tgt, c] == 0 and cap[c] > 0.0:
                    released = False
            if released:
                x[X_TPHASE] += dt
                if x[X_TPHASE] >= gb.apply_delay_s:
                    for c in range(ncl):
                        if mask[tgt, c] == 1 and s[S_CMD0 + c] == 0:
                            s[S_CMD0 + c] = 1
                            x[X_CL0 + X_PER_CL * c + 2] = 0.0
                    s[S_PHASE] = PHASE_APPLY
        phase = s[S_PHASE]
        locked = phase == PHASE_IN_GEAR
        if phase == PHASE_RELEASE and _gear_capacity(mask, gear, cap) > 0.0:
            locked = True  # the off-going clutches still hold the old gear
        g_cap = _gear_capacity(mask, gear if locked else tgt, cap)

        # ---------------------------------------------------------------- 5. road load
        f_grade, f_roll, f_aero = road_load(veh, v, sin_th, cos_th)
        f_brake = brk * veh.brake_max_n

        # ---------------------------------------------------------------- 6. integrate
        snap_loss = 0.0
        if locked:
            g_sp = gear_ratio[gear] * i_f / r
            t_drive = t_e if locked_up else t_t
            m_eff = m_v + j1 * g_sp * g_sp
            if locked_up:
                m_eff += je * g_sp * g_sp
            t_go = through(t_drive, w_t, gear_ratio[gear], gear_eff[gear])
            f_w = through(t_go, w_out, i_f, veh.final_eff) / r
            v_new, fric = advance(v, f_w - f_grade - f_aero, f_roll + f_brake, m_eff, dt)
            acc_v = (v_new - v) / dt
            t_in = t_drive - (j1 + (je if locked_up else 0.0)) * g_sp * acc_v
            w_t_new = g_sp * v_new
            w_t_mid = 0.5 * (w_t + w_t_new)
            if phase == PHASE_IN_GEAR and abs(t_in) > g_cap:
                s[S_PHASE] = PHASE_APPLY  # the gear breaks loose: slip until it holds again
                s[S_TARGET] = gear
                if locked_up:
                    s[S_LOCKUP] = 0
                    _event(ev, s, t, EV_LOCKUP_OFF, gear + 1, 0.0)
                _event(ev, s, t, EV_BREAKAWAY, gear + 1, t_in)
            slip = 0.0
            v_mid = 0.5 * (v + v_new)
            e_gear = (t_drive * g_sp - f_w) * v_mid * dt
            e_clutch = 0.0
        else:
            g_sp = gear_ratio[tgt] * i_f / r
            slip = w_t - g_sp * v
            t_cl = 0.0
            if g_cap > 0.0:
                t_cl = g_cap * slip_factor(c3, c4, slip)
                if slip < 0.0:
                    t_cl = -t_cl
                elif slip == 0.0:
                    t_cl = t_t
            t_go = through(t_cl, w_t, gear_ratio[tgt], gear_eff[tgt])
            f_w = through(t_go, w_out, i_f, veh.final_eff) / r
            v_new, fric = advance(v, f_w - f_grade - f_aero, f_roll + f_brake, m_v, dt)
            w_t_new = w_t + (t_t - t_cl) / j1 * dt
            acc_v = (v_new - v) / dt
            t_in = t_cl
            v_mid = 0.5 * (v + v_new)
            w_t_mid = 0.5 * (w_t + w_t_new)
            e_clutch = t_cl * (w_t_mid - g_sp * v_mid) * dt
            e_gear = (t_cl * g_sp - f_w) * v_mid * dt
            slip_new = w_t_new - g_sp * v_new
            if g_cap > 0.0 and (slip * slip_new <= 0.0 or abs(slip_new) <= gb.lock_slip_radps):
                # would the gear hold if it were locked? (static capacity, no coS)
                m_eff = m_v + j1 * g_sp * g_sp
                t_go_l = through(t_t, w_t, gear_ratio[tgt], gear_eff[tgt])
                f_w_l = through(t_go_l, w_out, i_f, veh.final_eff) / r
                v_l, fric_l = advance(v, f_w_l - f_grade - f_aero, f_roll + f_brake, m_eff, dt)
                t_need = t_t - j1 * g_sp * (v_l - v) / dt
                if abs(t_need) <= g_cap:
                    # lock: the end state snaps to a common speed conserving momentum
                    v_lock = (m_v * v_new + j1 * g_sp * w_t_new) / m_eff
                    snap_loss = 0.5 * m_v * v_new * v_new + 0.5 * j1 * w_t_new * w_t_new - 0.5 * m_eff * v_lock * v_lock
                    v_new = v_lock
                    w_t_new = g_sp * v_lock
                    _event(ev, s, t, EV_SHIFT_END, tgt + 1, t - x[X_TSHIFT])
                    s[S_GEAR] = tgt
                    s[S_PHASE] = PHASE_IN_GEAR
                    x[X_TGEAR] = 0.0
        # engine
        if locked_up:
            w_e_new = w_t_new
        else:
            w_e_new = w_e + (t_e - t_p) / je * dt
        w_e_mid = 0.5 * (w_e + w_e_new)
        t_e_new = torque_step(t_e, t_cmd, tau, dt, eng.lag_on_decrease)
        if t_e_new > t_full:
            t_e_new = t_full
        if t_e_new < t_mot:
            t_e_new = t_mot
        # lock-up clutch [extension]: engage in allowed gears above the speed ratio, release below
        if P.lockup_enabled == 1 and s[S_PHASE] == PHASE_IN_GEAR:
            gl = s[S_GEAR]
            if s[S_LOCKUP] == 0 and lockup_mask[gl] == 1 and sr >= tc.lockup_min_ratio and w_e_new >= tc.lockup_min_spd_radps:
                g_l = gear_ratio[gl] * i_f / r
                m_nl = m_v + j1 * g_l * g_l
                m_l = m_nl + je * g_l * g_l
                v_lock = (m_nl * v_new + je * g_l * w_e_new) / m_l
                snap_loss += 0.5 * m_nl * v_new * v_new + 0.5 * je * w_e_new * w_e_new - 0.5 * m_l * v_lock * v_lock
                v_new = v_lock
                w_t_new = g_l * v_lock
                w_e_new = w_t_new
                s[S_LOCKUP] = 1
                _event(ev, s, t, EV_LOCKUP_ON, gl + 1, 0.0)
            elif s[S_LOCKUP] == 1 and w_e_new < tc.lockup_min_spd_radps:
                s[S_LOCKUP] = 0
                _event(ev, s, t, EV_LOCKUP_OFF, gl + 1, 0.0)

        # ---------------------------------------------------------------- 7. accumulate
        p_eng = t_e * w_e_mid
        if p_eng >= 0.0:
            acc[A_E_ENG_POS] += p_eng * dt
        else:
            acc[A_E_ENG_NEG] += p_eng * dt
        p_conv = 0.0
        if not locked_up:
            p_conv = t_p * w_e_mid - t_t * w_t_mid
        acc[A_E_CONV] += p_conv * dt
        acc[A_E_GEAR] += e_gear
        acc[A_E_CLUTCH] += e_clutch + snap_loss
        fric_total = f_roll + f_brake
        e_fric = fric * v_mid * dt
        if fric_total > 0.0:
            acc[A_E_ROLL] += e_fric * f_roll / fric_total
            acc[A_E_BRAKE] += e_fric * f_brake / fric_total
        acc[A_E_AERO] += f_aero * v_mid * dt
        acc[A_E_GRADE] += f_grade * v_mid * dt
        acc[A_FUEL_KG] += mdot * dt
        err = v_tgt - v
        acc[A_ERR_SQ] += err * err
        if abs(err) > acc[A_ERR_MAX]:
            acc[A_ERR_MAX] = abs(err)
        acc[A_N] += 1.0
        ie = int((t - P.env_t0_s) / P.env_dt_s)
        if ie < 0:
            ie = 0
        if ie > n_env - 2:
            ie = n_env - 2
        fe = (t - P.env_t0_s) / P.env_dt_s - ie
        if fe > 1.0:
            fe = 1.0
        lo = env_lo[ie] + fe * (env_lo[ie + 1] - env_lo[ie])
        hi = env_hi[ie] + fe * (env_hi[ie + 1] - env_hi[ie])
        if v < lo or v > hi:
            acc[A_VIOL_S] += dt
        if outside:
            acc[A_OUT_S] += dt
            dev = max(t_e - fm_trq[fm_trq.shape[0] - 1], fm_spd[0] - w_e, w_e - fm_spd[fm_spd.shape[0] - 1])
            if dev > acc[A_OUT_WORST]:
                acc[A_OUT_WORST] = dev
                acc[A_OUT_W] = w_e
                acc[A_OUT_T] = t_e
            if s[S_OUTSIDE] == 0:
                _event(ev, s, t, EV_MAP_OUT, w_e, t_e)
            if P.strict_map == 1:
                s[S_FAULT_STEP] = k
                return FAULT_MAP
        s[S_OUTSIDE] = 1 if outside else 0
        acc[A_TGEAR0 + gear] += dt
        x[X_TGEAR] += dt
        x[X_DIST] += v_mid * dt

        if to_log == 0:
            to_log = every
            lr = log[row]
            lr[L_T] = t
            lr[L_VT] = v_tgt
            lr[L_THR] = thr
            lr[L_BRK] = brk
            lr[L_ERR] = err
            lr[L_WE] = w_e
            lr[L_TE] = t_e
            lr[L_TC] = t_cmd
            lr[L_TFULL] = t_full
            lr[L_PE] = t_e * w_e
            lr[L_CUT] = 1.0 if fuel_cut else 0.0
            lr[L_SR] = sr
            lr[L_TP] = t_p
            lr[L_TT] = t_t
            lr[L_WT] = w_t
            lr[L_PCONV] = p_conv
            lr[L_LOCK] = 1.0 if locked_up else 0.0
            lr[L_GEAR] = gear + 1
            lr[L_TGT] = tgt + 1
            lr[L_PHASE] = phase
            lr[L_TIN] = t_in
            lr[L_SLIP] = slip
            lr[L_TOUT] = t_go
            lr[L_V] = v
            lr[L_A] = acc_v
            lr[L_DIST] = x[X_DIST]
            lr[L_GRADE] = grade
            lr[L_FTR] = f_w
            lr[L_FBRK] = f_brake
            lr[L_FRR] = f_roll
            lr[L_FAERO] = f_aero
            lr[L_FG] = f_grade
            lr[L_FUELR] = mdot
            lr[L_FUEL] = acc[A_FUEL_KG]
            lr[L_OUT] = 1.0 if outside else 0.0
            for c in range(ncl):
                lr[L_CL0 + L_PER_CL * c] = press[c]
                lr[L_CL0 + L_PER_CL * c + 1] = x[X_CL0 + X_PER_CL * c]
                lr[L_CL0 + L_PER_CL * c + 2] = cap[c]
            row += 1
        to_log -= 1

        x[X_V] = v_new
        x[X_WT] = w_t_new
        x[X_WE] = w_e_new
        x[X_TE] = t_e_new
        if not (np.isfinite(v_new) and np.isfinite(w_e_new) and np.isfinite(w_t_new) and np.isfinite(t_e_new)):
            s[S_FAULT_STEP] = k
            return FAULT_NAN
        if w_e_new < eng.spd_stall_radps:
            s[S_FAULT_STEP] = k
            return FAULT_STALL
        if w_e_new > 1.5 * eng.spd_max_radps or abs(v_new) > 120.0 or abs(w_t_new) > 3.0 * eng.spd_max_radps:
            s[S_FAULT_STEP] = k
            return FAULT_UNSTABLE
    return OK
