"""``hdpt import fastsim``: a FASTSim 3 conventional vehicle (``.yaml`` or ``.json``) as an hdpt vehicle file.

FASTSim (NREL's quasi-static simulator) describes a vehicle by its chassis and a power-based
powertrain; a conventional one (``pt_type: Conv``) has

* ``chassis``: ``drag_coef`` × ``frontal_area_square_meters``, ``wheel_rr_coef``,
  ``wheel_radius_meters``, ``wheel_inertia_kilogram_square_meters`` per wheel × ``num_wheels``;
* ``mass_kilograms`` (the whole vehicle), ``pwr_aux_base_watts`` (accessories);
* ``pt_type.Conv.fc`` (the engine): ``pwr_out_max_watts``, ``pwr_idle_fuel_watts`` and
  ``eff_interp_from_pwr_out`` — efficiency against the fraction of maximum power, with no speed;
* ``pt_type.Conv.transmission.eff_interp``: one efficiency for the whole driveline.

What FASTSim does not have — engine speeds and torques, gears, torque converter, clutches, throttle
table, driver — comes from a template vehicle (``--template``, default the shipped hd16t), and is
named in the file's ``provenance`` and in the report. The template's engine is scaled in torque to
FASTSim's maximum power (its speeds kept), its fuel map rebuilt from FASTSim's efficiency curve
(fuel power = output power / η(P/P_max), the idle fuel power at zero output: the same at every
speed, as in FASTSim), its converter scaled with the torque so that the stall speed stays, and its
final drive scaled with the wheel radius so that engine speed over vehicle speed stays.
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any, Callable

import numpy as np

from hdpt.config.yaml_io import json_key_lines, load_yaml, read_limited
from hdpt.errors import ConfigError, UsageError
from hdpt.vecto import Imported, assemble, load_template, safe_name

MAX_BYTES = 2 * 1024 * 1024
MIN_EFFICIENCY = 0.01  # of an engine's efficiency curve above zero power
MAX_TEXT = 200  # characters of a FASTSim name carried into texts
DEFAULTS_NOTE = "not in FASTSim, from the template vehicle"


def _err(path: Path, msg: str) -> UsageError:
    return UsageError(f"{path}: {msg}")


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict:
    out: dict = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"duplicate key {k!r}")
        out[k] = v
    return out


class _Doc:
    """The parsed file with the line of each key (YAML) for errors that name file, line and key path."""

    def __init__(self, path: Path):
        self.path = path
        self.line_of: Callable[[tuple], int | None] = lambda loc: None
        if path.suffix.lower() == ".json":
            try:
                raw = read_limited(path, "FASTSim vehicle file", MAX_BYTES)
            except ValueError as exc:
                raise UsageError(str(exc)) from None
            try:
                text = raw.decode("utf-8-sig")  # a byte-order mark, as some Windows editors write, is not content
                self.data = json.loads(text, object_pairs_hook=_no_duplicates)
                self.line_of = json_key_lines(text)
            except UnicodeDecodeError:
                raise _err(path, "not UTF-8 text (a FASTSim vehicle is YAML or JSON)") from None
            except json.JSONDecodeError as exc:
                raise ConfigError(str(path), [("", exc.lineno, f"not valid JSON: {exc.msg}")]) from None
            except (ValueError, RecursionError) as exc:
                raise _err(path, f"not valid JSON ({str(exc)[:80] if isinstance(exc, ValueError) else 'nested too deeply'})") from None
        else:
            loaded = load_yaml(path)  # size limit, alias bombs, duplicate keys, line numbers
            self.data, self.line_of = loaded.data, loaded.line_of
        if not isinstance(self.data, dict):
            raise ConfigError(str(path), [("", 1, "expected a FASTSim vehicle (a mapping with chassis, pt_type and mass_kilograms)")])

    def error(self, keys: str, msg: str) -> ConfigError:
        return ConfigError(str(self.path), [(keys, self.line_of(tuple(keys.split("."))), msg)])

    def get(self, keys: str) -> Any:
        cur: Any = self.data
        for k in keys.split("."):
            if not isinstance(cur, dict) or k not in cur:
                raise self.error(keys, "missing (a FASTSim 3 vehicle file has it)")
            cur = cur[k]
        return cur

    def num(self, keys: str, *, lo: float, hi: float, strict: bool = False, whole: bool = False) -> float:
        """The number at ``keys`` within lo … hi (``strict``: both ends excluded, as hdpt's own bounds are)."""
        v = self.get(keys)
        try:
            f = float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan
        except OverflowError:
            f = math.inf
        if not math.isfinite(f):
            raise self.error(keys, f"expected a number, got {str(v)[:40]!r}")
        if (f <= lo or f >= hi) if strict else (f < lo or f > hi):
            raise self.error(keys, f"{f:g} is outside {lo:g} … {hi:g}" + (" (ends excluded)" if strict else ""))
        if whole and f != int(f):
            raise self.error(keys, f"{f:g}: expected a whole number")
        return f


def _curve(doc: _Doc, keys: str) -> tuple[np.ndarray, np.ndarray]:
    """FASTSim's 1-D interpolator (``data.grid[0]``, ``data.values``) as two arrays, checked."""
    body = doc.get(keys)
    try:
        rows, values = body["data"]["grid"], body["data"]["values"]
        if not isinstance(rows, list) or len(rows) != 1 or not isinstance(rows[0], list) or not isinstance(values, list):
            raise TypeError
        if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in rows[0] + values):
            raise TypeError
        grid = np.asarray(rows[0], float)
        vals = np.asarray(values, float)
    except (KeyError, IndexError, TypeError, ValueError, OverflowError):
        raise doc.error(keys, "expected FASTSim's 1-D interpolator: data.grid (one list) and data.values, of numbers") from None
    if grid.shape != vals.shape or len(grid) < 2:
        raise doc.error(keys, "grid and values must be two equally long lists (2 points at least)")
    if not (np.all(np.isfinite(grid)) and np.all(np.isfinite(vals))) or np.any(np.diff(grid) <= 0):
        raise doc.error(keys, "the grid must be finite and increasing, the values finite")
    if grid[0] != 0.0 or abs(grid[-1] - 1.0) > 1e-9 or np.any(vals < 0) or np.any(vals > 1):
        raise doc.error(keys, "expected efficiencies in [0, 1] over power fractions from 0 to 1")
    if np.any(vals[1:] < MIN_EFFICIENCY):
        raise doc.error(keys, f"an efficiency below {MIN_EFFICIENCY:g} above zero power: not an engine (FASTSim's curves are 0 only at zero power)")
    return grid, vals


