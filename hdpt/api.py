"""The Python API behind the command line; tests call it directly.

from hdpt.api import load_inputs, run
inputs = load_inputs("vehicles/hd16t.yaml", cycle="us06")
out = run(inputs, alpha_deg=65, out_dir="runs/")
out.summary["fuel_kg"], out.mcap_path
"""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np

from hdpt import __version__, stop
from hdpt.errors import ConfigError, Interrupted, OutputError, SimulationFault, UsageError
from hdpt.io import input_cache
from hdpt.io.events import INFO, WARNING, flatten
from hdpt.io.run_files import RunFiles
from hdpt.sim import kernel as K
from hdpt.sim.params import DT_LONG_S, Compiled
from hdpt.sim.run import SimResult, simulate
from hdpt.summary import summarize
from hdpt.units import j_to_kj, radps_to_rpm, s_to_ms

if TYPE_CHECKING:
    from hdpt.config import Cycle, Schedule, Vehicle

# The configuration models (pydantic) are imported where files are loaded, not here: a run whose
# inputs the input cache holds (``prepare_files``) starts without them (hdpt.io.input_cache).


@dataclass(frozen=True)
class RunInputs:
    vehicle: Vehicle
    cycle: Cycle
    schedule: Schedule
    vehicle_path: Path
    cycle_path: Path
    schedule_path: Path
    # the vehicle file's hash: of the bytes load_inputs validated, or given where the file is not at hand (a batch worker); None: read it
    vehicle_sha256: str | None = None


def load_inputs(vehicle: str | Path, cycle: str | Path | None = None, schedule: str | Path | None = None) -> RunInputs:
    from hdpt.config import load_cycle, load_schedule, load_vehicle_and_hash, resolve_file

    vpath = resolve_file(vehicle, "vehicle")  # a path, or a stem: hd16t (the project's vehicles/ or shipped)
    veh, vsha = load_vehicle_and_hash(vpath)
    for kind, ref in (("cycle", cycle), ("schedule", schedule)):
        if ref is not None and not str(ref).strip():
            raise UsageError(f"--{kind} is empty: give a {kind} file or a shipped stem, or leave the option out")
    cpath = resolve_file(cycle if cycle is not None else veh.default_cycle, "cycle", vpath)
    spath = resolve_file(schedule if schedule is not None else veh.default_schedule, "schedule", vpath)
    return RunInputs(veh, load_cycle(cpath), load_schedule(spath), vpath, cpath, spath, vehicle_sha256=vsha)


def compile_inputs(inputs: RunInputs, **options) -> Compiled:
    """``compile_run`` of these inputs (``options``: its keywords). Its checks of one file against another
    (a schedule's gears against the vehicle's gearbox) name the key path; the line is looked up here."""
    from hdpt.compile import compile_run
    from hdpt.config.yaml_io import with_lines

    try:
        return compile_run(
            inputs.vehicle, inputs.cycle, inputs.schedule, schedule_file=str(inputs.schedule_path), vehicle_file=str(inputs.vehicle_path), **options
        )
    except ConfigError as exc:
        raise with_lines(exc) from None


def input_warnings(inputs: RunInputs) -> list[str]:
    """What about these inputs will surprise a user though the run is valid: a gear sequence made for
    another cycle, and its commands that come at or after the cycle's end (never reached)."""
    sched, cyc = inputs.schedule, inputs.cycle
    seq = sched.gear_sequence if sched.kind == "gear_sequence" else None
    if seq is None:
        return []
    out = []
    made_for = (sched.derivation or {}).get("cycle")
    if made_for and made_for != cyc.name:
        out.append(f"schedule {sched.name} is a gear sequence for cycle {made_for}, driven here on {cyc.name}")
    late = [t for t in seq.time_s if t >= cyc.time_s[-1]]
    if late:
        out.append(
            f"{len(late)} of the {len(seq.time_s)} gear commands of schedule {sched.name} come at or after the end of "
            f"cycle {cyc.name} ({cyc.time_s[-1]:g} s; the first at {late[0]:g} s): never reached"
        )
    return out


