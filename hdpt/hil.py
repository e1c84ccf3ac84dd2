"""Controller in the loop over a CAN bus: ``hdpt hil`` (the plant) and ``hdpt ecu`` (hdpt's reference controller).

The paper's rig ran the plant on a real-time simulator and the powertrain controller on a separate
module, talking J1939 over CAN. Here the plant is ``hdpt.plant.Plant`` and the messages are the
shipped DBC's (``hdpt.can.j1939``); the bus is any python-can interface (``udp_multicast`` or
``virtual`` on one machine, ``socketcan`` and vendor interfaces for hardware).

One control tick of the plant (default 10 ms)::

    measure (the driver presses the pedals) → broadcast EEC1, EEC2, ETC2, CCVS1, ETC1 (those due)
    → take the controller's TSC1 / TC1 → watchdog → step the plant's kernel steps with the requests

Pacing: ``realtime`` (each tick starts on the wall clock, ``period = tick / factor``; the requests
in effect are those received before the tick starts, so a controller's answer acts one tick later,
as on a real bench) or ``lockstep`` (each tick waits for the controller's TSC1 answering its own
broadcast: no transport delay, deterministic, as fast as both sides go).

Watchdog: a tick without a valid torque request (no fresh TSC1 in torque control) counts as silent;
``watchdog_ticks`` silent ticks in a row put the plant in its safe state (zero-fuel torque request
above idle with the idle governor keeping the engine alive, gear held) with a FATAL event and exit
3 (``on_watchdog="stop"``), or a WARNING and the run goes on until the controller is back
(``"continue"``). In lockstep a controller that does not answer within ``lockstep_timeout_s`` of
wall time trips the watchdog at once.
"""

from __future__ import annotations

import io
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import can
import numpy as np

from hdpt import __version__, stop
from hdpt.api import RunFacts, RunInputs, _run_metadata, describe_events
from hdpt.can import j1939 as J
from hdpt.errors import HdptError, Interrupted, OutputError, SimulationFault, UsageError
from hdpt.io.events import INFO, WARNING, flatten
from hdpt.io.mcap_log import RunLog
from hdpt.io.run_files import RunFiles
from hdpt.plant import Plant, ReferenceController, compile_for
from hdpt.sim.layout import CTL, LOG, M, X
from hdpt.sim.params import Compiled
from hdpt.summary import summarize
from hdpt.units import s_to_ms

EXIT_WATCHDOG = 3
HIL_CHUNK_BYTES = 256 * 1024  # smaller MCAP chunks than a run's: compressing one fits in a tick's slack
# the codec's counters that are about one signal in an accepted frame (the others are about whole frames). The
# reference controller sends TSC1's requested speed as not available in torque control mode: one per tick.
SIGNAL_STATS = ("not_available", "error_value", "out_of_range", "stale")


class BusConflict(HdptError):
    """Another node uses the plant's addresses: the results would be wrong (exit 3, the log kept)."""

    exit_code = 3
    log_path: Path | None = None


class NoPeer(HdptError):
    """Nothing answered on the bus within the connect timeout (exit 3; no run, so no log)."""

    exit_code = 3


class WatchdogTrip(HdptError):
    """The controller fell silent and the run was configured to stop (exit 3)."""

    exit_code = EXIT_WATCHDOG

    def __init__(self, message: str, log_path: Path | None = None):
        super().__init__(message)
        self.log_path = log_path


# ============================================================================== the bus
def open_bus(interface: str, channel: str | None = None, *, port: int | None = None, bitrate: int | None = None) -> can.BusABC:
    """A python-can bus, or a UsageError that says what was asked and why it failed."""
    kwargs: dict[str, Any] = {}
    if port is not None:
        if interface != "udp_multicast":
            raise UsageError(f"--bus-port applies to the udp_multicast interface only, not {interface!r}")
        kwargs["port"] = int(port)
    if bitrate is not None:
        kwargs["bitrate"] = int(bitrate)
    if interface == "udp_multicast":
        kwargs.setdefault("fd", True)  # FD frames arrive (and are counted and ignored) rather than vanish inside recv
    if interface not in can.VALID_INTERFACES:
        raise UsageError(f"unknown CAN interface {interface!r}; python-can knows: {', '.join(sorted(can.VALID_INTERFACES))}")
    try:
        if channel is None:
            return can.Bus(interface=interface, **kwargs) if interface != "virtual" else can.Bus(interface="virtual", channel="hdpt", **kwargs)
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except Exception as exc:  # noqa: BLE001 - a driver may fail in any way (a missing vendor library raises NameError)
        raise UsageError(f"cannot open the CAN bus (interface {interface}, channel {channel or 'default'}): {type(exc).__name__}: {exc}") from None


UNREADABLE = [0]  # datagrams or frames the bus itself could not turn into a message (counted, never fatal)


def _recv(bus: can.BusABC, timeout: float) -> can.Message | None:
    """``bus.recv``, with whatever the bus cannot read (a stray datagram, an invalid id) counted and skipped."""
    try:
        return bus.recv(timeout=timeout)
    except (can.CanError, ValueError, TypeError, OSError):
        UNREADABLE[0] += 1
        return None


def _drain(bus: can.BusABC, limit: int = 10_000) -> list[can.Message]:
    """Everything the bus holds now (a skipped unreadable datagram does not end the drain)."""
    out = []
    for _ in range(limit):
        before = UNREADABLE[0]
        msg = _recv(bus, 0.0)
        if msg is None:
            if UNREADABLE[0] != before:
                continue
            break
        out.append(msg)
    return out


def _send(bus: can.BusABC, msg: can.Message) -> bool:
    try:
        bus.send(msg)
        return True
    except (can.CanError, OSError):
        return False


