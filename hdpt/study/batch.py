"""``hdpt batch``: the runs of a job file on an engine, one row per run in a table.

The job file (``hdpt.config.jobs``) expands into runs (``plan``); each run has a name (its file
stem) and a key, a hash of everything its result depends on (the validated vehicle with its mass
variant, cycle, schedule or derivation settings, α, step, stepping, hdpt's version and sources).
``run_batch`` writes, in the output folder:

* ``runs/<name>.summary.json`` for every finished run, as it finishes, with a ``batch`` block
  (key, variant, mass); with ``log: true`` also ``runs/<name>.mcap``;
* ``runs.parquet`` and ``runs.csv``: one row per planned run, the identifying columns first, then
  ``status`` (``ok`` or ``failed``), ``error``, and every figure of the summary flattened to
  dotted column names (``drivability.peak_jerk_p95_mps3``, ``energy_audit.converter_loss_j``, …);
* ``batch.json``: the job, the engine, counts, timings and the failures.

A second call with the same job skips every run whose summary is there with the same key
(resumable after Ctrl-C, a lost cluster or a failure fixed in the input). A run that fails is
retried once, then reported in its row; the others are not lost.
"""

from __future__ import annotations

import hashlib
import json
import os
import stat
import time
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Callable

from hdpt import __version__, _jit_cache, stop
from hdpt.compile import check_steps, compile_run
from hdpt.config import Cycle, Schedule, Vehicle, load_cycle, load_schedule, resolve_file, validate_doc
from hdpt.config.jobs import MAX_RUNS, JobFile, RunEntry, Variant
from hdpt.config.yaml_io import load_yaml, with_lines
from hdpt.errors import ConfigError, HdptError, OutputError, UsageError
from hdpt.io import atomic
from hdpt.io.tables import write_table
from hdpt.study.derive import DeriveSettings, fixed_schedule
from hdpt.study.engine import DaskEngine, LocalEngine, TaskFailure
from hdpt.study.runner import RunTask, VehicleRef, _derived_path, derive_task, simulate_task
from hdpt.summary import flat_figures
from hdpt.units import ms_to_s

Engine = LocalEngine | DaskEngine
Progress = Callable[[int, int], None]
MAX_SUMMARY_BYTES = 16 * 1024 * 1024  # a run's summary is a few kB
ID_COLUMNS = ("run", "vehicle", "variant", "mass_kg", "cycle", "schedule", "alpha_deg", "stepping", "dt_s", "status", "error")


@dataclass(frozen=True)
class BatchRun:
    """One planned run of a batch."""

    name: str
    key: str
    vehicle: VehicleRef
    variant: str
    cycle: Cycle
    cycle_path: str
    schedule: Schedule | None  # None: derived for α
    schedule_path: str
    alpha_deg: float

    @property
    def schedule_label(self) -> str:
        return "derived" if self.schedule is None else Path(self.schedule_path).stem


@dataclass
class BatchResult:
    out_dir: Path
    rows: list[dict]
    table_paths: list[Path]
    computed: int
    reused: int
    failures: list[dict] = field(default_factory=list)
    wall_s: float = 0.0


_LINES: dict[int, tuple[JobFile, Callable[[tuple], int | None]]] = {}


def load_job(path: str | Path) -> JobFile:
    """The validated job file; the lines of its keys are kept for the messages of ``plan``."""
    doc = load_yaml(path)
    job = validate_doc(JobFile, doc)
    _LINES[id(job)] = (job, doc.line_of)
    return job


def _line(job: JobFile, where: str) -> str:
    hit = _LINES.get(id(job))
    if hit is None or hit[0] is not job:
        return ""
    loc = tuple(int(p) if p.isdigit() else p for p in where.split("."))
    line = hit[1](loc)
    return f"{line}:" if line else ""