def file_sha256(path: Path) -> str:
    """The SHA-256 of a regular file's bytes (a file that is not one is a ConfigError naming it)."""
    from hdpt.config.yaml_io import read_limited

    try:
        return hashlib.sha256(read_limited(Path(path))).hexdigest()
    except ValueError as exc:
        raise ConfigError(str(path), [("", None, str(exc))]) from None


def _shift_quality_text(v: np.ndarray) -> str:
    return (
        f"shift quality {int(v[0])}→{int(v[1])} ({K.SHIFT_TYPE_NAMES[int(v[2])].replace('_', ' ')}): "
        f"duration {v[3]:.3f} s, torque interruption {v[4]:.3f} s, slip energy {j_to_kj(v[5]):.2f} kJ, "
        f"max |Δa| {v[6]:.2f} m/s², peak jerk {v[7]:.1f} m/s³"
    )


EVENT_TEXT = {
    K.EV_SHIFT_START: (INFO, "gearbox", lambda v: f"shift {int(v[0])}→{int(v[1])} started"),
    K.EV_SHIFT_END: (INFO, "gearbox", lambda v: f"shift to {int(v[0])} complete after {v[1]:.3f} s"),
    K.EV_LOCKUP_ON: (INFO, "converter", lambda v: f"lock-up engaged in gear {int(v[0])}"),
    K.EV_LOCKUP_OFF: (INFO, "converter", lambda v: f"lock-up released in gear {int(v[0])}"),
    K.EV_BREAKAWAY: (WARNING, "gearbox", lambda v: f"gear {int(v[0])} slips: {v[1]:.0f} N·m exceeds the clutch capacity"),
    K.EV_MAP_OUT: (WARNING, "engine", lambda v: f"operating point outside the fuel map ({radps_to_rpm(v[0]):.0f} rpm, {v[1]:.0f} N·m), clamped"),
    K.EV_SHIFT_QUALITY: (INFO, "gearbox", _shift_quality_text),
}


def describe_events(ev: np.ndarray) -> list[tuple[float, int, str, str]]:
    out = []
    for row in ev:
        level, name, text = EVENT_TEXT[int(row[1])]
        out.append((float(row[0]), level, text(row[2:]), name))
    return out


TIMESERIES_FORMATS = ("parquet", "csv")
# --log-time sim: the cycle's t = 0 is 2000-01-01T00:00:00Z, the same for every run (they line up, and a run
# gives the same file), and a plausible date for Foxglove (log times near 1970 read as a unit mistake)
SIM_EPOCH_NS = 946_684_800 * 1_000_000_000
LOG_TIMES = ("sim", "wall")


@dataclass
class RunOutput:
    summary: dict
    result: SimResult
    mcap_path: Path | None
    summary_path: Path | None
    timings_s: dict
    timeseries_path: Path | None = None

    @property
    def timeseries(self):
        """The log rows as a pyarrow Table: named columns, units in the field metadata (``.to_pandas()``,
        ``polars.from_arrow``). Kept when the run has no ``out_dir`` or was given ``timeseries=``."""
        if self.result.log is None or not len(self.result.log):
            raise UsageError("this run kept no log rows: run it without out_dir, or with timeseries='parquet' (or 'csv')")
        from hdpt.io.tables import timeseries_table

        return timeseries_table(self.result.log, self.result.compiled.clutch_names)


STEPPING = ("fixed", "adaptive")
MAX_LONG_STEP_S = 0.1  # adaptive stepping's longest long step (README, Adaptive stepping)