def _engine(doc: _Doc, tmpl: dict, lhv_mj_per_kg: float, notes: list[str]) -> tuple[dict, float]:
    fc = "pt_type.Conv.fc"
    path = doc.path
    p_max = doc.num(f"{fc}.pwr_out_max_watts", lo=1e3, hi=5e6, strict=True)
    p_idle = doc.num(f"{fc}.pwr_idle_fuel_watts", lo=0.0, hi=1e6)
    frac, eff = _curve(doc, f"{fc}.eff_interp_from_pwr_out")
    eng = copy.deepcopy(tmpl["engine"])
    scale = p_max / 1000.0 / float(eng["rated_power_kw"])
    lhv = lhv_mj_per_kg * 1e6
    fl_n = np.asarray(eng["full_load"]["speed_rpm"], float)
    fl_t = np.asarray(eng["full_load"]["torque_nm"], float) * scale
    mot_t = np.asarray(eng["motoring"]["torque_nm"], float) * scale
    speeds = np.asarray(eng["fuel_map"]["speed_rpm"], float)
    torques = np.linspace(0.0, math.ceil(fl_t.max() * 1.1 / 10.0) * 10.0, 25)
    grid = np.empty((len(speeds), len(torques)))
    eff_pos = float(eff[eff > 0].min())
    for i, n in enumerate(speeds):
        p_out = torques * n * math.pi / 30.0
        e = np.interp(np.minimum(p_out / p_max, frac[-1]), frac, eff)
        fuel_w = np.where(p_out > 0, p_out / np.maximum(e, eff_pos), p_idle)
        grid[i] = np.maximum(fuel_w, p_idle) / lhv * 1000.0  # W → g/s of the template's fuel
    grid = np.maximum.accumulate(grid, axis=1)
    eng.update(
        {
            "source": (
                f"Imported from FASTSim {path.name}: maximum power {p_max / 1000:g} kW; the template's full-load and motoring "
                f"torque × {scale:.5f} on its speeds (FASTSim's engine has no speed); fuel map from FASTSim's efficiency against "
                f"the power fraction and its idle fuel power {p_idle:g} W, the same at every speed"
            ),
            "rated_power_kw": p_max / 1000.0,
            "inertia_kgm2": round(float(eng["inertia_kgm2"]) * scale, 4),
            "full_load": {"speed_rpm": fl_n.tolist(), "torque_nm": fl_t.round(3).tolist()},
            "motoring": {"speed_rpm": list(eng["motoring"]["speed_rpm"]), "torque_nm": mot_t.round(3).tolist()},
            "fuel_map": {
                "source": f"FASTSim {path.name}: fuel power = T·ω / η(T·ω / {p_max:g} W), at least the idle fuel power; g/s with the template's heating value",
                "speed_rpm": speeds.tolist(),
                "torque_nm": torques.round(3).tolist(),
                "fuel_g_per_s": grid.round(6).tolist(),
            },
        }
    )
    if "pwr_aux_base_watts" in doc.data:
        aux = doc.num("pwr_aux_base_watts", lo=0.0, hi=1e5)
        eng["accessory_load"] = {"source": f"FASTSim {path.name} pwr_aux_base_watts, constant over speed", "power_kw": [aux / 1000.0]}
    else:
        notes.append(f"accessory load: {DEFAULTS_NOTE} (the file has no pwr_aux_base_watts)")
    if "torque_time_constant" in eng:
        eng["torque_time_constant"]["source"] = f"The template's torque lag, unscaled ({DEFAULTS_NOTE})"
    notes.append(
        f"engine speeds (idle {eng['idle_speed_rpm']:g}, rated {eng['rated_speed_rpm']:g} rpm), torque lag and inertia (× {scale:.3f}): "
        f"{DEFAULTS_NOTE} (FASTSim's engine is a power and an efficiency curve): a {p_max / 1000:g} kW engine with the template's speeds"
    )
    notes.append(
        f"fuel density and heating value: the template's ({lhv_mj_per_kg:g} MJ/kg): litres, L/100 km and mpg are of that fuel, "
        "compare fuel energy (kg × heating value) with FASTSim's"
    )
    if p_idle == 0:
        notes.append("idle fuel power 0 in FASTSim: the fuel map burns nothing at zero torque")
    return eng, scale


