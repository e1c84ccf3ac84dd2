"""Optimise α and the speed–throttle shift lines with a global optimiser (docs/model.md §14).

The decision vector is α and, per gear pair, four numbers that place its lines: where the upshift
line sits at 0 % pedal (a fraction of the speeds the pair can shift at: from the next gear's idle
to this gear's highest speed), how much later it upshifts at 100 % pedal (a fraction of what is
left), and the hysteresis of the downshift line at 0 % and at 100 % pedal. Every vector in the box
is a valid schedule by construction: the lines rise with the gear, the downshift lines lie below the
upshift lines and above 1 mph.

The objective is the fuel summed over the cycles, each relative to the baseline's on that cycle and
weighted, plus penalties that make a schedule that tracks worse than the baseline (time outside the
trace tolerance, RMS speed error) or shifts more than the cap times the baseline's count lose to any
that does not; optionally a shift-quality term (the 95th percentile of peak jerk relative to the
baseline's). Each evaluation drives every cycle in the dynamic kernel. scipy's differential evolution
searches the box with a fixed seed; its ``workers`` map is the study engine (process pool or Dask),
so the same seed gives the same result on either.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from hdpt import __version__
from hdpt.config import Cycle, Schedule, Vehicle
from hdpt.errors import Interrupted, SimulationFault, UsageError
from hdpt.units import MPH, RPM

ALPHA_BOUNDS_DEG = (10.0, 80.0)
HYST_BOUNDS_MPH = (1.0, 8.0)
MIN_DOWNSHIFT_MPH = 1.0
LINE_GAP_MPH = 1.0  # the next pair's upshift line lies at least this far above
PENALTY_TRACKING_PER_S = 0.1  # objective added per second outside the tolerance beyond the baseline's bound
PENALTY_RMS = 5.0  # ... per unit of RMS speed error above 1.02 × the baseline's
PENALTY_SHIFT = 0.01  # ... per shift above the cap
FAILED_OBJECTIVE = 100.0  # a run that faults (stall, overspeed) scores this


@dataclass(frozen=True)
class OptimizeSettings:
    budget: int = 600  # evaluations (each drives every cycle)
    seed: int = 1
    popsize: int = 4  # population = popsize × dimensions (scipy's convention)
    shift_cap: float = 1.2  # at most this × the baseline's shifts on each cycle
    quality_weight: float = 0.0  # weight of the peak-jerk term (0 = fuel only)
    stepping: str = "adaptive"  # the search's runs (the report re-runs the best on the fixed step)
    min_time_in_gear_s: float = 2.0
    min_upshift_speed_mph: float = 5.0

    def check(self) -> None:
        if not 20 <= self.budget <= 100_000:
            raise UsageError(f"--budget {self.budget}: give 20–100000 evaluations")
        if not 0 <= self.seed < 2**32:
            raise UsageError(f"--seed {self.seed}: give 0 … 2³²−1")
        if not 2 <= self.popsize <= 50:
            raise UsageError(f"--popsize {self.popsize}: give 2–50")
        if not (math.isfinite(self.shift_cap) and 1.0 <= self.shift_cap <= 10.0):
            raise UsageError(f"--shift-cap {self.shift_cap:g}: give 1–10 (times the baseline's shifts)")
        if not (math.isfinite(self.quality_weight) and 0.0 <= self.quality_weight <= 10.0):
            raise UsageError(f"--quality-weight {self.quality_weight:g}: give 0–10")


@dataclass(frozen=True)
class Space:
    """The box the optimiser searches and how a point of it becomes a schedule."""

    n_pairs: int
    lo_mph: tuple[float, ...]  # per pair: the next gear's idle speed × margin (lowest sensible upshift)
    hi_mph: tuple[float, ...]  # per pair: this gear's speed at rated engine speed (highest)

    @classmethod
    def of(cls, vehicle: Vehicle, idle_margin: float = 1.1) -> Space:
        b, fd = vehicle.body, vehicle.final_drive
        i_f = fd.planetary_ratio * fd.side_ratio
        ratios = [g.ratio for g in vehicle.gearbox.gears]
        if len(ratios) < 2:
            raise UsageError(f"vehicle {vehicle.name} has one gear: nothing to optimise")

        def mph(rpm: float, ratio: float) -> float:
            return rpm * RPM / (ratio * i_f) * b.wheel_radius_m / MPH

        idle, rated = vehicle.engine.idle_speed_rpm, vehicle.engine.rated_speed_rpm
        lo = tuple(max(3.0, mph(idle * idle_margin, ratios[k + 1])) for k in range(len(ratios) - 1))
        hi = tuple(mph(rated, ratios[k]) for k in range(len(ratios) - 1))
        return cls(len(ratios) - 1, lo, hi)

    @property
    def bounds(self) -> list[tuple[float, float]]:
        return [ALPHA_BOUNDS_DEG] + [(0.0, 1.0), (0.0, 1.0), HYST_BOUNDS_MPH, HYST_BOUNDS_MPH] * self.n_pairs

    def lines(self, x: np.ndarray) -> list[dict]:
        """The speed–throttle lines of point ``x`` (mph at 0 and 100 % pedal), valid by construction."""
        out = []
        prev_u0 = prev_u1 = -math.inf
        for k in range(self.n_pairs):
            f0, f1, h0, h1 = (float(v) for v in x[1 + 4 * k : 5 + 4 * k])
            lo, hi = self.lo_mph[k], self.hi_mph[k]
            u0 = max(lo + f0 * (hi - lo), prev_u0 + LINE_GAP_MPH)
            u1 = max(u0 + f1 * max(hi - u0, 0.0), prev_u1 + LINE_GAP_MPH)
            d0 = max(u0 - h0, MIN_DOWNSHIFT_MPH)
            d1 = max(u1 - h1, MIN_DOWNSHIFT_MPH)
            d0, d1 = min(d0, u0 - 0.1), min(d1, u1 - 0.1)
            out.append(
                {
                    "from_gear": k + 1,
                    "pedal_pct": [0.0, 100.0],
                    "upshift_speed_mph": [round(u0, 4), round(u1, 4)],
                    "downshift_speed_mph": [round(d0, 4), round(d1, 4)],
                }
            )
            prev_u0, prev_u1 = u0, u1
        return out

    def encode(self, alpha_deg: float, sched: Schedule) -> np.ndarray:
        """The point nearest a speed–throttle schedule (a starting point for the search)."""
        st = sched.speed_throttle
        if st is None or len(st.lines) != self.n_pairs:
            raise UsageError(f"schedule {sched.name}: a starting point must be a speed_throttle schedule with {self.n_pairs} gear pairs")
        x = [float(np.clip(alpha_deg, *ALPHA_BOUNDS_DEG))]
        for k, ln in enumerate(st.lines):
            up = np.interp([0.0, 100.0], ln.pedal_pct, ln.upshift_speed_mph)
            dn = np.interp([0.0, 100.0], ln.pedal_pct, ln.downshift_speed_mph) if ln.downshift_speed_mph else up - st.hysteresis_mph
            lo, hi = self.lo_mph[k], self.hi_mph[k]
            f0 = float(np.clip((up[0] - lo) / (hi - lo), 0.0, 1.0))
            u0 = lo + f0 * (hi - lo)
            f1 = float(np.clip((up[1] - u0) / max(hi - u0, 1e-9), 0.0, 1.0))
            x += [f0, f1, float(np.clip(up[0] - dn[0], *HYST_BOUNDS_MPH)), float(np.clip(up[1] - dn[1], *HYST_BOUNDS_MPH))]
        return np.asarray(x)

    def schedule(self, x: np.ndarray, name: str, settings: OptimizeSettings, derivation: dict | None = None) -> Schedule:
        return Schedule(
            schema_version=1,
            name=name,
            kind="speed_throttle",
            description=f"Speed–throttle lines optimised with α = {float(x[0]):.2f}° (run it with --alpha {float(x[0]):.2f})",
            source=f"hdpt {__version__} optimize (scipy differential evolution)",
            min_time_in_gear_s=settings.min_time_in_gear_s,
            min_upshift_speed_mph=settings.min_upshift_speed_mph,
            speed_throttle={"hysteresis_mph": 3.0, "lines": self.lines(x)},
            derivation=derivation,
        )


@dataclass(frozen=True)
class Reference:
    """The baseline's figures on one cycle: what a candidate must match."""

    fuel_kg: float
    trace_violation_s: float
    speed_error_rms_mps: float
    shift_count: int
    peak_jerk_p95_mps3: float | None