def _with_mass(ref: VehicleRef, variant: Variant | RunEntry | None) -> tuple[VehicleRef, str]:
    if variant is None or (variant.payload_kg is None and variant.mass_kg is None):
        return ref, getattr(variant, "variant", None) or ""
    body = ref.vehicle.body
    mass = variant.mass_kg if variant.mass_kg is not None else body.mass_kg + (variant.payload_kg or 0.0)
    name = getattr(variant, "name", None) or getattr(variant, "variant", None)
    if not name:
        name = f"mass{mass:g}kg" if variant.mass_kg is not None else f"payload{variant.payload_kg:g}kg"
    try:
        new_body = type(body).model_validate(body.model_dump() | {"mass_kg": mass})
    except ValueError as exc:
        raise UsageError(f"variant {name!r} of {ref.vehicle.name}: {exc}") from None
    veh: Vehicle = ref.vehicle.model_copy(update={"body": new_body})
    return VehicleRef(veh, ref.path, ref.sha256), name


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


_HASHES: dict[int, tuple[object, str]] = {}


def _model_sha(model) -> str:
    """The hash of a validated model's content, once per object (a batch names the same cycle in many runs)."""
    hit = _HASHES.get(id(model))
    if hit is None or hit[0] is not model:
        hit = (model, _sha(model.model_dump_json()))
        _HASHES[id(model)] = hit
    return hit[1]


def run_key(ref: VehicleRef, cycle: Cycle, schedule: Schedule | None, alpha: float, job: JobFile, settings: DeriveSettings) -> str:
    blob = {
        "vehicle": _model_sha(ref.vehicle),
        "cycle": _model_sha(cycle),
        "schedule": _model_sha(schedule) if schedule is not None else {"derived": asdict(settings)},
        "alpha_deg": alpha,
        "stepping": job.stepping,
        "dt_ms": job.dt_ms,
        "log_rate_hz": job.log_rate_hz if job.log else None,
        "hdpt": [__version__, _jit_cache.package_hash()],
    }
    return _sha(json.dumps(blob, sort_keys=True))[:24]


def settings_of(job: JobFile) -> DeriveSettings:
    return DeriveSettings(method=job.derive_method)


