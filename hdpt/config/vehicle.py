"""The vehicle file: engine, engine controller, converter, gearbox, final drive, body, driver."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import ConfigDict, Field, ValidationInfo, model_validator

from hdpt.config.base import (
    SCHEMA_VERSION,
    CsvBacked,
    Spec,
    _columns_optional_in_schema,
    at_key,
    read_csv_columns,
    same_length,
    strictly_increasing,
    table_path,
)
from hdpt.units import bar_to_pa, kw_to_w, pa_to_bar, rpm_to_radps, w_to_kw

# ----------------------------------------------------------------------------- engine


class SpeedTorqueCurve(CsvBacked):
    """A torque curve over engine speed (full load or motoring)."""

    csv: str | None = Field(None, description="CSV file next to the YAML with columns speed_rpm, torque_nm")
    source: str = Field("", description="Where the numbers come from")
    speed_rpm: list[float] = Field(..., min_length=2, description="Engine speed axis, strictly increasing, rpm")
    torque_nm: list[float] = Field(..., min_length=2, description="Torque at each speed, N·m")

    @model_validator(mode="after")
    def _check(self):
        same_length({"speed_rpm": self.speed_rpm, "torque_nm": self.torque_nm})
        strictly_increasing(self.speed_rpm, "speed_rpm")
        if self.speed_rpm[0] < 0:
            raise ValueError("speed_rpm must be >= 0")
        return self


class TimeConstantCurve(CsvBacked):
    """First-order torque lag time constant over engine speed (docs/model.md, eq 29)."""

    csv: str | None = Field(None, description="CSV file with columns speed_rpm, time_constant_s")
    source: str = Field("", description="Where the numbers come from")
    speed_rpm: list[float] = Field(..., min_length=1, description="Engine speed axis, strictly increasing, rpm")
    time_constant_s: list[float] = Field(..., min_length=1, description="Torque build-up time constant, s (> 0)")

    @model_validator(mode="after")
    def _check(self):
        same_length({"speed_rpm": self.speed_rpm, "time_constant_s": self.time_constant_s})
        strictly_increasing(self.speed_rpm, "speed_rpm")
        if min(self.time_constant_s) <= 0:
            raise ValueError("time_constant_s must be > 0")
        return self


class FuelMap(Spec):
    """Steady-state fuel map on a speed × torque grid; rows are speeds, columns torques.

    Give either ``fuel_g_per_s`` (full grid, torque axis starting at 0 N·m) or
    ``bsfc_g_per_kwh`` for torque > 0 plus ``zero_torque_fuel_g_per_s`` per speed. With ``csv:``
    the grid is read from a long-format CSV next to the YAML (columns speed_rpm, torque_nm and
    fuel_g_per_s, one row per grid point, every speed × torque combination present).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False, json_schema_extra=_columns_optional_in_schema)

    csv: str | None = Field(None, description="Long-format CSV (speed_rpm, torque_nm, fuel_g_per_s) holding the grid")
    source: str = Field("", description="Where the numbers come from and how they were scaled")
    speed_rpm: list[float] = Field(..., min_length=2, description="Speed axis, strictly increasing, rpm")
    torque_nm: list[float] = Field(..., min_length=2, description="Torque axis, strictly increasing, starting at 0 N·m")
    fuel_g_per_s: list[list[float]] | None = Field(None, description="Fuel mass flow, g/s, one row per speed")
    bsfc_g_per_kwh: list[list[float]] | None = Field(
        None, description="Brake-specific fuel consumption, g/kWh, one row per speed, for torque > 0 (the first column, at 0 N·m, is ignored)"
    )
    zero_torque_fuel_g_per_s: list[float] | None = Field(None, description="Fuel flow at 0 N·m per speed, g/s; required with bsfc_g_per_kwh")

    @model_validator(mode="before")
    @classmethod
    def _load_csv(cls, data, info: ValidationInfo):
        if not isinstance(data, dict) or "csv" not in data:
            return data
        rel = data["csv"]
        cols = read_csv_columns(table_path(Path((info.context or {}).get("base_dir", ".")), str(rel)))
        need = ("speed_rpm", "torque_nm", "fuel_g_per_s")
        if any(c not in cols for c in need):
            raise ValueError(f"{rel}: needs the columns {', '.join(need)}")
        speeds = sorted(set(cols["speed_rpm"]))
        torques = sorted(set(cols["torque_nm"]))
        grid = {(n, t): q for n, t, q in zip(cols["speed_rpm"], cols["torque_nm"], cols["fuel_g_per_s"])}
        if len(speeds) * len(torques) != len(grid) or len(grid) != len(cols["speed_rpm"]):
            # a full grid has one row per speed × torque, each once; name one hole without listing them all
            hole = next(((n, t) for n in speeds for t in torques if (n, t) not in grid), None)
            what = f"no row for {hole[0]:g} rpm, {hole[1]:g} N·m" if hole else "some speed × torque rows repeat"
            raise ValueError(f"{rel}: not a full grid of {len(speeds)} speeds × {len(torques)} torques ({what})")
        return {**data, "speed_rpm": speeds, "torque_nm": torques, "fuel_g_per_s": [[grid[(n, t)] for t in torques] for n in speeds]}

    @model_validator(mode="after")
    def _check(self):
        strictly_increasing(self.speed_rpm, "speed_rpm")
        strictly_increasing(self.torque_nm, "torque_nm")
        if self.torque_nm[0] != 0.0:
            raise at_key("torque_nm.0", "torque_nm must start at 0 (the map must cover zero torque: idle and friction fuel)")
        if (self.fuel_g_per_s is None) == (self.bsfc_g_per_kwh is None):
            raise ValueError("give exactly one of fuel_g_per_s or bsfc_g_per_kwh")
        grid = self.fuel_g_per_s if self.fuel_g_per_s is not None else self.bsfc_g_per_kwh
        assert grid is not None  # exactly one of the two was given (checked just above)
        name = "fuel_g_per_s" if self.fuel_g_per_s is not None else "bsfc_g_per_kwh"
        if len(grid) != len(self.speed_rpm):
            raise ValueError(f"{name} has {len(grid)} rows, expected one per speed ({len(self.speed_rpm)})")
        for i, row in enumerate(grid):
            if len(row) != len(self.torque_nm):
                raise at_key(f"{name}.{i}", f"{name} row {i} has {len(row)} values, expected one per torque ({len(self.torque_nm)})")
            vals = row if name == "fuel_g_per_s" else row[1:]
            if any((not math.isfinite(v)) or v < 0 for v in vals):
                raise at_key(f"{name}.{i}", f"{name} row {i} has a negative or non-finite value")
            limit = 1000.0 if name == "fuel_g_per_s" else 5000.0
            if any(v > limit for v in vals):
                raise at_key(f"{name}.{i}", f"{name} row {i} has a value above {limit:g} (no engine burns that much: check the unit)")
        if self.bsfc_g_per_kwh is not None:
            z = self.zero_torque_fuel_g_per_s
            if z is None or len(z) != len(self.speed_rpm):
                raise ValueError("zero_torque_fuel_g_per_s (one value per speed) is required with bsfc_g_per_kwh")
            if min(z) < 0 or max(z) > 1000.0:
                raise ValueError("zero_torque_fuel_g_per_s must lie within 0–1000 g/s")
        return self