# ============================================================================== CAN in the MCAP log
RAW_SCHEMA = {
    "title": "hdpt.can.Frame",
    "type": "object",
    "properties": {
        "t_s": {"type": "number", "description": "Simulated time, s"},
        "id": {"type": "integer", "description": "29-bit (or 11-bit) identifier"},
        "extended": {"type": "boolean", "description": "29-bit identifier"},
        "dlc": {"type": "integer", "description": "Data length, bytes"},
        "data": {"type": "string", "description": "Payload, hex"},
        "name": {"type": "string", "description": "Message name in the DBC (empty: not one of hdpt's)"},
        "pgn": {"type": "integer", "description": "J1939 parameter group number"},
        "sa": {"type": "integer", "description": "Source address"},
    },
}
REALTIME_SCHEMA = {
    "title": "hdpt.realtime",
    "type": "object",
    "properties": {
        "t_s": {"type": "number", "description": "Simulated time at the tick's start, s"},
        "tick": {"type": "integer", "description": "Tick number"},
        "lateness_s": {"type": "number", "description": "Wall-clock start of the tick after its deadline, s (real time; 0 in lockstep)"},
        "cpu_s": {"type": "number", "description": "CPU time of the tick's work (measure, CAN, kernel, log), s"},
        "wait_s": {"type": "number", "description": "Wall time waiting for the controller (lockstep), s"},
        "overrun": {"type": "integer", "description": "1 if the tick's work ended after the next tick's deadline"},
        "safe_state": {"type": "integer", "description": "1 while the watchdog holds the plant in its safe state"},
    },
}


def decoded_schema(name: str) -> dict:
    msg = J.database().get_message_by_name(name)
    props: dict[str, Any] = {"t_s": {"type": "number", "description": "Simulated time, s"}}
    for s in msg.signals:
        unit = f", {s.unit}" if s.unit else ""
        props[s.name] = {"type": "number", "description": f"{(s.comment or s.name).splitlines()[0]}{unit} (absent: not available or error)"}
    return {"title": f"hdpt.can.{name}", "type": "object", "properties": props}


def can_topics() -> dict[str, dict]:
    """Topic → JSON schema of the CAN and real-time channels: raw frames each way, decoded signals per message."""
    out = {"/can/tx": RAW_SCHEMA, "/can/rx": RAW_SCHEMA, "/realtime": REALTIME_SCHEMA}
    for direction in ("tx", "rx"):  # a plant may hear any of the seven (another node's, or a bus that echoes)
        for name in (*J.PLANT_MESSAGES, *J.CONTROLLER_MESSAGES):
            out[f"/can/{direction}/{name}"] = decoded_schema(name)
    return out


def _raw_json(t_s: float, msg: can.Message, name: str) -> dict:
    j = J.parse_can_id(int(msg.arbitration_id)) if msg.is_extended_id else None
    return {
        "t_s": round(t_s, 6),
        "id": int(msg.arbitration_id),
        "extended": bool(msg.is_extended_id),
        "dlc": int(msg.dlc),
        "data": bytes(msg.data).hex(),
        "name": name,
        "pgn": j.pgn if j else 0,
        "sa": j.sa if j else 0,
    }


def _raw_text(t_s: float, msg: can.Message, name: str) -> str:
    """``_raw_json`` as JSON text, formatted directly (a few frames every 10 ms: json.dumps of the dict took
    five times as long). ``name`` is a DBC message name or empty, so it needs no escaping."""
    aid = int(msg.arbitration_id)
    if msg.is_extended_id:
        j = J.parse_can_id(aid)
        ext, pgn, sa = "true", j.pgn, j.sa
    else:
        ext, pgn, sa = "false", 0, 0
    t = round(t_s, 6)
    if type(t) is not float or not math.isfinite(t):  # not a finite Python float: json's own rules (and errors)
        return _JSON(_raw_json(t_s, msg, name))
    data = bytes(msg.data).hex()
    return f'{{"t_s":{t!r},"id":{aid},"extended":{ext},"dlc":{int(msg.dlc)},"data":"{data}","name":"{name}","pgn":{pgn},"sa":{sa}}}'


def _values_text(t_s: float, values: dict[str, float | None]) -> str:
    """The decoded-signals message as JSON text: ``t_s`` and every finite value (DBC signal names need no escaping)."""
    body = _values_body(t_s, values)
    if all(type(v) is float for v in body.values()) and math.isfinite(body["t_s"]):
        return "{" + ",".join(f'"{k}":{v!r}' for k, v in body.items()) + "}"
    return _JSON(body)  # an int, a bool or a numpy number among them: json's own rules (and errors)


def _values_body(t_s: float, values: dict[str, float | None]) -> dict[str, Any]:
    body: dict[str, Any] = {"t_s": round(t_s, 6)}
    body.update({k: v for k, v in values.items() if v is not None and math.isfinite(v)})
    return body


_JSON = json.JSONEncoder(separators=(",", ":")).encode  # one encoder for every record (json.dumps builds one per call)


class CanLog:
    """Buffers the CAN and real-time messages of a run and hands them to the run log (and live view) in time order."""

    def __init__(self, log: RunLog | None, live: Any | None = None):
        self.log = log
        self.live = live
        self.pending: list[tuple[float, int, str]] = []
        self.ids: dict[str, int] = {}  # channels are added to the log when first used
        self.schemas = can_topics()

    def _queue(self, t_s: float, topic: str, text: str) -> None:
        ch = self.ids.get(topic)
        if ch is None:
            assert self.log is not None
            ch = self.ids[topic] = self.log.add_channel(topic, self.schemas[topic])
        self.pending.append((t_s, ch, text))

    def add(self, t_s: float, topic: str, message: dict) -> None:
        if self.log is not None:
            self._queue(t_s, topic, _JSON(message))
        if self.live is not None:
            self.live.publish(topic, message, _ns(t_s))

    def frame(self, t_s: float, direction: str, msg: can.Message, decoded: dict[str, float | None] | None, name: str) -> None:
        if self.live is not None:  # the live view takes dicts: build them, and log those
            self.add(t_s, f"/can/{direction}", _raw_json(t_s, msg, name))
            if decoded is not None and name:
                self.add(t_s, f"/can/{direction}/{name}", _values_body(t_s, decoded))
            return
        if self.log is None:
            return
        self._queue(t_s, f"/can/{direction}", _raw_text(t_s, msg, name))
        if decoded is not None and name:
            self._queue(t_s, f"/can/{direction}/{name}", _values_text(t_s, decoded))

    def take(self) -> list[tuple[float, int, bytes]]:
        out = [(t, ch, text.encode()) for t, ch, text in self.pending]
        self.pending = []
        return out


_LIVE_T0_NS = time.time_ns()


def _ns(t_s: float) -> int:
    return _LIVE_T0_NS + int(round(t_s * 1e9))


