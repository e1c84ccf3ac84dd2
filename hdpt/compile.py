"""The one place where validated configuration becomes flat SI arrays for the kernel.

Every engineering unit of the YAML boundary (rpm, bar, mph, kW, g/s, %) is converted here, once.
"""

from __future__ import annotations

import math

import numpy as np

from hdpt.config import Cycle, Schedule, Vehicle
from hdpt.config.vehicle import SHIFT_TYPES
from hdpt.errors import ConfigError, UsageError
from hdpt.model.driver import DriverParams
from hdpt.model.engine import EngineParams
from hdpt.model.engine_control import ControllerParams
from hdpt.model.gearbox import CL_COLS, SHIFT_TYPE_NAMES, GearboxParams
from hdpt.model.shift_controller import KIND_ENGINE_SPEED, KIND_FIXED, KIND_GEAR_SEQUENCE, KIND_SPEED_THROTTLE, ScheduleParams
from hdpt.model.torque_converter import ConverterParams
from hdpt.model.vehicle import VehicleParams
from hdpt.sim.params import DT_LONG_S, Compiled, SimParams, step_limits
from hdpt.units import BAR, MPH, RPM

TRACE_TOL_MPS = 2 * MPH  # dynamometer tolerance: 2 mph ...
TRACE_TOL_S = 1.0  # ... at some instant within ±1 s
ENV_DT_S = 0.1
DT_BUSY_S = 0.005  # adaptive stepping's step while anything fast happens (docs/model.md §11: 5 ms moves shift quality < 5 %)
MAX_STEPS = 500_000_000  # steps per run: 139 h of cycle at 1 ms, about a minute of kernel time
FUEL_MAP_TOL_RPM = 10.0  # operation this close outside the fuel map's grid is not reported as outside
FUEL_MAP_TOL_TRQ_FRAC = 0.01  # ... nor this fraction of the map's torque range above it


def _a(x) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(x, dtype=np.float64))


def engine_params(v: Vehicle) -> EngineParams:
    e = v.engine
    speeds = sorted(set(e.full_load.speed_rpm) | set(e.torque_time_constant.speed_rpm) | (set(e.motoring.speed_rpm) if e.motoring else set()))
    axis = np.array([n for n in speeds if e.full_load.speed_rpm[0] <= n <= e.full_load.speed_rpm[-1]] or speeds)
    full = np.interp(axis, e.full_load.speed_rpm, e.full_load.torque_nm)
    motor = np.interp(axis, e.motoring.speed_rpm, e.motoring.torque_nm) if e.motoring else np.zeros_like(axis)
    tau = np.interp(axis, e.torque_time_constant.speed_rpm, e.torque_time_constant.time_constant_s)
    aux = e.accessory_load
    if aux is None:
        aux_w = np.zeros_like(axis)
    elif aux.speed_rpm is None:
        aux_w = np.full_like(axis, aux.power_kw[0] * 1000.0)
    else:
        aux_w = np.interp(axis, aux.speed_rpm, aux.power_kw) * 1000.0
    fm = e.fuel_map
    n = np.asarray(fm.speed_rpm)
    tq = np.asarray(fm.torque_nm)
    if fm.fuel_g_per_s is not None:
        grid = np.asarray(fm.fuel_g_per_s) / 1000.0
    else:
        bsfc = np.asarray(fm.bsfc_g_per_kwh)
        power_kw = (n[:, None] * RPM) * tq[None, :] / 1000.0
        grid = bsfc * power_kw / 3600.0 / 1000.0  # g/kWh · kW -> g/h -> kg/s
        grid[:, 0] = np.asarray(fm.zero_torque_fuel_g_per_s) / 1000.0
    return EngineParams(
        spd_axis_radps=_a(axis * RPM),
        trq_full_nm=_a(full),
        trq_motor_nm=_a(motor),
        tau_s=_a(tau),
        aux_pwr_w=_a(aux_w),
        inertia_kgm2=float(e.inertia_kgm2),
        spd_idle_radps=float(e.idle_speed_rpm * RPM),
        spd_stall_radps=float(e.stall_speed_rpm * RPM),
        spd_max_radps=float(e.full_load.speed_rpm[-1] * RPM),
        fm_spd_radps=_a(n * RPM),
        fm_trq_nm=_a(tq),
        fm_fuel_kgps=_a(grid),
        lhv_jpkg=float(e.fuel_lhv_mj_per_kg * 1e6),
        fm_tol_spd_radps=float(FUEL_MAP_TOL_RPM * RPM),
        fm_tol_trq_nm=float(FUEL_MAP_TOL_TRQ_FRAC * tq[-1]),
        lag_on_decrease=int(e.torque_lag_on_decrease),
    )


