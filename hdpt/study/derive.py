"""Derive the fuel-optimal speed–throttle schedule for one α (docs/model.md §9, the paper's §4).

1. For each acceleration a and each gear, drive a ramp v(t) = a·t in that gear alone
   (``dynamic``: the full simulation; ``quasi_static``: steady operating points) and record the
   fuel rate and the pedal position against vehicle speed.
2. For each a and gear pair, the speed where gear g+1 starts to burn less fuel than gear g is a
   fuel-optimal shift point; the pedal of gear g there makes it a point in the (speed, pedal) plane.
3. A least-squares line per gear pair through those points, clamped to the minimum upshift speed
   (and to the speed where the lower gear reaches rated engine speed), and a downshift line below
   it by the hysteresis, make the schedule.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import numpy as np

from hdpt import __version__
from hdpt.compile import compile_run
from hdpt.config import Cycle, Schedule, Vehicle
from hdpt.errors import SimulationFault, UsageError
from hdpt.sim.layout import LOG
from hdpt.sim.run import simulate
from hdpt.study.fit import bin_by_speed, first_crossing, fit_line
from hdpt.units import MPH, RPM, frac_to_pct, per_s_to_per_h

ACCELERATIONS_MPH_PER_S = (0.2, 0.4, 0.6, 0.8, 1.0, 2.0, 3.0)
PEDAL_GRID_PCT = tuple(float(p) for p in range(0, 101, 10))
LAUNCH_MPH = 2.0  # below this the converter launch transient dominates the fuel rate
END_TRIM_MPH = 1.5  # dynamic ramps: speed range dropped where a gear starts to fall behind


@dataclass(frozen=True)
class DeriveSettings:
    method: str = "dynamic"  # or "quasi_static"
    accelerations_mph_per_s: tuple[float, ...] = ACCELERATIONS_MPH_PER_S
    top_speed_mph: float = 60.0
    speed_step_mph: float = 0.5
    tracking_tol_mph: float = 1.0  # dynamic: compare gears only where the ramp is followed this well
    hysteresis_mph: float = 3.0
    min_upshift_speed_mph: float = 5.0
    idle_margin: float = 1.1  # an upshift must leave the gearbox input at ≥ this × idle speed
    min_time_in_gear_s: float = 2.0
    dt_s: float = 1e-3

    def __post_init__(self):
        if self.method not in ("dynamic", "quasi_static"):
            raise UsageError(f"unknown method {self.method!r}: use dynamic or quasi-static")
        acc = self.accelerations_mph_per_s
        if not acc or not all(math.isfinite(a) and 0.05 <= a <= 10.0 for a in acc):
            raise UsageError("accelerations must be finite, between 0.05 and 10 mph/s")
        if len(acc) > 20:
            raise UsageError(f"{len(acc)} accelerations, over the limit of 20")
        if not (math.isfinite(self.hysteresis_mph) and 0.0 <= self.hysteresis_mph <= 30.0):
            raise UsageError(f"hysteresis {self.hysteresis_mph:g} mph must lie within 0–30 mph")
        if not (math.isfinite(self.min_upshift_speed_mph) and 0.0 <= self.min_upshift_speed_mph <= 100.0):
            raise UsageError(f"minimum upshift speed {self.min_upshift_speed_mph:g} mph must lie within 0–100 mph")


@dataclass
class RampCurves:
    """Fuel rate (kg/h) and pedal (0–1) per acceleration and gear on a common speed grid (mph)."""

    speed_mph: np.ndarray
    fuel_kgph: np.ndarray  # [accel, gear, speed]
    pedal: np.ndarray  # [accel, gear, speed]
    notes: list[str] = field(default_factory=list)


def _grid(s: DeriveSettings) -> np.ndarray:
    return np.arange(s.speed_step_mph, s.top_speed_mph + 1e-9, s.speed_step_mph)


def fixed_schedule(gear: int) -> Schedule:
    """A schedule that holds ``gear`` (the ramps' manual gear; a stand-in where only the vehicle's gears matter)."""
    return Schedule(schema_version=1, name=f"fixed{gear}", kind="fixed", fixed={"gear": gear}, min_time_in_gear_s=0.0)


def ramp_run(vehicle: Vehicle, alpha_deg: float, accel_mph_per_s: float, gear: int, s: DeriveSettings):
    """One manual-gear ramp; returns (speed mph, fuel kg/h, pedal) binned on the grid, or a note."""
    t_end = s.top_speed_mph / accel_mph_per_s
    cyc = Cycle(schema_version=1, name="ramp", time_s=[0.0, t_end], speed_mps=[0.0, s.top_speed_mph * MPH])
    c = compile_run(vehicle, cyc, fixed_schedule(gear), dt_s=s.dt_s, log_rate_hz=20.0, alpha_deg=alpha_deg)
    grid = _grid(s)
    try:
        log = simulate(c).log
        assert log is not None  # without a sink, simulate keeps the rows in memory
    except SimulationFault as exc:
        nan = np.full(len(grid), np.nan)
        return nan, nan, f"gear {gear}, {accel_mph_per_s:g} mph/s: {exc}"
    v = log[:, LOG.spd_vehicle_mps] / MPH
    # compare gears only where this gear follows the ramp with pedal to spare, past the launch
    follows = (np.abs(log[:, LOG.spd_target_mps] - log[:, LOG.spd_vehicle_mps]) / MPH <= s.tracking_tol_mph) & (log[:, LOG.pedal_throttle_frac] < 0.995)
    follows &= v >= LAUNCH_MPH
    fuel_b = bin_by_speed(v[follows], per_s_to_per_h(log[follows, LOG.fuel_rate_kgps]), grid)
    pedal_b = bin_by_speed(v[follows], log[follows, LOG.pedal_throttle_frac], grid)
    # the last bins before the gear runs out of pedal mix in the fall-off: drop them
    ok = np.flatnonzero(np.isfinite(fuel_b))
    if len(ok):
        tail = ok[ok > ok[-1] - END_TRIM_MPH / s.speed_step_mph]
        fuel_b[tail] = pedal_b[tail] = np.nan
    return fuel_b, pedal_b, None


def quasi_static_curves(vehicle: Vehicle, alpha_deg: float, s: DeriveSettings) -> RampCurves:
    """Steady operating points: the torque converter in equilibrium, no time simulation."""
    dummy = Cycle(schema_version=1, name="qs", time_s=[0.0, 1.0], speed_mps=[0.0, 0.0])
    P = compile_run(vehicle, dummy, fixed_schedule(1), alpha_deg=alpha_deg).params
    grid = _grid(s)
    v = grid * MPH
    ng = P.gb.ratio.shape[0]
    r, i_f = P.veh.wheel_radius_m, P.veh.final_ratio
    m_v = P.veh.mass_kg + P.veh.wheel_inertia_kgm2 / r**2
    f_road = P.veh.mass_kg * P.veh.gravity_mps2 * P.veh.crr + 0.5 * P.veh.rho_air * P.veh.cda_m2 * v**2
    tc = P.tc
    n_idle = P.eng.spd_idle_radps
    n_max_tab = P.ctl.spd_max_radps
    fuel = np.full((len(s.accelerations_mph_per_s), ng, len(grid)), np.nan)
    pedal = np.full_like(fuel, np.nan)
    for ai, a_mph in enumerate(s.accelerations_mph_per_s):
        a = a_mph * MPH
        for g in range(ng):
            gsp = P.gb.ratio[g] * i_f / r
            w_t = gsp * v
            f_w = (m_v + tc.turbine_inertia_kgm2 * gsp**2) * a + f_road
            t_t = f_w * r / (P.gb.ratio[g] * P.gb.efficiency[g] * i_f * P.veh.final_eff)
            # converter equilibrium: K(i)·C(i)·ω_p² = T_t with i = ω_t/ω_p, bisection on ω_p
            lo = np.maximum(w_t / 0.999, 0.5 * n_idle)
            hi = np.full_like(v, P.eng.spd_max_radps)
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                i = np.clip(w_t / mid, 0.0, 1.0)
                t_turb = np.interp(i, tc.ratio_axis, tc.torque_ratio) * np.interp(i, tc.ratio_axis, tc.capacity_nms2) * mid**2
                low = t_turb < t_t
                lo = np.where(low, mid, lo)
                hi = np.where(low, hi, mid)
            w_p = 0.5 * (lo + hi)
            i = np.clip(w_t / w_p, 0.0, 1.0)
            # brake torque: the pump's load plus the accessories (T_aux of eq 1)
            t_e = np.interp(i, tc.ratio_axis, tc.capacity_nms2) * w_p**2 + np.interp(w_p, P.eng.spd_axis_radps, P.eng.aux_pwr_w) / w_p
            t_full = np.interp(w_p, P.eng.spd_axis_radps, P.eng.trq_full_nm)
            # the idle governor keeps the engine at idle when little torque is needed
            w_p = np.maximum(w_p, n_idle)
            ped = (w_p + t_e / P.ctl.tan_alpha_nms - n_idle) / (n_max_tab - n_idle)
            ok = (t_e <= t_full) & (ped <= 1.0) & (w_p < P.eng.spd_max_radps * 0.999)
            q = np.array([_map_fuel(P.eng, wp, te) for wp, te in zip(w_p, t_e)])
            fuel[ai, g] = np.where(ok, per_s_to_per_h(q), np.nan)
            pedal[ai, g] = np.where(ok, np.clip(ped, 0.0, 1.0), np.nan)
    return RampCurves(grid, fuel, pedal)


def _map_fuel(eng, w, t) -> float:
    n = eng.fm_spd_radps
    tq = eng.fm_trq_nm
    g = eng.fm_fuel_kgps
    w = min(max(w, n[0]), n[-1])
    t = min(max(t, 0.0), tq[-1])
    row = np.array([np.interp(t, tq, g[k]) for k in range(len(n))])
    return float(np.interp(w, n, row))


def dynamic_curves(vehicle: Vehicle, alpha_deg: float, s: DeriveSettings, map_fn: Callable = map) -> RampCurves:
    ng = len(vehicle.gearbox.gears)
    jobs = [(vehicle, alpha_deg, a, g + 1, s) for a in s.accelerations_mph_per_s for g in range(ng)]
    out = list(map_fn(_ramp_job, jobs))
    grid = _grid(s)
    fuel = np.full((len(s.accelerations_mph_per_s), ng, len(grid)), np.nan)
    pedal = np.full_like(fuel, np.nan)
    notes = []
    for k, (f, p, note) in enumerate(out):
        ai, g = divmod(k, ng)
        fuel[ai, g], pedal[ai, g] = f, p
        if note:
            notes.append(note)
    return RampCurves(grid, fuel, pedal, notes)


def _ramp_job(args):
    return ramp_run(*args)


@dataclass
class Derivation:
    schedule: Schedule
    curves: RampCurves
    points: list[dict]
    fits: list[dict]


def min_upshift_mph(vehicle: Vehicle, to_gear: int, s: DeriveSettings) -> float:
    """Lowest speed at which an upshift into ``to_gear`` leaves the gearbox input above idle × margin."""
    ratio = vehicle.gearbox.gears[to_gear - 1].ratio * vehicle.final_drive.planetary_ratio * vehicle.final_drive.side_ratio
    v_idle = s.idle_margin * vehicle.engine.idle_speed_rpm * RPM * vehicle.body.wheel_radius_m / ratio / MPH
    return max(s.min_upshift_speed_mph, v_idle)


def max_upshift_mph(vehicle: Vehicle, from_gear: int) -> float:
    """Highest useful upshift speed: where gear ``from_gear``'s input reaches the engine's rated speed.

    Beyond it the gear runs out of power, so a line fitted to points at lower speeds must not be
    extrapolated past it (at small α the fit otherwise keeps a heavy vehicle in a low gear).
    """
    ratio = vehicle.gearbox.gears[from_gear - 1].ratio * vehicle.final_drive.planetary_ratio * vehicle.final_drive.side_ratio
    return vehicle.engine.rated_speed_rpm * RPM * vehicle.body.wheel_radius_m / ratio / MPH


def build_schedule(vehicle: Vehicle, alpha_deg: float, curves: RampCurves, s: DeriveSettings, vehicle_sha256: str = "", vehicle_file: str = "") -> Derivation:
    ng = len(vehicle.gearbox.gears)
    points: list[dict[str, Any]] = []
    fits: list[dict[str, Any]] = []
    lines: list[dict[str, Any]] = []
    for g in range(1, ng):
        pts = []
        for ai, a in enumerate(s.accelerations_mph_per_s):
            v_x = first_crossing(curves.speed_mph, curves.fuel_kgph[ai, g - 1], curves.fuel_kgph[ai, g])
            if v_x is None:
                continue
            ped_curve = curves.pedal[ai, g - 1]
            ok = np.isfinite(ped_curve)
            ped = float(np.interp(v_x, curves.speed_mph[ok], ped_curve[ok])) if ok.any() else float("nan")
            if not math.isfinite(ped):
                continue
            pts.append({"from_gear": g, "accel_mph_per_s": a, "speed_mph": round(v_x, 4), "pedal_pct": round(frac_to_pct(ped), 4)})
        v_min = min_upshift_mph(vehicle, g + 1, s)
        if pts:
            intercept, slope = fit_line([p["pedal_pct"] for p in pts], [p["speed_mph"] for p in pts])
        else:
            intercept, slope = v_min, 0.0  # no crossing found: shift as early as allowed
        v_max = max(max_upshift_mph(vehicle, g), v_min + 1.0)
        up = [min(v_max, max(v_min, intercept + slope * p)) for p in PEDAL_GRID_PCT]
        # keep the lines ordered by gear: an upshift line never lies below the previous pair's
        if lines:
            up = [max(u, prev + 0.5) for u, prev in zip(up, lines[-1]["upshift_speed_mph"])]
        down = [max(u - s.hysteresis_mph, 0.5 * u) for u in up]
        lines.append(
            {
                "from_gear": g,
                "pedal_pct": list(PEDAL_GRID_PCT),
                "upshift_speed_mph": [round(u, 4) for u in up],
                "downshift_speed_mph": [round(d, 4) for d in down],
            }
        )
        fits.append(
            {
                "from_gear": g,
                "n_points": len(pts),
                "intercept_mph": round(intercept, 6),
                "slope_mph_per_pedal_pct": round(slope, 8),
                "min_upshift_speed_mph": round(v_min, 4),
                "max_upshift_speed_mph": round(v_max, 4),
            }
        )
        points.extend(pts)
    sched = Schedule(
        schema_version=1,
        name=f"{vehicle.name}_derived_a{alpha_deg:g}",
        description=f"Fuel-optimal speed–throttle schedule for {vehicle.name} at α = {alpha_deg:g}°, derived by hdpt ({s.method}).",
        source=f"hdpt {__version__} derive-schedule ({s.method}), docs/model.md §9",
        kind="speed_throttle",
        min_time_in_gear_s=s.min_time_in_gear_s,
        min_upshift_speed_mph=s.min_upshift_speed_mph,
        speed_throttle={"hysteresis_mph": s.hysteresis_mph, "lines": lines},
        derivation={
            "alpha_deg": alpha_deg,
            "vehicle": vehicle.name,
            "vehicle_file": vehicle_file,
            "vehicle_sha256": vehicle_sha256,
            "method": s.method,
            "hdpt_version": __version__,
            "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(s).items()},
            "points": points,
            "fit": fits,
            "notes": curves.notes,
        },
    )
    return Derivation(sched, curves, points, fits)


def derive(
    vehicle: Vehicle, alpha_deg: float, s: DeriveSettings = DeriveSettings(), *, vehicle_sha256: str = "", vehicle_file: str = "", map_fn: Callable = map
) -> Derivation:
    if not 0 < alpha_deg < 90:
        raise UsageError(f"α = {alpha_deg:g}° is outside 0 < α < 90")
    if len(vehicle.gearbox.gears) < 2:
        raise UsageError(f"vehicle {vehicle.name} has one gear: a shift schedule needs at least two")
    curves = quasi_static_curves(vehicle, alpha_deg, s) if s.method == "quasi_static" else dynamic_curves(vehicle, alpha_deg, s, map_fn)
    return build_schedule(vehicle, alpha_deg, curves, s, vehicle_sha256, vehicle_file)
