"""The plant on its own: hdpt's engine, converter, gearbox, vehicle and driver, stepped from outside.

``hdpt run`` fuses the powertrain controller into the kernel's step. Here the controller is
outside: each control tick (default 10 ms = 10 kernel steps) the plant reports what it measures,
a controller of yours (or hdpt's ``ReferenceController``, the same α table, idle governor and shift
schedule the kernel runs) answers with a torque request and a gear request, and the plant runs the
tick's steps with those requests held::

    from hdpt.plant import Plant, ReferenceController
    plant = Plant.from_files("vehicles/hd16t.yaml", cycle="ftp75", tick_s=0.01)
    ctl = ReferenceController(plant)
    while not plant.done:
        m = plant.measure()             # Measurement: pedals, speeds, torques, gear, … (SI)
        plant.step(ctl.update(m))       # Requests: engine torque, gear
    out = plant.finish()                # the same summary (and result arrays) as hdpt.api.run

``Measurement`` and ``Requests`` name their quantities with their units; the arrays behind them
are declared once in ``hdpt.sim.layout`` (``M``). At a 1 ms tick with the reference controller the
run equals ``hdpt run`` exactly (tests/integration/test_plant.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Callable

import numpy as np

from hdpt import _aot
from hdpt.api import RunFacts, RunInputs, check_step_and_log_rate, compile_inputs, load_inputs
from hdpt.errors import UsageError
from hdpt.sim import kernel as K
from hdpt.sim.control import controller_step
from hdpt.sim.layout import CTL, M, S, X, log_width
from hdpt.sim.params import Compiled
from hdpt.sim.run import EVENT_CAPACITY, SimResult, check_step, drop_events_after, fault, initial_state, n_log_rows, nonfinite_fault
from hdpt.summary import summarize

LogSink = Callable[[np.ndarray, np.ndarray], None]  # (log rows, events since the last call)


@dataclass(frozen=True)
class Measurement:
    """What the plant measures at the start of a tick, SI (the driver has pressed the pedals for it)."""

    time_s: float
    pedal_throttle: float  # accelerator pedal, 0–1
    pedal_brake: float  # brake pedal, 0–1
    spd_engine_radps: float
    trq_engine_nm: float  # actual brake torque
    trq_full_load_nm: float  # full-load torque at the engine speed
    trq_motoring_nm: float  # motoring (zero-fuel) torque at the engine speed
    spd_turbine_radps: float  # gearbox input speed
    spd_output_radps: float  # gearbox output speed
    spd_vehicle_mps: float
    gear: int  # engaged gear, 1-based (the from-gear during a shift)
    gear_target: int  # the shift's target gear (the engaged gear when none runs)
    shift_in_process: bool
    lockup: bool  # converter lock-up clutch engaged
    frc_road_n: float  # grade + rolling + aero: what a TCU's grade logic estimates
    grade: float  # rise/run

    @classmethod
    def from_array(cls, m: np.ndarray) -> Measurement:
        return cls(
            float(m[M.time_s]),
            float(m[M.pedal_throttle]),
            float(m[M.pedal_brake]),
            float(m[M.spd_engine]),
            float(m[M.trq_engine]),
            float(m[M.trq_full_load]),
            float(m[M.trq_motoring]),
            float(m[M.spd_turbine]),
            float(m[M.spd_output]),
            float(m[M.spd_vehicle]),
            int(m[M.gear]),
            int(m[M.gear_target]),
            bool(m[M.shift_in_process]),
            bool(m[M.lockup]),
            float(m[M.frc_road]),
            float(m[M.grade]),
        )

    def to_array(self) -> np.ndarray:
        """The ``M`` layout again (what ``controller_step`` reads)."""
        m = np.zeros(len(M))
        for slot, f in zip(M, fields(self)):
            m[slot] = float(getattr(self, f.name))
        return m


@dataclass(frozen=True)
class Requests:
    """What a controller asks of the plant for the next tick, SI.

    ``trq_engine_nm``: the engine torque request (clipped by the plant to motoring … full load; it
    reaches the crankshaft through the engine's torque lag). ``trq_governor_nm``: the idle governor's
    part, which acts at once (0 for none). ``gear``: the gear to be in, 1-based; ``None`` holds the
    present gear. A request for a gear the gearbox does not have is ignored (the gear is held).
    """

    trq_engine_nm: float
    gear: int | None = None
    trq_governor_nm: float = 0.0


# the order of Measurement's fields is M's: one declaration of the layout
assert len(fields(Measurement)) == len(M) and all(f.name.startswith(m.name) for f, m in zip(fields(Measurement), M)), (
    "Measurement must follow hdpt.sim.layout.M"
)


def compile_for(inputs: RunInputs, alpha_deg: float | None, dt_s: float = 1e-3, log_rate_hz: float = 50.0) -> tuple[Compiled, float]:
    """The fused kernel's parameters of these inputs (α: the vehicle file's unless given), and α."""
    alpha = float(alpha_deg if alpha_deg is not None else inputs.vehicle.engine_controller.alpha_deg)
    c = compile_inputs(inputs, dt_s=dt_s, log_rate_hz=log_rate_hz, alpha_deg=alpha)
    return c, alpha


@dataclass
class PlantOutput:
    summary: dict
    result: SimResult


class Plant:
    """One run of the plant stepped in control ticks (see the module docstring).

    ``sink(rows, events)`` receives the kernel's log rows (``hdpt.sim.layout.log_columns``) and
    events as they are produced, every ``flush_s`` of simulated time and at once when there are
    events; without a sink the rows are kept and returned in ``finish().result.log``.
    """

    def __init__(
        self,
        compiled: Compiled,
        *,
        tick_s: float = 0.01,
        inputs: RunInputs | None = None,
        alpha_deg: float | None = None,
        sink: LogSink | None = None,
        flush_s: float = 1.0,
    ):
        P = compiled.params
        try:
            n = float(tick_s) / P.dt_s
        except (TypeError, ValueError):
            raise UsageError(f"control tick must be a number of seconds, not {tick_s!r}") from None
        if not math.isfinite(n) or n < 1 or abs(n - round(n)) > 1e-6 * n:
            raise UsageError(f"control tick {tick_s * 1e3:g} ms must be a whole number (≥ 1) of the {P.dt_s * 1e3:g} ms kernel step")
        self.compiled = Compiled(P._replace(external=1, adaptive=0, coarse_steps=1), compiled.n_steps, compiled.clutch_names, compiled.gear_count)
        check_step(self.compiled)
        self.P = self.compiled.params
        self.tick_steps = int(round(n))
        self.tick_s = self.tick_steps * P.dt_s
        self.inputs = inputs
        self.alpha_deg = alpha_deg
        self.x, self.s, self.acc = initial_state(self.compiled)
        self.x0 = self.x.copy()
        self.s[S.req_gear] = self.s[S.gear]
        self.x[X.req_trq_nm] = self.x[X.trq_engine]
        self.ev = np.zeros((EVENT_CAPACITY, K.EV_COLS))
        self.ncols = log_width(len(compiled.clutch_names))
        self.w = np.zeros(self.ncols)
        self.m = np.zeros(len(M))
        self.k = 0
        self.fault: Exception | None = None  # the SimulationFault that stopped the run, if one did
        self._sink = sink
        self._kept: list[np.ndarray] = []
        self._pending: list[np.ndarray] = []
        self._ev_done = 0
        self.flush_steps = max(1, int(round(flush_s / self.P.dt_s))) if math.isfinite(flush_s) else 1 << 62  # rows and events this often
        self._flushed_k = 0
        # the kernel's entry points with the plant's own arrays (log: a fresh float64 block; k: Python ints)
        self._measure = _aot.Site(K.plant_measure, fixed=(0, 1, 2, 3, 4, 5))
        self._run_segment = _aot.Site(K.run_segment, fixed=(0, 1, 2, 3, 7, 8))

    @classmethod
    def from_files(
        cls,
        vehicle: str | Path,
        cycle: str | Path | None = None,
        schedule: str | Path | None = None,
        *,
        alpha_deg: float | None = None,
        dt_s: float = 1e-3,
        tick_s: float = 0.01,
        log_rate_hz: float = 50.0,
        sink: LogSink | None = None,
    ) -> Plant:
        """The plant of a vehicle file on a cycle (the schedule only sets the start gear and what
        ``ReferenceController`` does)."""
        inputs = load_inputs(vehicle, cycle, schedule)
        try:
            dt, rate = float(dt_s), float(log_rate_hz)
        except (TypeError, ValueError):
            raise UsageError(f"the step and the log rate must be numbers, not {dt_s!r} / {log_rate_hz!r}") from None
        check_step_and_log_rate(dt, rate)
        c, alpha = compile_for(inputs, alpha_deg, dt, rate)
        return cls(c, tick_s=tick_s, inputs=inputs, alpha_deg=alpha, sink=sink)

    # --------------------------------------------------------------------------- stepping
    @property
    def done(self) -> bool:
        return self.k >= self.compiled.n_steps

    @property
    def time_s(self) -> float:
        return self.P.t0_s + self.k * self.P.dt_s

    @property
    def duration_s(self) -> float:
        return self.compiled.n_steps * self.P.dt_s

    def measure_array(self) -> np.ndarray:
        """The measurement as the ``M`` array (no objects: for loops that must be fast)."""
        self._measure(self.P, self.x, self.s, self.acc, self.w, self.m, self.k)
        return self.m

    def measure(self) -> Measurement:
        return Measurement.from_array(self.measure_array())

    def set_requests(self, trq_engine_nm: float, gear: int | None, trq_governor_nm: float = 0.0) -> None:
        """Latch the requests the next ticks run with (``step(None)`` keeps them)."""
        try:
            t = float(trq_engine_nm)
            g = float(trq_governor_nm)
            n = None if gear is None else float(gear)
        except (TypeError, ValueError):
            raise UsageError(f"requests must be numbers: torque {trq_engine_nm!r}, governor {trq_governor_nm!r}, gear {gear!r}") from None
        if not (math.isfinite(t) and math.isfinite(g)):
            raise UsageError(f"torque requests must be finite numbers, not {trq_engine_nm!r} / {trq_governor_nm!r}")
        if n is not None and not (math.isfinite(n) and n == round(n)):
            raise UsageError(f"the gear request must be a whole number (1 … {self.compiled.gear_count}) or None, not {gear!r}")
        self.x[X.req_trq_nm] = t
        self.x[X.req_trq_governor_nm] = max(g, 0.0)
        if n is not None:
            self.s[S.req_gear] = int(n) - 1 if 1 <= n <= self.compiled.gear_count else self.s[S.gear]

    def step(self, req: Requests | None = None, n_ticks: int | np.integer = 1) -> None:
        """Run ``n_ticks`` control ticks with ``req`` (or the latched requests) held."""
        if self.fault is not None:
            raise UsageError(f"the plant stopped with a fault and cannot go on: {self.fault}")
        if isinstance(n_ticks, np.integer):
            n_ticks = int(n_ticks)
        if not isinstance(n_ticks, int) or isinstance(n_ticks, bool) or n_ticks < 1:
            raise UsageError(f"n_ticks must be a whole number of at least 1, not {n_ticks!r}")
        if req is not None:
            self.set_requests(req.trq_engine_nm, req.gear, req.trq_governor_nm)
        if self.done:
            raise UsageError(f"the cycle is over ({self.duration_s:g} s): no tick left to step")
        k0 = self.k
        k1 = min(k0 + n_ticks * self.tick_steps, self.compiled.n_steps)
        log = np.empty((n_log_rows(k0, k1, self.P.log_every), self.ncols))
        status = self._run_segment(self.P, self.x, self.s, self.acc, k0, k1, log, self.ev, self.w)
        if status != K.OK:
            kf = int(self.s[S.fault_step])
            self._deliver(log[: n_log_rows(k0, kf + 1, self.P.log_every)], force=True)
            self.k = kf + 1
            self.fault = fault(self.compiled, status, kf, self.x, self.s)
            raise self.fault
        bad = nonfinite_fault(self.compiled, self.x, self.s, self.acc, log, self.P.t0_s + k1 * self.P.dt_s)
        if bad is not None:  # a NaN or inf the kernel does not check at each step (hdpt.sim.run.nonfinite_fault)
            drop_events_after(self.s, self.ev, self._ev_done, bad[1].time_s)  # the kernel ran on to the call's end
            self._deliver(log[: bad[0]], force=True)
            self.k = k1
            self.fault = bad[1]
            raise self.fault
        self.k = k1
        self._deliver(log, force=self.done)

    def _deliver(self, rows: np.ndarray, force: bool = False) -> None:
        if rows.shape[0]:
            self._pending.append(rows)
        n = int(self.s[S.n_events])
        if not force and self.k - self._flushed_k < self.flush_steps and (n == self._ev_done or self.flush_steps == 1 << 62):
            return
        self._flushed_k = self.k
        block = np.concatenate(self._pending) if self._pending else np.empty((0, self.ncols))
        self._pending = []
        if self._sink is not None:
            self._sink(block, self.ev[self._ev_done : n])
        else:
            self._kept.append(block)
        self._ev_done = n

    def flush(self) -> None:
        """Hand the rows and events held so far to the sink now (e.g. before a safe-state stop)."""
        self._deliver(np.empty((0, self.ncols)), force=True)

    # --------------------------------------------------------------------------- the end
    def result(self) -> SimResult:
        """The run so far (or complete) as ``hdpt.sim.run.SimResult``."""
        x, s = self.x, self.s
        if self.done and s[S.sq_active] == 1 and x[X.sq_tail_s] >= 0.0:
            _aot.call(K.emit_shift_quality, self.ev, x, s, self.P.t0_s + self.compiled.n_steps * self.P.dt_s)
        self.flush()
        n_ev = int(s[S.n_events])
        res = SimResult(self.compiled, self.x0, x, s, self.acc, self.ev[:n_ev].copy(), int(s[S.events_dropped]), self.k * self.P.dt_s)
        if self._sink is None:
            res.log = np.concatenate(self._kept) if self._kept else np.empty((0, self.ncols))
        return res

    def finish(self) -> PlantOutput:
        """The summary of the run (as ``hdpt run`` writes it) and its result arrays."""
        res = self.result()
        if self.inputs is None:
            raise UsageError("a summary needs the run's inputs: build the plant with Plant.from_files or pass inputs=")
        if self.fault is not None:
            raise UsageError(f"the run stopped with a fault; no summary (its result() holds the state up to it): {self.fault}")
        alpha = self.alpha_deg if self.alpha_deg is not None else self.inputs.vehicle.engine_controller.alpha_deg
        return PlantOutput(summarize(res, RunFacts.of(self.inputs, alpha)), res)


class ReferenceController:
    """hdpt's own powertrain controller (α table, idle governor, shift schedule) as an outside controller.

    ``update(measurement)`` returns the ``Requests`` for the next tick. It is the kernel's code
    (``hdpt.sim.control.controller_step``), so with ``plant`` at a 1 ms tick the run equals the
    fused ``hdpt run``.
    """

    def __init__(self, plant_or_compiled: Plant | Compiled, *, tick_s: float | None = None, int_governor_nm: float | None = None):
        if isinstance(plant_or_compiled, Plant):
            c = plant_or_compiled.compiled
            tick = plant_or_compiled.tick_s
            gov0 = float(plant_or_compiled.x0[X.int_governor])
        elif not isinstance(plant_or_compiled, Compiled):
            raise UsageError(f"ReferenceController needs a Plant (or a Compiled run), not {type(plant_or_compiled).__name__}")
        else:
            c = plant_or_compiled
            tick = c.params.dt_s * 10
            gov0 = float(initial_state(c)[0][X.int_governor])
        self.P = c.params
        try:
            self.tick_s = float(tick_s if tick_s is not None else tick)
        except (TypeError, ValueError):
            raise UsageError(f"the controller's tick must be a number of seconds, not {tick_s!r}") from None
        if not (math.isfinite(self.tick_s) and 0 < self.tick_s <= 1.0):
            raise UsageError(f"the controller's tick {self.tick_s:g} s must lie in (0, 1] s")
        self.c = np.zeros(len(CTL))
        self.c[CTL.int_governor] = gov0 if int_governor_nm is None else float(int_governor_nm)
        self._step = _aot.Site(controller_step, fixed=(0, 1, 2))  # checked again for another measurement array

    def update_array(self, m: np.ndarray) -> tuple[float, float, int]:
        """(T_request, T_governor, gear 1-based) from the ``M`` array (``len(M)`` numbers)."""
        if type(m) is not np.ndarray or m.dtype != np.float64 or m.shape != (len(M),) or not m.flags.c_contiguous:
            try:
                m = np.ascontiguousarray(m, dtype=np.float64)
            except (TypeError, ValueError):
                raise UsageError(f"a measurement must be {len(M)} numbers (the M layout), not {type(m).__name__}") from None
            if m.shape != (len(M),):
                raise UsageError(f"a measurement must be {len(M)} numbers (the M layout), not an array of shape {m.shape}")
        t_cmd, t_gov, gear = self._step(self.P, self.c, m, self.tick_s)
        return float(t_cmd), float(t_gov), int(gear)

    def update(self, meas: Measurement | np.ndarray) -> Requests:
        m = meas.to_array() if isinstance(meas, Measurement) else meas
        t_cmd, t_gov, gear = self.update_array(m)
        return Requests(trq_engine_nm=t_cmd, gear=gear, trq_governor_nm=t_gov)


def run_split(plant: Plant, controller: ReferenceController | None = None) -> PlantOutput:
    """The whole cycle with ``controller`` (default: the reference controller) outside the plant."""
    ctl = controller or ReferenceController(plant)
    while not plant.done:
        t_cmd, t_gov, gear = ctl.update_array(plant.measure_array())
        plant.set_requests(t_cmd, gear, t_gov)
        plant.step()
    return plant.finish()