def throttle_n_max_rpm(v: Vehicle) -> float:
    """n_max of eq 25: the 100 % line covers the peak-torque and the rated-power point."""
    fl = v.engine.full_load
    tan_a = math.tan(math.radians(v.engine_controller.alpha_deg)) * v.engine_controller.alpha_scale_nm_per_rpm
    i_tmax = int(np.argmax(fl.torque_nm))
    n_tmax, t_max = fl.speed_rpm[i_tmax], fl.torque_nm[i_tmax]
    n_p = v.engine.rated_speed_rpm
    t_p = float(np.interp(n_p, fl.speed_rpm, fl.torque_nm))
    return max(n_tmax + t_max / tan_a, n_p + t_p / tan_a)


def controller_params(v: Vehicle) -> ControllerParams:
    ec = v.engine_controller
    tan_a = math.tan(math.radians(ec.alpha_deg)) * ec.alpha_scale_nm_per_rpm  # N·m per rpm
    g = ec.idle_governor
    return ControllerParams(
        tan_alpha_nms=float(tan_a / RPM),
        spd_max_radps=float(throttle_n_max_rpm(v) * RPM),
        spd_idle_radps=float(v.engine.idle_speed_rpm * RPM),
        gov_kp_nms=float(g.kp_nm_per_rpm / RPM),
        gov_ki_nm=float(g.ki_nm_per_rpm_s / RPM),
        gov_max_nm=float(g.max_torque_nm),
    )


def converter_capacity_nms2(tc) -> np.ndarray:
    """C(i) in N·m/(rad/s)² from any of the three capacity forms (docs/model.md §4)."""
    if tc.capacity_form == "reference_torque":
        w_ref = tc.reference_speed_rpm * RPM
        return np.asarray(tc.input_torque_at_reference_nm) / w_ref**2
    if tc.capacity_form == "performance_factor":
        # T_p = λ ρ g n² D⁵ with n in rpm  ->  C = λ ρ g D⁵ / RPM²
        return np.asarray(tc.performance_factor) * tc.oil_density_kg_per_m3 * 9.81 * tc.diameter_m**5 / RPM**2
    kf = np.asarray(tc.k_factor_rpm_per_sqrt_nm)  # n = K √T  ->  T = (n/K)²
    return 1.0 / (kf * RPM) ** 2


def converter_params(v: Vehicle) -> ConverterParams:
    tc = v.torque_converter
    ng = len(v.gearbox.gears)
    mask = np.zeros(ng, dtype=np.int64)
    lk = tc.lockup
    if lk is not None:
        for g in lk.gears:
            mask[g - 1] = 1
    return ConverterParams(
        ratio_axis=_a(tc.speed_ratio),
        torque_ratio=_a(tc.torque_ratio),
        capacity_nms2=_a(converter_capacity_nms2(tc)),
        has_overrun=int(tc.speed_ratio[-1] > 1.0),
        turbine_inertia_kgm2=float(tc.turbine_inertia_kgm2),
        lockup_gear_mask=mask,
        lockup_min_ratio=float(lk.min_speed_ratio if lk else 2.0),
        lockup_min_spd_radps=float((lk.min_engine_speed_rpm if lk else 1e6) * RPM),
    )


