"""Per-run results of docs/model.md §10: fuel, distance, tracking, shifts and the energy audit."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from hdpt import __version__
from hdpt.sim import kernel as K
from hdpt.sim.layout import A_NEG_MIN0, A_NEG_N0, A_TGEAR0, LOSS_TERMS, A, S, X
from hdpt.sim.run import SimResult
from hdpt.units import frac_to_pct, j_to_kj, j_to_kwh, kg_to_g, km_to_m, km_to_miles, l_to_us_gallons, m_to_km, radps_to_rpm, s_to_ms

MIN_DISTANCE_KM = 0.01  # below 10 m a per-distance fuel figure means nothing


def _kinetic(res: SimResult, x: np.ndarray) -> dict[str, float]:
    P = res.compiled.params
    v = x[X.spd_vehicle]
    r = P.veh.wheel_radius_m
    return {
        "vehicle": 0.5 * P.veh.mass_kg * v * v,
        "wheels": 0.5 * P.veh.wheel_inertia_kgm2 * (v / r) ** 2,
        "turbine": 0.5 * P.tc.turbine_inertia_kgm2 * x[X.spd_turbine] ** 2,
        "engine": 0.5 * P.eng.inertia_kgm2 * x[X.spd_engine] ** 2,
    }


def energy_audit(res: SimResult) -> dict[str, float]:
    a = res.acc
    P = res.compiled.params
    k0, k1 = _kinetic(res, res.x0), _kinetic(res, res.x)
    d = {k: k1[k] - k0[k] for k in k0}
    e = {
        "fuel_energy_j": a[A.fuel_kg] * P.eng.lhv_jpkg,
        "engine_work_positive_j": a[A.e_engine_pos],
        "engine_work_negative_j": a[A.e_engine_neg],
        "converter_loss_j": a[A.e_converter],
        "gearbox_loss_j": a[A.e_gearbox],
        "final_drive_loss_j": a[A.e_final_drive],
        "accessory_j": a[A.e_accessory],
        "clutch_slip_loss_j": a[A.e_clutch],
        "brake_j": a[A.e_brake],
        "rolling_resistance_j": a[A.e_rolling],
        "aero_drag_j": a[A.e_aero],
        "grade_j": a[A.e_grade],
        "kinetic_vehicle_change_j": d["vehicle"],
        "rotational_change_j": d["wheels"] + d["turbine"] + d["engine"],
    }
    sinks = sum(v for k, v in e.items() if k not in ("fuel_energy_j", "engine_work_positive_j", "engine_work_negative_j"))
    residual = e["engine_work_positive_j"] + e["engine_work_negative_j"] - sinks
    e["residual_j"] = residual
    e["residual_frac"] = residual / e["engine_work_positive_j"] if e["engine_work_positive_j"] > 0 else 0.0
    return {k: float(v) for k, v in e.items()}


def loss_sign_check(res: SimResult) -> dict[str, dict[str, float]]:
    """Per dissipative term: steps where its instantaneous power was negative, and the most negative power."""
    a = res.acc
    return {name: {"negative_steps": int(a[A_NEG_N0 + i]), "most_negative_w": float(a[A_NEG_MIN0 + i])} for i, name in enumerate(LOSS_TERMS)}


SHIFT_METRICS = ("duration_s", "interruption_s", "slip_energy_j", "max_delta_acc_mps2", "peak_jerk_mps3")


def shift_records(events: np.ndarray) -> list[dict]:
    """One record per completed shift, from the kernel's EV_SHIFT_QUALITY events."""
    out = []
    for row in events[events[:, 1] == K.EV_SHIFT_QUALITY]:
        out.append(
            {
                "time_s": float(row[0]),
                "from_gear": int(row[2]),
                "to_gear": int(row[3]),
                "type": K.SHIFT_TYPE_NAMES[int(row[4])],
                **{m: float(v) for m, v in zip(SHIFT_METRICS, row[5:10])},
            }
        )
    return out


def shift_quality(recs: list[dict]) -> dict:
    """Counts and percentiles (p50, p95, max) of each shift metric per shift type (docs/model.md §8)."""
    out: dict = {}
    for kind in K.SHIFT_TYPE_NAMES:
        rs = [r for r in recs if r["type"] == kind]
        entry: dict = {"count": len(rs)}
        for m in SHIFT_METRICS:
            vals = np.array([r[m] for r in rs])
            entry[m] = {"p50": float(np.percentile(vals, 50)), "p95": float(np.percentile(vals, 95)), "max": float(vals.max())} if len(vals) else None
        out[kind] = entry
    return out