class AccessoryLoad(Spec):
    """Accessory load on the crankshaft (fan, air compressor, steering pump, alternator): T_aux of eq 1.

    Either a constant (``power_kw`` with one value and no ``speed_rpm``) or a table over engine speed.
    """

    source: str = Field("", description="Where the estimate comes from")
    speed_rpm: list[float] | None = Field(None, min_length=2, description="Engine speed axis, strictly increasing, rpm; absent = constant power")
    power_kw: list[float] = Field(..., min_length=1, description="Mechanical power the accessories take from the crankshaft, kW (>= 0)")

    @model_validator(mode="after")
    def _check(self):
        if self.speed_rpm is None:
            if len(self.power_kw) != 1:
                raise at_key("power_kw", "without speed_rpm, power_kw is one constant value")
        else:
            same_length({"speed_rpm": self.speed_rpm, "power_kw": self.power_kw})
            strictly_increasing(self.speed_rpm, "speed_rpm")
        for i, p in enumerate(self.power_kw):
            if not 0.0 <= p <= 200.0:
                raise at_key(f"power_kw.{i}", f"accessory power {p:g} kW is outside 0–200 kW")
        return self


class Engine(Spec):
    """Diesel engine: torque curves, fuel map, inertia, torque lag (docs/model.md §2)."""

    source: str = Field("", description="Provenance of the engine data")
    idle_speed_rpm: float = Field(..., gt=200, lt=1500, description="Idle speed, rpm")
    rated_speed_rpm: float = Field(..., gt=500, lt=6000, description="Rated-power speed, rpm (checked against full_load)")
    rated_power_kw: float = Field(..., gt=1, lt=5000, description="Rated power, kW (checked against full_load within 3 %)")
    inertia_kgm2: float = Field(..., gt=0, lt=100, description="Crankshaft + flywheel + converter pump inertia, kg·m²")
    stall_speed_rpm: float = Field(300.0, gt=0, description="Below this engine speed the run stops with a stall fault, rpm")
    full_load: SpeedTorqueCurve = Field(..., description="Full-load (peak) torque curve; must fall to 0 N·m at high idle")
    motoring: SpeedTorqueCurve | None = Field(None, description="Motoring (zero-fuel) torque curve, <= 0 N·m; absent = 0 (paper eq 28)")
    torque_time_constant: TimeConstantCurve = Field(..., description="Torque lag time constant over speed (eq 29)")
    torque_lag_on_decrease: bool = Field(
        False,
        description="[extension] Apply eq 29's lag also when the torque falls (the paper's literal model). Default: the "
        "lag limits torque rises (boost build-up) and a lower command acts at once (injection cut)",
    )
    fuel_map: FuelMap = Field(..., description="Steady-state fuel map")
    accessory_load: AccessoryLoad | None = Field(None, description="Accessory load T_aux of eq 1 (burns fuel at idle and on the road); absent = none")
    fuel_density_kg_per_l: float = Field(0.832, gt=0.5, lt=1.2, description="Fuel density, kg/L (diesel 0.832)")
    fuel_lhv_mj_per_kg: float = Field(42.7, gt=10, lt=130, description="Fuel lower heating value, MJ/kg")

    @model_validator(mode="after")
    def _check(self):
        fl = self.full_load
        if fl.torque_nm[-1] != 0.0:
            raise at_key(
                f"full_load.torque_nm.{len(fl.torque_nm) - 1}",
                "full_load.torque_nm must end at 0 N·m (high idle), so full throttle cannot over-speed the engine",
            )
        if min(fl.torque_nm[:-1]) <= 0:
            raise ValueError("full_load.torque_nm must be > 0 below high idle")
        if self.motoring is not None and max(self.motoring.torque_nm) > 0:
            raise ValueError("motoring.torque_nm must be <= 0 N·m")
        if self.stall_speed_rpm >= self.idle_speed_rpm:
            raise at_key(
                "stall_speed_rpm",
                f"stall_speed_rpm = {self.stall_speed_rpm:g} must be below idle_speed_rpm = {self.idle_speed_rpm:g}: the engine would count as stalled at idle",
            )
        if not fl.speed_rpm[0] <= self.idle_speed_rpm < fl.speed_rpm[-1]:
            raise ValueError("idle_speed_rpm must lie inside the full_load speed range")
        pmax = w_to_kw(max(rpm_to_radps(n) * t for n, t in zip(fl.speed_rpm, fl.torque_nm)))
        if abs(pmax - self.rated_power_kw) > 0.03 * self.rated_power_kw:
            raise at_key("rated_power_kw", f"rated_power_kw = {self.rated_power_kw:g} but the full_load curve peaks at {pmax:.1f} kW")
        if not self.idle_speed_rpm < self.rated_speed_rpm < fl.speed_rpm[-1]:
            raise ValueError("rated_speed_rpm must lie between idle and high idle")
        return self