@dataclass(frozen=True)
class RunFacts:
    """What a run needs of its validated inputs besides the compiled arrays: the names, files and few
    settings its summary and log quote, the inputs' warnings and their documents (JSON, for the log).
    Plain data, no pydantic: the input cache keeps it beside the arrays (``prepare_files``)."""

    vehicle: str
    cycle: str
    schedule: str
    schedule_kind: str
    vehicle_path: Path
    cycle_path: Path
    schedule_path: Path
    vehicle_sha256: str
    alpha_deg: float  # the run's α (the vehicle file's unless overridden)
    file_alpha_deg: float  # the vehicle file's α
    alpha_scale_nm_per_rpm: float
    fuel_density_kg_per_l: float
    warnings: tuple[str, ...]
    docs: dict[str, dict]  # vehicle (with the run's α), cycle, schedule: the log's attachments

    @classmethod
    def of(cls, inputs: RunInputs, alpha_deg: float) -> RunFacts:
        veh = inputs.vehicle
        return cls(
            veh.name,
            inputs.cycle.name,
            inputs.schedule.name,
            inputs.schedule.kind,
            inputs.vehicle_path,
            inputs.cycle_path,
            inputs.schedule_path,
            inputs.vehicle_sha256 or file_sha256(inputs.vehicle_path),
            float(alpha_deg),
            float(veh.engine_controller.alpha_deg),
            float(veh.engine_controller.alpha_scale_nm_per_rpm),
            float(veh.engine.fuel_density_kg_per_l),
            tuple(input_warnings(inputs)),
            _config_docs(inputs, alpha_deg),
        )


@dataclass(frozen=True)
class Prepared:
    """A run's inputs compiled with its options (``prepare``, ``prepare_files``), ready for ``run_prepared``."""

    facts: RunFacts
    compiled: Compiled
    dt_s: float
    log_rate_hz: float
    stepping: str
    dt_long_s: float
    rows: bool  # compiled with log rows (False: a run without log or time series)
    compile_s: float
    cached: bool = False  # taken from the input cache


def output_stem(facts: RunFacts, dt_s: float = 1e-3, stepping: str = "fixed", dt_long_s: float = DT_LONG_S) -> str:
    """``vehicle-cycle-schedule``, plus every override that changes the result (α, step), so two
    different runs never share an output name."""
    stem = f"{facts.vehicle}-{facts.cycle}-{facts.schedule}"
    if facts.alpha_deg != facts.file_alpha_deg:
        stem += f"-a{facts.alpha_deg:.12g}"
    if dt_s != 1e-3:
        stem += f"-dt{s_to_ms(dt_s):g}ms"
    if stepping != "fixed":
        stem += f"-{stepping}" + (f"{s_to_ms(dt_long_s):g}ms" if dt_long_s != DT_LONG_S else "")
    return stem


def _check_compile_options(alpha_deg, dt_s, log_rate_hz, stepping, dt_long_s) -> tuple[float | None, float, float, float]:
    try:
        dt_s, log_rate_hz, dt_long_s = float(dt_s), float(log_rate_hz), float(dt_long_s)
        alpha = None if alpha_deg is None else float(alpha_deg)
    except (TypeError, ValueError) as exc:
        raise UsageError(f"the step, log rate, long step and α must be numbers: {exc}") from None
    check_step_and_log_rate(dt_s, log_rate_hz)
    if stepping not in STEPPING:
        raise UsageError(f"stepping {stepping!r} is not one of {', '.join(STEPPING)}")
    if stepping == "adaptive":
        check_long_step(dt_s, dt_long_s)
    return alpha, dt_s, log_rate_hz, dt_long_s


def prepare(
    inputs: RunInputs,
    *,
    alpha_deg: float | None = None,
    dt_s: float = 1e-3,
    log_rate_hz: float = 50.0,
    strict: bool = False,
    stepping: str = "fixed",
    dt_long_s: float = DT_LONG_S,
    rows: bool = True,
) -> Prepared:
    """Check the options that shape the kernel's arrays and compile ``inputs`` with them (``rows``: log rows
    at ``log_rate_hz``; without them the kernel logs nothing). See ``run`` for the options."""
    alpha, dt_s, log_rate_hz, dt_long_s = _check_compile_options(alpha_deg, dt_s, log_rate_hz, stepping, dt_long_s)
    return _compile(inputs, alpha, dt_s, log_rate_hz, strict, stepping, dt_long_s, rows)