def plan(job: JobFile, job_path: str | Path, say: Callable[[str], None] = lambda s: None) -> list[BatchRun]:
    """Every run of the job, in the order of the file (matrix first), with names and keys."""
    job_path = Path(job_path)
    project = job_path.parent
    settings = settings_of(job)
    vehicles: dict[str, VehicleRef] = {}
    cycles: dict[str, tuple[Cycle, Path]] = {}
    schedules: dict[str, tuple[Schedule, Path]] = {}

    def find(ref: str, kind: str) -> Path:
        p = Path(ref)
        if p.suffix in (".yaml", ".yml") or len(p.parts) > 1:
            return p if p.is_absolute() else project / p
        return resolve_file(ref, kind, project / "_" / "_")  # stems: the job file's project first

    def vehicle(ref: str) -> VehicleRef:
        if ref not in vehicles:
            vehicles[ref] = VehicleRef.load(find(ref, "vehicle"))
        return vehicles[ref]

    def cycle(ref: str) -> tuple[Cycle, Path]:
        if ref not in cycles:
            p = find(ref, "cycle")
            cycles[ref] = (load_cycle(p), p)
        return cycles[ref]

    def schedule(ref: str | None, veh: VehicleRef) -> tuple[Schedule | None, str]:
        if ref == "derived":
            return None, "derived"
        if ref is None:
            p = resolve_file(veh.vehicle.default_schedule, "schedule", Path(veh.path))
            ref = str(p)
        if ref not in schedules:
            p = find(ref, "schedule")
            schedules[ref] = (load_schedule(p), p)
        s, p = schedules[ref]
        return s, str(p)

    m = job.matrix
    # the size first (a huge matrix is refused before anything is loaded), then every file the job names,
    # all problems at once
    n_runs = len(job.runs)
    if m is not None:
        n_var = sum(max(1, len(e.variants)) if not isinstance(e, str) else 1 for e in m.vehicles)
        n_runs += n_var * len(m.cycles) * max(1, len(m.schedules)) * max(1, len(m.alpha_deg))
    if n_runs > MAX_RUNS:
        raise UsageError(f"{job_path}: the batch has {n_runs} runs, over the limit of {MAX_RUNS:,} per job file")
    problems: list[str] = []

    def check(where: str, fn, *args) -> None:
        try:
            fn(*args)
        except HdptError as exc:
            problems.append(f"{job_path}:{_line(job, where)} {where}: {exc}")

    if m is not None:
        for i, entry in enumerate(m.vehicles):
            check(f"matrix.vehicles.{i}", vehicle, entry if isinstance(entry, str) else entry.vehicle)
        for i, c in enumerate(m.cycles):
            check(f"matrix.cycles.{i}", cycle, c)
        for i, sname in enumerate(m.schedules):
            if sname != "derived":
                check(f"matrix.schedules.{i}", lambda r: schedules.setdefault(r, (load_schedule(find(r, "schedule")), find(r, "schedule"))), sname)
    for i, r in enumerate(job.runs):
        check(f"runs.{i}.vehicle", vehicle, r.vehicle)
        check(f"runs.{i}.cycle", cycle, r.cycle)
        if r.schedule not in (None, "derived"):
            check(f"runs.{i}.schedule", lambda ref: schedules.setdefault(ref, (load_schedule(find(ref, "schedule")), find(ref, "schedule"))), r.schedule)
    for vkey, vobj in list(vehicles.items()):
        check(f"the default schedule of {vkey}", schedule, None, vobj)
    if problems:
        raise UsageError("\n".join(problems) if len(problems) == 1 else f"{len(problems)} problems:\n" + "\n".join(problems))

    specs: list[tuple[VehicleRef, str, str, str | None, float | None]] = []  # (vehicle, variant, cycle, schedule, α)
    if m is not None:
        for entry in m.vehicles:
            e = entry if not isinstance(entry, str) else None
            base = vehicle(entry if isinstance(entry, str) else entry.vehicle)
            variants: list[Variant | None] = list(e.variants) if e is not None and e.variants else [None]
            for var in variants:
                ref, vname = _with_mass(base, var)
                for c in m.cycles:
                    for s in m.schedules or [None]:  # type: ignore[list-item]
                        for a in m.alpha_deg or [None]:  # type: ignore[list-item]
                            specs.append((ref, vname, c, s, a))
    for r in job.runs:
        ref, vname = _with_mass(vehicle(r.vehicle), r)
        specs.append((ref, vname, r.cycle, r.schedule, r.alpha_deg))
    out: list[BatchRun] = []
    seen: dict[str, int] = {}
    say(f"{len(specs)} runs")
    for k, (ref, vname, c, sref, aref) in enumerate(specs):
        if k % 200 == 0:
            stop.check()  # SIGTERM while a large batch is planned
        cyc, cpath = cycle(c)
        sched, spath = schedule(sref, ref)
        alpha = float(aref if aref is not None else ref.vehicle.engine_controller.alpha_deg)
        vlabel = ref.vehicle.name + (f".{vname}" if vname else "")
        slabel = "derived" if sched is None else Path(spath).stem
        name = f"{vlabel}-{cyc.name}-{slabel}-a{alpha:g}"
        if name in seen:
            raise UsageError(f"the batch has two runs named {name} (entries {seen[name] + 1} and {len(out) + 1}): each run must differ")
        seen[name] = len(out)
        key = run_key(ref, cyc, sched, alpha, job, settings)
        out.append(BatchRun(name, key, ref, vname, cyc, str(cpath), sched, spath if sched is not None else _derived_path(alpha), alpha))
    _preflight(out, job, job_path)
    return out


