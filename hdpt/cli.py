"""Command line: a few lines per command, calling hdpt.api."""

from __future__ import annotations

import errno
import json
import os
import signal
import sys
import time
from typing import Any

import click

from hdpt import __version__, _aot, _jit_cache, stop
from hdpt.errors import HdptError


class Progress:
    """A one-line progress bar on stderr, shown only once a run has taken more than a moment."""

    def __init__(self, label: str, delay_s: float = 0.5, unit: str = "s simulated"):
        self.label = label
        self.unit = unit
        self.t0 = time.monotonic()
        self.delay_s = delay_s
        self.shown = False
        self.enabled = sys.stderr is not None and sys.stderr.isatty()  # None: standard error closed (`2>&-`)

    def __call__(self, done: float, total: float) -> None:
        if not self.enabled or time.monotonic() - self.t0 < self.delay_s:
            return
        frac = done / total if total > 0 else 1.0
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r{self.label} [{bar:<30}] {done:8.0f} / {total:.0f} {self.unit}")
        sys.stderr.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            sys.stderr.write("\n")


def _terminate_like_ctrl_c() -> None:
    """SIGTERM and SIGHUP end a command the way Ctrl-C does: temporary files are removed, a study's
    pool is shut down (its forked workers get the signal from their parent), exit code 130."""
    parent = os.getpid()
    stop.requested = False

    def handler(signum, _frame):
        if stop.requested and os.getpid() == parent:  # the second signal: now
            raise KeyboardInterrupt
        # honoured at the next safe point (hdpt.stop); in a forked pool worker too, so that the
        # worker's run removes its temporary files and reports back instead of dying
        stop.requested = True

    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, handler)


class Main(click.Group):
    """Turns hdpt errors into one clear message and their exit code (2 = bad input)."""

    def invoke(self, ctx):
        from hdpt.io import atomic

        _terminate_like_ctrl_c()
        atomic.TRACK["pid"] = os.getpid()
        try:
            return self._invoke(ctx)
        except BaseException as exc:
            if not (isinstance(exc, click.exceptions.Exit) and exc.exit_code == 0):
                atomic.remove_created_dirs()  # a failed command leaves no empty output folders
            raise
        finally:
            atomic.TRACK["pid"] = None
            atomic.CREATED_DIRS.clear()

    def _invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except HdptError as exc:
            try:
                click.echo(f"error: {exc}", err=True)
                log_path, log_error = getattr(exc, "log_path", None), getattr(exc, "log_error", None)
                if log_path:
                    click.echo(f"the log up to the fault is in {log_path}", err=True)
                if log_error:
                    click.echo(log_error, err=True)
            except OSError:  # standard error is closed or full: the exit code still tells
                pass
            ctx.exit(exc.exit_code)
        except _jit_cache.CACHE_ERRORS as exc:
            # numba's compiled-code cache is damaged: delete it and run the command once more, afresh
            folder = _jit_cache.active_folder()
            if os.environ.get("HDPT_CACHE_REBUILT") or folder is None or not _jit_cache.from_damaged_cache(exc):
                raise
            import shutil

            shutil.rmtree(folder, ignore_errors=True)
            click.echo(f"the compiled-code cache {folder} was damaged: deleted it, compiling afresh", err=True)
            os.environ["HDPT_CACHE_REBUILT"] = "1"
            os.execv(sys.executable, [sys.executable, "-m", "hdpt", *sys.argv[1:]])
        except OSError as exc:  # standard output or error unwritable (a full disk, a closed pipe)
            if exc.errno is None:
                raise
            if exc.errno == errno.EPIPE:  # the reader stopped early (`hdpt diff A B | head`): quiet, as Unix tools are
                sys.stdout = open(os.devnull, "w")  # noqa: SIM115  (nothing more can reach the broken stream at exit)
                ctx.exit(128 + signal.SIGPIPE)
            try:
                click.echo(f"error: cannot write the output: {exc.strerror or exc}", err=True)
            except OSError:
                pass
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115  (nothing more can reach the broken stream at exit)
            ctx.exit(2)
        except KeyboardInterrupt:  # outside a simulation (loading, writing study files)
            click.echo("\ninterrupted: no partial output was left under a final name", err=True)
            ctx.exit(130)


_END_AT_ONCE: list[bool] = []  # set by a command whose work is all written and whose threads are idle when it returns


def entry() -> None:
    """The ``hdpt`` console command (and ``python -m hdpt``): ``main``. After ``hdpt run`` the process
    then ends at once with the command's exit code (``os._exit``), its output flushed, without
    Python's teardown of everything loaded (50–80 ms of a 0.65 s run here: numpy, pydantic, the
    compiled kernel). ``run`` has committed its files when it returns, and its only threads, the log
    encoder's, are idle. Exit handlers (``atexit``) do not run then; under a profiler, coverage or a
    debugger (``sys.getprofile``, ``sys.gettrace``) the process exits the ordinary way, as do the other
    commands (pools, servers, a bus) and a run that fails. Code that embeds hdpt calls ``hdpt.api``."""
    try:
        main()
        code: Any = 0
    except SystemExit as exc:
        code = exc.code
    if not _END_AT_ONCE or not isinstance(code, int) or sys.gettrace() is not None or sys.getprofile() is not None:
        sys.exit(code)  # a profiler, coverage or a debugger writes its results in the ordinary teardown
    try:
        for stream in (sys.stdout, sys.stderr):
            if stream is not None:  # None: the descriptor was closed when the process started (`>&-`)
                stream.flush()
    except (OSError, ValueError):  # the ordinary exit reports what cannot be written
        sys.exit(code)
    os._exit(code)


@click.group(cls=Main)
@click.version_option(__version__, prog_name="hdpt")
def main() -> None:
    """hdpt — heavy-duty powertrain simulator (see README.md)."""
    _aot.on_first_jit(_say_compiling)


def _say_compiling(why: str) -> None:
    """Said once, on a terminal, when numba's JIT is about to serve with an empty cache (the run
    compiles first, silently, for about a minute)."""
    if sys.stderr is not None and sys.stderr.isatty() and _jit_cache.looks_cold():
        click.echo(f"hdpt: {why}; compiling the kernel with numba's JIT (about a minute, once: it is cached)", err=True)