def drivability(recs: list[dict], handovers: int) -> dict:
    """A few flat figures over all shifts, for study tables next to fuel."""

    def pct(m, q):
        vals = [r[m] for r in recs]
        return float(np.percentile(vals, q)) if vals else None

    return {
        "shifts_measured": len(recs),
        "shift_duration_p50_s": pct("duration_s", 50),
        "shift_duration_p95_s": pct("duration_s", 95),
        "slip_energy_total_kj": float(j_to_kj(sum(r["slip_energy_j"] for r in recs))),
        "max_delta_acc_p95_mps2": pct("max_delta_acc_mps2", 95),
        "peak_jerk_p95_mps3": pct("peak_jerk_mps3", 95),
        "pedal_handovers": int(handovers),
    }


def target_distance_m(res: SimResult) -> float:
    P = res.compiled.params
    t_end = P.t0_s + res.duration_s
    t, v = P.cyc_t_s, P.cyc_v_mps
    tt = np.concatenate([t[t < t_end], [t_end]])
    vv = np.interp(tt, t, v)
    return float(np.sum(0.5 * (vv[1:] + vv[:-1]) * np.diff(tt)))


def summarize(res: SimResult, facts) -> dict:
    """The run's summary. ``facts``: its inputs' names and settings (``hdpt.api.RunFacts``: ``vehicle``,
    ``cycle``, ``schedule``, ``alpha_deg``, ``alpha_scale_nm_per_rpm``, ``fuel_density_kg_per_l``)."""
    a = res.acc
    P = res.compiled.params
    fuel_kg = float(a[A.fuel_kg])
    fuel_l = fuel_kg / facts.fuel_density_kg_per_l
    dist_km = m_to_km(float(res.x[X.dist]))
    e_pos = float(a[A.e_engine_pos])
    time_s = max(a[A.time_s], 1e-300)
    gears = {str(g + 1): float(round(a[A_TGEAR0 + g], 6)) for g in range(res.compiled.gear_count)}
    shifts = shift_records(res.events)
    return {
        "hdpt_version": __version__,
        "vehicle": facts.vehicle,
        "cycle": facts.cycle,
        "schedule": facts.schedule,
        "alpha_deg": float(facts.alpha_deg),
        "alpha_scale_nm_per_rpm": float(facts.alpha_scale_nm_per_rpm),
        "dt_s": float(P.dt_s),
        "stepping": {
            "mode": "adaptive" if P.adaptive == 1 else "fixed",
            "dt_long_s": float(P.coarse_steps * P.dt_s) if P.adaptive == 1 else float(P.dt_s),
            "kernel_steps": int(res.s[S.steps]),
        },
        "duration_s": float(res.duration_s),
        "fuel_kg": fuel_kg,
        "fuel_l": fuel_l,
        # per-distance figures need a distance: standing still (or nearly) is a legitimate run
        "fuel_l_per_100km": fuel_l / dist_km * 100.0 if dist_km >= MIN_DISTANCE_KM else None,
        "mpg_us": km_to_miles(dist_km) / l_to_us_gallons(fuel_l) if dist_km >= MIN_DISTANCE_KM and fuel_l > 0 else None,
        "per_distance_note": ""
        if dist_km >= MIN_DISTANCE_KM
        else f"distance {km_to_m(dist_km):.3g} m is below {km_to_m(MIN_DISTANCE_KM):g} m: no per-distance fuel figures",
        "avg_bsfc_g_per_kwh": kg_to_g(fuel_kg) / j_to_kwh(e_pos) if e_pos > 0 else 0.0,
        "distance_km": dist_km,
        "target_distance_km": m_to_km(target_distance_m(res)),
        "shift_count": int(a[A.shifts]),
        "time_in_gear_s": gears,
        "speed_error_rms_mps": float(math.sqrt(a[A.err_sq] / time_s)),
        "speed_error_max_mps": float(a[A.err_max]),
        "trace_violation_s": float(a[A.viol_s]),
        "fuel_map_outside_s": float(a[A.out_s]),
        "fuel_map_worst_point": {
            "speed_rpm": float(radps_to_rpm(a[A.out_w])),
            "torque_nm": float(a[A.out_t]),
        },
        "events_dropped": int(res.events_dropped),
        "driver": {
            "pedal_handovers": int(a[A.handovers]),
            "brake_toggles": int(a[A.brake_toggles]),
        },
        "shift_quality": shift_quality(shifts),
        "drivability": drivability(shifts, int(a[A.handovers])),
        "energy_audit": energy_audit(res),
        "loss_sign_check": loss_sign_check(res),
    }


def _shift_line(sq: dict, metric: str, fmt: str) -> str:
    """One metric over all shift types: the median of the types' medians would mislead, so per type."""
    parts = []
    for kind, entry in sq.items():
        if entry["count"] and entry[metric] is not None:
            parts.append(f"{kind.replace('_', ' ')} {fmt.format(entry[metric]['p50'])} / {fmt.format(entry[metric]['max'])}")
    return "; ".join(parts) or "no shifts"