def gearbox_params(v: Vehicle, dt_s: float) -> GearboxParams:
    gb = v.gearbox
    names = list(gb.clutches)
    cl = [gb.clutches[n] for n in names]
    assert SHIFT_TYPES == SHIFT_TYPE_NAMES  # the file's keys, in the kernel's ST_* order
    profiles = [getattr(gb.shift_profiles, kind) for kind in SHIFT_TYPES]  # row = shift type (ST_*)
    nmax = max(len(p.time_s) for p in profiles)
    pt = np.zeros((len(profiles), nmax))
    pp = np.zeros((len(profiles), nmax))
    for i, prof in enumerate(profiles):
        k = len(prof.time_s)
        pt[i, :k] = prof.time_s
        pt[i, k:] = prof.time_s[-1] + 1.0 + np.arange(nmax - k)
        pp[i, :k] = np.asarray(prof.pressure_bar) * BAR
        pp[i, k:] = pp[i, k - 1]
    mask = np.zeros((len(gb.gears), len(cl)), dtype=np.int64)
    for g, gear in enumerate(gb.gears):
        for n in gear.clutches:
            mask[g, names.index(n)] = 1
    table = np.zeros((len(cl), CL_COLS))
    for i, c in enumerate(cl):
        decay = math.exp(-c.spring_rate_n_per_m * dt_s / c.piston_damping_n_s_per_m)
        table[i] = (
            c.piston_area_m2,
            c.piston_damping_n_s_per_m,
            c.spring_rate_n_per_m,
            c.spring_preload_n,
            c.stroke_m,
            c.friction_coefficient * c.friction_surfaces * c.mean_radius_m,
            c.torque_ratio_to_input,
            decay,
        )
    return GearboxParams(
        ratio=_a([g.ratio for g in gb.gears]),
        efficiency=_a([g.efficiency for g in gb.gears]),
        clutch_mask=mask,
        cl=_a(table),
        prof_time_s=_a(pt),
        prof_pressure_pa=_a(pp),
        prof_len=np.array([len(p.time_s) for p in profiles], dtype=np.int64),
        line_pressure_pa=float(gb.shift.line_pressure_bar * BAR),
        power_on_min_pedal=float(gb.shift.power_on_min_pedal_pct / 100.0),
        apply_delay_s=float(gb.shift.apply_delay_s),
        lock_slip_radps=float(gb.shift.lock_slip_rpm * RPM),
        cos_c3=float(gb.shift.cos_c3),
        cos_c4_per_radps=float(gb.shift.cos_c4_per_rpm / RPM),
    )


def vehicle_params(v: Vehicle) -> VehicleParams:
    b = v.body
    return VehicleParams(
        mass_kg=float(b.mass_kg),
        crr=float(b.rolling_resistance_coefficient),
        cda_m2=float(b.drag_area_m2),
        rho_air=float(b.air_density_kg_per_m3),
        wheel_radius_m=float(b.wheel_radius_m),
        wheel_inertia_kgm2=float(b.wheel_inertia_kgm2),
        brake_max_n=b.brake_force_n(),
        gravity_mps2=float(b.gravity_mps2),
        final_ratio=float(v.final_drive.planetary_ratio * v.final_drive.side_ratio),
        final_eff=float(v.final_drive.efficiency),
    )


def driver_params(v: Vehicle) -> DriverParams:
    d = v.driver
    return DriverParams(
        thr_kp=float(d.throttle.kp_per_mps),
        thr_ki=float(d.throttle.ki_per_m),
        brk_kp=float(d.brake.kp_per_mps),
        brk_ki=float(d.brake.ki_per_m),
        preview_s=float(d.preview_s),
        feedforward_s2pm=float(d.feedforward_per_mps2),
        standstill_brake=float(d.standstill_brake),
        standstill_spd_mps=float(d.standstill_speed_mps),
        thr_rate_per_s=float(d.throttle_rate_per_s),
        brk_rate_per_s=float(d.brake_rate_per_s),
        handover_band=float(d.handover_band),
        hill_hold=int(d.hill_hold),
    )


