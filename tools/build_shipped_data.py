"""Build the shipped vehicle and cycle files from ../shared/reference-data and ../shared/cycles-data.

Run once by a maintainer (``python tools/build_shipped_data.py``, with hdpt installed: it uses
``hdpt.units``); the outputs are committed.
Every number written is either copied from a public source file or computed here by a formula
stated in the output file's ``source``/``provenance`` text.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np
import yaml

from hdpt.units import bar_to_pa, kw_to_w, per_h_to_per_s, rpm_to_radps, w_to_kw

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
REF = SHARED / "reference-data"
CYC = SHARED / "cycles-data"


def read(path: Path) -> dict[str, list[str]]:
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: [r[k] for r in rows] for k in rows[0]}


def f(col):
    return [float(x) for x in col]


def r(x, nd=4):
    return float(round(float(x), nd))


class Flow(list):
    """A list dumped in YAML flow style ([a, b, c]) to keep tables compact."""


def _flow_rep(dumper, data):
    return dumper.represent_sequence("tag:yaml.org,2002:seq", list(data), flow_style=True)


yaml.SafeDumper.add_representer(Flow, _flow_rep)


def dump(path: Path, header: str, doc: dict) -> None:
    text = yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, width=110)
    path.write_text(header + text, encoding="utf-8")
    print("wrote", path.relative_to(ROOT))


def grid_fuel_map(speeds, torques, fuel_gph, torque_axis):
    """Scattered VECTO points (speed, torque, g/h) on a regular speed grid -> rectangular g/s grid.

    Within each speed the fuel is interpolated linearly over torque; above the highest measured
    torque it is extrapolated linearly from the last two points (those cells lie above full load
    and are only reached transiently, clamped to the full-load curve). A speed that has only the
    zero-torque point takes the torque increments of the speed below.
    """
    speeds = np.asarray(speeds)
    axis_n = sorted(set(speeds.tolist()))
    grid = []
    prev = None
    for n in axis_n:
        sel = (speeds == n) & (np.asarray(torques) >= 0)
        t = np.asarray(torques)[sel]
        q = per_h_to_per_s(np.asarray(fuel_gph)[sel])
        o = np.argsort(t)
        t, q = t[o], q[o]
        if len(t) >= 2:
            row = np.interp(torque_axis, t, q)
            hi = torque_axis > t[-1]
            slope = (q[-1] - q[-2]) / (t[-1] - t[-2])
            row[hi] = q[-1] + slope * (torque_axis[hi] - t[-1])
        else:
            row = q[0] + (prev - prev[0])
        grid.append(row)
        prev = row
    return np.asarray(axis_n, float), np.asarray(grid)


# ----------------------------------------------------------------------------- hd16t engine


def hd16t_engine():
    fl = read(REF / "engine_vecto_generic_325kW_12.7L_full_load_motoring.csv")
    n_src, t_src, m_src = f(fl["engine_speed_rpm"]), f(fl["full_load_torque_Nm"]), f(fl["motoring_torque_Nm"])
    n_src, t_src, m_src = np.array(n_src), np.array(t_src), np.array(m_src)
    # rated point of the source: maximise power on the piecewise-linear curve (fine grid)
    nf = np.linspace(n_src[0], n_src[-1], 160001)
    pf = rpm_to_radps(nf) * np.interp(nf, n_src, t_src)
    n_rated_src = float(nf[np.argmax(pf)])
    # target: idle 600, rated 2100, high idle 2400 (estimate) -- piecewise-linear speed map
    knots_src = [n_src[0], n_rated_src, n_src[-1]]
    knots_dst = [600.0, 2100.0, 2400.0]

    def nmap(n):
        return np.interp(n, knots_src, knots_dst)

    t_rated_src = float(np.interp(n_rated_src, n_src, t_src))
    k_trq = kw_to_w(290.0) / rpm_to_radps(t_rated_src * 2100)  # rated power over rated torque × speed
    # full-load / motoring points: every 5th published point plus the source rated point
    idx = list(range(0, len(n_src), 5))
    if idx[-1] != len(n_src) - 1:
        idx.append(len(n_src) - 1)
    pts_src = sorted(set([float(n_src[i]) for i in idx] + [n_rated_src]))
    pts_src = np.array(pts_src)
    fl_n = nmap(pts_src)
    fl_t = np.interp(pts_src, n_src, t_src) * k_trq
    mot_t = np.interp(pts_src, n_src, m_src) * (11.9 / 12.74)

    fm = read(REF / "engine_vecto_generic_325kW_12.7L_fuel_map.csv")
    torque_axis_src = np.array([0, 186, 371, 557, 743, 928, 1114, 1300, 1486, 1671, 1857, 2043, 2135], float)
    axis_n_src, grid_src = grid_fuel_map(f(fm["engine_speed_rpm"]), f(fm["torque_Nm"]), f(fm["fuel_consumption_g_per_h"]), torque_axis_src)
    axis_n_dst = nmap(axis_n_src)
    power_ratio = k_trq * axis_n_dst / axis_n_src  # fuel scales with power: BSFC unchanged
    grid_dst = grid_src * power_ratio[:, None]
    torque_axis_dst = torque_axis_src * k_trq

    pmax = w_to_kw(float(np.max(rpm_to_radps(fl_n) * fl_t)))
    peak_t = float(np.max(fl_t))
    source = (
        "Derived from the VECTO generic 325 kW / 12.7 l engine (Class 5 tractor generic vehicle, files 325kW.vfld and "
        "325kW.vmap; derived from VECTO generic vehicle data, (c) European Commission, EUPL). Scaled by hdpt's "
        "tools/build_shipped_data.py to the paper's 290 kW at 2,100 rpm: engine speed mapped piecewise-linearly "
        f"(source {knots_src[0]:.0f} / {n_rated_src:.1f} / {knots_src[2]:.0f} rpm = idle / rated / high idle -> "
        "600 / 2100 / 2400 rpm; the 2400 rpm high idle is an engineering estimate), torque multiplied by "
        f"{k_trq:.5f} so that rated power is 290 kW, fuel flow multiplied by the local power ratio so that BSFC is "
        "unchanged, motoring torque scaled by displacement 11.9/12.74. Fuel-map cells above the published points of "
        "each speed are linear extrapolations in torque (they lie above the full-load curve)."
    )
    return dict(
        pts=(fl_n, fl_t, mot_t),
        map=(axis_n_dst, torque_axis_dst, grid_dst),
        source=source,
        pmax_kw=pmax,
        peak_t=peak_t,
        k_trq=k_trq,
    )


def bus_engine():
    fl = read(REF / "engine_vecto_generic_220kW_7.7L_full_load_motoring.csv")
    fm = read(REF / "engine_vecto_generic_220kW_7.7L_fuel_map.csv")
    torque_axis = np.array([0, 70, 100, 200, 300, 400, 500, 600, 700, 800, 900, 1000, 1100, 1200], float)
    axis_n, grid = grid_fuel_map(f(fm["engine_speed_rpm"]), f(fm["torque_Nm"]), f(fm["fuel_consumption_g_per_h"]), torque_axis)
    n, t, m = np.array(f(fl["engine_speed_rpm"])), np.array(f(fl["full_load_torque_Nm"])), np.array(f(fl["motoring_torque_Nm"]))
    return dict(pts=(n, t, m), map=(axis_n, torque_axis, grid))


def curve(n, t, source=""):
    d = {}
    if source:
        d["source"] = source
    d["speed_rpm"] = Flow([r(x, 2) for x in n])
    d["torque_nm"] = Flow([r(x, 2) for x in t])
    return d


def fuel_map_doc(axis_n, axis_t, grid, source):
    return {
        "source": source,
        "speed_rpm": Flow([r(x, 2) for x in axis_n]),
        "torque_nm": Flow([r(x, 2) for x in axis_t]),
        "fuel_g_per_s": [Flow([r(x, 5) for x in row]) for row in grid],
    }


TAU = {
    "source": "VECTO 2015 generic 12.73 l engine PT1 time constants (40t_Long_Haul_Truck.vfld, (c) European Commission, EUPL): "
    "0.6 s up to 1,400 rpm, 0.49 s at 1,600 rpm, 0.25 s from 1,800 rpm, used unscaled on this engine's speed axis",
    "speed_rpm": Flow([600.0, 1400.0, 1600.0, 1800.0, 2400.0]),
    "time_constant_s": Flow([0.6, 0.6, 0.49, 0.25, 0.25]),
}


def converter_doc(path: Path, scale: float, source: str, inertia: float):
    d = read(path)
    ratio = f(d["speed_ratio"])
    k_ratio = [r(x, 6) for x in f(d["torque_ratio"])]
    # at coupling (i = 1, zero capacity) the torque ratio must be 1: linear interpolation towards the
    # published coupling value (0.95) would make the converter create energy just above i = 1, where
    # the over-run rows have K·i >= 1 (hdpt's validation checks the interpolated curve)
    fixed = [j for j, i in enumerate(ratio) if i == 1.0 and k_ratio[j] != 1.0]
    for j in fixed:
        source += f" The torque ratio at speed ratio 1 is set to 1 (published {k_ratio[j]:g}) so that the interpolated curve cannot create energy."
        k_ratio[j] = 1.0
    return {
        "source": source,
        "capacity_form": "reference_torque",
        "reference_speed_rpm": 1000.0,
        "turbine_inertia_kgm2": inertia,
        "speed_ratio": Flow(ratio),
        "torque_ratio": Flow(k_ratio),
        "input_torque_at_reference_nm": Flow([r(x * scale, 3) for x in f(d["input_torque_at_1000rpm_Nm"])]),
    }


PISTON = {"area_m2": 0.025, "mass_kg": 2.0, "spring_n_per_m": 2.0e5, "preload_n": 2500.0, "stroke_m": 0.002, "fill_bar": 2.5, "fill_s": 0.15}
# flow restriction from the fill time: B_O = (P_fill·A − preload)·t_fill / stroke (docs/model.md §12)
PISTON["damping"] = round((bar_to_pa(PISTON["fill_bar"]) * PISTON["area_m2"] - PISTON["preload_n"]) * PISTON["fill_s"] / PISTON["stroke_m"], -3)


def clutch(area, surfaces, radius, ratio):
    return {
        "piston_area_m2": area,
        "piston_mass_kg": PISTON["mass_kg"],
        "piston_damping_n_s_per_m": PISTON["damping"],
        "spring_rate_n_per_m": PISTON["spring_n_per_m"],
        "spring_preload_n": PISTON["preload_n"],
        "stroke_m": PISTON["stroke_m"],
        "friction_coefficient": 0.12,
        "friction_surfaces": surfaces,
        "mean_radius_m": radius,
        "torque_ratio_to_input": ratio,
    }


def profile(times, bars):
    return {"time_s": Flow(times), "pressure_bar": Flow(bars)}


# on-coming apply profiles per shift type (bar, time since the fill command): a fill step that strokes
# the piston in about 0.16 s, then a ramp whose start and slope suit what the clutch must do
SHIFT_PROFILES = {
    # the clutch pulls turbine and engine down against the turbine torque: firm ramp
    "power_on_upshift": profile([0.0, 0.16, 0.17, 0.8], [2.5, 2.5, 3.0, 7.0]),
    "coast_upshift": profile([0.0, 0.16, 0.17, 0.8], [2.5, 2.5, 2.0, 5.0]),
    # kick-down: low capacity first so the converter can flare the turbine up to the new speed
    "power_on_downshift": profile([0.0, 0.16, 0.17, 0.7], [2.5, 2.5, 1.8, 6.0]),
    # coast: the clutch speeds the turbine up from the vehicle's kinetic energy: long and gentle
    "coast_downshift": profile([0.0, 0.16, 0.17, 1.2], [2.5, 2.5, 1.5, 3.5]),
}

CLUTCH_NOTE = (
    "Clutch pistons, springs, friction packs and the pressure profiles are engineering estimates (docs/model.md §12): "
    f"area 0.025 m², 2 kg, 2e5 N/m with {PISTON['preload_n'] / 1000:g} kN preload, 2 mm stroke, flow restriction "
    f"B_O = (P_fill·A − preload)·t_fill / stroke = {PISTON['damping']:.0f} N·s/m for a 0.15 s fill at 2.5 bar "
    "(return to the stop in about 0.2 s), wet friction μ 0.12, line pressure 13 bar (the paper's Figure 6 ramps to "
    "13 bar). Each shift type has its own on-coming profile: a fill step at 2.5 bar for 0.16 s, then a ramp (firm for "
    "power-on upshifts, low and slow for coast downshifts). Full-pressure capacity referred to the input is at least "
    "1.3 × the converter stall turbine torque. The 2×2 clutch pattern (1 = CL+C1, 2 = CH+C1, 3 = CL+C2, 4 = CH+C2, "
    "R = CR+C1) is docs/model.md §1's assumption; only 1st = CL+C1 is confirmed by the paper."
)


def gearbox_doc(ratios, effs, source, c1_ratio, c2_ratio):
    clutches = {
        "CL": clutch(0.025, 12, 0.12, 1.0),
        "CH": clutch(0.025, 12, 0.12, 1.0),
        "CR": clutch(0.025, 12, 0.12, 1.0),
        "C1": clutch(0.025, 16, 0.14, c1_ratio),
        "C2": clutch(0.025, 12, 0.12, c2_ratio),
    }
    pattern = [["CL", "C1"], ["CH", "C1"], ["CL", "C2"], ["CH", "C2"]]
    return {
        "source": source + " " + CLUTCH_NOTE,
        "clutches": clutches,
        "gears": [{"ratio": g, "efficiency": e, "clutches": Flow(c)} for g, e, c in zip(ratios, effs, pattern)],
        "shift": {
            "apply_delay_s": 0.05,
            "lock_slip_rpm": 8.0,
            "cos_c3": 0.05,
            "cos_c4_per_rpm": -0.01,
            "line_pressure_bar": 13.0,
            "power_on_min_pedal_pct": 5.0,
        },
        "shift_profiles": SHIFT_PROFILES,
    }


DRIVER = {
    "throttle": {"kp_per_mps": 0.6, "ki_per_m": 0.15},
    "brake": {"kp_per_mps": 0.4, "ki_per_m": 0.1},
    "preview_s": 1.0,
    "feedforward_per_mps2": 0.4,
    "standstill_brake": 0.3,
    "standstill_speed_mps": 0.1,
    "throttle_rate_per_s": 2.5,
    "brake_rate_per_s": 4.0,
    "handover_band": 0.05,
    "hill_hold": True,
}

# VECTO's standard auxiliaries for a class 3 rigid truck (12-16 t) in urban delivery, default
# technologies (Declaration/VAUX tables): fan 516 W, steering pump 350 W, electric system 1,000 W,
# pneumatic system 1,200 W, HVAC 150 W
AUX_TRUCK_KW = round(w_to_kw(516 + 350 + 1000 + 1200 + 150), 2)
AUX_BUS_KW = 6.0

HEADER = "# yaml-language-server: $schema=../schemas/vehicle.schema.json\n"


def build_hd16t():
    e = hd16t_engine()
    fl_n, fl_t, mot_t = e["pts"]
    # converter: VECTO Class 9 serial TC (stall torque ratio 1.8); capacity scaled for a 1,550 rpm
    # full-throttle stall: T_ref'(0) = T_fl(1550) / 1.55^2
    tc_path = REF / "torque_converter_vecto_class9_AT_serial_TqMax1200.csv"
    t_ref0 = float(read(tc_path)["input_torque_at_1000rpm_Nm"][0])
    t_fl_stall = float(np.interp(1550.0, fl_n, fl_t))
    scale = (t_fl_stall / 1.55**2) / t_ref0
    doc = {
        "schema_version": 1,
        "name": "hd16t",
        "description": "The paper's 16 t heavy-duty vehicle with a 290 kW / 2,100 rpm diesel, torque converter and 4-speed AT (Wang, Zhu & Zhang 2013).",
        "provenance": (
            "Mass and engine rating from the paper (seed/). No data of the paper's Deutz engine or vehicle are public: the "
            "engine, converter and body below are public stand-ins, scaled as each section's source says. VECTO data: "
            "derived from VECTO generic vehicle data, (c) European Commission, EUPL 1.1/1.2; ADVISOR data: (c) 2002-2011 "
            "Alliance for Sustainable Energy, LLC, used under the ADVISOR licence (its copyright and permission notice is in "
            "NOTICES.md). Values marked 'estimate' are engineering estimates (docs/model.md §12). "
            "Generated by tools/build_shipped_data.py."
        ),
        "default_cycle": "ftp75",
        "default_schedule": "baseline_engine_speed",
        "engine": {
            "source": e["source"],
            "idle_speed_rpm": 600.0,
            "rated_speed_rpm": 2100.0,
            "rated_power_kw": r(e["pmax_kw"], 2),
            "inertia_kgm2": 4.823,
            "stall_speed_rpm": 300.0,
            "full_load": curve(fl_n, fl_t),
            "motoring": curve(fl_n, mot_t),
            "torque_time_constant": TAU,
            "fuel_map": fuel_map_doc(*e["map"], source="see engine.source"),
            "fuel_density_kg_per_l": 0.832,
            "fuel_lhv_mj_per_kg": 42.7,
            "accessory_load": {
                "source": "VECTO standard auxiliaries of a class 3 rigid truck (12-16 t) in urban delivery with default "
                "technologies (VECTO declaration tables VAUX: cooling fan 516 W, steering pump 350 W, electric system "
                f"1,000 W, pneumatic system 1,200 W, HVAC 150 W) = {AUX_TRUCK_KW:g} kW, taken as constant over speed",
                "power_kw": Flow([AUX_TRUCK_KW]),
            },
        },
        "engine_controller": {
            "alpha_deg": 40.0,
            "alpha_scale_nm_per_rpm": 1.0,
            "idle_governor": {"kp_nm_per_rpm": 10.0, "ki_nm_per_rpm_s": 30.0, "max_torque_nm": 400.0},
        },
        "torque_converter": converter_doc(
            tc_path,
            scale,
            "VECTO generic serial torque converter of the Class 9 rigid truck with AT (TorqueConverter_Serial_TqMax1200.vtcc, "
            "derived from VECTO generic vehicle data, (c) European Commission, EUPL), torque ratio unchanged, reference torque "
            f"(including the over-run rows) multiplied by {scale:.4f} so that full-throttle stall is at 1,550 rpm on this engine "
            "(T_ref(0) = T_full_load(1550 rpm) / 1.55²). Turbine + axis-1 inertia 0.5 kg m² from the VECTO AT-TC demo bus.",
            0.5,
        ),
        "gearbox": gearbox_doc(
            [3.58, 2.09, 1.39, 1.00],
            [0.97, 0.97, 0.975, 0.98],
            "Ratios of the Allison MT-643 4-speed AT (ADVISOR TX_MT643_MT.m); efficiencies per gear are estimates "
            "(ADVISOR's constant 0.85 is for the whole transmission including converter losses, which hdpt models "
            "separately). Clutch torque ratios to the input (C1 2.0, C2 1.2) are estimates.",
            2.0,
            1.2,
        ),
        "final_drive": {"planetary_ratio": 1.5, "side_ratio": 2.6, "efficiency": 0.97},
        "body": {
            "source": "Mass 16,000 kg (the paper). c_r 0.007, CdA 5.6 m² (VECTO AT-TC demo bus 5.36 m², rounded up for a truck body), "
            "air density 1.188 kg/m³ (VECTO), dynamic radius 0.488 m (315/70 R22.5 on 5° DC rims, VECTO tyre table), axle "
            "inertias 20 + 18 kg m² (VECTO demo bus), brake capability 0.6 g (estimate). Final drive 1.5 × 2.6 = 3.9 "
            "(estimate: 4th near 60 mph at rated speed), efficiency 0.97 (estimate).",
            "mass_kg": 16000.0,
            "rolling_resistance_coefficient": 0.007,
            "drag_area_m2": 5.6,
            "air_density_kg_per_m3": 1.188,
            "wheel_radius_m": 0.488,
            "wheel_inertia_kgm2": 38.0,
            "max_brake_deceleration_mps2": r(0.6 * 9.81, 3),
            "gravity_mps2": 9.81,
        },
        "driver": DRIVER,
    }
    dump(ROOT / "vehicles" / "hd16t.yaml", HEADER, doc)


def build_bus():
    e = bus_engine()
    n, t, m = e["pts"]
    pmax = w_to_kw(float(np.max(rpm_to_radps(n) * t)))
    n_rated = float(n[np.argmax(n * t)])
    vecto = "derived from VECTO generic vehicle data, (c) European Commission, EUPL"
    doc = {
        "schema_version": 1,
        "name": "citybus",
        "description": "A 13.5 t city bus with a 220 kW / 7.7 l diesel and a 4-speed AT: a second vehicle to show the schema is general.",
        "provenance": (
            "VECTO AT-TC demo city bus (Vehicle.vveh: 11.5 t curb + 2 t loading, CdA 5.36 m², r 0.465 m, c_r 0.007, axle "
            "inertias 20 + 18 kg m², converter inertia 0.5 kg m², converter TorqueConverter.vtcc) with the VECTO generic "
            f"220 kW 7.7 l engine (Engine_220kW.vfld/.vmap), unscaled; {vecto}. Gear ratios of the ZF 4HP590 (ADVISOR "
            "TX_ZF4HP590.m, (c) Alliance for Sustainable Energy, LLC); final drive 4.33 of ADVISOR's ZF5HP590-based bus "
            "transmission (TX_ZF5HP590AT.m; the VECTO demo bus's 6.2 axle goes with an overdrive gearbox). Efficiencies, "
            "clutches and driver are estimates. Generated by tools/build_shipped_data.py."
        ),
        "default_cycle": "nycc",
        "default_schedule": "citybus_engine_speed",
        "engine": {
            "source": f"VECTO generic 220 kW 7.7 l engine, unscaled; {vecto}. Fuel map put on a rectangular grid by linear "
            "interpolation in torque at each published speed (cells above the last published torque extrapolated linearly). "
            "Time constants: VECTO 2015 generic PT1 values.",
            "idle_speed_rpm": 600.0,
            "rated_speed_rpm": n_rated,
            "rated_power_kw": r(pmax, 2),
            "inertia_kgm2": 3.8,
            "stall_speed_rpm": 300.0,
            "full_load": curve(n, t),
            "motoring": curve(n, m),
            "torque_time_constant": {**TAU, "speed_rpm": Flow([600.0, 1400.0, 1600.0, 1800.0, 2600.0])},
            "fuel_map": fuel_map_doc(*e["map"], source="see engine.source"),
            "accessory_load": {
                "source": f"Estimate: the class 3 truck's VECTO standard auxiliaries ({AUX_TRUCK_KW:g} kW) plus a city bus's "
                "larger air system (doors, kneeling), electric and HVAC loads; VECTO models buses' auxiliaries separately "
                f"and gives no single figure. {AUX_BUS_KW:g} kW constant",
                "power_kw": Flow([AUX_BUS_KW]),
            },
        },
        "engine_controller": {
            "alpha_deg": 40.0,
            "alpha_scale_nm_per_rpm": 1.0,
            "idle_governor": {"kp_nm_per_rpm": 10.0, "ki_nm_per_rpm_s": 30.0, "max_torque_nm": 300.0},
        },
        "torque_converter": converter_doc(
            REF / "torque_converter_vecto_AT_TC_demo_bus_current.csv",
            1.0,
            f"VECTO AT-TC demo vehicle TorqueConverter.vtcc (current version), unscaled, with its drag points; {vecto}.",
            0.5,
        ),
        "gearbox": gearbox_doc(
            [3.43, 2.01, 1.42, 1.00],
            [0.97, 0.97, 0.975, 0.98],
            "Ratios of the ZF 4HP590 (ADVISOR TX_ZF4HP590.m). Clutch torque ratios are estimates.",
            2.0,
            1.2,
        ),
        "final_drive": {"planetary_ratio": 1.0, "side_ratio": 4.33, "efficiency": 0.97},
        "body": {
            "source": "VECTO AT-TC demo city bus Vehicle.vveh (curb + loading), brake capability 0.6 g (estimate).",
            "mass_kg": 13500.0,
            "rolling_resistance_coefficient": 0.007,
            "drag_area_m2": 5.36,
            "air_density_kg_per_m3": 1.188,
            "wheel_radius_m": 0.465,
            "wheel_inertia_kgm2": 38.0,
            "max_brake_deceleration_mps2": r(0.6 * 9.81, 3),
        },
        "driver": DRIVER,
    }
    dump(ROOT / "vehicles" / "citybus.yaml", HEADER, doc)


CYCLES = {
    "ftp75": ("FTP-75 (EPA Federal Test Procedure), phases 1-3 without the hot soak", "epa"),
    "udds": ("EPA Urban Dynamometer Driving Schedule (UDDS, LA-4); hdpt's 'urban' cycle (the paper does not identify its urban cycle)", "epa"),
    "us06": ("EPA US06 supplemental FTP (aggressive driving)", "epa"),
    "hwfet": ("EPA Highway Fuel Economy Test", "epa"),
    "hd_udds": ("EPA Urban Dynamometer Driving Schedule for Heavy-Duty Vehicles (UDDSHDV, 'cycle D')", "cfr"),
    "nycc": ("EPA New York City Cycle", "cfr"),
    "hhddt_cruise_smooth": (
        "Smoothed HHDDT-cruise-like trace shipped in FASTSim (not the CARB HHDDT Cruise schedule). Kept as shipped: "
        "its second sample is at 69.5 s, so the first 69.5 s interpolate from standstill to 0.89 m/s",
        "nrel",
    ),
    "long_haul_truck": ("Long-haul truck day with road grade shipped in FASTSim (longHaulDriveCycle.csv); 83,042 s, 805 km", "nrel"),
}


def build_cycles():
    for stem, (desc, kind) in CYCLES.items():
        src = CYC / f"{stem}.csv"
        with src.open() as fh:
            rows = list(csv.reader(fh))
        header = rows[0]
        out_header = ["time_s", "speed_mps"] + (["grade_frac"] if "grade" in header else [])
        with (ROOT / "cycles" / f"{stem}.csv").open("w", newline="") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(out_header)
            w.writerows(rows[1:])
        if kind == "epa":
            lic = "US government data (EPA dynamometer driving schedules, 40 CFR 86 App. I / 40 CFR 600 App. I): public domain."
            source = (
                "Values from FASTSim (NREL) resources, Apache-2.0 package; mph recovered and re-multiplied by exactly "
                "0.44704 (see shared/cycles-data/README.md)."
                + (" FTP-75 built from UDDS: rows 0-1369 then UDDS 1-505 appended at 1370-1874; the 10-minute hot soak is omitted." if stem == "ftp75" else "")
            )
        elif kind == "cfr":
            lic = "US government data (EPA schedule files), public domain."
            source = "EPA published schedule file (huddscol.txt / nycccol.txt), mph × 0.44704, checked row by row against ADVISOR's copy."
        else:
            lic = "From FASTSim (NREL/Alliance for Energy Innovation), Apache License 2.0."
            source = "FASTSim 2.1.5 wheel resources, values copied verbatim."
        doc = {
            "schema_version": 1,
            "name": stem,
            "description": desc,
            "source": source + " Header renamed to hdpt's column names" + (" (grade -> grade_frac)" if "grade" in header else "") + "; values unchanged.",
            "licence": lic,
            "csv": f"{stem}.csv",
        }
        dump(ROOT / "cycles" / f"{stem}.yaml", "# yaml-language-server: $schema=../schemas/cycle.schema.json\n", doc)


if __name__ == "__main__":
    if not REF.exists():
        sys.exit(f"reference data not found at {REF}")
    build_hd16t()
    build_bus()
    build_cycles()
