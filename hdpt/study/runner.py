"""Study orchestration: derived-schedule cache, sweep-alpha and compare-schedules on an engine.

Every simulation of a study is independent, so they run on an engine (``hdpt.study.engine``): a
pool of forked processes (``jobs``; 1 = in this process) or a Dask cluster. Results do not depend
on either: each run is deterministic and results are collected in submission order. Tasks carry
validated models (``RunTask``), not paths, so a worker on another machine needs no input files.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

from hdpt import _jit_cache
from hdpt.api import RunInputs, file_sha256, run
from hdpt.config import Cycle, Schedule, Vehicle, load_cycle, load_schedule, load_vehicle, resolve_file
from hdpt.errors import SimulationFault, UsageError
from hdpt.io import atomic
from hdpt.study.derive import Derivation, DeriveSettings, derive
from hdpt.study.engine import DaskEngine, LocalEngine
from hdpt.units import frac_to_pct

Engine = LocalEngine | DaskEngine

Progress = Callable[[int, int], None]


# ----------------------------------------------------------------------------- argument parsing

TRACKING_SLACK_S = 1.0  # a run with more time outside the trace tolerance than the reference by this ...
TRACKING_SLACK_FRAC = 0.02  # ... or by this fraction of it, if more, is not a fair "best" or "saving"


def tracking_bound(reference_s: float) -> float:
    """Most time outside the trace tolerance that still counts as following the trace as well."""
    return reference_s + max(TRACKING_SLACK_S, TRACKING_SLACK_FRAC * reference_s)


MAX_ALPHAS = 90  # values of α in one study (a 1° grid over the whole range)
NAME_PATTERN = r"^[A-Za-z0-9_.=-]{1,64}$"  # a configuration name becomes part of file names


def parse_alphas(text: str) -> list[float]:
    """``5:85:10`` (start:stop:step, stop included), ``40,65`` or ``65``."""
    try:
        if ":" in text:
            parts = [float(x) for x in text.split(":")]
            if len(parts) != 3:
                raise ValueError
            start, stop, step = parts
            if not all(math.isfinite(x) for x in parts):
                raise UsageError(f"--alpha {text}: start, stop and step must be finite numbers")
            if step <= 0:
                raise UsageError(f"--alpha {text}: the step must be > 0")
            ratio = (stop - start) / step
            if not math.isfinite(ratio) or ratio + 1 > MAX_ALPHAS:
                raise UsageError(f"--alpha {text}: more values of α than the limit of {MAX_ALPHAS} per study")
            n_f = math.floor(ratio + 1e-9) + 1
            if n_f > MAX_ALPHAS:
                raise UsageError(f"--alpha {text}: {n_f:.0f} values of α, over the limit of {MAX_ALPHAS} per study")
            n = int(n_f)
            if n < 1:
                raise UsageError(f"--alpha {text}: stop must not be below start")
            alphas = [round(start + k * step, 10) for k in range(n)]
        else:
            items = text.split(",")
            if len(items) > 1 and not all(x.strip() for x in items):
                raise UsageError(f"--alpha {text!r}: an empty entry in the comma list")
            alphas = [float(x) for x in items if x.strip()]
            twice = sorted({f"{a:g}" for a in alphas if alphas.count(a) > 1})
            if twice:
                raise UsageError(f"--alpha {text}: α {', '.join(twice)} given more than once (each would be the same run)")
            if len(alphas) > MAX_ALPHAS:
                raise UsageError(f"--alpha: {len(alphas)} values of α, over the limit of {MAX_ALPHAS} per study")
    except ValueError:
        raise UsageError(f"--alpha {text!r}: expected start:stop:step, a comma list or one value, in degrees") from None
    bad = [a for a in alphas if not 0 < a < 90]
    if not alphas or bad:
        raise UsageError(f"--alpha {text}: α must lie strictly between 0 and 90 degrees (got {', '.join(f'{a:g}' for a in bad) or 'nothing'})")
    return alphas


def one_alpha(text: str) -> float:
    """``--alpha`` of a command that takes one value."""
    alphas = parse_alphas(text)
    if len(alphas) != 1:
        raise UsageError(f"--alpha {text}: this command takes one value of α")
    return alphas[0]


def resolve_cycles(text: str, vehicle_path: Path) -> list[Path]:
    names = [c.strip() for c in text.split(",") if c.strip()]
    if not names:
        raise UsageError("--cycles: give at least one cycle")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise UsageError(f"--cycles: {', '.join(twice)} given more than once")
    return [resolve_file(n, "cycle", vehicle_path) for n in names]


@dataclass(frozen=True)
class Config:
    """One configuration of a comparison: a name, α and a schedule (a file, ``derived``, or ``dp``: the
    replay of each cycle's optimal gear sequence, ``hdpt optimal-gears``)."""

    name: str
    alpha_deg: float
    schedule: str  # "derived", "dp" or a resolved path


def parse_config(text: str, vehicle: Vehicle, vehicle_path: Path) -> Config:
    fields = {}
    for part in text.split(","):
        if "=" not in part:
            raise UsageError(f"{text!r}: expected key=value pairs such as alpha=40,schedule=derived")
        k, v = part.split("=", 1)
        if k.strip() in fields:
            raise UsageError(f"{text!r}: {k.strip()}= is given twice")
        fields[k.strip()] = v.strip()
    unknown = set(fields) - {"alpha", "schedule", "name"}
    if unknown:
        raise UsageError(f"{text!r}: unknown key {sorted(unknown)[0]!r} (use alpha, schedule, name)")
    if "schedule" not in fields:
        raise UsageError(f"{text!r}: schedule= is required (a schedule file, a shipped stem, derived, or dp)")
    alphas = parse_alphas(fields["alpha"]) if "alpha" in fields else [vehicle.engine_controller.alpha_deg]
    if len(alphas) != 1:
        raise UsageError(f"{text!r}: one α per configuration (give one configuration per α)")
    alpha = alphas[0]
    sched = fields["schedule"]
    if sched not in ("derived", "dp"):
        p = resolve_file(sched, "schedule", vehicle_path)
        sched = str(p)
        load_schedule(p)  # validate now, before any simulation
    stem = sched if sched in ("derived", "dp") else Path(sched).stem
    if "name" in fields and not fields["name"]:
        raise UsageError(f"{text!r}: name= is empty")
    name = fields.get("name") or f"a{alpha:g}_{stem}"
    if not re.match(NAME_PATTERN, name) or name in (".", ".."):
        raise UsageError(f"{text!r}: name {name!r} must be 1–64 letters, digits, '_', '.', '=' or '-' (it becomes part of output file names)")
    return Config(name, alpha, sched)


# ----------------------------------------------------------------------------- derived-schedule cache


def cache_dir() -> Path:
    base = os.environ.get("HDPT_CACHE_DIR") or str(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "hdpt")
    return Path(base) / "schedules"


def cache_key(vehicle_sha: str, alpha: float, settings: DeriveSettings) -> str:
    blob = json.dumps({"v": vehicle_sha, "a": alpha, "s": asdict(settings), "src": _jit_cache.package_hash()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def schema_modeline(kind: str, folder: Path) -> str:
    """The editor's ``$schema`` comment for a file written into ``folder``: the relative path to the
    nearest ``schemas/<kind>.schema.json`` in it or above it (a checkout, or a folder made by
    ``hdpt init``); none where there is no such file (``hdpt validate`` checks the file all the same)."""
    folder = folder.resolve()
    for d in (folder, *folder.parents):
        schema = d / "schemas" / f"{kind}.schema.json"
        if schema.is_file():
            return f"# yaml-language-server: $schema={Path(os.path.relpath(schema, folder)).as_posix()}\n"
    return ""


def schedule_yaml(sched: Schedule, modeline: str = "") -> str:
    doc = sched.model_dump(mode="json", exclude_none=True)
    return modeline + yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, width=110)


def write_schedule(sched: Schedule, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic.write_text(path, schedule_yaml(sched, schema_modeline("schedule", path.parent)))


def derived_schedule(
    vehicle_path: Path,
    alpha: float,
    settings: DeriveSettings,
    *,
    vehicle: Vehicle | None = None,
    use_cache: bool = True,
    vehicle_sha256: str | None = None,
) -> tuple[Schedule, Derivation | None]:
    """The derived schedule for (vehicle file, α, settings): from the cache, or derived and cached.
    ``vehicle`` (with the file's ``vehicle_sha256``) stands for the file's content where the file is not at hand."""
    sha = vehicle_sha256 or file_sha256(vehicle_path)
    vehicle = vehicle or load_vehicle(vehicle_path)
    # keyed on the validated content too: tables read from CSV files next to the YAML count
    content = hashlib.sha256(vehicle.model_dump_json().encode()).hexdigest()
    path = cache_dir() / f"{cache_key(sha + content, alpha, settings)}.yaml"
    if use_cache and path.exists():
        try:
            return load_schedule(path), None
        except Exception:  # a damaged cache entry is derived again
            pass
    d = derive(vehicle, alpha, settings, vehicle_sha256=sha, vehicle_file=str(vehicle_path))
    if use_cache:
        try:
            write_schedule(d.schedule, path)
        except OSError:
            pass  # the cache is an optimisation only
    return d.schedule, d


# ----------------------------------------------------------------------------- the engine


def pool_map(fn, items: list, jobs: int = 1, progress: Progress | None = None, engine: Engine | None = None) -> list:
    """``[fn(x) for x in items]`` on ``engine`` (default: ``jobs`` forked processes), in order, with progress;
    the first failure is raised (a study's table is all or nothing)."""
    return (engine or LocalEngine(jobs)).map(fn, items, progress)


def default_jobs() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


# ----------------------------------------------------------------------------- tasks (run in workers)

DRIVABILITY_KEYS = ("shift_duration_p50_s", "shift_duration_p95_s", "slip_energy_total_kj", "max_delta_acc_p95_mps2", "peak_jerk_p95_mps3", "pedal_handovers")
SUMMARY_KEYS = ("fuel_kg", "fuel_l_per_100km", "distance_km", "shift_count", "speed_error_rms_mps", "speed_error_max_mps", "trace_violation_s", "mpg_us")


@dataclass(frozen=True)
class VehicleRef:
    """A validated vehicle as a task carries it: the model, and the file it came from (for provenance)."""

    vehicle: Vehicle
    path: str
    sha256: str

    @classmethod
    def load(cls, path: str | Path) -> VehicleRef:
        return cls(load_vehicle(path), str(path), file_sha256(Path(path)))


@dataclass(frozen=True)
class RunTask:
    """One simulation: vehicle × cycle × schedule × α, with where its log goes (None: no log)."""

    vehicle: VehicleRef
    cycle: Cycle
    cycle_path: str
    schedule: Schedule
    schedule_path: str
    alpha_deg: float
    stepping: str = "fixed"
    log_dir: str | None = None
    name: str | None = None
    dt_s: float = 1e-3


def simulate_task(task: RunTask) -> dict:
    """The whole summary of one run (in a worker)."""
    veh = task.vehicle
    inputs = RunInputs(veh.vehicle, task.cycle, task.schedule, Path(veh.path), Path(task.cycle_path), Path(task.schedule_path), vehicle_sha256=veh.sha256)
    try:
        out = run(
            inputs,
            alpha_deg=task.alpha_deg,
            dt_s=task.dt_s,
            out_dir=task.log_dir,
            write_log=task.log_dir is not None,
            name=task.name if task.log_dir else None,
            stepping=task.stepping,
        )
    except SimulationFault as f:  # say which run of the study it was
        raise SimulationFault(
            f.kind, f.time_s, f.state, f"{f.detail} [run {veh.vehicle.name} / {task.cycle.name} / {task.schedule.name}, α = {task.alpha_deg:g}°]"
        ) from None
    return out.summary


def _run_task(task: RunTask) -> dict:
    """The figures a study's table keeps of one run."""
    summary = simulate_task(task)
    return {k: summary[k] for k in SUMMARY_KEYS} | summary["drivability"] | {"schedule": summary["schedule"]}


def _log_name(stem: str, stepping: str) -> str:
    """A study run's log name: the stepping is part of it, as in ``api.output_stem``."""
    return stem if stepping == "fixed" else f"{stem}-{stepping}"


def derive_task(args: tuple[VehicleRef, float, DeriveSettings]) -> Schedule:
    """The derived schedule for (vehicle, α, settings), from the cache of the machine it runs on, or derived."""
    ref, alpha, settings = args
    return derived_schedule(Path(ref.path), alpha, settings, vehicle=ref.vehicle, vehicle_sha256=ref.sha256)[0]


def derive_all(ref: VehicleRef, alphas: list[float], settings: DeriveSettings, engine: Engine, progress: Progress | None = None) -> dict[float, Schedule]:
    scheds = engine.map(derive_task, [(ref, a, settings) for a in alphas], progress)
    return dict(zip(alphas, scheds))


def _derived_path(alpha: float) -> str:
    return str(cache_dir() / f"derived α={alpha:g}")


# ----------------------------------------------------------------------------- sweep-alpha


def sweep(
    vehicle_path: Path,
    cycles: list[Path],
    alphas: list[float],
    settings: DeriveSettings,
    *,
    jobs: int = 1,
    log_dir: Path | None = None,
    progress: Progress | None = None,
    stepping: str = "fixed",
    engine: Engine | None = None,
) -> dict:
    engine = engine or LocalEngine(jobs)
    ref = VehicleRef.load(vehicle_path)
    veh = ref.vehicle
    cycs = [load_cycle(c) for c in cycles]
    total = len(alphas) * (1 + len(cycles))
    done = [0]

    def tick(k, n):
        if progress:
            progress(done[0] + k, total)

    # derive every α's schedule first (cached), then drive all cycles with them
    scheds = derive_all(ref, alphas, settings, engine, tick)
    done[0] = len(alphas)
    tasks = [
        RunTask(
            ref,
            cyc,
            str(c),
            scheds[a],
            _derived_path(a),
            a,
            stepping,
            str(log_dir) if log_dir else None,
            _log_name(f"{veh.name}-{cyc.name}-a{a:g}_derived", stepping),
        )
        for a in alphas
        for c, cyc in zip(cycles, cycs)
    ]
    results = engine.map(_run_task, tasks, tick)
    cyc_names = [c.name for c in cycs]
    out: dict[str, Any] = {
        "vehicle": veh.name,
        "vehicle_file": str(vehicle_path),
        "method": settings.method,
        "stepping": stepping,
        "alpha_deg": alphas,
        "cycles": {},
    }
    for ci, name in enumerate(cyc_names):
        rows = [results[ai * len(cycles) + ci] for ai in range(len(alphas))]
        fuel = [r["fuel_kg"] for r in rows]
        worst = max(fuel) if max(fuel) > 0 else 1.0  # a cycle too short to burn fuel: relative figures of 0
        # a best α may only be claimed among runs that follow the trace: no more time outside the
        # tolerance than the best-tracking α plus TRACKING_SLACK_S
        viol = [r["trace_violation_s"] for r in rows]
        tracking = [k for k in range(len(fuel)) if viol[k] <= tracking_bound(min(viol))]
        best = min(tracking, key=lambda k: fuel[k])
        distinct = max(fuel[k] for k in tracking) - fuel[best] > 1e-9 * max(fuel[best], 1e-12)
        out["cycles"][name] = {
            "fuel_kg": fuel,
            "fuel_rel": [f / worst for f in fuel],
            "best_alpha_deg": alphas[best] if distinct else None,  # None: every α burns the same
            "excluded_from_best_alpha_deg": [alphas[k] for k in range(len(fuel)) if k not in tracking],
            "fuel_l_per_100km": [r["fuel_l_per_100km"] for r in rows],
            "shift_count": [r["shift_count"] for r in rows],
            "speed_error_rms_mps": [r["speed_error_rms_mps"] for r in rows],
            "trace_violation_s": [r["trace_violation_s"] for r in rows],
            "distance_km": [r["distance_km"] for r in rows],
            **{k: [r[k] for r in rows] for k in DRIVABILITY_KEYS},
        }
    return out


# ----------------------------------------------------------------------------- compare-schedules


def compare(
    vehicle_path: Path,
    cycles: list[Path],
    baseline: Config,
    candidates: list[Config],
    settings: DeriveSettings,
    *,
    jobs: int = 1,
    log_dir: Path | None = None,
    progress: Progress | None = None,
    stepping: str = "fixed",
    engine: Engine | None = None,
    rules=None,
) -> dict:
    """Every configuration on every cycle against the baseline (the paper's Table 3). With a ``dp``
    configuration the DP bound of each cycle (``rules``: ``GearRules``, default) is reported beside."""
    from hdpt.study.optimal import GearRules

    rules = rules or GearRules()
    engine = engine or LocalEngine(jobs)
    ref = VehicleRef.load(vehicle_path)
    veh = ref.vehicle
    cycs = [load_cycle(c) for c in cycles]
    cyc_names = [c.name for c in cycs]
    configs = [baseline, *candidates]
    scheds = derive_all(ref, sorted({c.alpha_deg for c in configs if c.schedule == "derived"}), settings, engine)
    bounds = optimal_sequences(veh, cycs, rules) if any(c.schedule == "dp" for c in configs) else {}

    def schedule_of(cfg: Config, cyc: Cycle) -> Schedule:
        if cfg.schedule == "derived":
            return scheds[cfg.alpha_deg]
        if cfg.schedule == "dp":
            return bounds[cyc.name][1]
        return load_schedule(cfg.schedule)

    tasks = [
        RunTask(
            ref,
            cyc,
            str(c),
            schedule_of(cfg, cyc),
            _derived_path(cfg.alpha_deg) if cfg.schedule == "derived" else cfg.schedule,
            cfg.alpha_deg,
            stepping,
            str(log_dir) if log_dir else None,
            _log_name(f"{veh.name}-{cyc.name}-{cfg.name}", stepping),
        )
        for cfg in configs
        for c, cyc in zip(cycles, cycs)
    ]
    results = engine.map(_run_task, tasks, progress)
    by = {(cfg.name, n): results[k * len(cycles) + ci] for k, cfg in enumerate(configs) for ci, n in enumerate(cyc_names)}
    base_rows = {n: by[(baseline.name, n)] for n in cyc_names}
    out: dict[str, Any] = {
        "vehicle": veh.name,
        "stepping": stepping,
        "baseline": {
            "name": baseline.name,
            "alpha_deg": baseline.alpha_deg,
            "schedule": _sched_label(baseline),
            "cycles": {
                n: {
                    k: base_rows[n][k]
                    for k in ("fuel_kg", "fuel_l_per_100km", "distance_km", "shift_count", "speed_error_rms_mps", "trace_violation_s", *DRIVABILITY_KEYS)
                }
                for n in cyc_names
            },
        },
        "rows": [],
    }
    if bounds:
        out["bound"] = {
            n: {"fuel_kg": b.fuel_kg, "shift_count": b.shift_count, "short_of_trace_s": b.short_s, "rules": asdict(rules)} for n, (b, _) in bounds.items()
        }
    for cfg in candidates:
        for n in cyc_names:
            r, b = by[(cfg.name, n)], base_rows[n]
            out["rows"].append(
                {
                    "cycle": n,
                    "name": cfg.name,
                    "alpha_deg": cfg.alpha_deg,
                    "schedule": _sched_label(cfg),
                    "fuel_kg": r["fuel_kg"],
                    "fuel_l_per_100km": r["fuel_l_per_100km"],
                    "fuel_saving_pct": frac_to_pct(1.0 - r["fuel_kg"] / b["fuel_kg"]) if b["fuel_kg"] > 0 else None,
                    "fuel_economy_gain_pct": (
                        frac_to_pct((r["distance_km"] / r["fuel_kg"]) / (b["distance_km"] / b["fuel_kg"]) - 1.0)
                        if min(r["fuel_kg"], b["fuel_kg"], b["distance_km"]) > 0
                        else None
                    ),
                    "shift_count": r["shift_count"],
                    "speed_error_rms_mps": r["speed_error_rms_mps"],
                    "trace_violation_s": r["trace_violation_s"],
                    # a saving only counts if the candidate follows the trace as well as the baseline
                    "tracks_as_well_as_baseline": r["trace_violation_s"] <= tracking_bound(b["trace_violation_s"]),
                    **{k: r[k] for k in DRIVABILITY_KEYS},
                }
            )
    return out


def _sched_label(cfg: Config) -> str:
    return cfg.schedule if cfg.schedule in ("derived", "dp") else Path(cfg.schedule).stem


def optimal_sequences(vehicle: Vehicle, cycles: list[Cycle], rules) -> dict:
    """Each cycle's DP solution and its ``gear_sequence`` schedule (quick: numpy, in this process)."""
    from hdpt.study.optimal import optimal_gears

    out = {}
    for cyc in cycles:
        sol = optimal_gears(vehicle, cyc, rules)
        out[cyc.name] = (sol, sol.schedule(vehicle, cyc))
    return out


# ----------------------------------------------------------------------------- optimal-gears (the DP bound)


def optimal_gears_study(
    vehicle_path: Path,
    cycle_path: Path,
    rules,
    *,
    alpha_deg: float | None = None,
    replay: bool = True,
    lead_s: float = 0.0,
    stepping: str = "fixed",
) -> tuple[dict, Schedule]:
    """The DP bound of ``hdpt.study.optimal`` on one cycle, and its replay in the dynamic kernel.

    Returns the figures (bound, sequence, replay summary) and the ``gear_sequence`` schedule."""
    import time

    from hdpt.study.optimal import optimal_gears

    ref = VehicleRef.load(vehicle_path)
    cyc = load_cycle(cycle_path)
    alpha = ref.vehicle.engine_controller.alpha_deg if alpha_deg is None else alpha_deg
    t0 = time.perf_counter()
    sol = optimal_gears(ref.vehicle, cyc, rules)
    solve_s = time.perf_counter() - t0
    sched = sol.schedule(ref.vehicle, cyc, lead_s=lead_s)
    assert sched.derivation is not None
    sched.derivation["vehicle_sha256"] = ref.sha256
    gears = sol.gears
    out: dict[str, Any] = {
        "vehicle": ref.vehicle.name,
        "vehicle_sha256": ref.sha256,
        "cycle": cyc.name,
        "rules": asdict(rules),
        "bound": {
            "fuel_kg": sol.fuel_kg,
            "objective_kg": sol.cost_kg,
            "shift_count": sol.shift_count,
            "time_in_gear_s": {str(g): float(np.count_nonzero(gears == g) * rules.dt_s) for g in range(1, len(ref.vehicle.gearbox.gears) + 1)},
            "short_of_trace_s": sol.short_s,
            "overspeed_s": sol.overspeed_s,
            "solve_s": solve_s,
        },
        "sequence": {"time_s": sched.gear_sequence.time_s, "gear": sched.gear_sequence.gear} if sched.gear_sequence else None,
    }
    if replay:
        task = RunTask(ref, cyc, str(cycle_path), sched, f"{sched.name}.yaml", alpha, stepping)
        s = simulate_task(task)
        out["replay"] = {k: s[k] for k in SUMMARY_KEYS} | s["drivability"] | {"alpha_deg": alpha, "stepping": stepping, "lead_s": lead_s}
    return out, sched