class IdleGovernor(Spec):
    """PI on (idle − speed) that adds torque so small α cannot stall the engine (docs/model.md §2)."""

    kp_nm_per_rpm: float = Field(10.0, ge=0, description="Proportional gain, N·m per rpm below idle")
    ki_nm_per_rpm_s: float = Field(30.0, ge=0, description="Integral gain, N·m per (rpm·s)")
    max_torque_nm: float = Field(400.0, gt=0, description="Largest torque the governor may add, N·m")


class EngineController(Spec):
    """Throttle table with slope angle α (docs/model.md §3, eq 25–28) and idle governor."""

    alpha_deg: float = Field(..., gt=0, lt=90, description="Throttle slope angle α, degrees (0 < α < 90)")
    alpha_scale_nm_per_rpm: float = Field(1.0, gt=0, description="tan α is read in N·m per rpm times this scale (fixes the plot axes' aspect)")
    idle_governor: IdleGovernor = Field(default_factory=IdleGovernor, description="Idle speed governor")


# ----------------------------------------------------------------------------- torque converter


def converter_curve_creates_energy(ratio, k_ratio, cap, samples: int = 64):
    """First point where linear interpolation of K(i) makes the converter create energy, or None.

    The loss is T_p·ω_p·(1 − K·i): it is >= 0 only if K·i <= 1 where the pump is driven (i < 1) and
    K·i >= 1 in over-run (i > 1, T_p < 0). K·i is quadratic on each segment, so the rows alone do
    not tell; each segment is sampled. Returns (upper row index, speed ratio, efficiency).
    """
    for row in range(1, len(ratio)):
        i0, i1 = ratio[row - 1], ratio[row]
        for j in range(1, samples):
            f = j / samples
            i = i0 + f * (i1 - i0)
            k = k_ratio[row - 1] + f * (k_ratio[row] - k_ratio[row - 1])
            c = cap[row - 1] + f * (cap[row] - cap[row - 1])
            if c == 0.0:
                continue
            if (i < 1.0 and k * i > 1.0 + 1e-9) or (i > 1.0 and k * i < 1.0 - 1e-9):
                return row, i, k * i
    return None