# ============================================================================== options and results
@dataclass
class HilOptions:
    interface: str = "udp_multicast"
    channel: str | None = None
    bus_port: int | None = None
    bitrate: int | None = None
    realtime: float | None = 1.0  # pace factor (None: lockstep)
    lockstep: bool = False
    tick_s: float = 0.01
    watchdog_ticks: int = 10
    on_watchdog: str = "stop"  # or "continue"
    lockstep_timeout_s: float = 2.0
    connect_timeout_s: float = 30.0
    ref_torque_nm: float | None = None  # default: the peak of the full-load curve
    controller_sa: int = J.CONTROLLER_SA
    duration_s: float | None = None  # stop after this much simulated time (default: the whole cycle)
    live: Any | None = None  # a hdpt.io.live.LiveView, or None
    spin: bool = True  # real time: spin between ticks (one core busy) rather than sleep (late ticks, cold caches)


@dataclass
class HilOutput:
    summary: dict
    mcap_path: Path | None
    summary_path: Path | None


def reference_torque_nm(inputs: RunInputs) -> float:
    """SPN 544's value both sides use: the peak of the vehicle file's full-load curve."""
    return float(max(inputs.vehicle.engine.full_load.torque_nm))


# ============================================================================== the plant side
def plant_signals(plant: Plant, m: np.ndarray, t_req_nm: float, in_control: bool, controller_sa: int) -> J.PlantSignals:
    """The J1939 view of the plant's measurement (SI)."""
    P = plant.P
    gear = int(m[M.gear])
    target = int(m[M.gear_target])
    w_in = float(m[M.spd_turbine])
    w_out = float(m[M.spd_output])
    shifting = bool(m[M.shift_in_process])
    slip = 0.0
    if shifting and w_in > 1.0:
        slip = min(abs(w_in - P.gb.ratio[target - 1] * w_out) / w_in, 1.0)
    t_full = float(m[M.trq_full_load])
    t_act = float(m[M.trq_engine])
    return J.PlantSignals(
        spd_engine_radps=float(m[M.spd_engine]),
        trq_actual_nm=t_act,
        trq_driver_demand_nm=t_req_nm,
        trq_demand_nm=min(max(t_req_nm, float(m[M.trq_motoring])), t_full),
        trans_controlling_sa=controller_sa if in_control else J.TRANSMISSION_SA,
        torque_mode=1 if in_control else 0,  # SPN 899: 1 the controller's throttle map acts, 0 low-idle governor (safe state)
        controlling_sa=controller_sa if in_control else J.ENGINE_SA,
        pedal_frac=float(m[M.pedal_throttle]),
        load_frac=max(t_act, 0.0) / t_full if t_full > 0 else 0.0,
        spd_input_radps=w_in,
        spd_output_radps=w_out,
        shift_in_process=shifting,
        lockup_engaged=bool(m[M.lockup]),
        driveline_engaged=True,
        clutch_slip_frac=slip,
        gear_selected=target,
        gear_current=gear,
        ratio_actual=float(P.gb.ratio[gear - 1]),
        spd_vehicle_mps=float(m[M.spd_vehicle]),
        brake_switch=bool(m[M.pedal_brake] > 0.0),
    )


# plant_frames' order, with ETC1 last: the reference controller computes on each ETC1 (every tick)
_SEND_ORDER = {name: i for i, name in enumerate(("EEC2", "ETC2", "CCVS1", "EEC1", "ETC1"))}