def schedule_params(sched: Schedule, v: Vehicle, file: str = "") -> ScheduleParams:
    ng = len(v.gearbox.gears)
    up = np.zeros(max(ng - 1, 1))
    down = np.zeros(max(ng - 1, 1))
    npts = 2
    lines: list = []
    kinds = {"fixed": KIND_FIXED, "engine_speed": KIND_ENGINE_SPEED, "speed_throttle": KIND_SPEED_THROTTLE, "gear_sequence": KIND_GEAR_SEQUENCE}
    kind = kinds[sched.kind]
    seq_t = np.zeros(1)
    seq_g = np.zeros(1, dtype=np.int64)
    fixed = 0
    signal_engine = 0
    if sched.kind == "fixed":
        assert sched.fixed is not None  # the schedule model requires the part its kind names
        if sched.fixed.gear > ng:
            raise ConfigError(file, [("fixed.gear", None, f"gear {sched.fixed.gear} does not exist; vehicle {v.name} has gears 1..{ng}")])
        fixed = sched.fixed.gear - 1
    elif sched.kind == "engine_speed":
        es = sched.engine_speed
        assert es is not None
        short: list[tuple[str, int | None, str]] = [
            (f"engine_speed.{key}", None, f"needs {ng - 1} values for the {ng} gears of vehicle {v.name}, got {len(vals)}")
            for key, vals in (("upshift_rpm", es.upshift_rpm), ("downshift_rpm", es.downshift_rpm))
            if len(vals) != ng - 1
        ]
        if short:
            raise ConfigError(file, short)
        up[:] = np.asarray(es.upshift_rpm) * RPM
        down[:] = np.asarray(es.downshift_rpm) * RPM
        signal_engine = 1 if es.signal == "engine" else 0
    elif sched.kind == "gear_sequence":
        gs = sched.gear_sequence
        assert gs is not None
        too_high = [k for k, g in enumerate(gs.gear) if g > ng]
        if too_high:  # every one, up to ten (a DP replay for another vehicle may have thousands)
            problems: list[tuple[str, int | None, str]] = [
                (f"gear_sequence.gear.{k}", None, f"gear {gs.gear[k]} does not exist; vehicle {v.name} has gears 1..{ng}") for k in too_high[:10]
            ]
            if len(too_high) > 10:
                problems.append(("gear_sequence.gear", None, f"and {len(too_high) - 10} more gears above {ng}"))
            raise ConfigError(file, problems)
        seq_t = np.asarray(gs.time_s, dtype=float)
        seq_g = np.asarray(gs.gear, dtype=np.int64) - 1
    else:
        st = sched.speed_throttle
        assert st is not None
        if len(st.lines) != ng - 1:
            raise ConfigError(file, [("speed_throttle.lines", None, f"needs {ng - 1} gear pairs for the {ng} gears of vehicle {v.name}, got {len(st.lines)}")])
        lines = st.lines
        npts = max(len(ln.pedal_pct) for ln in lines)
    lp = np.zeros((max(ng - 1, 1), npts))
    lu = np.zeros_like(lp)
    ld = np.zeros_like(lp)
    ll = np.full(max(ng - 1, 1), 2, dtype=np.int64)
    lp[:, 1] = 1.0
    for k, ln in enumerate(lines):
        n = len(ln.pedal_pct)
        lp[k, :n] = np.asarray(ln.pedal_pct) / 100.0
        lu[k, :n] = np.asarray(ln.upshift_speed_mph) * MPH
        hyst = sched.speed_throttle.hysteresis_mph if sched.speed_throttle is not None else 0.0
        dn = ln.downshift_speed_mph if ln.downshift_speed_mph is not None else [u - hyst for u in ln.upshift_speed_mph]
        ld[k, :n] = np.asarray(dn) * MPH
        ll[k] = n
    return ScheduleParams(
        kind=kind,
        fixed_gear=fixed,
        signal_engine=signal_engine,
        up_radps=_a(up),
        down_radps=_a(down),
        line_pedal=_a(lp),
        line_up_mps=_a(lu),
        line_down_mps=_a(ld),
        line_len=ll,
        seq_t_s=_a(seq_t),
        seq_gear=np.ascontiguousarray(seq_g),
        min_time_in_gear_s=float(sched.min_time_in_gear_s),
        min_upshift_mps=float(sched.min_upshift_speed_mph * MPH),
        allow_skips=int(sched.allow_skips),
        n_gears=ng,
        spd_idle_radps=float(v.engine.idle_speed_rpm * RPM),
        spd_max_radps=float(v.engine.full_load.speed_rpm[-1] * RPM),
        force_reserve=float(sched.upshift_force_reserve_pct / 100.0),
    )