class Lockup(Spec):
    """Optional lock-up clutch coupling pump and turbine in chosen gears [extension]."""

    gears: list[int] = Field(..., min_length=1, description="Gears in which the lock-up clutch may engage")
    min_speed_ratio: float = Field(0.85, gt=0, lt=1, description="Engage when the speed ratio is above this")
    min_engine_speed_rpm: float = Field(1000.0, gt=0, description="Disengage below this engine speed, rpm")


class TorqueConverter(CsvBacked):
    """Torque converter curve over speed ratio i = ω_t/ω_p (docs/model.md §4, eq 2–6).

    Capacity in one of three forms, chosen by ``capacity_form``:
    ``reference_torque`` (pump torque at ``reference_speed_rpm``, VECTO style, negative for i > 1),
    ``performance_factor`` (λ with ``oil_density_kg_per_m3`` and ``diameter_m``, T_p = λ ρ g n² D⁵, n in rpm),
    ``k_factor`` (n_p = K √T_p, rpm/√(N·m), traction rows only).
    """

    csv: str | None = Field(None, description="CSV file with the table columns")
    source: str = Field("", description="Where the curve comes from and how it was scaled")
    capacity_form: Literal["reference_torque", "performance_factor", "k_factor"] = Field(..., description="Which capacity column the table uses")
    speed_ratio: list[float] = Field(..., min_length=3, description="Speed ratio axis, strictly increasing from 0")
    torque_ratio: list[float] = Field(..., min_length=3, description="Torque ratio K(i) = T_t/T_p")
    input_torque_at_reference_nm: list[float] | None = Field(None, description="Pump torque at reference speed, N·m")
    reference_speed_rpm: float = Field(1000.0, gt=0, description="Reference pump speed of input_torque_at_reference_nm, rpm")
    performance_factor: list[float] | None = Field(None, description="λ(i), the paper's performance factor (n in rpm)")
    oil_density_kg_per_m3: float = Field(860.0, gt=500, lt=1200, description="Oil density ρ, kg/m³ (performance_factor form)")
    diameter_m: float | None = Field(None, gt=0.1, lt=1.0, description="Circuit diameter D, m (performance_factor form)")
    k_factor_rpm_per_sqrt_nm: list[float] | None = Field(None, description="Capacity factor K = n_p/√T_p (k_factor form)")
    turbine_inertia_kgm2: float = Field(0.5, gt=0, lt=10, description="Turbine + gearbox input axis inertia J_1, kg·m²")
    lockup: Lockup | None = Field(None, description="Lock-up clutch; absent = none (the paper)")

    @model_validator(mode="after")
    def _check(self):
        cols = {"speed_ratio": self.speed_ratio, "torque_ratio": self.torque_ratio}
        form_col = {
            "reference_torque": "input_torque_at_reference_nm",
            "performance_factor": "performance_factor",
            "k_factor": "k_factor_rpm_per_sqrt_nm",
        }[self.capacity_form]
        for col in form_col, *(c for c in ("input_torque_at_reference_nm", "performance_factor", "k_factor_rpm_per_sqrt_nm") if c != form_col):
            val = getattr(self, col)
            if col == form_col and val is None:
                raise ValueError(f"capacity_form {self.capacity_form} needs the column {col}")
            if col != form_col and val is not None:
                raise ValueError(f"{col} does not belong to capacity_form {self.capacity_form}")
        cap = getattr(self, form_col)
        cols[form_col] = cap
        same_length(cols)
        strictly_increasing(self.speed_ratio, "speed_ratio")
        if self.speed_ratio[0] != 0.0:
            raise ValueError("speed_ratio must start at 0 (stall)")
        if self.capacity_form == "performance_factor" and self.diameter_m is None:
            raise ValueError("capacity_form performance_factor needs diameter_m")
        if min(self.torque_ratio) <= 0:
            raise ValueError("torque_ratio must be > 0")
        for row, (i, k, c) in enumerate(zip(self.speed_ratio, self.torque_ratio, cap)):
            if i < 1.0:
                if c <= 0:
                    raise at_key(f"{form_col}.{row}", f"capacity must be > 0 for speed ratio < 1 (at {i:g})")
                if k * i > 1.0 + 1e-9:
                    raise at_key(f"torque_ratio.{row}", f"efficiency K·i = {k * i:.4f} exceeds 1 at speed ratio {i:g}")
            elif i > 1.0:
                if self.capacity_form == "k_factor":
                    raise at_key(f"speed_ratio.{row}", "k_factor tables cannot describe over-run (speed ratio > 1); drop those rows")
                if c > 0:
                    raise at_key(f"{form_col}.{row}", f"over-run capacity must be <= 0 for speed ratio > 1 (at {i:g})")
                if k * i < 1.0 - 1e-9:
                    raise at_key(f"torque_ratio.{row}", f"over-run row at speed ratio {i:g} would create energy (K·i = {k * i:.4f} < 1)")
        bad = converter_curve_creates_energy(self.speed_ratio, self.torque_ratio, cap)
        if bad is not None:
            row, i, eff = bad
            if i > 1.0 and self.speed_ratio[row - 1] == 1.0:
                row -= 1  # just above coupling: it is K(1) that must change
            side = "exceeds 1 below" if i < 1.0 else "is below 1 above"
            raise at_key(
                f"torque_ratio.{row}",
                f"the interpolated curve creates energy: efficiency K·i = {eff:.4f} {side} "
                f"speed ratio 1 at i = {i:.4f} (next to row {row}); K·i must be <= 1 for i < 1 "
                "and >= 1 for i > 1 on every segment, so K(1) must be 1 where the capacity is not zero",
            )
        return self