@dataclass
class Objective:
    """Picklable: one evaluation of a point (in a worker). Returns (objective, figures per cycle)."""

    vehicle: Any  # runner.VehicleRef
    cycles: list[tuple[Cycle, str]]
    weights: list[float]
    refs: list[Reference]
    space: Space
    settings: OptimizeSettings

    def figures(self, x: np.ndarray) -> list[dict]:
        from hdpt.study.runner import RunTask, _run_task

        sched = self.space.schedule(x, "candidate", self.settings)
        return [_run_task(RunTask(self.vehicle, c, p, sched, "candidate.yaml", float(x[0]), self.settings.stepping)) for c, p in self.cycles]

    def score(self, figs: list[dict]) -> float:
        from hdpt.study.runner import tracking_bound

        total = 0.0
        for w, r, f in zip(self.weights, self.refs, figs):
            total += w * f["fuel_kg"] / r.fuel_kg
            total += PENALTY_TRACKING_PER_S * max(0.0, f["trace_violation_s"] - tracking_bound(r.trace_violation_s))
            total += PENALTY_RMS * max(0.0, f["speed_error_rms_mps"] / max(r.speed_error_rms_mps, 1e-9) - 1.02)
            total += PENALTY_SHIFT * max(0.0, f["shift_count"] - self.settings.shift_cap * r.shift_count)
            jerk, jerk0 = f.get("peak_jerk_p95_mps3"), r.peak_jerk_p95_mps3
            if self.settings.quality_weight > 0 and jerk is not None and jerk0:
                total += self.settings.quality_weight * w * jerk / jerk0
        return total

    def __call__(self, x: np.ndarray) -> float:
        try:
            return self.score(self.figures(np.asarray(x)))
        except SimulationFault:
            return FAILED_OBJECTIVE