def run_hil(
    inputs: RunInputs,
    opts: HilOptions,
    *,
    alpha_deg: float | None = None,
    out_dir: str | Path | None = None,
    name: str | None = None,
    log_rate_hz: float = 50.0,
    progress: Callable[[float, float], None] | None = None,
    say: Callable[[str], None] = lambda s: None,
) -> HilOutput:
    """Run the plant against a controller on the bus; write the summary and MCAP log as ``hdpt run`` does."""
    check_hil_options(opts, log_rate_hz)
    compiled, alpha = compile_for(inputs, alpha_deg, log_rate_hz=log_rate_hz)
    facts = RunFacts.of(inputs, alpha)
    stem = name or hil_stem(inputs, opts)
    files = RunFiles(out_dir, stem, write_log=True, log_rows=compiled.n_steps // compiled.params.log_every + 1)
    bus: can.BusABC | None = None
    try:
        log = files.open_log(
            chunk_bytes=HIL_CHUNK_BYTES,
            start_ns=time.time_ns(),
            clutches=compiled.clutch_names,
            config=facts.docs,
            run_metadata=_run_metadata(facts, compiled.params.dt_s, log_rate_hz) | _hil_metadata(opts),
        )
        canlog = CanLog(log, opts.live)

        def sink(rows: np.ndarray, events: np.ndarray) -> None:
            if log is not None:
                log.write_rows(rows, describe_events(events), canlog.take())
            if opts.live is not None:
                for r in rows:
                    opts.live.publish_row(r, _ns(float(r[LOG.time_s])))
                for t, level, text, who in describe_events(events):
                    opts.live.event(_ns(t), level, text, who)

        # the loop hands the rows to the log itself, right after each broadcast, while the controller works on its answer
        plant = Plant(compiled, tick_s=opts.tick_s, inputs=inputs, alpha_deg=alpha, sink=sink, flush_s=math.inf)
        if log is not None:
            log.event(
                compiled.params.t0_s,
                INFO,
                f"hdpt {__version__} hil: {stem}, α = {alpha:g}°, tick {s_to_ms(plant.tick_s):g} ms, {_mode(opts)}, bus {opts.interface}",
            )
        warm_up(compiled, inputs, plant.tick_s)
        bus = open_bus(opts.interface, opts.channel, port=opts.bus_port, bitrate=opts.bitrate)
        ref_nm = opts.ref_torque_nm or reference_torque_nm(inputs)
        loop = _PlantLoop(plant, bus, J.J1939(ref_nm, controller_sa=opts.controller_sa), canlog, opts, say, progress)
        try:
            loop.connect()
            loop.run()
        except KeyboardInterrupt:
            raise Interrupted(f"interrupted at t = {plant.time_s:.2f} s; nothing was written under a final name") from None
        except SimulationFault as fault:
            plant.flush()
            fault.log_path = files.keep_fault_log(fault.time_s, str(fault))
            raise
        except (WatchdogTrip, BusConflict) as trip:
            plant.flush()
            if log is not None:
                log.write_rows(np.empty((0, plant.ncols)), (), canlog.take())
            trip.log_path = files.keep_fault_log(plant.time_s, str(trip))
            raise
        except OSError as exc:
            raise OutputError(f"cannot write the log in {out_dir}: {exc.strerror or exc}; nothing was left under a final name") from None
        res = plant.result()
        if log is not None:
            log.write_rows(np.empty((0, plant.ncols)), (), canlog.take())
        summary = summarize(res, facts)
        summary["inputs"] = {"vehicle": str(inputs.vehicle_path), "cycle": str(inputs.cycle_path), "schedule": str(inputs.schedule_path)}
        summary["hil"] = loop.report()
        summary["hil"]["controller"] = (
            "outside the plant, on the bus: alpha_deg and schedule above are the vehicle file's and set only the start gear; "
            "what the controller did is in the CAN channels"
        )
        if log is not None:
            log.event(
                plant.time_s,
                INFO,
                f"hil run complete: {summary['fuel_kg']:.4f} kg fuel, {summary['shift_count']} shifts, "
                f"lateness p99 {summary['hil']['lateness_p99_ms']:.3f} ms, {summary['hil']['watchdog_trips']} watchdog trips",
            )
        files.commit(summary, flatten({k: v for k, v in summary.items() if k != "inputs"}))
        return HilOutput(summary, files.mcap_path, files.summary_path)
    finally:
        if bus is not None:
            bus.shutdown()
        files.discard()


def _number(name: str, value: object, lo: float, hi: float, *, lo_open: bool = True) -> float:
    """A finite number within (lo, hi] (or [lo, hi]), else a UsageError naming the option."""
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise UsageError(f"{name} must be a number, not {value!r}") from None
    if not math.isfinite(v) or v > hi or (v <= lo if lo_open else v < lo):
        raise UsageError(f"{name} {value!r} must be a finite number {'above' if lo_open else 'from'} {lo:g} up to {hi:g}")
    return v


def _check_bus(interface: str, bus_port: int | None, bitrate: int | None, tick_s: float, ref_torque_nm: float | None) -> None:
    if bus_port is not None:
        _number("--bus-port", bus_port, 1, 65535, lo_open=False)
    if bitrate is not None:
        _number("--bitrate", bitrate, 0, 10_000_000)
    _number("--tick-ms", tick_s * 1e3, 0, 1000)
    if ref_torque_nm is not None:
        _number("--ref-torque-nm", ref_torque_nm, 0, 100_000)


def check_hil_options(opts: HilOptions, log_rate_hz: float) -> None:
    """Every option of ``hdpt hil`` within its range, before anything is compiled, opened or written."""
    _check_bus(opts.interface, opts.bus_port, opts.bitrate, opts.tick_s, opts.ref_torque_nm)
    if not opts.lockstep:
        _number("--realtime", opts.realtime, 0, 1000)
    if not isinstance(opts.watchdog_ticks, int) or opts.watchdog_ticks < 1:
        raise UsageError(f"--watchdog-ticks must be a whole number of at least 1, not {opts.watchdog_ticks!r}")
    if opts.on_watchdog not in ("stop", "continue"):
        raise UsageError(f"--on-watchdog must be stop or continue, not {opts.on_watchdog!r}")
    _number("--lockstep-timeout-s", opts.lockstep_timeout_s, 0, 3600)
    _number("--connect-timeout-s", opts.connect_timeout_s, 0, 86_400)
    if opts.duration_s is not None:
        _number("--duration-s", opts.duration_s, 0, 1e6)
    if _number("--log-rate-hz", log_rate_hz, 0, 1000, lo_open=False) and log_rate_hz < 1e-3:
        raise UsageError(f"--log-rate-hz {log_rate_hz:g} must be 0 (no rows) or at least 0.001")
    _check_sa(opts.controller_sa)


def _check_sa(sa: int) -> None:
    if not 0 <= sa <= 253:
        raise UsageError(f"--controller-sa {sa} is not a J1939 source address 0-253")
    if sa in (J.ENGINE_SA, J.TRANSMISSION_SA):
        raise UsageError(f"--controller-sa 0x{sa:02X} is the plant's own address (engine 0x00, transmission 0x03): choose another (0x5A by default)")


def hil_stem(inputs: RunInputs, opts: HilOptions) -> str:
    """``vehicle-cycle-hil-lockstep`` or ``…-hil-rt1``, with ``-120s`` for a part of the cycle: runs with different
    settings never share a name."""
    mode = "lockstep" if opts.lockstep else f"rt{opts.realtime:g}"
    stem = f"{inputs.vehicle.name}-{inputs.cycle.name}-hil-{mode}"
    if opts.tick_s != 0.01:
        stem += f"-tick{s_to_ms(opts.tick_s):g}ms"
    if opts.duration_s is not None:
        stem += f"-{opts.duration_s:g}s"
    return stem


def format_report(h: dict) -> str:
    """The hil block of the summary as a few lines for the terminal."""
    ign = ", ".join(f"{k} {v}" for k, v in h["frames_ignored"].items()) or "none"
    sig = ", ".join(f"{k} {v}" for k, v in h["signals_ignored"].items()) or "none"
    return "\n".join(
        [
            f"hil: {h['mode']}"
            + (f" ×{h['realtime_factor']:g}" if h["realtime_factor"] else "")
            + f", bus {h['bus']}, {h['ticks']} ticks of {h['tick_s'] * 1e3:g} ms",
            f"  tick lateness p50 / p99 / max: {h['lateness_p50_ms']:.3f} / {h['lateness_p99_ms']:.3f} / {h['lateness_max_ms']:.3f} ms, "
            f"overruns {h['overruns']}",
            f"  CPU per tick p50 / p99: {h['cpu_per_tick_p50_ms']:.3f} / {h['cpu_per_tick_p99_ms']:.3f} ms",
            f"  frames sent {h['frames_sent']}, received {h['frames_received']}, ignored: {ign}; signals ignored: {sig}",
            f"  watchdog trips {h['watchdog_trips']}",
        ]
    )


def warm_up(compiled: Compiled, inputs: RunInputs, tick_s: float) -> None:
    """Load (or compile) every compiled function a tick calls, on a throwaway plant, before the clock starts:
    a first call that loads the cache mid-run would stall a tick by a fraction of a second."""
    p = Plant(compiled, tick_s=tick_s, inputs=inputs)
    ctl = ReferenceController(p)
    t_cmd, t_gov, gear = ctl.update_array(p.measure_array())
    p.set_requests(t_cmd, gear, t_gov)
    p.step()
    log = RunLog(io.BytesIO(), start_ns=0, clutches=compiled.clutch_names, config={}, run_metadata={})
    log.write_rows(np.zeros((1, p.ncols)), (), [(0.0, log.add_channel("/warm", RAW_SCHEMA), b"{}")])
    codec = J.J1939(100.0)
    for f in codec.controller_frames(J.Requests(10.0, 1), 0.0):
        codec.decode(f, 0.0)


def _mode(opts: HilOptions) -> str:
    return "lockstep" if opts.lockstep else f"real time ×{opts.realtime:g}"


def _hil_metadata(opts: HilOptions) -> dict[str, str]:
    return {
        "hil_mode": "lockstep" if opts.lockstep else "realtime",
        "hil_realtime_factor": "" if opts.lockstep else f"{opts.realtime:g}",
        "hil_bus": opts.interface,
        "hil_channel": opts.channel or "",
        "hil_tick_s": f"{opts.tick_s:g}",
        "hil_watchdog_ticks": str(opts.watchdog_ticks),
        "hil_on_watchdog": opts.on_watchdog,
        "hil_dbc": "hdpt/can/j1939.dbc",
    }


class _PlantLoop:
    def __init__(self, plant: Plant, bus: can.BusABC, codec: J.J1939, canlog: CanLog, opts: HilOptions, say, progress):
        self.plant = plant
        self.bus = bus
        self.codec = codec
        self.canlog = canlog
        self.opts = opts
        self.say = say
        self.progress = progress
        self.safe_ctl = ReferenceController(plant)  # the safe state's torque: its idle governor at zero pedal
        self.lateness: list[float] = []
        self.cpu: list[float] = []
        self.overruns = 0
        self.silent = 0
        self.trips = 0
        self.safe = False
        self.tx = 0
        self.tx_failed = 0
        self.rx = 0
        self.echoes = 0
        self.own_sa = {codec.engine_sa, codec.transmission_sa, codec.ccvs1_sa}
        self.t_req_nm = float(plant.x[X.req_trq_nm])
        self.tick = 0
        self.end_k = plant.compiled.n_steps
        if opts.duration_s is not None:
            self.end_k = min(self.end_k, int(round(opts.duration_s / plant.P.dt_s)))
        self.last_progress = 0.0
        self.wall_s = 0.0
        self.tsc1_at_trip = 0
        self.slips = 0
        self.no_answer = False
        self.flush_ticks = 1 if opts.live is not None else max(1, round(0.1 / plant.tick_s))  # 0.1 s of log at a time; each tick when live

    # ------------------------------------------------------------------ bus traffic
    def broadcast(self, m: np.ndarray) -> None:
        t = float(m[M.time_s]) - self.plant.P.t0_s
        sig = plant_signals(self.plant, m, self.t_req_nm, not self.safe, self.opts.controller_sa)
        named = sorted(((_name_of(f), f) for f in self.codec.plant_frames(sig, round(t / J.TICK_S) * J.TICK_S)), key=lambda nf: _SEND_ORDER[nf[0]])
        # the tick's frames back to back, then logged: a controller blocked on the bus wakes once a tick, not once a
        # frame (each wake-up adds tens of µs to the sender's send here)
        for _, f in named:
            if _send(self.bus, f):
                self.tx += 1
            else:
                self.tx_failed += 1
        for name, f in named:
            self.canlog.frame(float(m[M.time_s]), "tx", f, _decode_values(name, f), name)

    def receive(self, msgs: list[can.Message], t_s: float) -> None:
        for msg in msgs:
            if _own(msg, J.PLANT_MESSAGES, self.own_sa):
                self.echoes += 1  # our own broadcast, echoed by the bus (udp_multicast loops back to every socket)
                if self.echoes > self.tx + 50:
                    raise BusConflict(
                        f"frames from the plant's own addresses (engine 0x{self.codec.engine_sa:02X}, transmission "
                        f"0x{self.codec.transmission_sa:02X}) that it did not send: another plant on this bus? "
                        f"Give each rig its own --bus-port or --channel"
                    )
                continue
            self.rx += 1
            d = self.codec.decode(msg, t_s)
            self.canlog.frame(t_s, "rx", msg, d.signals if d else None, d.name if d else "")

    # ------------------------------------------------------------------ phases of the run
    def connect(self) -> None:
        """Broadcast the start state until the controller answers (it may start after the plant)."""
        t_end = time.monotonic() + self.opts.connect_timeout_s
        self.say(
            f"hil: waiting up to {self.opts.connect_timeout_s:g} s for a controller on {self.opts.interface} "
            f"(TSC1 to the engine from SA 0x{self.opts.controller_sa:02X})"
        )
        m = self.plant.measure_array()
        t0 = self.plant.time_s
        while True:
            stop.check()
            before = self.codec.rx["TSC1"]
            self.broadcast_quiet(m)
            deadline = time.monotonic() + 0.1
            while time.monotonic() < deadline and self.codec.rx["TSC1"] == before:
                msg = _recv(self.bus, 0.02)
                if msg is not None and not _own(msg, J.PLANT_MESSAGES, self.own_sa):
                    self.codec.decode(msg, t0)
            if self.codec.rx["TSC1"] > before:
                break
            if time.monotonic() > t_end:
                heard = {k: v for k, v in self.codec.stats.items() if v and k not in SIGNAL_STATS and k != "unprotected"}
                why = f"; frames were heard but ignored: {', '.join(f'{k} {v}' for k, v in heard.items())} (README, The messages)" if heard else ""
                hint = "; the virtual bus joins threads of one process only: between processes use udp_multicast" if self.opts.interface == "virtual" else ""
                raise NoPeer(
                    f"no controller answered on {self.opts.interface} within {self.opts.connect_timeout_s:g} s "
                    f"(no valid TSC1 to the engine 0x{self.codec.engine_sa:02X} from 0x{self.opts.controller_sa:02X}){why}{hint}"
                )
        time.sleep(0.05)  # let answers to the repeated start broadcasts arrive, then forget them
        for msg in _drain(self.bus):
            if not _own(msg, J.PLANT_MESSAGES, self.own_sa):
                self.codec.decode(msg, t0)
        self.say("hil: controller connected")

    def broadcast_quiet(self, m: np.ndarray) -> None:
        sig = plant_signals(self.plant, m, self.t_req_nm, True, self.opts.controller_sa)
        for f in sorted(self.codec.plant_frames(sig, 0.0), key=lambda f: _SEND_ORDER[_name_of(f)]):
            _send(self.bus, f)

    def run(self) -> None:
        plant = self.plant
        lockstep = self.opts.lockstep
        period = plant.tick_s / (self.opts.realtime or 1.0)
        wall0 = time.perf_counter() + 0.002
        self.wall0 = wall0
        while plant.k < self.end_k:
            if self.tick % 100 == 0:
                stop.check()
            lateness = 0.0
            wait = 0.0
            deadline = wall0 + self.tick * period
            if not lockstep:
                _sleep_until(deadline, period if self.opts.spin else 0.001)
                lateness = time.perf_counter() - deadline
                if lateness > period:
                    # a stall (the OS, a long log write) longer than a tick: the clock slips instead of catching up
                    # with ticks back to back, which no controller could answer in time
                    wall0 += lateness
                    self.slips += 1
            cpu0 = time.thread_time()
            m = plant.measure_array()
            t_s = float(m[M.time_s])
            before = self.tsc1_heard
            self.broadcast(m)
            if self.tick % self.flush_ticks == 0:
                plant.flush()  # the log rows and frames so far, while the controller computes its answer
            if lockstep:
                w0 = time.perf_counter()
                c0 = time.thread_time()
                answered = self._await_tsc1(before, t_s)
                wait = time.perf_counter() - w0
                cpu0 += time.thread_time() - c0  # the CPU time of the tick's work, not of waiting (spun or not)
                if not answered:
                    self.silent = self.opts.watchdog_ticks  # no answer in time: the controller is gone
                    self.no_answer = True
            else:
                self.receive(_drain(self.bus), t_s)
            self.act(m, t_s)
            plant.step()
            cpu = time.thread_time() - cpu0
            end = time.perf_counter()
            overrun = (not lockstep) and end > deadline + period
            self.overruns += int(overrun)
            self.lateness.append(lateness)
            self.cpu.append(cpu)
            self.canlog.add(
                t_s + plant.tick_s,  # logged at the tick's end, when its figures are known
                "/realtime",
                {
                    "t_s": round(t_s, 6),
                    "tick": self.tick,
                    "lateness_s": lateness,
                    "cpu_s": cpu,
                    "wait_s": wait,
                    "overrun": int(overrun),
                    "safe_state": int(self.safe),
                },
            )
            self.tick += 1
            if self.progress is not None and t_s - self.last_progress >= 10.0:
                self.last_progress = t_s
                self.progress(t_s - plant.P.t0_s, self.end_k * plant.P.dt_s)
        self.wall_s = time.perf_counter() - wall0

    @property
    def tsc1_heard(self) -> int:
        """TSC1s from the controller: accepted, or refused for their counter only (a lost or duplicated frame,
        after which the controller's next one is refused once too: the answer came, the watchdog judges it).
        A frame with a bad checksum does not count: it is not the controller's."""
        return self.codec.rx["TSC1"] + self.codec.stats["bad_counter"]

    def _await_tsc1(self, before: int, t_s: float) -> bool:
        """Wait for the controller's TSC1 of this tick (``tsc1_heard``)."""
        t_end = time.perf_counter() + self.opts.lockstep_timeout_s
        while self.tsc1_heard == before:
            left = t_end - time.perf_counter()
            if left <= 0:
                return False
            msg = _recv(self.bus, min(left, 0.1))
            if msg is not None:
                self.receive([msg], t_s)
            else:
                stop.check()
        self.receive(_drain(self.bus), t_s)  # anything sent with it
        return True

    def act(self, m: np.ndarray, t_s: float) -> None:
        """Requests → plant, through the watchdog."""
        req = self.codec.requests(t_s)
        valid = req.control_mode in (J.TORQUE_CONTROL, J.SPEED_TORQUE_LIMIT) and req.trq_request_nm is not None
        if valid and self.silent < self.opts.watchdog_ticks:
            self.silent = 0
        elif valid and self.safe and self.opts.on_watchdog == "continue" and self.codec.rx["TSC1"] > self.tsc1_at_trip:
            self.silent = 0
            self.safe = False
            self.plant_event(t_s, INFO, "watchdog: the controller is back; its requests act again")
        elif not valid:
            self.silent += 1
        if self.silent >= self.opts.watchdog_ticks and not self.safe:
            self.trips += 1
            self.tsc1_at_trip = self.codec.rx["TSC1"]  # back only on a TSC1 that arrives after this
            # bumpless: the safe state's idle governor starts from the torque the controller last asked for
            self.safe_ctl.c[CTL.int_governor] = min(max(self.t_req_nm, 0.0), float(self.plant.P.ctl.gov_max_nm))
            silent_ms = self.silent * self.plant.tick_s * 1e3
            if self.no_answer:
                text = f"watchdog: the controller did not answer tick {self.tick} within {self.opts.lockstep_timeout_s:g} s (lockstep) at t = {t_s:.2f} s"
            else:
                text = f"watchdog: no valid torque request from the controller for {self.silent} ticks ({silent_ms:g} ms) at t = {t_s:.2f} s"
            if self.opts.on_watchdog == "stop":
                self.safe = True
                raise WatchdogTrip(text + "; safe state (zero-fuel torque request, gear held), run stopped")
            self.safe = True
            self.plant_event(t_s, WARNING, text + "; safe state (zero-fuel torque request, gear held) until it is back")
        if self.safe:
            safe_m = m.copy()
            safe_m[M.pedal_throttle] = 0.0
            t_cmd, t_gov, _ = self.safe_ctl.update_array(safe_m)  # pedal 0: zero fuel above idle, the governor holds idle
            self.t_req_nm = t_cmd
            self.plant.set_requests(t_cmd, int(m[M.gear]), t_gov)
            return
        if not valid or req.trq_request_nm is None:
            return  # silent, not yet for long: the last requests stay latched (the watchdog counts)
        self.t_req_nm = req.trq_request_nm
        self.plant.set_requests(req.trq_request_nm, req.gear_request if req.gear_request and req.gear_request > 0 else None)

    def plant_event(self, t_s: float, level: int, text: str) -> None:
        self.say(f"hil: {text}")
        log = self.canlog.log
        if log is not None:
            self.plant.flush()
            log.write_rows(np.empty((0, self.plant.ncols)), [(t_s, level, text, "hil")], self.canlog.take())
        if self.canlog.live is not None:
            self.canlog.live.event(_ns(t_s), level, text, "hil")

    def report(self) -> dict:
        lat = np.array(self.lateness) if self.lateness else np.zeros(1)
        cpu = np.array(self.cpu) if self.cpu else np.zeros(1)
        return {
            "mode": "lockstep" if self.opts.lockstep else "realtime",
            "realtime_factor": None if self.opts.lockstep else self.opts.realtime,
            "bus": self.opts.interface,
            "tick_s": self.plant.tick_s,
            "ticks": self.tick,
            "wall_s": self.wall_s,
            "lateness_p50_ms": float(np.percentile(lat, 50) * 1e3),
            "lateness_p99_ms": float(np.percentile(lat, 99) * 1e3),
            "lateness_max_ms": float(lat.max() * 1e3),
            "overruns": self.overruns,
            "clock_slips": self.slips,
            "cpu_per_tick_p50_ms": float(np.percentile(cpu, 50) * 1e3),
            "cpu_per_tick_p99_ms": float(np.percentile(cpu, 99) * 1e3),
            "frames_sent": self.tx,
            "frames_send_failed": self.tx_failed,
            "frames_received": self.rx,
            "own_frames_echoed": self.echoes,
            "frames_accepted": dict(self.codec.rx),
            "frames_ignored": {k: v for k, v in self.codec.stats.items() if v and k not in SIGNAL_STATS and k != "unprotected"},
            "tsc1_unprotected": self.codec.stats["unprotected"],  # accepted without counter and checksum (older senders)
            "signals_ignored": {k: v for k, v in self.codec.stats.items() if v and k in SIGNAL_STATS},
            "watchdog_trips": self.trips,
            "ref_torque_nm": self.codec.ref_torque_nm,  # SPN 544 as this side took it: the controller must use the same
            "bus_unreadable": UNREADABLE[0],
        }


def _sleep_until(deadline: float, spin_s: float) -> None:
    """Sleep until ``spin_s`` before ``deadline``, then spin. The OS's sleep overshoots by up to a few hundred µs,
    and a process that sleeps between ticks wakes with cold caches (measured: the same tick's work takes 1.6×
    longer); ``hdpt hil`` spins the whole tick by default, as a real-time rig keeps a core for its loop."""
    while True:
        left = deadline - time.perf_counter()
        if left <= 0:
            return
        if left > spin_s + 0.0005:
            stop.check()  # a slow --realtime factor sleeps long: a SIGTERM ends it here
            time.sleep(min(left - spin_s, 0.2))


def _own(msg: can.Message, names: tuple[str, ...], own_sa: set[int]) -> bool:
    """One of our own messages (by PGN and source address): an echo, not a frame from the other side."""
    if not msg.is_extended_id:
        return False
    aid = int(msg.arbitration_id)
    return (aid & 0xFF) in own_sa and _BY_PGN.get(J.parse_can_id(aid).pgn, "") in names


def _name_of(msg: can.Message) -> str:
    j = J.parse_can_id(int(msg.arbitration_id))
    return _BY_PGN.get(j.pgn, "")


_BY_PGN = {J.parse_can_id(J.database().get_message_by_name(n).frame_id).pgn: n for n in (*J.PLANT_MESSAGES, *J.CONTROLLER_MESSAGES)}


def _unpack_table(name: str) -> list[tuple[str, int, int, float, float, int]]:
    """(signal, start bit, mask, scale, offset, lowest reserved raw value) of a message, from the DBC (all
    J1939 signals are little-endian)."""
    out = []
    for s in J.database().get_message_by_name(name).signals:
        assert s.byte_order == "little_endian"
        full = (1 << s.length) - 1
        reserved = 0xFB00 if s.length == 16 else 0xFB if s.length == 8 else full  # J1939: reserved, error, not available
        out.append((s.name, s.start, full, float(s.scale), float(s.offset), reserved))
    return out


_UNPACK = {n: _unpack_table(n) for n in (*J.PLANT_MESSAGES, *J.CONTROLLER_MESSAGES)}


def _decode_values(name: str, msg: can.Message) -> dict[str, float | None] | None:
    """The signals of one of our own frames in J1939 units, reserved (not available, error) ones left out: for
    the log only (the receiver's rules are ``hdpt.can.j1939``'s)."""
    table = _UNPACK.get(name)
    if table is None or len(msg.data) != 8:
        return None
    word = int.from_bytes(bytes(msg.data), "little")
    out: dict[str, float | None] = {}
    for sig, start, mask, scale, offset, reserved in table:
        r = (word >> start) & mask
        if r < reserved:
            out[sig] = r * scale + offset
    return out


# ============================================================================== the controller side (hdpt ecu)
@dataclass
class EcuOptions:
    interface: str = "udp_multicast"
    channel: str | None = None
    bus_port: int | None = None
    bitrate: int | None = None
    tick_s: float = 0.01
    ref_torque_nm: float | None = None
    controller_sa: int = J.CONTROLLER_SA
    connect_timeout_s: float = 60.0
    idle_exit_s: float = 10.0  # the plant silent this long after it spoke: the run is over


@dataclass
class EcuReport:
    ticks: int
    frames_sent: int
    frames_received: int
    frames_accepted: dict[str, int]
    frames_ignored: dict[str, int]
    stale_ticks: int


class ReferenceEcu:
    """hdpt's reference powertrain controller on the bus: the kernel's α table, idle governor and shift schedule.

    Computes on each ETC1 (the plant's last frame of a tick) from the plant's broadcast: pedal (EEC2),
    engine speed (EEC1), input and output shaft speeds, shift in process, lock-up (ETC1), current gear
    (ETC2, and between its 100 ms frames the gear the last shift went to). The grade logic's road load
    is estimated from the output shaft speed with the vehicle file's rolling and aero coefficients on a
    level road (J1939 carries no grade in these messages). Sends TSC1 every tick and TC1 every 50 ms and
    at once when the gear request changes.
    """

    def __init__(self, compiled: Compiled, codec: J.J1939, tick_s: float):
        self.ctl = ReferenceController(compiled, tick_s=tick_s)
        self.P = compiled.params
        self.codec = codec
        self.tick_s = tick_s
        self.m = np.zeros(len(M))
        self.gear = 1
        self.req_gear = 1
        self.last_sent_gear: int | None = None
        self.was_shifting = False
        self.t_shift_end = -math.inf
        self.etc2_t = -math.inf
        self.ticks = 0
        self.stale_ticks = 0
        self.sent = 0
        self.tc1_every = max(1, round(J.RATES_S["TC1"] / tick_s))

    def on_frame(self, msg: can.Message, now_s: float) -> list[can.Message]:
        d = self.codec.decode(msg, now_s)
        if d is None:
            return []
        if d.name == "ETC2":
            self.etc2_t = now_s
        if d.name != "ETC1":
            return []
        return self.tick(now_s)

    def tick(self, now_s: float) -> list[can.Message]:
        sig = self.codec.plant(now_s)
        need = (sig.spd_engine_radps, sig.spd_input_radps, sig.spd_output_radps, sig.pedal_frac, sig.shift_in_process)
        if any(v is None for v in need):
            self.stale_ticks += 1
            return []  # missing or stale inputs: say nothing (the plant's watchdog decides)
        P = self.P
        shifting = bool(sig.shift_in_process)
        if self.was_shifting and not shifting:
            self.gear = self.req_gear
            self.t_shift_end = now_s
        self.was_shifting = shifting
        if sig.gear_current is not None and self.etc2_t > self.t_shift_end and not shifting and 1 <= sig.gear_current <= P.gb.ratio.shape[0]:
            self.gear = int(sig.gear_current)  # a current gear reported after the last shift ended
        w_out = float(sig.spd_output_radps)  # type: ignore[arg-type]
        v = w_out * P.veh.wheel_radius_m / P.veh.final_ratio
        m = self.m
        m[M.time_s] = now_s
        m[M.pedal_throttle] = sig.pedal_frac
        m[M.spd_engine] = sig.spd_engine_radps
        m[M.trq_engine] = sig.trq_actual_nm or 0.0
        m[M.spd_turbine] = sig.spd_input_radps
        m[M.spd_output] = w_out
        m[M.spd_vehicle] = v
        m[M.gear] = self.gear
        m[M.gear_target] = self.req_gear if shifting else self.gear
        m[M.shift_in_process] = 1.0 if shifting else 0.0
        m[M.lockup] = 1.0 if sig.lockup_engaged else 0.0
        m[M.frc_road] = math.nan  # not on the bus: controller_step estimates it on a level road
        t_cmd, _t_gov, gear = self.ctl.update_array(m)
        if not shifting:
            self.req_gear = gear
        req = J.Requests(trq_request_nm=t_cmd, gear_request=self.req_gear)
        t_sched = round(self.ticks * self.tick_s / J.TICK_S) * J.TICK_S
        frames = []
        if self.ticks % self.tc1_every == 0 or self.req_gear != self.last_sent_gear:
            frames.append(self.codec.frame("TC1", req, t_sched))  # at its 50 ms rate, and at once on a change
        frames.append(self.codec.frame("TSC1", req, t_sched))  # TSC1 last: in lockstep it closes the tick
        self.last_sent_gear = self.req_gear
        self.ticks += 1
        self.sent += len(frames)
        return frames


def run_ecu(inputs: RunInputs, opts: EcuOptions, *, alpha_deg: float | None = None, say: Callable[[str], None] = lambda s: None) -> EcuReport:
    """Serve the plant on the bus until it falls silent (``idle_exit_s``) after the run."""
    _check_bus(opts.interface, opts.bus_port, opts.bitrate, opts.tick_s, opts.ref_torque_nm)
    _number("--idle-exit-s", opts.idle_exit_s, 0, 86_400)
    _number("--connect-timeout-s", opts.connect_timeout_s, 0, 86_400)
    _check_sa(opts.controller_sa)
    compiled, _ = compile_for(inputs, alpha_deg, log_rate_hz=0.0)
    warm_up(compiled, inputs, opts.tick_s)
    ref_nm = opts.ref_torque_nm or reference_torque_nm(inputs)
    codec = J.J1939(ref_nm, controller_sa=opts.controller_sa)
    ecu = ReferenceEcu(compiled, codec, opts.tick_s)
    bus = open_bus(opts.interface, opts.channel, port=opts.bus_port, bitrate=opts.bitrate)
    received = 0
    try:
        say(f"ecu: listening on {opts.interface} (SA 0x{opts.controller_sa:02X}, reference torque {ref_nm:g} N·m)")
        t_start = time.monotonic()
        t_last: float | None = None
        while True:
            msg = _recv(bus, 0.1)
            now = time.monotonic()
            if msg is None:
                stop.check()
                if t_last is None and now - t_start > opts.connect_timeout_s:
                    hint = "; the virtual bus joins threads of one process only: between processes use udp_multicast" if opts.interface == "virtual" else ""
                    raise NoPeer(f"no plant on {opts.interface} within {opts.connect_timeout_s:g} s (no ETC1 from the transmission){hint}")
                if t_last is not None and now - t_last > opts.idle_exit_s:
                    say(f"ecu: the plant has been silent for {opts.idle_exit_s:g} s: done")
                    break
                continue
            if _own(msg, J.CONTROLLER_MESSAGES, {opts.controller_sa}):
                continue  # our own frame, echoed by the bus
            received += 1
            t_last = now
            if received % 200 == 0:
                stop.check()  # a SIGTERM is honoured while the plant talks, too
            # the codec's clock: ticks of this controller (sim time in lockstep, wall time in real time)
            for f in ecu.on_frame(msg, ecu.ticks * opts.tick_s):
                _send(bus, f)
    except KeyboardInterrupt:
        raise Interrupted(f"ecu interrupted after {ecu.ticks} ticks answered") from None
    finally:
        bus.shutdown()
    return EcuReport(ecu.ticks, ecu.sent, received, dict(codec.rx), {k: v for k, v in codec.stats.items() if v}, ecu.stale_ticks)