# ----------------------------------------------------------------------------- gearbox


class PressureProfile(CsvBacked):
    """Apply pressure over time since the clutch was commanded (fill step, then ramp; Figure 6)."""

    csv: str | None = Field(None, description="CSV with columns time_s, pressure_bar")
    time_s: list[float] = Field(..., min_length=2, description="Time since command, s, strictly increasing from 0")
    pressure_bar: list[float] = Field(..., min_length=2, description="Control pressure, bar (gauge), >= 0")

    @model_validator(mode="after")
    def _check(self):
        same_length({"time_s": self.time_s, "pressure_bar": self.pressure_bar})
        strictly_increasing(self.time_s, "time_s")
        if self.time_s[0] != 0.0:
            raise ValueError("time_s must start at 0")
        if min(self.pressure_bar) < 0:
            raise ValueError("pressure_bar must be >= 0")
        return self


MIN_PISTON_DAMPING_RATIO = 10.0  # below this the piston's mass matters and the first-order limit is wrong


class Clutch(Spec):
    """A wet multi-plate clutch with its hydraulic piston (docs/model.md, eq 8–13)."""

    piston_area_m2: float = Field(..., gt=0, lt=1, description="Piston area A_P, m²")
    piston_mass_kg: float = Field(..., gt=0, lt=100, description="Piston mass m_P, kg (only checked: the flow-limited piston must be over-damped)")
    piston_damping_n_s_per_m: float = Field(
        ...,
        gt=0,
        lt=1e9,
        description="Flow restriction B_O of feed orifice and chamber, N·s/m: sets the fill time, "
        "B_O ≈ (P_fill·A_P − preload)·t_fill / stroke (of order 1e5–1e6 for a 0.1–0.3 s fill)",
    )
    spring_rate_n_per_m: float = Field(..., gt=0, description="Return-spring rate k_S, N/m")
    spring_preload_n: float = Field(0.0, ge=0, description="Return-spring force at the released stop x_0, N")
    stroke_m: float = Field(..., gt=0, lt=0.05, description="Piston travel from released stop x_0 to plate contact x_1, m")
    friction_coefficient: float = Field(..., gt=0, lt=1, description="Dynamic friction coefficient μ_d")
    friction_surfaces: int = Field(..., ge=1, le=64, description="Number of friction surfaces n_F")
    mean_radius_m: float = Field(..., gt=0, lt=1, description="Mean friction radius R_F, m")
    torque_ratio_to_input: float = Field(1.0, gt=0, description="Torque on this clutch per unit gearbox input torque")

    @model_validator(mode="after")
    def _check(self):
        zeta = self.piston_damping_n_s_per_m / (2.0 * math.sqrt(self.spring_rate_n_per_m * self.piston_mass_kg))
        if zeta < MIN_PISTON_DAMPING_RATIO:
            need = MIN_PISTON_DAMPING_RATIO * 2.0 * math.sqrt(self.spring_rate_n_per_m * self.piston_mass_kg)
            raise at_key(
                "piston_damping_n_s_per_m",
                f"damping ratio {zeta:.2f}: hdpt models the piston as flow-limited "
                f"(over-damped, first order), which needs a damping ratio >= {MIN_PISTON_DAMPING_RATIO:g}, i.e. "
                f"B_O >= {need:.0f} N·s/m; a real feed orifice gives B_O ≈ (P_fill·A_P − preload)·t_fill / stroke, "
                "of order 1e5–1e6 N·s/m for a 0.1–0.3 s fill",
            )
        return self


