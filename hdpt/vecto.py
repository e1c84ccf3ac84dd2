"""``hdpt import vecto``: a VECTO job (``.vecto``) or vehicle (``.vveh``) as an hdpt vehicle file.

VECTO (the European Commission's vehicle energy consumption tool) describes a truck in JSON
component files that point at CSV tables:

* ``.vecto`` (job): ``VehicleFile``, ``EngineFile``, ``GearboxFile``;
* ``.vveh`` (vehicle): ``CurbWeight``, ``CurbWeightExtra``, ``Loading``, ``CdA`` (or ``Cd`` ×
  ``CrossSecArea``), ``rdyn`` (mm; 0 in declaration mode: from the tyre), ``AxleConfig.Axles``
  (``Inertia`` per wheel, ``RRCISO``, ``AxleWeightShare``, ``TwinTyres``, ``Wheels``);
* ``.veng`` (engine): ``IdlingSpeed``, ``Inertia``, ``RatedPower``, ``RatedSpeed``,
  ``FullLoadCurve`` (``.vfld``: speed, full-load torque, motoring torque[, PT1]) and the fuel map
  (``Fuels[0].FuelMap`` or ``FuelMap``; ``.vmap``: speed, torque, g/h);
* ``.vgbx`` (gearbox): ``Gears`` (the first is the axle), each ``Ratio`` with ``Efficiency`` or a
  ``LossMap`` (``.vtlm``: input speed, input torque, torque loss), and ``TorqueConverter.File``
  (``.vtcc``: speed ratio, torque ratio, input torque at ``RefRPM``).

What VECTO does not have is taken from a template vehicle (``--template``, default the shipped
hd16t) and named in the file's ``provenance`` and in the report: the clutch pistons, friction
packs and shift pressure profiles, the throttle table (α) and idle governor, the engine torque
lag where the ``.vfld`` has no PT1 column, the accessory load, the driver and the brake. Engine
map, converter, gear ratios and losses, axle, tyres, mass and aerodynamics are VECTO's.
"""

from __future__ import annotations

import copy
import csv
import io
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

from hdpt.config import Vehicle, load_vehicle, resolve_file
from hdpt.config.base import SCHEMA_VERSION
from hdpt.config.yaml_io import json_key_lines, read_limited
from hdpt.errors import ConfigError, OutputError, UsageError

MAX_JSON_BYTES = 2 * 1024 * 1024
# each shift swaps one clutch; gears 1..6 of an Allison-type 6-speed (two rotating clutches C1, C2 and
# three brakes C3-C5), whose first gears also serve 2-, 3-, 4- and 5-speed boxes
CLUTCH_PATTERN = [("C1", "C5"), ("C1", "C4"), ("C1", "C3"), ("C1", "C2"), ("C2", "C3"), ("C2", "C4")]
DEFAULTS_NOTE = "not in VECTO, from the template vehicle"


@dataclass
class Imported:
    vehicle: dict
    schedule: dict
    name: str
    notes: list[str] = field(default_factory=list)


_LINES: dict[Path, Callable[[tuple], int | None]] = {}  # the line of each key of the VECTO JSON files read


def _err(path: Path, msg: str, key: str | None = None) -> UsageError | ConfigError:
    """An error of a VECTO file; with ``key`` (a path under ``Body``, dotted) also its line."""
    if key is None or path not in _LINES:
        return UsageError(f"{path}: {msg}")
    loc = ("Body", *(int(k) if k.isdigit() else k for k in key.split(".")))
    return ConfigError(str(path), [(".".join(str(k) for k in loc), _LINES[path](loc), msg)])


def _json(path: Path) -> dict:
    try:
        raw = read_limited(path, "VECTO file", MAX_JSON_BYTES)
    except (ConfigError, ValueError, OSError) as exc:
        raise UsageError(str(exc)) from None
    try:
        text = raw.decode("utf-8-sig")
        doc = json.loads(text)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise _err(path, f"not a VECTO JSON file ({type(exc).__name__}: {str(exc)[:80]})") from None
    _LINES[path] = json_key_lines(text)
    if not isinstance(doc, dict) or not isinstance(doc.get("Body"), dict):
        raise _err(path, "not a VECTO component file: no 'Body' object")
    return doc["Body"]