def format_table(s: dict) -> str:
    """The summary as an aligned text table for the terminal."""
    e = s["energy_audit"]
    rows = [
        ("vehicle / cycle / schedule", f"{s['vehicle']} / {s['cycle']} / {s['schedule']}"),
        ("throttle slope α", f"{s['alpha_deg']:g}° (scale {s['alpha_scale_nm_per_rpm']:g} N·m/rpm)"),
        ("step / duration", f"{s_to_ms(s['dt_s']):g} ms / {s['duration_s']:.1f} s"),
        (
            "stepping",
            f"{s['stepping']['mode']}"
            + (
                f", {s_to_ms(s['stepping']['dt_long_s']):g} ms long steps ({s['stepping']['kernel_steps']:,} kernel steps)"
                if s["stepping"]["mode"] == "adaptive"
                else ""
            ),
        ),
        ("fuel", f"{s['fuel_kg']:.4f} kg = {s['fuel_l']:.3f} L"),
        (
            "fuel economy",
            f"{s['fuel_l_per_100km']:.2f} L/100 km = {s['mpg_us']:.2f} mpg (US)"
            if s["fuel_l_per_100km"] is not None and s["mpg_us"] is not None
            else s["per_distance_note"] or "n/a",
        ),
        ("average BSFC", f"{s['avg_bsfc_g_per_kwh']:.1f} g/kWh"),
        ("distance (target)", f"{s['distance_km']:.3f} km ({s['target_distance_km']:.3f} km)"),
        ("shifts", str(s["shift_count"])),
        ("shift duration p50 / max", _shift_line(s["shift_quality"], "duration_s", "{:.2f} s")),
        ("shift |Δa| p50 / max", _shift_line(s["shift_quality"], "max_delta_acc_mps2", "{:.2f} m/s²")),
        (
            "pedal hand-overs",
            f"{s['driver']['pedal_handovers']} foot moves between pedals; the brake was applied or released {s['driver']['brake_toggles']} times",
        ),
        ("time in gear", ", ".join(f"{g}: {t:.0f} s" for g, t in s["time_in_gear_s"].items())),
        ("speed error rms / max", f"{s['speed_error_rms_mps']:.3f} / {s['speed_error_max_mps']:.3f} m/s"),
        ("outside ±2 mph / ±1 s", f"{s['trace_violation_s']:.1f} s"),
        ("outside fuel map", f"{s['fuel_map_outside_s']:.1f} s"),
        ("engine work + / −", f"{j_to_kwh(e['engine_work_positive_j']):.3f} / {j_to_kwh(e['engine_work_negative_j']):.3f} kWh"),
        ("accessories", f"{j_to_kwh(e['accessory_j']):.3f} kWh"),
        ("energy residual", f"{e['residual_j']:.3g} J ({frac_to_pct(e['residual_frac']):.2e} % of positive engine work)"),
        ("negative-loss steps", ", ".join(f"{k}: {v['negative_steps']}" for k, v in s["loss_sign_check"].items() if v["negative_steps"]) or "none"),
    ]
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k.ljust(w)}  {v}" for k, v in rows)


def flat_figures(d: dict, prefix: str = "", lists_as_json: bool = False) -> dict[str, Any]:
    """A summary's figures under dotted keys (``drivability.peak_jerk_p95_mps3``); lists are left out, or kept as
    JSON text with ``lists_as_json`` (a table cell)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flat_figures(v, key + ".", lists_as_json))
        elif isinstance(v, bool | int | float | str) or v is None:
            out[key] = v
        elif lists_as_json and isinstance(v, list | tuple):
            out[key] = json.dumps(v)
    return out


def diff_summaries(a: dict, b: dict) -> list[dict[str, Any]]:
    """Figure by figure, A against B: every key of either summary (nested keys dotted), both values, and
    for numbers the change B − A and the relative change (B − A) / |A| (None where A is 0 or either is missing)."""
    fa, fb = flat_figures(a), flat_figures(b)
    keys = list(fa) + [k for k in fb if k not in fa]
    rows = []
    for k in keys:
        va, vb = fa.get(k), fb.get(k)
        num = all(isinstance(v, int | float) and not isinstance(v, bool) for v in (va, vb))
        try:
            delta = float(vb) - float(va) if num else None  # type: ignore[arg-type]
            rel = delta / abs(float(va)) if delta is not None and va != 0 else None  # type: ignore[arg-type]
        except OverflowError:  # an integer beyond any float: no change can be given
            delta = rel = None
        if delta is not None and not math.isfinite(delta):
            delta = rel = None  # --json must stay JSON (no NaN or infinity)
        elif rel is not None and not math.isfinite(rel):
            rel = None
        rows.append({"key": k, "a": va, "b": vb, "change": delta, "rel_change": rel, "same": va == vb})
    return rows