def import_fastsim(path: str | Path, *, template: str = "hd16t", name: str | None = None) -> Imported:
    """Read a FASTSim 3 vehicle (YAML, or JSON from ``Vehicle.to_json``) into hdpt's vehicle and schedule dicts."""
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"{p}: " + ("not a regular file" if p.exists() else "no such file"))
    if p.suffix.lower() not in (".yaml", ".yml", ".json"):
        raise UsageError(f"{p}: expected a FASTSim 3 vehicle file (.yaml or .json)")
    doc = _Doc(p)
    pt = doc.get("pt_type")
    kinds = list(pt) if isinstance(pt, dict) else []
    if kinds != ["Conv"]:
        what = ", ".join(str(k) for k in kinds) if kinds else repr(str(pt)[:40])
        raise doc.error("pt_type", f"{what}: hdpt simulates a conventional powertrain (pt_type: Conv); hybrids and EVs are not imported")
    notes: list[str] = []
    tpath, tmpl, template_model = load_template(template)
    engine, scale = _engine(doc, tmpl, template_model.engine.fuel_lhv_mj_per_kg, notes)
    ignored = [k for k in ("cabin", "hvac") if doc.data.get(k) not in (None, "None")]
    fc_body = (doc.data.get("pt_type") or {}).get("Conv", {}).get("fc", {})
    if isinstance(fc_body, dict) and fc_body.get("thrml") not in (None, "None"):
        ignored.append("pt_type.Conv.fc.thrml")
    if ignored:
        notes.append(f"not imported: FASTSim's {', '.join(ignored)} (thermal models, cabin and HVAC: hdpt has none)")
    ch = "chassis"
    radius = doc.num(f"{ch}.wheel_radius_meters", lo=0.2, hi=1.0, strict=True)
    n_wheels = doc.num(f"{ch}.num_wheels", lo=2, hi=64, whole=True)
    drag_area = doc.num(f"{ch}.drag_coef", lo=0.0, hi=3.0, strict=True) * doc.num(f"{ch}.frontal_area_square_meters", lo=0.1, hi=30.0)
    if drag_area >= 20.0:
        raise doc.error(f"{ch}.drag_coef", f"drag coefficient × frontal area = {drag_area:g} m²: hdpt takes below 20 m²")
    wheel_inertia = doc.num(f"{ch}.wheel_inertia_kilogram_square_meters", lo=0.0, hi=500.0) * n_wheels
    if wheel_inertia >= 1000.0:
        raise doc.error(f"{ch}.wheel_inertia_kilogram_square_meters", f"× num_wheels = {wheel_inertia:g} kg·m²: hdpt takes below 1000")
    body = copy.deepcopy(tmpl["body"])
    body.update(
        {
            "source": f"FASTSim {p.name}: mass_kilograms, drag_coef × frontal area, wheel_rr_coef, wheel radius and inertia; brake: {DEFAULTS_NOTE}",
            "mass_kg": doc.num("mass_kilograms", lo=500.0, hi=1e5, strict=True),
            "rolling_resistance_coefficient": doc.num(f"{ch}.wheel_rr_coef", lo=0.0, hi=0.05, strict=True),
            "drag_area_m2": drag_area,
            "wheel_radius_m": radius,
            "wheel_inertia_kgm2": wheel_inertia,
        }
    )
    trans_eff = doc.get("pt_type.Conv.transmission.eff_interp")
    if isinstance(trans_eff, dict):
        _, vals = _curve(doc, "pt_type.Conv.transmission.eff_interp")
        eta = float(np.mean(vals))
        if eta <= 0.5:
            raise doc.error("pt_type.Conv.transmission.eff_interp", f"mean efficiency {eta:g}: hdpt's gears take above 0.5")
        notes.append(f"transmission efficiency: FASTSim's curve taken at its mean {eta:.4f}")
    elif isinstance(trans_eff, (int, float)) and not isinstance(trans_eff, bool):
        eta = doc.num("pt_type.Conv.transmission.eff_interp", lo=0.5, hi=1.0 + 1e-12, strict=True)
    else:
        raise doc.error("pt_type.Conv.transmission.eff_interp", "expected an efficiency")
    gearbox = copy.deepcopy(tmpl["gearbox"])
    for g in gearbox["gears"]:
        g["efficiency"] = eta
    gearbox["source"] = (
        f"The template {tpath.name}'s gear ratios, clutches, friction packs, shift settings and pressure profiles ({DEFAULTS_NOTE}); "
        f"every gear's efficiency is FASTSim {p.name}'s transmission efficiency {eta:g}"
    )
    final = copy.deepcopy(tmpl["final_drive"])
    r_scale = radius / float(tmpl["body"]["wheel_radius_m"])
    final["side_ratio"] = round(float(final["side_ratio"]) * r_scale, 6)
    final["efficiency"] = 1.0
    conv = copy.deepcopy(tmpl["torque_converter"])
    if conv.get("capacity_form") == "reference_torque":
        conv["input_torque_at_reference_nm"] = [round(v * scale, 4) for v in conv["input_torque_at_reference_nm"]]
        conv["source"] = (
            f"The template {tpath.name}'s converter ({DEFAULTS_NOTE}): its torque ratio, and its reference torque × {scale:.5f} "
            "with the engine's torque, so that full-throttle stall stays at the template's engine speed"
        )
        notes.append(f"torque converter: {DEFAULTS_NOTE}, its capacity scaled with the engine torque (× {scale:.3f})")
    else:
        notes.append(f"torque converter: {DEFAULTS_NOTE}, unscaled (its capacity form is {conv.get('capacity_form')})")
    notes.append(
        f"gears, clutches and shift pressure profiles: {DEFAULTS_NOTE}; every gear's efficiency is FASTSim's transmission efficiency "
        f"{eta:g} and the final drive's 1 (FASTSim has one driveline efficiency); final drive side ratio × {r_scale:.4f} with the wheel radius"
    )
    notes.append(f"brake capability, driver, throttle table (α) and idle governor: {DEFAULTS_NOTE}")
    own = doc.data.get("name")
    vname = safe_name(name or (own if isinstance(own, str) and own else p.stem), "fastsim_vehicle")
    return assemble(
        p,
        tpath,
        tmpl,
        vname,
        f"Imported from the FASTSim vehicle {p.name} ({own[:MAX_TEXT] if isinstance(own, str) else ''}) by hdpt import fastsim",
        f"FASTSim 3 data from {p.name} (FASTSim: © Alliance for Energy Innovation, LLC (NREL), Apache-2.0). "
        f"Template for what FASTSim does not describe: {tpath.name}. ",
        notes,
        {"engine": engine, "torque_converter": conv, "gearbox": gearbox, "final_drive": final, "body": body},
        "hdpt import fastsim",
    )