def _table(path: Path, ncols: int, what: str) -> np.ndarray:
    """A VECTO CSV table: an optional header line, ``#`` comments, the first ``ncols`` columns as numbers."""
    try:
        text = read_limited(path, f"VECTO {what}").decode("utf-8-sig")
    except (ConfigError, ValueError, OSError) as exc:
        raise UsageError(str(exc)) from None
    except UnicodeDecodeError:
        raise _err(path, f"the {what} is not UTF-8 text") from None
    rows: list[list[float]] = []
    first = True
    for lineno, row in enumerate(csv.reader(io.StringIO(text)), start=1):
        cells = [c.strip() for c in row]
        if not cells or not cells[0] or cells[0].startswith("#"):
            continue
        header, first = first, False
        try:
            vals = [float(c) for c in cells[:ncols]]
        except ValueError:
            if header:
                continue  # the header line
            raise _err(path, f"line {lineno}: expected {ncols} numbers") from None
        if len(vals) < ncols or not all(math.isfinite(v) for v in vals):
            raise _err(path, f"line {lineno}: expected {ncols} finite numbers")
        rows.append(vals)
    if len(rows) < 2:
        raise _err(path, f"the {what} has fewer than two rows")
    return np.array(rows)


def _file(base: Path, ref: Any, what: str, owner: Path) -> Path:
    if not isinstance(ref, str) or not ref.strip() or ref.strip() == "<NOFILE>":
        raise _err(owner, f"names no {what} file")
    p = Path(ref.strip().replace("\\", "/"))
    if p.is_absolute() or ".." in p.parts:
        raise _err(owner, f"{what} file {ref!r} must be a relative path within the job's folder")
    full = base / p
    if not full.is_file():
        raise _err(owner, f"{what} file {ref!r} not found (looked for {full})")
    return full


def _num(body: dict, key: str, owner: Path, *, lo: float = -math.inf, hi: float = math.inf, at: str | None = None) -> float:
    """``body[key]`` as a number within lo … hi; ``at``: the key's path under Body, if not ``key``."""
    v: Any = body.get(key)
    try:
        x = float(v)  # VECTO writes some numbers as strings ("Displacement": "7700")
    except (TypeError, ValueError):
        raise _err(owner, f"{key} is missing or not a number", at or key) from None
    if not (math.isfinite(x) and lo <= x <= hi):
        raise _err(owner, f"{key} = {v!r} is outside {lo:g} … {hi:g}", at or key)
    return x


def safe_name(name: str, fallback: str = "vecto_vehicle") -> str:
    """A vehicle name fit for a file name: letters, digits, ``_ . -``, at most 64 characters."""
    s = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_.-")
    return (s or fallback)[:64]