class Gear(Spec):
    """One forward gear (reverse is not driven by the cycles)."""

    ratio: float = Field(..., gt=0.2, lt=20, description="Input/output speed ratio i_g")
    efficiency: float = Field(..., gt=0.5, le=1.0, description="Mechanical efficiency η_g (power-flow aware)")
    clutches: list[str] = Field(..., min_length=1, description="Names of the clutches this gear engages")


class ShiftTiming(Spec):
    """Timing and lock detection of a shift (docs/model.md §5)."""

    apply_delay_s: float = Field(0.05, ge=0, le=2, description="Valve delay between off-going release and on-coming fill, s")
    lock_slip_rpm: float = Field(8.0, gt=0, le=100, description="Lock threshold δ on clutch slip, rpm")
    cos_c3: float = Field(0.05, ge=0, le=0.5, description="Slip-damping coefficient c_3 of coS (eq 13)")
    cos_c4_per_rpm: float = Field(-0.01, lt=0, gt=-10, description="Slip-damping exponent c_4 of coS, per rpm (< 0)")
    line_pressure_bar: float = Field(13.0, gt=0, le=40, description="Pressure on the engaged clutches once a shift has locked, bar")
    power_on_min_pedal_pct: float = Field(
        5.0, ge=0, le=100, description="A shift commanded with the accelerator at or above this is power-on, below it coast, %"
    )


SHIFT_TYPES = ("power_on_upshift", "coast_upshift", "power_on_downshift", "coast_downshift")


class ShiftProfiles(Spec):
    """On-coming clutch apply pressure for each shift type (docs/model.md §8): time since the fill command → bar."""

    power_on_upshift: PressureProfile = Field(..., description="Upshift with the accelerator pressed: the clutch pulls the engine down")
    coast_upshift: PressureProfile = Field(..., description="Upshift with the accelerator released")
    power_on_downshift: PressureProfile = Field(..., description="Kick-down: the converter speeds the turbine up, the clutch catches it")
    coast_downshift: PressureProfile = Field(
        ..., description="Zero-pedal downshift: the clutch speeds the turbine up from the vehicle's kinetic energy, so it should slip long and gently"
    )


_CLUTCH_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,15}")