def check_budget(s: OptimizeSettings, n_dims: int) -> None:
    pop = s.popsize * n_dims
    if s.budget < pop:
        raise UsageError(
            f"--budget {s.budget}: the first population alone takes {pop} evaluations ({s.popsize} × {n_dims} dimensions); give more or a smaller --popsize"
        )


@dataclass
class History:
    evaluations: list[int] = field(default_factory=list)
    best: list[float] = field(default_factory=list)


def optimize(
    objective: Objective,
    x0: np.ndarray | None,
    map_fn: Callable[[Callable, list], list],
    progress: Callable[[int, int], None] | None = None,
) -> tuple[np.ndarray, float, int, History]:
    """Differential evolution over the box, at most ``settings.budget`` evaluations. Returns the
    best point, its objective, the evaluations made and the convergence history."""
    from scipy.optimize import differential_evolution

    s = objective.settings
    bounds = objective.space.bounds
    n = len(bounds)
    pop = s.popsize * n
    check_budget(s, n)
    maxiter = s.budget // pop - 1  # the initial population counts as a generation: at most budget evaluations
    hist = History()
    count = [0]
    best = [math.inf]

    def workers(fn, xs):
        xs = list(xs)
        try:
            vals = map_fn(fn, xs)
        except Interrupted as exc:
            raise Interrupted(
                f"interrupted after {count[0]} of the budget's {s.budget} evaluations (this generation's {len(xs)} unfinished); "
                "nothing was written" + (f" ({exc})" if "died" in str(exc) or "cancelled" in str(exc) else "")
            ) from None
        for v in vals:
            count[0] += 1
            best[0] = min(best[0], float(v))
            hist.evaluations.append(count[0])
            hist.best.append(best[0])
        if progress:
            progress(min(count[0], s.budget), s.budget)
        return vals

    res = differential_evolution(
        objective,
        bounds,
        seed=s.seed,
        popsize=s.popsize,
        maxiter=maxiter,
        tol=0.0,
        atol=0.0,
        polish=False,
        updating="deferred",
        workers=workers,
        x0=x0,
        init="latinhypercube",
    )
    return np.asarray(res.x), float(res.fun), count[0], hist