def _preflight(runs: list[BatchRun], job: JobFile, job_path: Path) -> None:
    """What compiling a run would refuse, found before any run starts (exit 2, nothing written) rather than as a
    failed run each: a schedule's gears against its vehicle's gearbox, α and the step against the model (once per
    distinct vehicle, schedule and α, on a cycle of a second at rest), and each cycle's number of steps."""
    dt_s = ms_to_s(job.dt_ms)
    rest = Cycle(schema_version=1, name="preflight", time_s=[0.0, 1.0], speed_mps=[0.0, 0.0])
    problems: list[str] = []
    done: set[tuple] = set()

    def check(key: tuple, run: BatchRun, fn: Callable[[], Any]) -> None:
        if key in done:
            return
        done.add(key)
        try:
            fn()
        except ConfigError as exc:
            problems.append(f"{job_path}: run {run.name}: {with_lines(exc)}")
        except HdptError as exc:
            problems.append(f"{job_path}: run {run.name}: {exc}")

    for r in runs:  # the step against each cycle first (a step that fails there fails the model's check too)
        check(("cycle", r.cycle_path), r, partial(check_steps, r.cycle, dt_s))
    for r in runs if not problems else []:
        sched = r.schedule or fixed_schedule(1)  # a derived schedule is made for the vehicle's own gears
        model = partial(
            compile_run,
            r.vehicle.vehicle,
            rest,
            sched,
            dt_s=dt_s,
            log_rate_hz=job.log_rate_hz,
            alpha_deg=r.alpha_deg,
            adaptive=job.stepping == "adaptive",
            schedule_file=r.schedule_path,
            vehicle_file=r.vehicle.path,
        )
        check(("model", r.vehicle.path, r.variant, r.schedule_path if r.schedule else "derived", r.alpha_deg), r, model)
        if len(problems) >= 20:
            break
    if problems:
        raise UsageError(problems[0] if len(problems) == 1 else f"{len(problems)} problems:\n" + "\n".join(problems))


def _summary_path(out_dir: Path, run: BatchRun) -> Path:
    return out_dir / "runs" / f"{run.name}.summary.json"


def _finished(out_dir: Path, run: BatchRun, need_log: bool) -> dict | None:
    """The summary of a run finished by an earlier call with the same key, if there is one."""
    p = _summary_path(out_dir, run)
    try:
        st = os.stat(p)
        if not stat.S_ISREG(st.st_mode) or st.st_size > MAX_SUMMARY_BYTES:
            return None  # a FIFO would block the read for ever; a huge file is not one of ours
        summary = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict) or not isinstance(summary.get("batch"), dict) or summary["batch"].get("key") != run.key:
        return None
    if not all(isinstance(summary.get(k), int | float) and not isinstance(summary.get(k), bool) for k in ("fuel_kg", "distance_km", "shift_count")):
        return None  # not a summary hdpt wrote (edited or damaged): the run is computed again
    if need_log and not (out_dir / "runs" / f"{run.name}.mcap").is_file():
        return None
    return summary


SKIP = {"inputs", "batch", "hdpt_version", "vehicle", "cycle", "schedule", "alpha_deg", "dt_s"}


def table_row(run: BatchRun, summary: dict | None, failure: dict | None) -> dict[str, Any]:
    row: dict[str, Any] = {
        "run": run.name,
        "vehicle": run.vehicle.vehicle.name,
        "variant": run.variant,
        "mass_kg": run.vehicle.vehicle.body.mass_kg,
        "cycle": run.cycle.name,
        "schedule": run.schedule_label,
        "alpha_deg": run.alpha_deg,
        "stepping": "",
        "dt_s": None,
        "status": "ok" if summary is not None else "failed",
        "error": "" if failure is None else f"{failure['kind']}: {failure['message']}",
    }
    if summary is not None:
        row["dt_s"] = summary.get("dt_s")
        flat = flat_figures({k: v for k, v in summary.items() if k not in SKIP}, lists_as_json=True)
        row["stepping"] = flat.pop("stepping.mode", "") or ""
        row.update({k: v for k, v in flat.items() if k not in ID_COLUMNS})  # the identifying columns are the batch's, not the file's
    return row