def _compile(inputs: RunInputs, alpha: float | None, dt_s: float, log_rate_hz: float, strict: bool, stepping: str, dt_long_s: float, rows: bool) -> Prepared:
    """``prepare`` with its options checked."""
    alpha = alpha if alpha is not None else float(inputs.vehicle.engine_controller.alpha_deg)
    t0 = time.perf_counter()
    compiled = compile_inputs(
        inputs,
        dt_s=dt_s,
        log_rate_hz=log_rate_hz if rows else 0.0,
        alpha_deg=alpha,
        strict=strict,
        adaptive=stepping == "adaptive",
        dt_long_s=dt_long_s,
    )
    facts = RunFacts.of(inputs, alpha)
    return Prepared(facts, compiled, dt_s, log_rate_hz, stepping, dt_long_s, bool(rows), time.perf_counter() - t0)


def prepare_files(
    vehicle: str | Path,
    cycle: str | Path | None = None,
    schedule: str | Path | None = None,
    *,
    alpha_deg: float | None = None,
    dt_s: float = 1e-3,
    log_rate_hz: float = 50.0,
    strict: bool = False,
    stepping: str = "fixed",
    dt_long_s: float = DT_LONG_S,
    rows: bool = True,
) -> Prepared:
    """``prepare(load_inputs(vehicle, cycle, schedule), ...)``, through the input cache: when none of the files
    changed since the same command last ran here, the compiled arrays are read back instead of loading,
    validating and compiling the files again (hdpt.io.input_cache; ``HDPT_INPUT_CACHE=0`` turns it off)."""
    alpha, dt_s, log_rate_hz, dt_long_s = _check_compile_options(alpha_deg, dt_s, log_rate_hz, stepping, dt_long_s)
    refs = [None if r is None else str(r) for r in (vehicle, cycle, schedule)]
    request = {"refs": refs, "alpha_deg": alpha, "dt_s": dt_s, "log_rate_hz": log_rate_hz, "strict": bool(strict), "stepping": stepping}
    request |= {"dt_long_s": dt_long_s, "rows": bool(rows)}
    t0 = time.perf_counter()
    name = input_cache.key(request) if input_cache.enabled() else None
    hit = input_cache.load(name)
    if isinstance(hit, Prepared):
        return replace(hit, compile_s=time.perf_counter() - t0, cached=True)
    from hdpt.config.files import recording_reads

    with recording_reads() as reads:
        inputs = load_inputs(vehicle, cycle, schedule)
    prepared = _compile(inputs, alpha, dt_s, log_rate_hz, strict, stepping, dt_long_s, rows)
    input_cache.store(name, reads, prepared)
    return prepared


def run(
    inputs: RunInputs,
    *,
    alpha_deg: float | None = None,
    dt_s: float = 1e-3,
    log_rate_hz: float = 50.0,
    out_dir: str | Path | None = None,
    write_log: bool = True,
    name: str | None = None,
    progress: Callable[[float, float], None] | None = None,
    strict: bool = False,
    stepping: str = "fixed",
    dt_long_s: float = DT_LONG_S,
    timeseries: str | None = None,
    log_time: str = "sim",
) -> RunOutput:
    """Simulate one vehicle × cycle × schedule. With ``out_dir``, write the summary JSON and (unless
    ``write_log`` is False) the MCAP log there, each complete or not at all. ``strict`` makes leaving
    the fuel map's grid a fault instead of a clamp that is reported in the summary. ``stepping`` is
    ``"fixed"`` (every step ``dt_s``) or ``"adaptive"`` (``dt_long_s`` while nothing fast happens).
    ``timeseries`` (``"parquet"`` or ``"csv"``) also writes the log rows as ``<stem>.timeseries.<fmt>``
    and keeps them for ``out.timeseries``. ``log_time``: the MCAP log times are the simulated time
    (``"sim"``, the default: two runs line up in Foxglove and the same run gives the same file) or the
    wall-clock start plus the simulated time (``"wall"``)."""
    _check_output_options(timeseries, log_time, log_rate_hz)
    prepared = prepare(
        inputs,
        alpha_deg=alpha_deg,
        dt_s=dt_s,
        log_rate_hz=log_rate_hz,
        strict=strict,
        stepping=stepping,
        dt_long_s=dt_long_s,
        rows=write_log or timeseries is not None,
    )
    return run_prepared(
        prepared,
        out_dir=out_dir,
        write_log=write_log,
        name=name,
        progress=progress,
        timeseries=timeseries,
        log_time=log_time,
    )