def reference_of(figs: dict) -> Reference:
    return Reference(
        float(figs["fuel_kg"]),
        float(figs["trace_violation_s"]),
        float(figs["speed_error_rms_mps"]),
        int(figs["shift_count"]),
        figs.get("peak_jerk_p95_mps3"),
    )


def parse_weights(text: str | None, n: int) -> list[float]:
    """``--weights 2,1,1``: one per cycle, normalised to sum 1 (default equal)."""
    if not text:
        return [1.0 / n] * n
    try:
        w = [float(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(f"--weights {text!r}: expected a comma list of numbers, one per cycle") from None
    if len(w) != n or not all(math.isfinite(v) and v >= 0 for v in w) or sum(w) <= 0:
        raise UsageError(f"--weights {text!r}: give {n} finite numbers ≥ 0, not all 0 (one per cycle)")
    return [v / sum(w) for v in w]


def run_optimization(
    vehicle_path: Path,
    cycle_paths: list[Path],
    weights: list[float],
    baseline,  # runner.Config
    start,  # runner.Config, or None: no starting point
    settings: OptimizeSettings,
    engine,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[dict, Schedule, History]:
    """The whole study: the baseline's figures, the search, the best schedule with its provenance."""
    from hdpt.study import runner
    from hdpt.study.derive import DeriveSettings

    settings.check()
    ref = runner.VehicleRef.load(vehicle_path)
    space = Space.of(ref.vehicle)
    cycles = [(runner.load_cycle(p), str(p)) for p in cycle_paths]

    def schedule_of(cfg) -> Schedule:
        if cfg.schedule == "derived":
            return runner.derive_all(ref, [cfg.alpha_deg], DeriveSettings(), engine)[cfg.alpha_deg]
        return runner.load_schedule(cfg.schedule)

    def runs(entries: list[tuple[Schedule, float]], stepping: str) -> list[list[dict]]:
        """Each (schedule, α) on every cycle: one engine map, the figures grouped by entry."""
        tasks = [runner.RunTask(ref, c, p, sch, sch.name, a, stepping) for sch, a in entries for c, p in cycles]
        flat = engine.map(runner._run_task, tasks)
        return [flat[k * len(cycles) : (k + 1) * len(cycles)] for k in range(len(entries))]

    check_budget(settings, len(space.bounds))
    sched0 = None
    if start is not None and start.schedule != "derived":
        sched0 = runner.load_schedule(start.schedule)
        space.encode(start.alpha_deg, sched0)  # refuse a start that is no speed_throttle schedule before any run
    base_sched = schedule_of(baseline)
    base_figs = runs([(base_sched, baseline.alpha_deg)], settings.stepping)[0]
    objective = Objective(ref, cycles, weights, [reference_of(f) for f in base_figs], space, settings)
    x0 = None
    start_figs = None
    if start is not None:
        sched0 = sched0 or schedule_of(start)
        x0 = space.encode(start.alpha_deg, sched0)
        start_figs = runs([(sched0, start.alpha_deg)], settings.stepping)[0]
    t0 = time.perf_counter()
    x, fun, evals, hist = optimize(objective, x0, lambda fn, xs: engine.map(fn, xs), progress)
    wall_s = time.perf_counter() - t0
    cycle_names = [c.name for c, _ in cycles]
    start_obj = objective.score(start_figs) if start_figs else None
    # the start enters the search as its nearest point in the box, which can score worse than the
    # start itself: if no point beat the start, the start is the result
    kept_start = start_obj is not None and start_obj <= fun
    alpha_best = float(start.alpha_deg) if kept_start and start is not None else float(x[0])
    provenance = {
        "method": "scipy.optimize.differential_evolution over α and the speed–throttle lines (docs/model.md §14)",
        "hdpt_version": __version__,
        "vehicle": ref.vehicle.name,
        "vehicle_sha256": ref.sha256,
        "alpha_deg": round(alpha_best, 4),
        "result": "the starting schedule: no point the search evaluated scored better" if kept_start else "the best point the search evaluated",
        "cycles": cycle_names,
        "weights": weights,
        "objective": fun,
        "objective_terms": "Σ w·fuel/fuel_baseline + penalties (tracking, RMS error, shifts over the cap)"
        + (f" + {settings.quality_weight:g}·Σ w·jerk_p95/jerk_p95_baseline" if settings.quality_weight else ""),
        "baseline": {"alpha_deg": baseline.alpha_deg, "schedule": Path(baseline.schedule).stem},
        "start": None if start is None else {"alpha_deg": start.alpha_deg, "schedule": Path(start.schedule).stem},
        "seed": settings.seed,
        "evaluations": evals,
        "budget": settings.budget,
        "popsize": settings.popsize,
        "shift_cap": settings.shift_cap,
        "stepping": settings.stepping,
        "x": [float(v) for v in x],
    }
    best = space.schedule(x, f"{ref.vehicle.name}-optimized", settings, provenance)
    if kept_start and sched0 is not None:
        best = sched0.model_copy(
            update={
                "name": best.name,
                "derivation": provenance,
                "description": f"{sched0.description} (kept by hdpt optimize: nothing it evaluated scored better)".strip(),
            }
        )
    # the report: baseline, start and best on the fixed step (the search's stepping may differ)
    entries = [(base_sched, baseline.alpha_deg), (best, alpha_best)] + ([(sched0, start.alpha_deg)] if sched0 is not None and start is not None else [])
    rep_figs = runs(entries, "fixed")
    base_r, best_r = rep_figs[0], rep_figs[1]
    start_r = rep_figs[2] if len(rep_figs) > 2 else None
    out: dict[str, Any] = {
        "vehicle": ref.vehicle.name,
        "provenance": provenance,
        "wall_s": wall_s,
        # the objective as the search saw it (its stepping); the cycles' figures on the fixed step
        "objective": {
            "best": min(fun, start_obj) if start_obj is not None else fun,
            "search_best": fun,
            "start": start_obj,
            "baseline": objective.score(base_figs),
        },
        "search_stepping": settings.stepping,
        "report_stepping": "fixed",
        "cycles": {
            n: {"baseline": _keep(b), "start": _keep(s0) if start_r else None, "optimized": _keep(o)}
            for n, b, s0, o in zip(cycle_names, base_r, start_r or [{}] * len(cycles), best_r)
        },
        "history": {"evaluations": hist.evaluations, "best_objective": hist.best},
    }
    return out, best, hist


KEEP = ("fuel_kg", "shift_count", "trace_violation_s", "speed_error_rms_mps", "shift_duration_p95_s", "peak_jerk_p95_mps3", "slip_energy_total_kj")


def _keep(figs: dict | None) -> dict | None:
    return None if figs is None else {k: figs.get(k) for k in KEEP}