class Gearbox(Spec):
    """Automatic gearbox: clutches, gears (in order 1, 2, ...) and shift timing."""

    source: str = Field("", description="Provenance of ratios and clutch data")
    clutches: dict[str, Clutch] = Field(..., min_length=1, description="Clutches by name (e.g. CL, CH, CR, C1, C2)")
    gears: list[Gear] = Field(..., min_length=1, max_length=12, description="Forward gears, first gear first")
    shift: ShiftTiming = Field(default_factory=ShiftTiming, description="Shift timing")
    shift_profiles: ShiftProfiles = Field(..., description="On-coming clutch pressure profile per shift type")

    @model_validator(mode="after")
    def _check(self):
        for name in self.clutches:
            if not _CLUTCH_NAME.fullmatch(name):
                raise at_key(
                    "clutches",  # the mapping's line: a name with a dot or a bracket would not read back as a key path
                    f"clutch name {name!r}: a clutch name is a letter followed by up to 15 letters, digits or underscores "
                    "(it names fields of the log: JSON keys, table columns like CH.pressure_pa)",
                )
        line = self.shift.line_pressure_bar
        for kind in SHIFT_TYPES:
            prof = getattr(self.shift_profiles, kind)
            for j, p in enumerate(prof.pressure_bar):
                if p > line + 1e-9:
                    raise at_key(f"shift_profiles.{kind}.pressure_bar.{j}", f"{p:g} bar exceeds the line pressure {line:g} bar")
        for name, c in self.clutches.items():
            touch_n = c.spring_preload_n + c.spring_rate_n_per_m * c.stroke_m
            for kind in SHIFT_TYPES:
                p_end = bar_to_pa(getattr(self.shift_profiles, kind).pressure_bar[-1])
                if p_end * c.piston_area_m2 <= touch_n:
                    raise at_key(
                        f"shift_profiles.{kind}.pressure_bar",
                        f"its last pressure {pa_to_bar(p_end):g} bar cannot close clutch "
                        f"{name}: the piston needs more than {pa_to_bar(touch_n / c.piston_area_m2):.2f} bar to reach the plates "
                        f"(preload + spring at full stroke over the piston area)",
                    )
        for gi, g in enumerate(self.gears):
            for cname in g.clutches:
                if cname not in self.clutches:
                    raise at_key(f"gears.{gi}.clutches", f"gear {gi + 1} names clutch {cname!r}, which is not in clutches ({', '.join(self.clutches)})")
            if len(set(g.clutches)) != len(g.clutches):
                raise ValueError(f"gear {gi + 1} names a clutch twice")
        ratios = [g.ratio for g in self.gears]
        for gi, (a, b) in enumerate(zip(ratios, ratios[1:]), start=1):
            if not b < a:
                raise at_key(f"gears.{gi}.ratio", "gear ratios must decrease from first gear up")
        sets = [frozenset(g.clutches) for g in self.gears]
        if len(set(sets)) != len(sets):
            raise ValueError("two gears engage the same set of clutches")
        return self


class FinalDrive(Spec):
    """Planetary drive and side drive between gearbox output and wheels."""

    planetary_ratio: float = Field(..., gt=0.2, lt=20, description="Planetary drive ratio i_p")
    side_ratio: float = Field(..., gt=0.2, lt=20, description="Side drive ratio i_s")
    efficiency: float = Field(..., gt=0.5, le=1.0, description="Combined efficiency η_f (power-flow aware)")


class Body(Spec):
    """Longitudinal vehicle (docs/model.md §6)."""

    source: str = Field("", description="Provenance")
    mass_kg: float = Field(..., gt=500, lt=100000, description="Vehicle test mass, kg")
    rolling_resistance_coefficient: float = Field(..., gt=0, lt=0.05, description="Rolling resistance coefficient c_r")
    drag_area_m2: float = Field(..., gt=0, lt=20, description="Drag coefficient × frontal area C_d·A, m²")
    air_density_kg_per_m3: float = Field(1.188, gt=0.5, lt=1.5, description="Air density ρ_air, kg/m³")
    wheel_radius_m: float = Field(..., gt=0.2, lt=1.0, description="Dynamic wheel radius r, m")
    wheel_inertia_kgm2: float = Field(..., ge=0, lt=1000, description="Sum of axle and wheel inertias, kg·m²")
    max_brake_force_n: float | None = Field(None, gt=0, lt=1e7, description="Service brake force at full pedal, N (or give max_brake_deceleration_mps2)")
    max_brake_deceleration_mps2: float | None = Field(
        None, gt=0.5, le=12, description="Service brake capability at full pedal as a deceleration, m/s² (force = this × mass; 0.6 g = 5.886)"
    )
    gravity_mps2: float = Field(9.81, gt=9.7, lt=9.9, description="Gravitational acceleration, m/s²")

    @model_validator(mode="after")
    def _check(self):
        if (self.max_brake_force_n is None) == (self.max_brake_deceleration_mps2 is None):
            raise ValueError("give exactly one of max_brake_force_n or max_brake_deceleration_mps2")
        return self

    def brake_force_n(self) -> float:
        """Service brake force at full pedal, N."""
        if self.max_brake_force_n is not None:
            return float(self.max_brake_force_n)
        assert self.max_brake_deceleration_mps2 is not None  # exactly one of the two is given (checked above)
        return float(self.max_brake_deceleration_mps2) * self.mass_kg