def _check_output_options(timeseries: str | None, log_time: str, log_rate_hz: float) -> None:
    if timeseries is not None and timeseries not in TIMESERIES_FORMATS:
        raise UsageError(f"timeseries format {timeseries!r} is not one of {', '.join(TIMESERIES_FORMATS)}")
    if timeseries is not None and log_rate_hz == 0:
        raise UsageError("a time series needs log rows: give a log rate above 0")
    if log_time not in LOG_TIMES:
        raise UsageError(f"log time {log_time!r} is not one of {', '.join(LOG_TIMES)}")


def run_prepared(
    prepared: Prepared,
    *,
    out_dir: str | Path | None = None,
    write_log: bool = True,
    name: str | None = None,
    progress: Callable[[float, float], None] | None = None,
    timeseries: str | None = None,
    log_time: str = "sim",
) -> RunOutput:
    """``run`` of inputs already prepared (``prepare``, ``prepare_files``); the options as ``run``'s."""
    _check_output_options(timeseries, log_time, prepared.log_rate_hz)
    if (write_log or timeseries is not None) and not prepared.rows:
        raise UsageError("these inputs were prepared without log rows (rows=False): prepare them with rows for a log or a time series")
    facts, compiled = prepared.facts, prepared.compiled
    alpha, dt_s, log_rate_hz, stepping, dt_long_s = facts.alpha_deg, prepared.dt_s, prepared.log_rate_hz, prepared.stepping, prepared.dt_long_s
    timings = {"compile_s": prepared.compile_s}
    t0 = time.perf_counter()
    stem = name or output_stem(facts, dt_s, stepping, dt_long_s)
    files = RunFiles(
        out_dir,
        stem,
        write_log=write_log,
        log_rows=compiled.n_steps // compiled.params.log_every + 1 if write_log else 0,
        timeseries=timeseries,
    )
    kept: list[np.ndarray] = []
    try:
        log = files.open_log(
            start_ns=SIM_EPOCH_NS if log_time == "sim" else time.time_ns(),
            clutches=compiled.clutch_names,
            config=facts.docs,
            run_metadata=_run_metadata(facts, dt_s, log_rate_hz, stepping, dt_long_s, log_time),
        )
        sink = None
        if log is not None:
            log.event(compiled.params.t0_s, INFO, f"hdpt {__version__}: {stem}, α = {alpha:g}°, dt = {s_to_ms(dt_s):g} ms, {stepping} stepping")
        if log is not None or (timeseries and out_dir is not None):

            def sink(rows: np.ndarray, events: np.ndarray) -> None:
                if log is not None:
                    log.write_rows(rows, describe_events(events))
                if timeseries:
                    kept.append(rows.copy())

        res = _simulate(compiled, files, sink, progress, out_dir)
        if kept:
            res.log = np.concatenate(kept)
        elif out_dir is not None or not write_log:
            res.log = None  # no rows were asked for (a log rate of 0 still leaves the first row)
        timings["simulate_and_log_s"] = time.perf_counter() - t0
        summary = summarize(res, facts)
        summary["inputs"] = {"vehicle": str(facts.vehicle_path), "cycle": str(facts.cycle_path), "schedule": str(facts.schedule_path)}
        if log is not None:
            log.event(
                compiled.params.t0_s + res.duration_s,
                INFO,
                f"run complete: {summary['fuel_kg']:.4f} kg fuel, {summary['distance_km']:.3f} km, {summary['shift_count']} shifts",
            )
        files.commit(summary, flatten({k: v for k, v in summary.items() if k != "inputs"}), timeseries=res.log, clutches=compiled.clutch_names)
        timings["total_s"] = time.perf_counter() - t0 + prepared.compile_s
        return RunOutput(summary, res, files.mcap_path, files.summary_path, timings, files.timeseries_path)
    finally:
        files.discard()