def run_batch(
    job: JobFile,
    job_path: str | Path,
    out_dir: str | Path,
    *,
    engine: Engine,
    progress: Progress | None = None,
    resume: bool = True,
    say: Callable[[str], None] = lambda s: None,
) -> BatchResult:
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    for d in (out_dir, out_dir / "runs"):  # before planning (which may take a while): an --out in the way fails at once
        if d.exists() and not d.is_dir():
            raise OutputError(f"output path {d} exists and is not a directory")
    runs = plan(job, job_path, say)
    atomic.check_writable(out_dir / "runs")  # created only for a job that plans
    for target in (out_dir / "runs.parquet", out_dir / "runs.csv", out_dir / "batch.json", *(_summary_path(out_dir, r) for r in runs)):
        atomic.check_target(target)  # a folder, FIFO or device in the way is found before anything runs
    settings = settings_of(job)
    summaries: dict[int, dict] = {}
    failures: dict[int, dict] = {}
    if resume:
        for k, r in enumerate(runs):
            s = _finished(out_dir, r, job.log)
            if s is not None:
                summaries[k] = s
    todo = [k for k in range(len(runs)) if k not in summaries]
    reused = len(summaries)
    if reused:
        say(f"{reused} of {len(runs)} runs finished by an earlier call with the same inputs: not recomputed")

    # derived schedules first: one per (vehicle variant, α) that a run still to do needs
    need = sorted({(runs[k].vehicle.vehicle.model_dump_json(), runs[k].alpha_deg) for k in todo if runs[k].schedule is None})
    refs = {(runs[k].vehicle.vehicle.model_dump_json(), runs[k].alpha_deg): runs[k].vehicle for k in todo if runs[k].schedule is None}
    total = len(need) + len(todo)
    done = [0]

    def tick(n: int, _total: int) -> None:
        if progress:
            progress(done[0] + n, total)

    derived: dict[tuple[str, float], Schedule | TaskFailure] = {}
    if need:
        got = engine.map(derive_task, [(refs[n], n[1], settings) for n in need], tick, retries=1, collect=True)
        derived = dict(zip(need, got))
        done[0] = len(need)
    tasks: list[RunTask] = []
    task_runs: list[int] = []
    log_dir = str(out_dir / "runs") if job.log else None
    for k in todo:
        r = runs[k]
        sched = r.schedule if r.schedule is not None else derived[(r.vehicle.vehicle.model_dump_json(), r.alpha_deg)]
        if isinstance(sched, TaskFailure):
            failures[k] = {"run": r.name, "kind": sched.kind, "message": f"deriving its schedule failed: {sched.message}", "attempts": sched.attempts}
            continue
        tasks.append(RunTask(r.vehicle, r.cycle, r.cycle_path, sched, r.schedule_path, r.alpha_deg, job.stepping, log_dir, r.name, ms_to_s(job.dt_ms)))
        task_runs.append(k)

    def each(i: int, result: Any) -> None:
        k = task_runs[i]
        if isinstance(result, TaskFailure):
            failures[k] = {"run": runs[k].name, "kind": result.kind, "message": result.message, "attempts": result.attempts}
            return
        r = runs[k]
        result["batch"] = {"job": job.name, "key": r.key, "variant": r.variant, "mass_kg": r.vehicle.vehicle.body.mass_kg, "run": r.name}
        atomic.write_json(_summary_path(out_dir, r), result)  # at once: an interrupted batch resumes from here
        summaries[k] = result

    engine.map(simulate_task, tasks, tick, retries=1, collect=True, each=each)
    rows = [table_row(r, summaries.get(k), failures.get(k)) for k, r in enumerate(runs)]
    paths = write_table(rows, out_dir / "runs", first=ID_COLUMNS)
    wall = time.perf_counter() - t0
    atomic.write_json(
        out_dir / "batch.json",
        {
            "hdpt_version": __version__,
            "job": job.model_dump(mode="json"),
            "job_file": str(job_path),
            "engine": engine.name,
            "workers": engine.workers,
            "runs": len(runs),
            "computed": len(tasks) - sum(1 for k in task_runs if k in failures),
            "reused": reused,
            "failed": len(failures),
            "wall_s": wall,
            "failures": [failures[k] for k in sorted(failures)],
        },
    )
    return BatchResult(out_dir, rows, paths, len(summaries) - reused, reused, [failures[k] for k in sorted(failures)], wall)