class PedalPI(Spec):
    """A PI controller on the speed error, output saturated to [0, 1]."""

    kp_per_mps: float = Field(..., ge=0, description="Proportional gain, pedal fraction per m/s")
    ki_per_m: float = Field(..., ge=0, description="Integral gain, pedal fraction per m")


class Driver(Spec):
    """PI driver with anti-windup on both pedals (docs/model.md §7)."""

    throttle: PedalPI = Field(..., description="Accelerator pedal PI")
    brake: PedalPI = Field(..., description="Brake pedal PI")
    preview_s: float = Field(0.0, ge=0, le=5, description="Look-ahead on the target speed, s [extension]")
    feedforward_per_mps2: float = Field(0.0, ge=0, le=5, description="Pedal per m/s² of target acceleration [extension]")
    standstill_brake: float = Field(0.3, ge=0, le=1, description="Brake pedal held at a stop with zero target speed")
    standstill_speed_mps: float = Field(0.1, gt=0, le=2, description="Below this speed with zero target the driver holds the brake, m/s")
    throttle_rate_per_s: float = Field(2.5, gt=0, le=100, description="Fastest accelerator pedal movement, full travel per s")
    brake_rate_per_s: float = Field(4.0, gt=0, le=100, description="Fastest brake pedal movement, full travel per s")
    handover_band: float = Field(
        0.05,
        ge=0,
        le=0.5,
        description="Hysteresis of the pedal hand-over: the foot moves to the brake once the demand is "
        "below −band and back to the accelerator once it is above +band (demand in pedal fractions)",
    )
    hill_hold: bool = Field(
        True,
        description="At a stop the brake holds the vehicle, and at launch it is released only once the drive force "
        "holds it against the grade (as a driver with a hill-start aid does): no roll-back",
    )


class Vehicle(Spec):
    """A complete vehicle file."""

    schema_version: Literal[1] = Field(..., description=f"File format version (currently {SCHEMA_VERSION})")
    name: str = Field(..., min_length=1, pattern=r"^[A-Za-z0-9_.-]+$", description="Short name used in output file names")
    description: str = Field("", description="What this vehicle is")
    provenance: str = Field("", description="Sources, licences and how the data were derived")
    default_cycle: str = Field(..., description="Cycle stem or path used when --cycle is not given")
    default_schedule: str = Field(..., description="Schedule stem or path used when --schedule is not given")
    engine: Engine = Field(..., description="Engine")
    engine_controller: EngineController = Field(..., description="Engine controller")
    torque_converter: TorqueConverter = Field(..., description="Torque converter")
    gearbox: Gearbox = Field(..., description="Gearbox and clutches")
    final_drive: FinalDrive = Field(..., description="Final drive")
    body: Body = Field(..., description="Body and wheels")
    driver: Driver = Field(..., description="Driver model")

    @model_validator(mode="after")
    def _check(self):
        aux = self.engine.accessory_load
        if aux is not None:
            idle = self.engine.idle_speed_rpm
            p_idle = aux.power_kw[0] if aux.speed_rpm is None else float(np.interp(idle, aux.speed_rpm, aux.power_kw))
            t_aux = kw_to_w(p_idle) / rpm_to_radps(idle)
            t_gov = self.engine_controller.idle_governor.max_torque_nm
            if t_aux >= 0.5 * t_gov:
                raise at_key(
                    "engine.accessory_load.power_kw",
                    f"the accessories take {t_aux:.0f} N·m at idle "
                    f"({p_idle:g} kW at {idle:g} rpm), more than half of what the idle governor may add "
                    f"(engine_controller.idle_governor.max_torque_nm = {t_gov:g} N·m): the engine would stall "
                    "at idle in gear; raise the governor's limit or lower the load",
                )
        if self.torque_converter.lockup is not None:
            n = len(self.gearbox.gears)
            for g in self.torque_converter.lockup.gears:
                if not 1 <= g <= n:
                    raise ValueError(f"torque_converter.lockup.gears names gear {g}, but the gearbox has gears 1..{n}")
        return self