@main.command()
@click.argument("vehicle", type=click.Path(dir_okay=False))
@click.option("--cycle", help="Cycle file or shipped stem (default: the vehicle's default_cycle).")
@click.option("--schedule", help="Schedule file or shipped stem (default: the vehicle's default_schedule).")
@click.option("--alpha", "alpha_deg", type=float, help="Throttle slope angle α in degrees (default: the vehicle file's).")
@click.option("--dt-ms", type=float, default=1.0, show_default=True, help="Time step, ms.")
@click.option("--log-rate-hz", type=float, default=50.0, show_default=True, help="MCAP log rate; 1000 at 1 ms = every step.")
@click.option("--out", "out_dir", default="runs", show_default=True, help="Output directory.")
@click.option("--no-log", is_flag=True, help="Write only the summary, no MCAP log.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@click.option("--strict", is_flag=True, help="Stop with an error when the engine leaves the fuel map's grid.")
@click.option(
    "--stepping",
    type=click.Choice(["fixed", "adaptive"]),
    default="fixed",
    show_default=True,
    help="fixed: every step --dt-ms; adaptive: --dt-long-ms while nothing fast happens (README, Adaptive stepping).",
)
@click.option("--dt-long-ms", type=float, default=None, help="Adaptive stepping's long step, ms (default 50; at most 100).")
@click.option("--timeseries", type=click.Choice(["parquet", "csv"]), help="Also write the log rows as <stem>.timeseries.parquet (or .csv), named columns.")
@click.option(
    "--log-time",
    type=click.Choice(["sim", "wall"]),
    default="sim",
    show_default=True,
    help="MCAP log times: simulated time (runs line up in Foxglove; the same run gives the same file) or wall-clock start + simulated time.",
)
def run(vehicle, cycle, schedule, alpha_deg, dt_ms, log_rate_hz, out_dir, no_log, as_json, strict, stepping, dt_long_ms, timeseries, log_time):
    """Simulate VEHICLE on a cycle; write <vehicle>-<cycle>-<schedule>.mcap and .summary.json.

    Files unchanged since the same command last ran here are not validated again: their compiled
    inputs come from the input cache in $HDPT_CACHE_DIR/inputs (README, Caches; HDPT_INPUT_CACHE=0: off)."""
    from hdpt import api
    from hdpt.summary import format_table
    from hdpt.units import ms_to_s

    if dt_long_ms is not None and stepping != "adaptive":
        from hdpt.errors import UsageError

        raise UsageError("--dt-long-ms is adaptive stepping's long step: give --stepping adaptive with it")
    prepared = api.prepare_files(  # through the input cache: unchanged files are not loaded and validated again
        vehicle,
        cycle,
        schedule,
        alpha_deg=alpha_deg,
        dt_s=ms_to_s(dt_ms),
        log_rate_hz=log_rate_hz,
        strict=strict,
        stepping=stepping,
        dt_long_s=api.DT_LONG_S if dt_long_ms is None else ms_to_s(dt_long_ms),
        rows=not no_log or timeseries is not None,
    )
    for text in prepared.facts.warnings:
        click.echo(f"warning: {text}", err=True)
    bar = Progress(f"{prepared.facts.vehicle}/{prepared.facts.cycle}")
    try:
        out = api.run_prepared(prepared, out_dir=out_dir, write_log=not no_log, progress=bar, timeseries=timeseries, log_time=log_time)
    finally:
        bar.close()
    if as_json:
        click.echo(json.dumps(out.summary, indent=2))
    else:
        click.echo(format_table(out.summary))
    for p in (out.mcap_path, out.timeseries_path, out.summary_path):
        if p is not None:
            click.echo(f"wrote {p}", err=as_json)
    _END_AT_ONCE.append(True)


class Address(click.ParamType):
    """A J1939 source address, decimal or 0x-hex, 0-253."""

    name = "address"

    def convert(self, value, param, ctx):
        if isinstance(value, int):
            n = value
        else:
            try:
                n = int(str(value), 0)
            except ValueError:
                self.fail(f"{value!r} is not an address (decimal, or hex as 0x5A)", param, ctx)
        if not 0 <= n <= 253:
            self.fail(f"{value} is not a J1939 source address 0-253 (254 is the null address, 255 global)", param, ctx)
        return n


def _bus_options(f):
    f = click.option(
        "--bus",
        "interface",
        default="udp_multicast",
        show_default=True,
        help="python-can interface: udp_multicast (two processes on one machine), virtual (one process), socketcan (hardware), …",
    )(f)
    f = click.option("--channel", help="Bus channel: the multicast group for udp_multicast, can0 for socketcan (default: the interface's).")(f)
    f = click.option("--bus-port", type=int, help="udp_multicast: the UDP port (default python-can's, 43113); give each rig its own.")(f)
    f = click.option("--bitrate", type=int, help="Bit rate for interfaces that set it (J1939: 250000 or 500000).")(f)
    f = click.option("--tick-ms", type=float, default=10.0, show_default=True, help="Control tick, ms (a whole number of 1 ms kernel steps).")(f)
    f = click.option("--ref-torque-nm", type=float, help="Reference engine torque (SPN 544) both sides use (default: the full-load curve's peak).")(f)
    f = click.option("--controller-sa", type=Address(), default="0x5A", show_default=True, help="The controller's J1939 source address, 0-253 (0x27 or 39).")(f)
    return f


@main.command()
@click.argument("vehicle", type=click.Path(dir_okay=False))
@click.option("--cycle", help="Cycle file or shipped stem (default: the vehicle's default_cycle).")
@click.option("--schedule", help="Schedule file or shipped stem (sets the start gear; the controller is outside).")
@click.option("--realtime", "realtime", type=float, default=1.0, show_default=True, help="Pace to the wall clock: simulated seconds per wall second.")
@click.option("--lockstep", is_flag=True, help="Each tick waits for the controller's answer: deterministic, as fast as both sides go.")
@click.option("--watchdog-ticks", type=click.IntRange(min=1), default=10, show_default=True, help="Ticks without a valid TSC1 before the safe state.")
@click.option(
    "--on-watchdog",
    type=click.Choice(["stop", "continue"]),
    default="stop",
    show_default=True,
    help="stop: FATAL event, fault log, exit 3; continue: WARNING, safe state until the controller is back.",
)
@click.option("--lockstep-timeout-s", type=float, default=2.0, show_default=True, help="Lockstep: wall time to wait for an answer before the watchdog trips.")
@click.option("--connect-timeout-s", type=float, default=30.0, show_default=True, help="Wall time to wait for the controller's first TSC1.")
@click.option("--duration-s", type=float, help="Stop after this much simulated time (default: the whole cycle).")
@click.option("--log-rate-hz", type=float, default=50.0, show_default=True, help="MCAP log rate of the plant's channels.")
@click.option(
    "--spin/--no-spin",
    default=True,
    show_default=True,
    help="Real time: spin between ticks (one core busy, ticks on time) or sleep (late by up to ~2 ms).",
)
@click.option("--live", is_flag=True, help="Serve the plant's channels to Foxglove while it runs (ws://localhost:8765).")
@click.option("--live-port", type=int, default=8765, show_default=True, help="Port of the live view's WebSocket server.")
@click.option("--out", "out_dir", default="runs", show_default=True, help="Output directory.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@_bus_options
def hil(
    vehicle,
    cycle,
    schedule,
    realtime,
    lockstep,
    watchdog_ticks,
    on_watchdog,
    lockstep_timeout_s,
    connect_timeout_s,
    duration_s,
    log_rate_hz,
    spin,
    live,
    live_port,
    out_dir,
    as_json,
    **bus,
):
    """The plant on a CAN bus, against an outside controller (README, Controller in the loop)."""
    from hdpt import api
    from hdpt import hil as H
    from hdpt.summary import format_table
    from hdpt.units import ms_to_s

    if lockstep and click.get_current_context().get_parameter_source("realtime") == click.core.ParameterSource.COMMANDLINE:
        from hdpt.errors import UsageError

        raise UsageError("--lockstep and --realtime exclude each other: lockstep runs as fast as both sides go")
    inputs = api.load_inputs(vehicle, cycle, schedule)
    opts = H.HilOptions(
        interface=bus["interface"],
        channel=bus["channel"],
        bus_port=bus["bus_port"],
        bitrate=bus["bitrate"],
        realtime=None if lockstep else realtime,
        lockstep=lockstep,
        tick_s=ms_to_s(bus["tick_ms"]),
        watchdog_ticks=watchdog_ticks,
        on_watchdog=on_watchdog,
        lockstep_timeout_s=lockstep_timeout_s,
        connect_timeout_s=connect_timeout_s,
        ref_torque_nm=bus["ref_torque_nm"],
        controller_sa=bus["controller_sa"],
        duration_s=duration_s,
        spin=spin,
    )
    view = None
    if live:
        from hdpt.io.live import LiveView

        view = LiveView(tuple(inputs.vehicle.gearbox.clutches), port=live_port, extra_channels=H.can_topics())
        click.echo(f"live view: open ws://localhost:{view.port} in Foxglove (Open connection → Foxglove WebSocket)", err=True)
        opts.live = view
    bar = Progress(f"{inputs.vehicle.name}/{inputs.cycle.name} hil")
    try:
        out = H.run_hil(inputs, opts, out_dir=out_dir, log_rate_hz=log_rate_hz, progress=bar, say=lambda s: click.echo(s, err=True))
    finally:
        bar.close()
        if view is not None:
            view.close()
    click.echo(json.dumps(out.summary, indent=2) if as_json else format_table(out.summary) + "\n" + H.format_report(out.summary["hil"]))
    for p in (out.mcap_path, out.summary_path):
        if p is not None:
            click.echo(f"wrote {p}", err=as_json)


@main.command()
@click.argument("vehicle", type=click.Path(dir_okay=False))
@click.option("--schedule", help="Schedule file or shipped stem (default: the vehicle's default_schedule).")
@click.option("--alpha", "alpha_deg", type=float, help="Throttle slope angle α in degrees (default: the vehicle file's).")
@click.option("--lockstep", is_flag=True, help="Accepted for symmetry with hdpt hil: the controller answers each tick either way.")
@click.option("--idle-exit-s", type=float, default=10.0, show_default=True, help="Exit once the plant has been silent this long.")
@click.option("--connect-timeout-s", type=float, default=60.0, show_default=True, help="Exit 3 if no plant speaks within this time.")
@_bus_options
def ecu(vehicle, schedule, alpha_deg, lockstep, idle_exit_s, connect_timeout_s, **bus):
    """hdpt's reference powertrain controller (α table, idle governor, shift schedule) on a CAN bus."""
    from hdpt import api
    from hdpt import hil as H
    from hdpt.units import ms_to_s

    inputs = api.load_inputs(vehicle, None, schedule)
    opts = H.EcuOptions(
        interface=bus["interface"],
        channel=bus["channel"],
        bus_port=bus["bus_port"],
        bitrate=bus["bitrate"],
        tick_s=ms_to_s(bus["tick_ms"]),
        ref_torque_nm=bus["ref_torque_nm"],
        controller_sa=bus["controller_sa"],
        connect_timeout_s=connect_timeout_s,
        idle_exit_s=idle_exit_s,
    )
    rep = H.run_ecu(inputs, opts, alpha_deg=alpha_deg, say=lambda s: click.echo(s, err=True))
    click.echo(f"ecu: {rep.ticks} ticks answered, {rep.frames_sent} frames sent, {rep.frames_received} received; ignored: {rep.frames_ignored or 'none'}")


def _settings(method: str, accelerations: str | None, hysteresis_mph: float, min_upshift_mph: float):
    from hdpt.errors import UsageError
    from hdpt.study.derive import ACCELERATIONS_MPH_PER_S, DeriveSettings

    acc: tuple[float, ...] = ACCELERATIONS_MPH_PER_S
    if accelerations:
        try:
            acc = tuple(float(a) for a in accelerations.split(","))
        except ValueError:
            raise UsageError(f"--accelerations {accelerations!r}: expected a comma list of mph/s") from None
    return DeriveSettings(method=method.replace("-", "_"), accelerations_mph_per_s=acc, hysteresis_mph=hysteresis_mph, min_upshift_speed_mph=min_upshift_mph)


def _study_options(f):
    f = click.option(
        "--method",
        type=click.Choice(["dynamic", "quasi-static"]),
        default="dynamic",
        show_default=True,
        help="Schedule derivation: manual-gear ramps simulated, or steady operating points.",
    )(f)
    f = click.option("--accelerations", help="Ramp accelerations in mph/s (default 0.2,0.4,0.6,0.8,1,2,3).")(f)
    f = click.option("--hysteresis-mph", type=float, default=3.0, show_default=True, help="Downshift line below the upshift line.")(f)
    f = click.option("--min-upshift-mph", type=float, default=5.0, show_default=True, help="Never upshift below this speed.")(f)
    return f


def _jobs_log(f):
    f = click.option("--jobs", type=click.IntRange(min=1), default=None, help="Parallel simulations on this machine (default: all cores).")(f)
    f = click.option("--scheduler", help="Run on a Dask cluster instead: tcp://host:8786 (a running scheduler) or local:N (N local workers).")(f)
    f = click.option("--log", "write_logs", is_flag=True, help="Also write each run's MCAP log into --out/logs.")(f)
    f = click.option(
        "--stepping",
        type=click.Choice(["fixed", "adaptive"]),
        default="fixed",
        show_default=True,
        help="The runs' stepping (README, Adaptive stepping); the derivation's ramps always use the fixed step.",
    )(f)
    return f


@main.command("derive-schedule")
@click.argument("vehicle", type=click.Path(dir_okay=False))
@click.option("--alpha", "alpha_text", help="Throttle slope angle α, degrees (default: the vehicle file's).")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="Schedule file to write.")
@click.option("--plots", "plots_dir", type=click.Path(file_okay=False), help="Folder for the PNGs (default: next to --output).")
@_study_options
def derive_schedule(vehicle, alpha_text, output, plots_dir, method, accelerations, hysteresis_mph, min_upshift_mph):
    """Derive the fuel-optimal speed–throttle schedule for one α (docs/model.md §9)."""
    from pathlib import Path

    from hdpt.api import file_sha256
    from hdpt.config import load_vehicle, resolve_file
    from hdpt.io import plots
    from hdpt.study.derive import derive
    from hdpt.study.runner import one_alpha, write_schedule

    vpath = resolve_file(vehicle, "vehicle")
    veh = load_vehicle(vpath)
    alpha = one_alpha(alpha_text) if alpha_text else veh.engine_controller.alpha_deg
    s = _settings(method, accelerations, hysteresis_mph, min_upshift_mph)
    out = Path(output)
    pdir = Path(plots_dir) if plots_dir else out.parent
    from hdpt.io import atomic

    atomic.check_writable(out.parent)  # both folders before the (slow) derivation, so nothing is half done
    atomic.check_writable(pdir)
    atomic.check_target(out)
    for png in ("fuel_rate.png", "shift_map.png"):
        atomic.check_target(pdir / f"{out.stem}.{png}")
    d = derive(veh, alpha, s, vehicle_sha256=file_sha256(vpath), vehicle_file=str(vpath))
    write_schedule(d.schedule, out)
    ai = min(range(len(s.accelerations_mph_per_s)), key=lambda k: abs(s.accelerations_mph_per_s[k] - 1.0))
    pngs = [
        plots.fuel_rate_by_gear(d.curves, ai, s.accelerations_mph_per_s, veh.name, pdir / f"{out.stem}.fuel_rate.png", alpha_deg=alpha),
        plots.shift_map(d.schedule, d.points, f"{veh.name}, α = {alpha:g}° ({s.method})", pdir / f"{out.stem}.shift_map.png"),
    ]
    click.echo(f"{veh.name}, α = {alpha:g}°, method {s.method}: crossing points (speed mph @ pedal %)")
    for fit in d.fits:
        g = fit["from_gear"]
        pts = ", ".join(f"{p['speed_mph']:.1f}@{p['pedal_pct']:.0f}" for p in d.points if p["from_gear"] == g)
        click.echo(
            f"  {g}→{g + 1}: {pts or 'none'}; fit v = {fit['intercept_mph']:.2f} + {fit['slope_mph_per_pedal_pct']:.4f}·pedal, "
            f"clamped ≥ {fit['min_upshift_speed_mph']:.1f} mph"
        )
    for p in (out, *pngs):
        click.echo(f"wrote {p}")


def _fmt(value, fmt: str) -> str:
    if value is None:
        return "–"
    try:
        return fmt.format(value)
    except (ValueError, TypeError):  # a reused summary edited by hand: show what is there
        return _printable(str(value))


def _printable(text: str) -> str:
    """Text without terminal control characters (a value from a file must not drive the terminal)."""
    return "".join(c if c.isprintable() else "?" for c in text)


def _print_table(headers, rows):
    w = [max([len(str(h))] + [len(str(r[i])) for r in rows]) for i, h in enumerate(headers)]
    click.echo("  ".join(str(h).ljust(w[i]) for i, h in enumerate(headers)))
    for r in rows:
        click.echo("  ".join(str(c).ljust(w[i]) for i, c in enumerate(r)))


@main.command("sweep-alpha")
@click.argument("vehicle", type=click.Path(dir_okay=False))
@click.option("--cycles", "cycles_text", default="ftp75,us06,udds", show_default=True, help="Comma list of cycle stems or files.")
@click.option("--alpha", "alpha_text", default="5:85:10", show_default=True, help="start:stop:step or a comma list, degrees.")
@click.option(
    "--out", "out_dir", default="runs/sweep-alpha", show_default=True, help="Output folder (the committed studies/ are written with --out studies/sweep)."
)
@_study_options
@_jobs_log
def sweep_alpha(vehicle, cycles_text, alpha_text, out_dir, method, accelerations, hysteresis_mph, min_upshift_mph, jobs, scheduler, write_logs, stepping):
    """For each α derive its schedule and drive each cycle (the paper's Figure 17)."""
    from pathlib import Path

    from hdpt.config import resolve_file
    from hdpt.io import atomic, plots
    from hdpt.study import runner
    from hdpt.study.engine import make_engine

    vpath = resolve_file(vehicle, "vehicle")
    runner.load_vehicle(vpath)
    alphas = runner.parse_alphas(alpha_text)
    cycles = runner.resolve_cycles(cycles_text, vpath)
    s = _settings(method, accelerations, hysteresis_mph, min_upshift_mph)
    out = Path(out_dir)
    atomic.check_writable(out)
    bar = Progress("sweep-alpha", delay_s=0.5, unit="tasks")
    engine = make_engine(scheduler, jobs or runner.default_jobs())
    try:
        res = runner.sweep(vpath, cycles, alphas, s, engine=engine, log_dir=out / "logs" if write_logs else None, progress=bar, stepping=stepping)
    finally:
        bar.close()
        engine.close()
    atomic.write_json(out / "sweep.json", res)
    atomic.write_csv(
        out / "sweep.csv",
        (
            {
                "alpha_deg": a,
                "cycle": c,
                **{
                    k: res["cycles"][c][k][i]
                    for k in ("fuel_kg", "fuel_rel", "fuel_l_per_100km", "shift_count", "speed_error_rms_mps", "trace_violation_s", *runner.DRIVABILITY_KEYS)
                },
            }
            for c in res["cycles"]
            for i, a in enumerate(alphas)
        ),
    )
    png = plots.sweep_figure(res, out / "sweep.png")
    names = list(res["cycles"])
    rows = [[f"{a:g}"] + [f"{res['cycles'][c]['fuel_kg'][i]:.3f} ({res['cycles'][c]['fuel_rel'][i]:.3f})" for c in names] for i, a in enumerate(alphas)]
    rows.append(["best α"] + [_fmt(res["cycles"][c]["best_alpha_deg"], "{:g}°") for c in names])
    _print_table(["α (°)"] + [f"{c} fuel kg (rel.)" for c in names], rows)
    for c in names:
        ex = res["cycles"][c]["excluded_from_best_alpha_deg"]
        if ex:
            click.echo(
                f"{c}: α = {', '.join(f'{a:g}°' for a in ex)} left out of 'best α': more time outside the "
                "trace tolerance than the best-tracking α (they save fuel by driving less)"
            )
    click.echo(f"runs on {stepping} stepping")
    for p in (out / "sweep.json", out / "sweep.csv", png):
        click.echo(f"wrote {p}")


@main.command("compare-schedules")
@click.argument("vehicle", type=click.Path(dir_okay=False))
@click.option("--cycles", "cycles_text", default="ftp75,us06,udds", show_default=True, help="Comma list of cycle stems or files.")
@click.option(
    "--baseline",
    "baseline_text",
    default="alpha=40,schedule=baseline_engine_speed",
    show_default=True,
    help="alpha=…,schedule=… (a file, a shipped stem or derived)[,name=…]",
)
@click.option("--candidate", "candidate_texts", multiple=True, required=True, help="Like --baseline; repeat for more.")
@click.option(
    "--out",
    "out_dir",
    default="runs/compare-schedules",
    show_default=True,
    help="Output folder (the committed studies/ are written with --out studies/compare).",
)
@_study_options
@_jobs_log
def compare_schedules(
    vehicle, cycles_text, baseline_text, candidate_texts, out_dir, method, accelerations, hysteresis_mph, min_upshift_mph, jobs, scheduler, write_logs, stepping
):
    """Compare configurations (α × schedule) against a baseline (the paper's Table 3)."""
    from pathlib import Path

    from hdpt.config import resolve_file
    from hdpt.io import atomic, plots
    from hdpt.study import runner
    from hdpt.study.engine import make_engine

    vpath = resolve_file(vehicle, "vehicle")
    veh = runner.load_vehicle(vpath)
    cycles = runner.resolve_cycles(cycles_text, vpath)
    base = runner.parse_config(baseline_text, veh, vpath)
    cands = [runner.parse_config(t, veh, vpath) for t in candidate_texts]
    if len({c.name for c in [base, *cands]}) != 1 + len(cands):
        from hdpt.errors import UsageError

        raise UsageError("configurations need distinct names (add name=… to tell them apart)")
    s = _settings(method, accelerations, hysteresis_mph, min_upshift_mph)
    out = Path(out_dir)
    atomic.check_writable(out)
    bar = Progress("compare-schedules", delay_s=0.5, unit="runs")
    engine = make_engine(scheduler, jobs or runner.default_jobs())
    try:
        res = runner.compare(vpath, cycles, base, cands, s, engine=engine, log_dir=out / "logs" if write_logs else None, progress=bar, stepping=stepping)
    finally:
        bar.close()
        engine.close()
    atomic.write_json(out / "compare.json", res)
    atomic.write_csv(out / "compare.csv", res["rows"])
    png = plots.compare_figure(res, out / "compare.png")
    click.echo(f"fuel saving (economy gain) against {base.name}, by cycle:")
    names = [c.name for c in cands]
    cyc = list(res["baseline"]["cycles"])
    rows = []
    for c in cyc:
        row = [c, f"{res['baseline']['cycles'][c]['fuel_kg']:.3f} kg"]
        for n in names:
            r = next(x for x in res["rows"] if x["cycle"] == c and x["name"] == n)
            flag = "" if r["tracks_as_well_as_baseline"] else " *"
            row.append(f"{_fmt(r['fuel_saving_pct'], '{:.2f} %')} ({_fmt(r['fuel_economy_gain_pct'], '{:.2f} %')}){flag}")
        rows.append(row)
    _print_table(["cycle", "baseline fuel"] + names, rows)
    if any(not r["tracks_as_well_as_baseline"] for r in res["rows"]):
        click.echo("* follows the trace less well than the baseline (more time outside the ±2 mph tolerance): not a fair saving")
    if "bound" in res:
        click.echo("least fuel of any gear sequence (DP, quasi-static model on the exact trace; the dp rows are its replay in the dynamic kernel):")
        click.echo("  " + ", ".join(f"{c} {b['fuel_kg']:.3f} kg ({b['shift_count']} shifts)" for c, b in res["bound"].items()))
    click.echo("drivability (shifts; shift duration p95; |Δa| p95; jerk p95; slip energy):")
    rows = []
    for c in cyc:
        b = res["baseline"]["cycles"][c]
        entries = [(base.name, b)] + [(n, next(x for x in res["rows"] if x["cycle"] == c and x["name"] == n)) for n in names]
        for n, r in entries:
            rows.append(
                [
                    c,
                    n,
                    str(r["shift_count"]),
                    _fmt(r["shift_duration_p95_s"], "{:.2f} s"),
                    _fmt(r["max_delta_acc_p95_mps2"], "{:.2f} m/s²"),
                    _fmt(r["peak_jerk_p95_mps3"], "{:.1f} m/s³"),
                    f"{r['slip_energy_total_kj']:.0f} kJ",
                ]
            )
    _print_table(["cycle", "configuration", "shifts", "duration p95", "|Δa| p95", "jerk p95", "slip energy"], rows)
    click.echo(f"runs on {stepping} stepping")
    for p in (out / "compare.json", out / "compare.csv", png):
        click.echo(f"wrote {p}")


@main.command("optimal-gears")
@click.argument("vehicle", type=click.Path(dir_okay=False))
@click.option("--cycle", "cycle_ref", default=None, help="Cycle stem or file (default: the vehicle file's).")
@click.option("--alpha", "alpha_text", help="α of the replay, degrees (default: the vehicle file's).")
@click.option("--min-time-in-gear-s", type=float, default=2.0, show_default=True, help="No shift sooner than this after the last one.")
@click.option("--shift-cost-g", type=float, default=1.0, show_default=True, help="Fuel charged per shift for its interruption and slip, g.")
@click.option("--standstill-gear", type=int, default=1, show_default=True, help="Gear while the vehicle stands (0 = any).")
@click.option("--allow-skips", is_flag=True, help="Allow shifts of more than one gear.")
@click.option("--lead-s", type=float, default=0.0, show_default=True, help="Replay: command each shift this much earlier.")
@click.option("--no-replay", is_flag=True, help="Only the quasi-static bound; no dynamic replay.")
@click.option("--out", "out_dir", default="runs/optimal-gears", show_default=True, help="Output folder.")
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON on stdout.")
def optimal_gears(vehicle, cycle_ref, alpha_text, min_time_in_gear_s, shift_cost_g, standstill_gear, allow_skips, lead_s, no_replay, out_dir, as_json):
    """The least fuel any gear choice can burn on the cycle (dynamic programming), and its replay (docs/model.md §13)."""
    import math
    from pathlib import Path

    from hdpt.config import load_vehicle, resolve_file
    from hdpt.errors import UsageError
    from hdpt.io import atomic
    from hdpt.study import runner
    from hdpt.study.optimal import GearRules

    vpath = resolve_file(vehicle, "vehicle")
    veh = load_vehicle(vpath)
    cpath = resolve_file(cycle_ref or veh.default_cycle, "cycle", vpath)
    alpha = runner.one_alpha(alpha_text) if alpha_text else None
    if not (math.isfinite(lead_s) and 0 <= lead_s <= 5):
        raise UsageError(f"--lead-s {lead_s:g}: must lie within 0–5 s")
    rules = GearRules(min_time_in_gear_s, shift_cost_g, allow_skips, standstill_gear)
    rules.check(len(veh.gearbox.gears))
    out = Path(out_dir)
    atomic.check_writable(out)
    res, sched = runner.optimal_gears_study(vpath, cpath, rules, alpha_deg=alpha, replay=not no_replay, lead_s=lead_s)
    stem = f"{res['vehicle']}-{res['cycle']}-dp" + rules.suffix() + (f"-lead{lead_s:g}s" if lead_s else "")
    runner.write_schedule(sched, out / f"{stem}.yaml")
    atomic.write_json(out / f"{stem}.json", res)
    if as_json:
        click.echo(json.dumps(res, indent=1))
    else:
        b = res["bound"]
        click.echo(f"{res['vehicle']} on {res['cycle']}: least fuel of any gear sequence {b['fuel_kg']:.4f} kg, {b['shift_count']} shifts")
        click.echo("  (quasi-static model on the exact trace; a dynamic run that rounds off the trace within its tolerance can burn less)")
        click.echo(f"  rules: ≥ {rules.min_time_in_gear_s:g} s in gear, {rules.shift_cost_g:g} g per shift, standstill gear {rules.standstill_gear or 'any'}")
        click.echo("  time in gear: " + ", ".join(f"{g}: {t:.0f} s" for g, t in b["time_in_gear_s"].items()))
        if b["short_of_trace_s"] or b["overspeed_s"]:
            short, over = b["short_of_trace_s"], b["overspeed_s"]
            click.echo(f"  the trace asks more than the vehicle can give for {short:.0f} s (flat out there); overspeed {over:.0f} s")
        if "replay" in res:
            r = res["replay"]
            click.echo(
                f"replayed in the dynamic kernel at α = {r['alpha_deg']:g}°: {r['fuel_kg']:.4f} kg, {r['shift_count']} shifts, "
                f"RMS speed error {r['speed_error_rms_mps']:.3f} m/s, {r['trace_violation_s']:.1f} s outside the trace tolerance"
            )
        click.echo(f"wrote {out / f'{stem}.json'}")
        click.echo(f"wrote {out / f'{stem}.yaml'}")


@main.command()
@click.argument("vehicle", type=click.Path(dir_okay=False))
@click.option("--cycles", "cycles_text", default="ftp75,us06,udds", show_default=True, help="Comma list of cycles the fuel is summed over.")
@click.option("--weights", "weights_text", help="One weight per cycle (default equal).")
@click.option(
    "--baseline", "baseline_text", default="alpha=40,schedule=baseline_engine_speed", show_default=True, help="What tracking and shifts are held against."
)
@click.option("--start", "start_text", default="derived", show_default=True, help="Starting point: alpha=…,schedule=… (speed_throttle or derived), or none.")
@click.option("--budget", type=int, default=600, show_default=True, help="Evaluations (each drives every cycle).")
@click.option("--seed", type=int, default=1, show_default=True, help="Random seed: the same seed gives the same result.")
@click.option("--popsize", type=int, default=4, show_default=True, help="Population per dimension (scipy's popsize).")
@click.option("--shift-cap", type=float, default=1.2, show_default=True, help="At most this × the baseline's shifts per cycle.")
@click.option("--quality-weight", type=float, default=0.0, show_default=True, help="Weight of a peak-jerk term (0 = fuel only).")
@click.option("--out", "out_dir", default="runs/optimize", show_default=True, help="Output folder.")
@click.option("--jobs", type=click.IntRange(min=1), default=None, help="Parallel simulations on this machine (default: all cores).")
@click.option("--scheduler", help="Run on a Dask cluster instead: tcp://host:8786 or local:N.")
@click.option(
    "--stepping",
    type=click.Choice(["fixed", "adaptive"]),
    default="adaptive",
    show_default=True,
    help="The search's runs (adaptive: the kernel about 15× faster, fuel within 0.35 % of the fixed step; the report re-runs on the fixed step).",
)
def optimize(
    vehicle, cycles_text, weights_text, baseline_text, start_text, budget, seed, popsize, shift_cap, quality_weight, out_dir, jobs, scheduler, stepping
):
    """Optimise α and the speed–throttle lines with differential evolution (docs/model.md §14)."""
    from pathlib import Path

    from hdpt.io import atomic, plots
    from hdpt.study import optimize as opt
    from hdpt.study import runner
    from hdpt.study.engine import make_engine

    vpath = runner.resolve_file(vehicle, "vehicle")
    veh = runner.load_vehicle(vpath)
    cycles = runner.resolve_cycles(cycles_text, vpath)
    weights = opt.parse_weights(weights_text, len(cycles))
    base = runner.parse_config(baseline_text, veh, vpath)
    start = None if start_text == "none" else runner.parse_config(start_text if "=" in start_text else f"schedule={start_text}", veh, vpath)
    for what, cfg in (("--baseline", base), ("--start", start)):
        if cfg is not None and cfg.schedule == "dp":
            from hdpt.errors import UsageError

            raise UsageError(f"{what}: schedule=dp (a gear sequence per cycle) cannot be {what[2:]} of optimize; give a schedule file or derived")
    settings = opt.OptimizeSettings(budget, seed, popsize, shift_cap, quality_weight, stepping)
    settings.check()
    out = Path(out_dir)
    atomic.check_writable(out)
    bar = Progress("optimize", delay_s=0.5, unit="evaluations")
    engine = make_engine(scheduler, jobs or runner.default_jobs())
    try:
        res, best, hist = opt.run_optimization(vpath, cycles, weights, base, start, settings, engine, progress=bar)
    finally:
        bar.close()
        engine.close()
    sched_path = out / f"{best.name}.yaml"
    runner.write_schedule(best, sched_path)
    atomic.write_json(out / "optimize.json", res)
    obj = res["objective"]
    png = plots.convergence_figure(res["history"], f"{veh.name}: differential evolution, seed {seed}", out / "convergence.png", obj["start"], obj["baseline"])
    alpha = res["provenance"]["alpha_deg"]
    start_obj = _fmt(obj["start"], "{:.5f}")
    evals = res["provenance"]["evaluations"]
    click.echo(f"{evals} evaluations in {res['wall_s']:.0f} s; objective {obj['best']:.5f} (start {start_obj}, baseline {obj['baseline']:.5f}); α = {alpha:g}°")
    rows = []
    for c, figs in res["cycles"].items():
        for label in ("baseline", "start", "optimized"):
            f = figs[label]
            if f is not None:
                rows.append(
                    [c, label, f"{f['fuel_kg']:.4f} kg", str(f["shift_count"]), f"{f['trace_violation_s']:.1f} s", f"{f['speed_error_rms_mps']:.3f} m/s"]
                )
    click.echo(f"the cycles on the fixed step (the search ran on {res['search_stepping']} stepping):")
    _print_table(["cycle", "schedule", "fuel", "shifts", "outside trace", "RMS error"], rows)
    if obj["start"] is not None and obj["start"] > obj["baseline"]:
        click.echo("(the start's objective is above the baseline's where it breaks a constraint: tracking, RMS error or the shift cap)")
    if res["provenance"]["result"].startswith("the starting"):
        click.echo("no point the search evaluated scored better than the starting schedule: it is written as the result")
    first_cycle = cycles_text.split(",")[0].strip()
    click.echo(f"run it with: hdpt run {vehicle} --cycle {first_cycle} --schedule {sched_path} --alpha {alpha:g}")
    click.echo(f"or compare: hdpt compare-schedules {vehicle} --cycles {cycles_text} --candidate alpha={alpha:g},schedule={sched_path}")
    for p in (sched_path, out / "optimize.json", png):
        click.echo(f"wrote {p}")


@main.command()
@click.argument("job_file", type=click.Path(dir_okay=False))
@click.option("--out", "out_dir", help="Output folder (default: runs/<the job's name>).")
@click.option("--jobs", type=click.IntRange(min=1), default=None, help="Parallel simulations on this machine (default: all cores).")
@click.option("--scheduler", help="Run on a Dask cluster: tcp://host:8786 (a running scheduler) or local:N (a LocalCluster of N workers here).")
@click.option("--no-resume", is_flag=True, help="Recompute every run, even those an earlier call finished with the same inputs.")
@click.option("--json", "as_json", is_flag=True, help="Print batch.json's figures as JSON on stdout.")
def batch(job_file, out_dir, jobs, scheduler, no_resume, as_json):
    """Run every run of JOB_FILE (a matrix and/or a list); one row per run in runs.parquet and runs.csv."""
    from pathlib import Path

    from hdpt.study import batch as B
    from hdpt.study.engine import make_engine
    from hdpt.study.runner import default_jobs

    job = B.load_job(job_file)
    out = Path(out_dir) if out_dir else Path("runs") / job.name
    engine = make_engine(scheduler, jobs or default_jobs())
    click.echo(f"{job.name}: on {engine.name}", err=True)
    bar = Progress(f"batch {job.name}", delay_s=0.5, unit="tasks")
    try:
        res = B.run_batch(job, job_file, out, engine=engine, progress=bar, resume=not no_resume, say=lambda t: click.echo(t, err=True))
    finally:
        bar.close()
        engine.close()
    ok = sum(1 for r in res.rows if r["status"] == "ok")
    if as_json:
        click.echo(
            json.dumps({"runs": len(res.rows), "ok": ok, "computed": res.computed, "reused": res.reused, "failed": len(res.failures), "wall_s": res.wall_s})
        )
    else:
        _print_table(
            ["run", "status", "fuel kg", "L/100km", "shifts", "trace viol. s"],
            [
                [
                    r["run"],
                    r["status"],
                    _fmt(r.get("fuel_kg"), "{:.3f}"),
                    _fmt(r.get("fuel_l_per_100km"), "{:.1f}"),
                    _fmt(r.get("shift_count"), "{}"),
                    _fmt(r.get("trace_violation_s"), "{:.1f}"),
                ]
                for r in res.rows
            ],
        )
        click.echo(f"{ok} of {len(res.rows)} runs ok ({res.computed} computed, {res.reused} reused) in {res.wall_s:.1f} s")
    for p in (*res.table_paths, out / "batch.json"):
        click.echo(f"wrote {p}", err=as_json)
    if res.failures:
        for f in res.failures:
            click.echo(f"failed: {f['run']}: {f['kind']}: {f['message']} (tried {f['attempts']}×)", err=True)
        sys.exit(3)


@main.command()
@click.argument("logs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--out", "out_dir", type=click.Path(file_okay=False), help="Folder for the PNGs (default: next to the (first) log).")
@click.option("--units", type=click.Choice(["mph", "kmh"]), help="Speed axes in mph or km/h (default: the unit the cycle file gave its speeds in).")
def plot(logs, out_dir, units):
    """Figures from a run's MCAP log (speed trace, fuel rate, operating points over BSFC, gear and slip); with
    two or more logs, one overlay of them on simulated time."""
    from pathlib import Path

    from hdpt.io import atomic, plots

    for log in logs:
        _check_log_file(log)
    out = Path(out_dir) if out_dir else Path(logs[0]).parent
    atomic.check_writable(out)  # created (and checked) before the logs are read
    try:
        paths = plots.plot_log(Path(logs[0]), out, units) if len(logs) == 1 else [plots.plot_overlay([Path(p) for p in logs], out, units)]
    except KeyboardInterrupt:
        raise
    except OSError as exc:
        from hdpt.errors import OutputError

        raise OutputError(f"cannot write the figures in {out}: {exc.strerror or exc}") from None
    except Exception as exc:  # not an MCAP file, or not an hdpt log; the file's bytes are not echoed
        raise _not_a_log(logs[0] if len(logs) == 1 else ", ".join(logs), exc, "plot") from None
    for p in paths:
        click.echo(f"wrote {p}")


@main.command()
@click.argument("folder", type=click.Path(file_okay=False))
@click.option("--from", "template", default="hd16t", show_default=True, help="Vehicle to start from: a shipped stem (hd16t, citybus) or a file.")
def init(folder, template):
    """A new project FOLDER: the vehicle (renamed to the folder's name), its schedule, cycle and the schemas."""
    from hdpt.project import init_project

    p = init_project(folder, template=template)
    for f in p.files:
        click.echo(f"wrote {f}")
    click.echo(f"next: cd {p.folder} && hdpt run {p.vehicle.relative_to(p.folder)}")


@main.command()
@click.argument("log", type=click.Path(dir_okay=False))
@click.option("--format", "fmt", type=click.Choice(["parquet", "csv"]), default="parquet", show_default=True, help="Table format.")
@click.option("-o", "--output", type=click.Path(dir_okay=False), help="File to write (default: <log stem>.timeseries.<format> next to the log).")
def export(log, fmt, output):
    """A run's MCAP log as a table: one row per log row, one named column per field (units in the names)."""
    from pathlib import Path

    from hdpt.io import tables

    path = Path(log)
    _check_log_file(path)
    out = Path(output) if output else path.with_name(f"{path.stem}.timeseries.{fmt}")
    if out.exists() and os.path.samefile(out, path):
        from hdpt.errors import UsageError

        raise UsageError(f"-o {out} is the log itself: give another file for the table")
    try:
        arr, clutches, _ = tables.log_from_mcap(path)
    except KeyboardInterrupt:
        raise
    except Exception as exc:
        raise _not_a_log(path, exc) from None
    tables.write_timeseries(tables.timeseries_table(arr, clutches), out, fmt)
    click.echo(f"wrote {out} ({arr.shape[0]} rows, {arr.shape[1]} columns)")


@main.command()
@click.argument("a", type=click.Path(dir_okay=False))
@click.argument("b", type=click.Path(dir_okay=False))
@click.option("--all", "show_all", is_flag=True, help="Also list the figures that are the same.")
@click.option("--json", "as_json", is_flag=True, help="Every figure as JSON on stdout.")
def diff(a, b, show_all, as_json):
    """Two runs' summaries (A, B: .summary.json files) figure by figure, with the change B − A and its relative size."""
    from pathlib import Path

    from hdpt.errors import UsageError
    from hdpt.summary import diff_summaries

    docs = []
    for p in (a, b):
        _check_log_file(p)  # a regular file (a FIFO would block the read for ever)
        if os.stat(p).st_size > 64 * 1024 * 1024:
            raise UsageError(f"{p}: over 64 MiB: not a run's summary")
        try:
            d = json.loads(Path(p).read_text())
        except FileNotFoundError:
            raise UsageError(f"{p}: no such file") from None
        except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
            raise UsageError(f"{p}: not a summary JSON file ({type(exc).__name__})") from None
        if not isinstance(d, dict) or "fuel_kg" not in d:
            raise UsageError(f"{p}: not an hdpt summary (no fuel_kg)")
        docs.append(d)
    rows = diff_summaries(*docs)
    if as_json:
        click.echo(json.dumps(rows, indent=1))
        return
    shown = [r for r in rows if show_all or not r["same"]]
    click.echo(f"A = {a}\nB = {b}")
    _print_table(
        ["figure", "A", "B", "B − A", "rel."],
        [
            [
                r["key"],
                _short(r["a"]),
                _short(r["b"]),
                _fmt(r["change"], "{:+.6g}"),
                _fmt(None if r["rel_change"] is None else 100 * r["rel_change"], "{:+.3f} %"),
            ]
            for r in shown
        ],
    )
    click.echo(f"{sum(1 for r in rows if not r['same'])} of {len(rows)} figures differ")


def _short(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.6g}"
    text = _printable(str(v))
    return text if len(text) <= 40 else text[:37] + "..."


def _check_log_file(path) -> None:
    import stat as _stat

    from hdpt.errors import UsageError

    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise UsageError(f"{path}: no such file") from None
    except OSError as exc:
        raise UsageError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if not _stat.S_ISREG(mode):
        raise UsageError(f"{path}: not a regular file")


def _not_a_log(path, exc, verb: str = "read"):
    from hdpt.errors import UsageError

    why = "not a valid MCAP file" if "magic" in str(exc) or not str(exc) else f"{type(exc).__name__}"
    return UsageError(f"{path}: cannot {verb}: {why} (is it an hdpt run's .mcap log?)")


@main.group("import")
def import_group():
    """Vehicles from other tools' files (hdpt import vecto JOB.vecto, hdpt import fastsim VEHICLE.yaml)."""


def import_options(what: str, default_name: str):
    def wrap(f):
        f = click.option("--template", default="hd16t", show_default=True, help=f"Vehicle (stem or file) that supplies what {what} does not describe.")(f)
        f = click.option("--name", help=f"Vehicle name (default: {default_name}).")(f)
        f = click.option("--force", is_flag=True, help="Replace a vehicle or schedule file of the same name (refused without it).")(f)
        return click.option(
            "--out", "out_dir", default=".", show_default=True, help="Project folder: writes vehicles/<name>.yaml and schedules/<name>_engine_speed.yaml."
        )(f)

    return wrap


def _report_import(imp, source: str, what: str, out_dir, force: bool) -> None:
    from hdpt.vecto import write_imported

    paths = write_imported(imp, out_dir, replace=force)
    source = str(source).encode("utf-8", "replace").decode("utf-8")  # a file name's undecodable bytes
    click.echo(f"{imp.name}: from {what} {source}; not in {what}, or changed on the way (also in the file's provenance):")
    for n in imp.notes:
        click.echo(f"  - {n}")
    for p in paths:
        click.echo(f"wrote {p}")
    click.echo(f"next: hdpt run {paths[0]}")


@import_group.command("vecto")
@click.argument("job", type=click.Path(dir_okay=False))
@import_options("VECTO", "the job file's stem")
def import_vecto_cmd(job, out_dir, name, template, force):
    """A VECTO job (.vecto with its .vveh, .veng, .vgbx and tables) as an hdpt vehicle and schedule."""
    from hdpt.vecto import import_vecto

    _report_import(import_vecto(job, template=template, name=name), job, "VECTO", out_dir, force)


@import_group.command("fastsim")
@click.argument("vehicle_file", type=click.Path(dir_okay=False))
@import_options("FASTSim", "the vehicle's name in the file")
def import_fastsim_cmd(vehicle_file, out_dir, name, template, force):
    """A FASTSim 3 conventional vehicle (.yaml or .json) as an hdpt vehicle and schedule.

    FASTSim's chassis, mass, accessories, engine power and efficiency curve and driveline efficiency
    come over; engine speeds, gears, converter, clutches and controller come from the template."""
    from hdpt.fastsim_import import import_fastsim

    _report_import(import_fastsim(vehicle_file, template=template, name=name), vehicle_file, "FASTSim", out_dir, force)


@main.command()
@click.option("--vehicle", help="Vehicle whose clutches the pressure panel shows (default: hd16t's five).")
def layout(vehicle):
    """Print hdpt's Foxglove layout (hdpt layout > hdpt.json, then in Foxglove: Layouts → Import from file)."""
    from hdpt.io.layout import layout_json

    if vehicle:
        from hdpt.config import load_vehicle, resolve_file

        click.echo(layout_json(tuple(load_vehicle(resolve_file(vehicle, "vehicle")).gearbox.clutches)))
    else:
        click.echo(layout_json())


@main.command()
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--kind", type=click.Choice(["vehicle", "cycle", "schedule", "jobs"]), help="File kind (default: detected from the keys).")
def validate(files, kind):
    """Check vehicle, cycle and schedule files without simulating; list every problem."""
    from hdpt.config.validate import validate_file

    bad = 0
    for f in files:
        k, problems = validate_file(f, kind)
        if problems:
            bad += 1
            for p in problems:
                click.echo(p, err=True)
        else:
            click.echo(f"{f}: ok ({k})")
    if bad:
        click.echo(f"{bad} of {len(files)} file(s) have problems", err=True)
        sys.exit(2)


@main.command()
@click.argument("kind", type=click.Choice(["vehicle", "cycle", "schedule", "jobs"]))
def schema(kind):
    """Print the JSON Schema of a file kind (the files in schemas/ are these)."""
    from hdpt.config.validate import json_schema_text

    click.echo(json_schema_text(kind), nl=False)