def _clean(obj: Any) -> Any:
    """The imported dicts with every text valid UTF-8 (a file name's undecodable bytes arrive as lone
    surrogates, which YAML writes but no YAML reader takes back)."""
    if isinstance(obj, str):
        return obj.encode("utf-8", "replace").decode("utf-8")
    if isinstance(obj, dict):
        return {_clean(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    return obj


def has_csv_tables(doc: Any) -> bool:
    """Does a vehicle document keep any of its tables in a CSV file (``csv:``)?"""
    if isinstance(doc, dict):
        return "csv" in doc or any(has_csv_tables(v) for v in doc.values())
    if isinstance(doc, list):
        return any(has_csv_tables(v) for v in doc)
    return False


def load_template(template: str) -> tuple[Path, dict, Vehicle]:
    """The template vehicle: its file, its YAML as written and its validated model. Refused if a table
    of it lies in a CSV file (the imported vehicle is written elsewhere and could not find it)."""
    tpath = resolve_file(template, "vehicle")
    model = load_vehicle(tpath)  # a valid vehicle (and a file safe to parse) before its text is used
    tmpl: dict = yaml.safe_load(tpath.read_text())
    if has_csv_tables(tmpl):
        raise UsageError(f"{tpath}: a template whose tables lie in CSV files (csv:) cannot be copied into an import; write them inline")
    return tpath, tmpl, model


def _engine(veng: Path, notes: list[str], template: dict) -> dict:
    b = _json(veng)
    base = veng.parent
    fld_ref = b.get("FullLoadCurve")
    if fld_ref is None and isinstance(b.get("FullLoadCurves"), list) and b["FullLoadCurves"]:
        fld_ref = b["FullLoadCurves"][0].get("Path")
    fld_path = _file(base, fld_ref, "full-load curve (.vfld)", veng)
    fuels = b.get("Fuels")
    map_ref = fuels[0].get("FuelMap") if isinstance(fuels, list) and fuels and isinstance(fuels[0], dict) else b.get("FuelMap")
    map_path = _file(base, map_ref, "fuel map (.vmap)", veng)
    fuel_type = fuels[0].get("FuelType", "DieselCI") if isinstance(fuels, list) and fuels and isinstance(fuels[0], dict) else "DieselCI"
    if fuel_type not in ("DieselCI", "Diesel", ""):
        notes.append(f"fuel type {fuel_type}: hdpt's density and heating value are diesel's (template) — set fuel_density_kg_per_l and fuel_lhv_mj_per_kg")
    idle = _num(b, "IdlingSpeed", veng, lo=200, hi=1500)
    inertia = _num(b, "Inertia", veng, lo=0.01, hi=100)
    fld = _table(fld_path, 3, "full-load curve")
    pt1: np.ndarray | None = None
    try:
        fld4 = _table(fld_path, 4, "full-load curve")  # an older .vfld: a PT1 column too
        pt1 = fld4[:, 3]
    except UsageError:
        pass
    order = np.argsort(fld[:, 0], kind="stable")
    n, t_full, t_mot = fld[order, 0], fld[order, 1], fld[order, 2]
    if pt1 is not None:
        pt1 = pt1[order]
    if np.any(np.diff(n) <= 0):
        raise _err(fld_path, "engine speeds must be distinct")
    if n[0] > idle + 1e-9:
        raise _err(fld_path, f"the curve starts at {n[0]:g} rpm, above the idle speed {idle:g} rpm")
    keep = n >= idle - 1e-9
    n, t_full, t_mot = n[keep], t_full[keep], t_mot[keep]
    pt1 = pt1[keep] if pt1 is not None else None
    if t_full[-1] > 0:
        # VECTO's curve may end before the governor cuts the torque: hdpt's must reach 0 N·m at high idle
        n_hi = n[-1] * 1.05
        notes.append(f"full-load curve ends at {n[-1]:g} rpm with {t_full[-1]:g} N·m: a governor droop to 0 N·m at {n_hi:g} rpm was added")
        n, t_full, t_mot = np.append(n, n_hi), np.append(t_full, 0.0), np.append(t_mot, t_mot[-1])
        pt1 = np.append(pt1, pt1[-1]) if pt1 is not None else None
    power_w = t_full * n * math.pi / 30
    rated_power_w = float(b["RatedPower"]) if _finite(b.get("RatedPower")) else float(power_w.max())
    rated_speed = float(b["RatedSpeed"]) if _finite(b.get("RatedSpeed")) else float(n[int(np.argmax(power_w))])
    fmap = _fuel_map(_table(map_path, 3, "fuel map"), map_path, float(t_full.max()))
    eng = copy.deepcopy(template["engine"])
    eng.update(
        {
            "source": f"Imported from VECTO {veng.name} ({b.get('ModelName', '')}): full load and motoring from {fld_path.name}, fuel map from {map_path.name}",
            "idle_speed_rpm": idle,
            "rated_speed_rpm": min(rated_speed, float(n[-1]) - 1.0),
            "rated_power_kw": rated_power_w / 1000.0,
            "inertia_kgm2": inertia,
            "stall_speed_rpm": round(0.5 * idle, 1),
            "full_load": {"speed_rpm": n.tolist(), "torque_nm": t_full.tolist()},
            "motoring": {"speed_rpm": n.tolist(), "torque_nm": np.minimum(t_mot, -1e-3).tolist()},
            "fuel_map": fmap,
        }
    )
    if pt1 is not None:
        eng["torque_time_constant"] = {"source": f"VECTO PT1 of {fld_path.name}", "speed_rpm": n.tolist(), "time_constant_s": np.maximum(pt1, 0.01).tolist()}
    else:
        notes.append(f"engine torque lag (torque_time_constant): {DEFAULTS_NOTE}")
        tc = eng["torque_time_constant"]
        lo, hi = float(n[0]), float(n[-1])
        sp = np.asarray(tc["speed_rpm"], float)
        eng["torque_time_constant"] = {
            "source": "Template's PT1 time constants, stretched onto this engine's speed range (not in VECTO's declaration .vfld)",
            "speed_rpm": (lo + (sp - sp[0]) / (sp[-1] - sp[0]) * (hi - lo)).tolist(),
            "time_constant_s": tc["time_constant_s"],
        }
    notes.append(f"stall_speed_rpm = half the idle speed ({0.5 * idle:g} rpm); accessory_load, fuel density and heating value: {DEFAULTS_NOTE}")
    return eng


def _finite(v: Any) -> bool:
    try:
        return math.isfinite(float(v)) and float(v) > 0
    except (TypeError, ValueError):
        return False


def _fuel_map(pts: np.ndarray, path: Path, t_max: float) -> dict:
    """VECTO's scattered (speed, torque, g/h) points as hdpt's speed × torque grid from 0 N·m: per speed of
    the map, linear in torque through that speed's points (extrapolated linearly above the last one)."""
    speeds = np.unique(pts[:, 0])
    if len(speeds) < 2:
        raise _err(path, "the fuel map needs points at two engine speeds at least")
    torques = np.linspace(0.0, math.ceil(t_max * 1.1 / 50.0) * 50.0, 25)
    grid = np.empty((len(speeds), len(torques)))
    for i, s in enumerate(speeds):
        row = pts[pts[:, 0] == s]
        row = row[np.argsort(row[:, 1])]
        tq, fc = row[:, 1], row[:, 2]
        if len(tq) < 2 or np.any(np.diff(tq) <= 0):
            raise _err(path, f"at {s:g} rpm the fuel map needs two distinct torques at least")
        g = np.interp(torques, tq, fc)
        hi = torques > tq[-1]
        slope = (fc[-1] - fc[-2]) / (tq[-1] - tq[-2])
        g[hi] = fc[-1] + slope * (torques[hi] - tq[-1])
        lo = torques < tq[0]
        g[lo] = fc[0]
        grid[i] = np.maximum(g, 0.0) / 3600.0  # g/h → g/s
    grid = np.maximum.accumulate(grid, axis=1)  # fuel never falls with torque at one speed
    return {
        "source": f"VECTO {path.name} ({len(pts)} points, g/h) on a grid: per speed linear in torque, extrapolated above the map",
        "speed_rpm": speeds.tolist(),
        "torque_nm": torques.tolist(),
        "fuel_g_per_s": grid.round(6).tolist(),
    }


def _efficiency(gear: dict, base: Path, owner: Path, t_in_nm: float, notes: list[str], label: str) -> float:
    if gear.get("Efficiency") not in (None, ""):
        try:
            eta = float(gear["Efficiency"])
        except (TypeError, ValueError):
            raise _err(owner, f"{label}: Efficiency {gear['Efficiency']!r} is not a number") from None
    else:
        lm = _table(_file(base, gear.get("LossMap"), f"{label} loss map (.vtlm)", owner), 3, "loss map")
        pos = lm[lm[:, 1] > 0]
        if not len(pos):
            raise _err(owner, f"{label}: its loss map has no point with positive input torque")
        # the loss at 1,200 rpm and the engine's maximum torque (nearest points of the map), as an efficiency
        d = np.hypot((pos[:, 0] - 1200.0) / 1000.0, (pos[:, 1] - t_in_nm) / max(t_in_nm, 1.0))
        k = int(np.argmin(d))
        eta = float(1.0 - pos[k, 2] / pos[k, 1])
        notes.append(f"{label}: efficiency {eta:.4f} from its loss map at {pos[k, 0]:g} rpm, {pos[k, 1]:g} N·m (hdpt's gear efficiency is one number)")
    if not 0.5 < eta <= 1.0:
        raise _err(owner, f"{label}: efficiency {eta:g} is outside (0.5, 1]")
    return eta


def _gearbox(vgbx: Path, notes: list[str], template: dict, t_max: float) -> tuple[dict, dict, dict]:
    b = _json(vgbx)
    base = vgbx.parent
    gears = b.get("Gears")
    if not isinstance(gears, list) or len(gears) < 3:
        raise _err(vgbx, "Gears must list the axle and at least two gears")
    tc = b.get("TorqueConverter") or {}
    if not isinstance(tc, dict) or not tc.get("Enabled", False):
        raise _err(
            vgbx,
            f"GearboxType {b.get('GearboxType')!r} has no torque converter: hdpt models an automatic gearbox with a converter "
            "(import an AT job, or add a converter to the vehicle file by hand)",
        )
    axle = gears[0]
    axle_ratio = _num(axle, "Ratio", vgbx, lo=1.0, hi=20.0, at="Gears.0.Ratio")
    axle_eta = _efficiency(axle, base, vgbx, t_max * 3.0, notes, "axle")
    ratios, etas = [], []
    for k, g in enumerate(gears[1:], start=1):
        if not isinstance(g, dict):
            raise _err(vgbx, f"Gears[{k}] is not an object", f"Gears.{k}")
        r = _num(g, "Ratio", vgbx, lo=0.3, hi=20.0, at=f"Gears.{k}.Ratio")
        ratios.append(r)
        etas.append(_efficiency(g, base, vgbx, t_max, notes, f"gear {k}"))
    if len(ratios) > len(CLUTCH_PATTERN):
        raise _err(vgbx, f"{len(ratios)} gears: hdpt's clutch pattern for imported gearboxes covers up to {len(CLUTCH_PATTERN)}")
    if any(b2 >= a for a, b2 in zip(ratios, ratios[1:])):
        raise _err(vgbx, f"gear ratios {ratios} must decrease from first gear up")
    tcc_path = _file(base, tc.get("File"), "torque converter (.vtcc)", vgbx)
    ref_rpm = float(tc.get("RefRPM") or 1000.0)
    tcc = _table(tcc_path, 3, "torque converter characteristic")
    tcc = tcc[np.argsort(tcc[:, 0], kind="stable")]
    if abs(tcc[0, 0]) > 1e-9:
        raise _err(tcc_path, "the characteristic must start at speed ratio 0 (stall)")
    at1 = np.flatnonzero(np.abs(tcc[:, 0] - 1.0) < 1e-9)
    if len(at1) and np.any(tcc[:, 0] > 1.0) and tcc[at1[0], 1] < 1.0:
        # between ν = 1 and the first over-run row the interpolated torque ratio is below 1 where the capacity
        # is not zero: the converter would create energy (hdpt refuses that); a fluid coupling has μ = 1 there
        notes.append(
            f"converter: torque ratio at speed ratio 1 set to 1 (VECTO {tc.get('File')}: {tcc[at1[0], 1]:g}), "
            "so that the over-run segment does not create energy"
        )
        tcc[at1[0], 1] = 1.0
    conv = copy.deepcopy(template["torque_converter"])
    for key in ("performance_factor", "k_factor", "diameter_m", "oil_density_kg_per_m3", "capacity_csv"):
        conv.pop(key, None)
    conv.update(
        {
            "source": f"VECTO {tcc_path.name} (speed ratio, torque ratio, input torque at {ref_rpm:g} rpm), rows as published",
            "capacity_form": "reference_torque",
            "reference_speed_rpm": ref_rpm,
            "speed_ratio": tcc[:, 0].tolist(),
            "torque_ratio": tcc[:, 1].tolist(),
            "input_torque_at_reference_nm": tcc[:, 2].tolist(),
        }
    )
    if tc.get("Inertia") not in (None, "") and _finite(tc.get("Inertia")):
        conv["turbine_inertia_kgm2"] = float(tc["Inertia"])
    gb = copy.deepcopy(template["gearbox"])
    n = len(ratios)
    pattern = CLUTCH_PATTERN[:n]
    used = sorted({c for pair in pattern for c in pair})
    tmpl_clutch = next(iter(template["gearbox"]["clutches"].values()))
    clutches = {}
    for c in used:
        cl = copy.deepcopy(tmpl_clutch)
        # the torque a clutch carries relative to the input: the rotating clutches the input torque, a brake
        # the reaction (ratio − 1) of the lowest gear it holds, at least the input torque
        holds = [ratios[g] for g, pair in enumerate(pattern) if c in pair]
        cl["torque_ratio_to_input"] = 1.0 if c in ("C1", "C2") else round(max(1.0, max(holds) - 1.0), 3)
        # friction pack sized like the template's for the converter's stall torque at this engine
        cl["friction_surfaces"] = int(
            max(8, math.ceil(tmpl_clutch["friction_surfaces"] * cl["torque_ratio_to_input"] / tmpl_clutch["torque_ratio_to_input"] * t_max / 1500.0))
        )
        clutches[c] = cl
    gb["clutches"] = clutches
    gb["gears"] = [{"ratio": r, "efficiency": e, "clutches": list(p)} for r, e, p in zip(ratios, etas, pattern)]
    gb["source"] = (
        f"Gear ratios and losses from VECTO {vgbx.name} ({b.get('ModelName', '')}). Clutches, pistons, friction packs, shift "
        f"settings and pressure profiles: {DEFAULTS_NOTE} (an Allison-type pattern, each shift swapping one clutch; "
        "brake torque ratios from the gear ratios, friction surfaces scaled with the engine's torque)"
    )
    notes.append(f"clutches ({', '.join(used)}), pistons, friction packs, shift settings and pressure profiles: {DEFAULTS_NOTE}")
    final = {"planetary_ratio": 1.0, "side_ratio": axle_ratio, "efficiency": axle_eta}
    notes.append(f"final drive: VECTO's axle gear ({axle_ratio:g}) as side_ratio, planetary_ratio 1")
    return gb, conv, final


def _tyre_radius_m(wheels: str, owner: Path) -> tuple[float, float | None]:
    from hdpt.config.files import shipped_dir

    table = Path(str(shipped_dir("vehicle").parent / "vecto" / "wheels.csv"))
    with table.open() as fh:
        for row in csv.DictReader(fh):
            if row["tyre"].replace(" ", "") == wheels.replace(" ", ""):
                return float(row["r_dyn_mm_derived_15deg_DC_rims"]) / 1000.0, float(row["inertia_kg_m2"])
    raise _err(owner, f"rdyn is 0 and tyre {wheels!r} is not in VECTO's declaration tyre table: give rdyn (mm) in the .vveh")


def _body(vveh: Path, notes: list[str], template: dict) -> dict:
    b = _json(vveh)
    mass = _num(b, "CurbWeight", vveh, lo=500, hi=60000) + float(b.get("CurbWeightExtra") or 0) + float(b.get("Loading") or 0)
    if not float(b.get("Loading") or 0) and b.get("SavedInDeclMode"):
        notes.append(
            f"mass {mass:g} kg is the curb weight: a declaration-mode .vveh has no loading (VECTO sets the payload per mission); "
            "give a payload as a batch variant (payload_kg) or edit body.mass_kg"
        )
    if _finite(b.get("CdA")):
        cda = float(b["CdA"])
    elif _finite(b.get("Cd")) and _finite(b.get("CrossSecArea")):
        cda = float(b["Cd"]) * float(b["CrossSecArea"])
    else:
        if b.get("CdA") is not None:
            raise _err(vveh, f"CdA = {b['CdA']!r} is not a finite number", "CdA")
        raise _err(vveh, "needs CdA (or Cd and CrossSecArea)")
    axles = (b.get("AxleConfig") or {}).get("Axles")
    if not isinstance(axles, list) or not axles:
        raise _err(vveh, "AxleConfig.Axles is missing")
    shares = [float(a.get("AxleWeightShare") or 0) for a in axles]
    if sum(shares) <= 0:
        shares = [1.0] * len(axles)
        notes.append("no axle weight shares (declaration mode): the rolling resistance is the mean of the axles' RRCISO")
    rrc = sum(s * float(a.get("RRCISO") or 0) for s, a in zip(shares, axles)) / sum(shares)
    inertia = 0.0
    rdyn_m = float(b.get("rdyn") or 0) / 1000.0
    for a in axles:
        per_wheel = float(a.get("Inertia") or 0)
        wheels = str(a.get("Wheels") or "")
        if rdyn_m <= 0 and wheels and a.get("Type", "VehicleDriven") == "VehicleDriven":
            rdyn_m, _ = _tyre_radius_m(wheels, vveh)
            notes.append(f"dynamic tyre radius {rdyn_m:.4f} m from VECTO's tyre table ({wheels}, 15° drop-centre rim)")
        inertia += per_wheel * (4 if a.get("TwinTyres") else 2)
    if rdyn_m <= 0:
        raise _err(vveh, "rdyn is 0 and no driven axle names its tyre")
    body = copy.deepcopy(template["body"])
    body.update(
        {
            "source": f"VECTO {vveh.name}: mass = CurbWeight + CurbWeightExtra + Loading, CdA, tyres and axles; brake: {DEFAULTS_NOTE}",
            "mass_kg": mass,
            "rolling_resistance_coefficient": round(rrc, 6),
            "drag_area_m2": cda,
            "wheel_radius_m": rdyn_m,
            "wheel_inertia_kgm2": inertia,
        }
    )
    notes.append(f"brake capability, driver, throttle table (α) and idle governor: {DEFAULTS_NOTE}")
    return body


def engine_speed_schedule(name: str, ratios: list[float], idle_rpm: float, rated_rpm: float, command: str = "hdpt import vecto") -> dict:
    """A plain turbine-speed schedule for the imported gearbox: upshift at 85 % of rated speed, downshift where
    the lower gear would land at 85 % of the upshift speed (no hunting), never below 1.3 × idle."""
    up, down = [], []
    for a, b2 in zip(ratios, ratios[1:]):
        u = 0.85 * rated_rpm
        d = max(1.3 * idle_rpm, 0.85 * u * b2 / a)
        up.append(round(u, 1))
        down.append(round(min(d, u * b2 / a * 0.95), 1))
    return {
        "schema_version": SCHEMA_VERSION,
        "name": name,
        "description": f"Turbine-speed schedule written by {command} for {name.removesuffix('_engine_speed')}: upshift at 85 % of rated speed, "
        "downshift below the speed after an upshift",
        "kind": "engine_speed",
        "engine_speed": {"signal": "turbine", "upshift_rpm": up, "downshift_rpm": down},
    }


def import_vecto(path: str | Path, *, template: str = "hd16t", name: str | None = None) -> Imported:
    """Read a ``.vecto`` job (or a ``.vveh`` with its engine and gearbox named by ``EngineFile`` /
    ``GearboxFile`` beside it is not VECTO's way: give the job) into hdpt's vehicle and schedule dicts."""
    try:
        return _import_vecto(path, template=template, name=name)
    finally:
        _LINES.clear()  # the files' line maps serve this import's errors only


def _import_vecto(path: str | Path, *, template: str, name: str | None) -> Imported:
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"{p}: no such file")
    notes: list[str] = []
    tpath, tmpl, _ = load_template(template)
    if p.suffix.lower() == ".vecto":
        job = _json(p)
        vveh = _file(p.parent, job.get("VehicleFile"), "vehicle (.vveh)", p)
        veng = _file(p.parent, job.get("EngineFile"), "engine (.veng)", p)
        vgbx = _file(p.parent, job.get("GearboxFile"), "gearbox (.vgbx)", p)
    elif p.suffix.lower() == ".vveh":
        raise UsageError(f"{p}: a .vveh holds only the body; give the .vecto job that names its engine and gearbox")
    else:
        raise UsageError(f"{p}: expected a VECTO job (.vecto)")
    engine = _engine(veng, notes, tmpl)
    t_max = max(engine["full_load"]["torque_nm"])
    gearbox, conv, final = _gearbox(vgbx, notes, tmpl, t_max)
    body = _body(vveh, notes, tmpl)
    vname = safe_name(name or p.stem)
    return assemble(
        p,
        tpath,
        tmpl,
        vname,
        f"Imported from the VECTO job {p.name} by hdpt import vecto",
        f"VECTO data from {p.name} and the files it names (derived from VECTO data, (c) European Commission, EUPL). "
        f"Template for what VECTO does not describe: {tpath.name}. ",
        notes,
        {"engine": engine, "torque_converter": conv, "gearbox": gearbox, "final_drive": final, "body": body},
        "hdpt import vecto",
    )


def assemble(source: Path, tpath: Path, tmpl: dict, vname: str, description: str, provenance: str, notes: list[str], parts: dict, command: str) -> Imported:
    """An imported vehicle from its ``parts`` (engine, torque_converter, gearbox, final_drive, body) and the
    template's controller, driver and anything else, with a turbine-speed schedule for its gears; checked
    against hdpt's vehicle model (a ``UsageError`` naming ``source`` if the import is not valid)."""
    engine = parts["engine"]
    ratios = [g["ratio"] for g in parts["gearbox"]["gears"]]
    sched = engine_speed_schedule(f"{vname}_engine_speed", ratios, engine["idle_speed_rpm"], engine["rated_speed_rpm"], command)
    veh = {
        "schema_version": SCHEMA_VERSION,
        "name": vname,
        "description": description,
        "provenance": provenance + " ".join(f"[{n}]" for n in notes),
        "default_cycle": "ftp75",
        "default_schedule": sched["name"],
        "engine": engine,
        "engine_controller": copy.deepcopy(tmpl["engine_controller"]),
        "torque_converter": parts["torque_converter"],
        "gearbox": parts["gearbox"],
        "final_drive": parts["final_drive"],
        "body": parts["body"],
        "driver": copy.deepcopy(tmpl["driver"]),
    }
    for k in tmpl:
        if k not in veh:
            veh[k] = copy.deepcopy(tmpl[k])
    try:
        Vehicle.model_validate(veh, context={"base_dir": tpath.parent})
    except ValueError as exc:
        raise UsageError(f"{source}: the imported vehicle is not valid for hdpt: {str(exc)[:1500]}") from None
    return Imported(_clean(veh), _clean(sched), vname, _clean(notes))


def write_imported(imp: Imported, out_dir: str | Path, *, replace: bool = False) -> list[Path]:
    """``out_dir/vehicles/<name>.yaml`` and ``out_dir/schedules/<name>_engine_speed.yaml`` (with the schemas), atomically.
    An existing vehicle or schedule file of that name is replaced only with ``replace`` (``--force``): it may hold edits."""
    from hdpt.config.files import shipped_dir
    from hdpt.io import atomic

    out = Path(out_dir)
    paths = [out / "vehicles" / f"{imp.name}.yaml", out / "schedules" / f"{imp.schedule['name']}.yaml"]
    for d in ("vehicles", "schedules", "schemas"):
        atomic.check_writable(out / d)
    for pth in paths:
        atomic.check_target(pth)
    there = [pth for pth in paths if pth.exists()]
    if there and not replace:
        raise OutputError(f"{', '.join(map(str, there))} exists: give --force to replace it, or --name for another name (nothing was written)")
    texts = [
        (
            paths[0],
            "# yaml-language-server: $schema=../schemas/vehicle.schema.json\n" + yaml.safe_dump(imp.vehicle, sort_keys=False, allow_unicode=True, width=120),
        ),
        (
            paths[1],
            "# yaml-language-server: $schema=../schemas/schedule.schema.json\n" + yaml.safe_dump(imp.schedule, sort_keys=False, allow_unicode=True, width=120),
        ),
    ]
    for kind in ("vehicle", "schedule"):
        target = out / "schemas" / f"{kind}.schema.json"
        if not target.exists():
            texts.append((target, (shipped_dir("schema") / f"{kind}.schema.json").read_text()))
    try:  # all of them or none: a full disk half-way must not leave a vehicle without its schedule, nor a file replaced
        atomic.write_texts(texts)
    except (OSError, OutputError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise OutputError(f"cannot write the import's files in {out}: {why}; nothing of the import was kept, no file was changed") from None
    return paths