def trace_envelope(t_s: np.ndarray, v_mps: np.ndarray):
    """Lower and upper speed bound of the dynamometer tolerance on a uniform grid."""
    grid = np.arange(t_s[0], t_s[-1] + ENV_DT_S / 2, ENV_DT_S)
    vg = np.interp(grid, t_s, v_mps)
    w = int(round(TRACE_TOL_S / ENV_DT_S))
    padded = np.pad(vg, w, mode="edge")  # a running min / max over ±w samples, the ends held
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * w + 1)
    lo = windows.min(axis=1) - TRACE_TOL_MPS
    hi = windows.max(axis=1) + TRACE_TOL_MPS
    if len(grid) < 2:
        grid, lo, hi = np.r_[grid, grid + ENV_DT_S], np.r_[lo, lo], np.r_[hi, hi]
    return float(grid[0]), _a(lo), _a(hi)


def check_brakes(vehicle: Vehicle, cycle: Cycle, vehicle_file: str = "") -> None:
    """The service brake must hold the vehicle at rest on the cycle's steepest grade (docs/model.md §6)."""
    gr = np.asarray(cycle.grade_si())
    if gr.size == 0:
        return
    steep = float(np.max(np.abs(gr)))
    b = vehicle.body
    need = b.mass_kg * b.gravity_mps2 * math.sin(math.atan(steep))
    have = b.brake_force_n()
    if have < need:
        key = "body.max_brake_force_n" if b.max_brake_force_n is not None else "body.max_brake_deceleration_mps2"
        raise ConfigError(
            vehicle_file,
            [
                (
                    key,
                    None,
                    f"the service brake ({have:.0f} N at full pedal) cannot hold {b.mass_kg:g} kg "
                    f"at rest on the {steep * 100:.1f} % grade of cycle {cycle.name}, "
                    f"which needs {need:.0f} N; give a larger brake capability "
                    f"(max_brake_deceleration_mps2 scales with the mass)",
                )
            ],
        )


def check_steps(cycle: Cycle, dt_s: float) -> None:
    """A run of ``cycle`` at ``dt_s`` must take at most MAX_STEPS steps (UsageError)."""
    steps = (cycle.time_s[-1] - cycle.time_s[0]) / dt_s
    if not steps <= MAX_STEPS:
        raise UsageError(
            f"{steps:.3g} steps ({cycle.time_s[-1] - cycle.time_s[0]:g} s of cycle {cycle.name} at "
            f"{dt_s * 1e3:g} ms) exceed the limit of {MAX_STEPS:.0e} steps per run; use a larger step "
            "or a shorter cycle"
        )