def _simulate(compiled: Compiled, files: RunFiles, sink, progress, out_dir) -> SimResult:
    """The simulation, with SIGTERM, Ctrl-C, a full disk and a numerical fault turned into hdpt errors."""
    reached = [0.0]

    def track(done_s, total_s):
        stop.check()  # a SIGTERM asked to stop: end here, like Ctrl-C
        reached[0] = done_s
        if progress is not None:
            progress(done_s, total_s)

    try:
        return simulate(compiled, sink=sink, progress=track, sink_thread=sink is not None)
    except KeyboardInterrupt:
        raise Interrupted(
            f"interrupted after {reached[0]:.0f} of {compiled.n_steps * compiled.params.dt_s:.0f} s simulated; nothing was written under a final name"
        ) from None
    except OSError as exc:
        raise OutputError(f"cannot write the log in {out_dir}: {exc.strerror or exc}; nothing was left under a final name") from None
    except SimulationFault as fault:
        try:
            fault.log_path = files.keep_fault_log(fault.time_s, str(fault))
        except OSError as exc:  # the fault is the news; that its log could not be kept is said beside it
            fault.log_error = f"the log up to the fault could not be kept in {out_dir}: {exc.strerror or exc}"
        raise


def _config_docs(inputs: RunInputs, alpha: float) -> dict[str, dict]:
    veh = inputs.vehicle.model_dump(mode="json")
    veh["engine_controller"]["alpha_deg"] = alpha
    return {"vehicle": veh, "cycle": inputs.cycle.model_dump(mode="json"), "schedule": inputs.schedule.model_dump(mode="json")}


def check_step_and_log_rate(dt_s: float, log_rate_hz: float) -> None:
    """The fine step within (0, 100] ms and the log rate 0 or within 0.001 Hz – 1 MHz (``run`` and ``hdpt.plant``)."""
    if not math.isfinite(dt_s) or dt_s <= 0 or dt_s > 0.1:
        raise UsageError(f"time step {s_to_ms(dt_s):g} ms is outside (0, 100] ms")
    if not math.isfinite(log_rate_hz) or log_rate_hz < 0 or 0 < log_rate_hz < 1e-3 or log_rate_hz > 1e6:
        raise UsageError(f"log rate {log_rate_hz:g} Hz must be 0 (no rows) or within 0.001 Hz – 1 MHz")


def check_long_step(dt_s: float, dt_long_s: float) -> None:
    """Adaptive stepping's long step: a whole number of fine steps, at most MAX_LONG_STEP_S."""
    if not math.isfinite(dt_long_s) or not dt_s <= dt_long_s <= MAX_LONG_STEP_S:
        raise UsageError(
            f"long step {s_to_ms(dt_long_s):g} ms must lie between the step ({s_to_ms(dt_s):g} ms) and {s_to_ms(MAX_LONG_STEP_S):g} ms "
            "(beyond that the driver and the shift controller react too late: at 200 ms HD-UDDS fuel rises 1.6 % and two shifts more)"
        )
    n = dt_long_s / dt_s
    if abs(n - round(n)) > 1e-6 * n:
        raise UsageError(f"long step {s_to_ms(dt_long_s):g} ms is not a whole number of {s_to_ms(dt_s):g} ms steps")


def _run_metadata(
    facts: RunFacts, dt_s: float, log_rate_hz: float, stepping: str = "fixed", dt_long_s: float = DT_LONG_S, log_time: str = "sim"
) -> dict[str, str]:
    return {
        "hdpt_version": __version__,
        "vehicle": facts.vehicle,
        "vehicle_file": str(facts.vehicle_path),
        "vehicle_sha256": facts.vehicle_sha256,
        "cycle": facts.cycle,
        "cycle_file": str(facts.cycle_path),
        "schedule": facts.schedule,
        "schedule_file": str(facts.schedule_path),
        "schedule_kind": facts.schedule_kind,
        "alpha_deg": f"{facts.alpha_deg:g}",
        "alpha_scale_nm_per_rpm": f"{facts.alpha_scale_nm_per_rpm:g}",
        "dt_s": f"{dt_s:g}",
        "stepping": stepping,
        "dt_long_s": f"{dt_long_s:g}" if stepping == "adaptive" else "",
        "log_rate_hz": f"{log_rate_hz:g}",
        "log_time": log_time,
        "units": "SI; field names carry the unit (_mps, _radps, _nm, _w, _kgps, _pa, _m, _n, _frac)",
    }