def compile_run(
    vehicle: Vehicle,
    cycle: Cycle,
    schedule: Schedule,
    *,
    dt_s: float = 1e-3,
    log_rate_hz: float = 50.0,
    alpha_deg: float | None = None,
    schedule_file: str = "",
    vehicle_file: str = "",
    strict: bool = False,
    adaptive: bool = False,
    dt_long_s: float = DT_LONG_S,
) -> Compiled:
    """Compile validated configuration into the kernel's parameters.

    ``adaptive`` turns on adaptive (multirate) stepping: ``dt_s`` while anything fast happens,
    ``dt_long_s`` (rounded to a multiple of ``dt_s``) otherwise.
    """
    if alpha_deg is not None:
        if not 0 < alpha_deg < 90:
            raise UsageError(f"α = {alpha_deg:g}° (given for this run, not the vehicle file's) is outside 0 < α < 90")
        ec = vehicle.engine_controller.model_copy(update={"alpha_deg": float(alpha_deg)})
        vehicle = vehicle.model_copy(update={"engine_controller": ec})
    check_brakes(vehicle, cycle, vehicle_file)
    check_steps(cycle, dt_s)
    t = _a(cycle.time_s)
    vv = _a(cycle.speed_si())
    gr = _a(cycle.grade_si())
    env_t0, env_lo, env_hi = trace_envelope(t, vv)
    log_every = max(1, int(round(1.0 / (log_rate_hz * dt_s)))) if log_rate_hz > 0 else 1 << 62
    try:
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):  # a non-finite result is refused below
            P = _params(vehicle, schedule, schedule_file, t, vv, gr, env_t0, env_lo, env_hi, dt_s, log_every, strict, adaptive, dt_long_s)
    except ArithmeticError as exc:  # values valid one by one whose arithmetic is not (a subnormal angle, a capacity of 1e-320)
        what = {ZeroDivisionError: "a division by zero", OverflowError: "a number beyond a float's range"}.get(type(exc), type(exc).__name__)
        raise ConfigError(vehicle_file or f"vehicle {vehicle.name}", [("", None, f"these values cannot be compiled into a model: {what} ({exc})")]) from None
    bad = non_finite(P)
    if bad:
        throttle = all(b.startswith("ctl.") for b in bad)  # only the throttle table: α is the cause
        if throttle and alpha_deg is not None:
            raise UsageError(f"α = {alpha_deg:g}° (given for this run) gives a throttle table that is not finite ({', '.join(bad)}): use a larger α")
        key = "engine_controller.alpha_deg" if throttle else ""
        raise ConfigError(vehicle_file or f"vehicle {vehicle.name}", [(key, None, f"compiling these values gives a non-finite {', '.join(bad)}")])
    n_steps = int(math.floor((t[-1] - t[0]) / dt_s + 1e-9))
    return Compiled(P, n_steps, tuple(vehicle.gearbox.clutches), len(vehicle.gearbox.gears))


def non_finite(P: tuple, prefix: str = "") -> list[str]:
    """The parameters (dotted names) of ``SimParams`` that are NaN or infinite somewhere."""
    out = []
    for name, v in zip(P._fields, P):  # type: ignore[attr-defined]
        if isinstance(v, tuple) and hasattr(v, "_fields"):
            out += non_finite(v, f"{prefix}{name}.")
        elif isinstance(v, (float, np.ndarray)) and not np.isfinite(v).all():
            out.append(prefix + name)
    return out


def _params(vehicle, schedule, schedule_file, t, vv, gr, env_t0, env_lo, env_hi, dt_s, log_every, strict, adaptive, dt_long_s) -> SimParams:
    P = SimParams(
        eng=engine_params(vehicle),
        ctl=controller_params(vehicle),
        tc=converter_params(vehicle),
        gb=gearbox_params(vehicle, dt_s),
        veh=vehicle_params(vehicle),
        drv=driver_params(vehicle),
        sch=schedule_params(schedule, vehicle, schedule_file),
        cyc_t_s=t,
        cyc_v_mps=vv,
        cyc_grade=gr,
        cyc_sin=_a(np.sin(np.arctan(gr))),
        cyc_cos=_a(np.cos(np.arctan(gr))),
        env_t0_s=env_t0,
        env_dt_s=ENV_DT_S,
        env_lo_mps=env_lo,
        env_hi_mps=env_hi,
        dt_s=float(dt_s),
        t0_s=float(t[0]),
        log_every=int(log_every),
        lockup_enabled=int(vehicle.torque_converter.lockup is not None),
        strict_map=int(strict),
        adaptive=int(adaptive),
        coarse_steps=max(1, int(round(dt_long_s / dt_s))),
        busy_steps=1,
        external=0,
    )
    if adaptive:
        P = P._replace(busy_steps=busy_steps(P))
    return P


def busy_steps(P: SimParams) -> int:
    """Fine steps per step of adaptive stepping while anything fast happens: ``DT_BUSY_S``, or less
    if a fast mode's explicit stability limit (``step_limits``) is shorter; at least one fine step."""
    dt_busy = min(DT_BUSY_S, *(lim.max_dt_s for lim in step_limits(P)))
    return max(1, int(dt_busy / P.dt_s + 1e-9))
