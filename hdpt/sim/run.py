"""Drive the kernel: initial state, segments (progress and log streaming), faults, results."""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from hdpt import _aot
from hdpt.errors import SimulationFault, UsageError
from hdpt.model.driver import FOOT_BRAKE, FOOT_THROTTLE
from hdpt.model.gearbox import CL_STROKE, PROFILE_LINE
from hdpt.model.shift_controller import KIND_FIXED, KIND_GEAR_SEQUENCE
from hdpt.model.torque_converter import torques
from hdpt.sim import kernel as K
from hdpt.sim.layout import A_NEG_MIN0, LOG, LOSS_TERMS, SC, XC, S, X, acc_size, block, log_width
from hdpt.sim.params import Compiled, step_limits
from hdpt.units import radps_to_rpm, s_to_ms

SEGMENT_STEPS = 100_000  # 100 s at 1 ms: progress granularity and log chunk size
EVENT_CAPACITY = 100_000


@dataclass
class SimResult:
    """Final state, accumulators and events of one run (the log goes to the sink)."""

    compiled: Compiled
    x0: np.ndarray
    x: np.ndarray
    s: np.ndarray
    acc: np.ndarray
    events: np.ndarray  # rows (time, code, a, b)
    events_dropped: int
    duration_s: float
    log: np.ndarray | None = None  # filled when no sink was given
    extra: dict = field(default_factory=dict)


def initial_state(c: Compiled):
    P = c.params
    ncl = len(c.clutch_names)
    x = np.zeros(len(X) + len(XC) * ncl)
    s = np.zeros(len(S) + len(SC) * ncl, dtype=np.int64)
    acc = np.zeros(acc_size(c.gear_count))
    w_idle = P.eng.spd_idle_radps
    x[X.spd_engine] = w_idle
    x[X.spd_vehicle] = P.cyc_v_mps[0]
    x[X.sq_tail_s] = -1.0
    x[X.fine_until] = P.t0_s + 1.0  # the first second runs on the fine step (the start settles)
    g0 = P.sch.fixed_gear if P.sch.kind == KIND_FIXED else 0
    if P.sch.kind == KIND_GEAR_SEQUENCE and P.sch.seq_t_s[0] <= P.t0_s:
        g0 = int(P.sch.seq_gear[0])  # the sequence's first command is in force from the start
    s[S.gear] = g0
    s[S.target] = g0
    if P.cyc_v_mps[0] <= 0.0:  # starting at rest: foot on the brake, holding the vehicle
        s[S.foot] = FOOT_BRAKE
        x[X.pedal_brake] = P.drv.standstill_brake
        s[S.brake_on] = 1 if P.drv.standstill_brake > 0.0 else 0
        s[S.hill_hold] = P.drv.hill_hold
    else:
        s[S.foot] = FOOT_THROTTLE
    gsp = P.gb.ratio[g0] * P.veh.final_ratio / P.veh.wheel_radius_m
    x[X.spd_turbine] = gsp * x[X.spd_vehicle]
    # engine at idle carrying the converter's load at the start speed ratio and the accessories
    t_p, _, _, _ = _aot.call(torques, P.tc.ratio_axis, P.tc.torque_ratio, P.tc.capacity_nms2, P.tc.has_overrun, w_idle, x[X.spd_turbine], 0)
    t_aux = float(np.interp(w_idle, P.eng.spd_axis_radps, P.eng.aux_pwr_w)) / w_idle
    x[X.trq_engine] = t_p + t_aux
    x[X.int_governor] = min(max(t_p + t_aux, 0.0), P.ctl.gov_max_nm)
    # first gear's clutches applied, pistons at the plates, at line pressure
    for cl in range(ncl):
        if P.gb.clutch_mask[g0, cl] == 1:
            s[block(len(S), len(SC), cl, SC.cmd)] = 1
            s[block(len(S), len(SC), cl, SC.profile)] = PROFILE_LINE
            x[block(len(X), len(XC), cl, XC.piston_pos)] = P.gb.cl[cl, CL_STROKE]
    acc[A_NEG_MIN0 : A_NEG_MIN0 + len(LOSS_TERMS)] = 0.0
    return x, s, acc


def check_step(c: Compiled) -> None:
    for lim in step_limits(c.params):
        if c.params.dt_s > lim.max_dt_s:
            raise UsageError(
                f"time step {s_to_ms(c.params.dt_s):g} ms is unstable for {lim.parameter} ({lim.why}); "
                f"the largest stable step is {s_to_ms(lim.max_dt_s):.3g} ms"
            )


def n_log_rows(k0: int, k1: int, every: int) -> int:
    first = -(-k0 // every) * every
    return 0 if first >= k1 else (k1 - 1 - first) // every + 1


LogSink = Callable[[np.ndarray, np.ndarray], None]  # (log rows, events since the last call)
Progress = Callable[[float, float], None]


def simulate(c: Compiled, *, sink: LogSink | None = None, progress: Progress | None = None, sink_thread: bool = False) -> SimResult:
    """Run the whole cycle in segments.

    After each segment ``sink(rows, events)`` receives its log rows and the kernel events
    (time, code, a, b) raised in it, so a writer can stream both; without a sink the rows are kept
    in memory (``SimResult.log``). On a fault the rows up to the fault are delivered first.

    With ``sink_thread`` the sink runs on a thread of its own, one segment behind the kernel (which
    releases the GIL): a log's encoding and compression overlap the simulation on a second core.
    The sink sees the same calls in the same order; an exception it raises is raised here, at the
    latest before ``simulate`` returns or raises, and no sink call is left running after that.
    """
    check_step(c)
    P = c.params
    x, s, acc = initial_state(c)
    x0 = x.copy()
    ev = np.zeros((EVENT_CAPACITY, K.EV_COLS))
    ncols = log_width(len(c.clutch_names))
    w = np.zeros(ncols)  # the step record: one log row, written by the kernel's phases
    kept: list[np.ndarray] = []
    ev_done = 0
    behind = _SinkThread(sink) if sink is not None and sink_thread else None

    def deliver(rows: np.ndarray) -> None:
        nonlocal ev_done
        n = int(s[S.n_events])
        if behind is not None:
            behind.submit(rows, ev[ev_done:n].copy())
        elif sink is not None:
            sink(rows, ev[ev_done:n])
        else:
            kept.append(rows)
        ev_done = n

    total = c.n_steps * P.dt_s
    seg = -(-SEGMENT_STEPS // P.coarse_steps) * P.coarse_steps  # segment ends on the long-step grid
    try:
        for k0 in range(0, c.n_steps, seg):
            k1 = min(k0 + seg, c.n_steps)
            log = np.empty((n_log_rows(k0, k1, P.log_every), ncols))
            status = _aot.call(K.run_segment, P, x, s, acc, k0, k1, log, ev, w)
            if status != K.OK:
                k = int(s[S.fault_step])
                deliver(log[: n_log_rows(k0, k + 1, P.log_every)])
                if behind is not None:
                    behind.drain()
                raise fault(c, status, k, x, s)
            bad = nonfinite_fault(c, x, s, acc, log, P.t0_s + k1 * P.dt_s)
            if bad is not None:
                # the kernel ran on to the segment's end: its rows and events after the fault are not delivered
                drop_events_after(s, ev, ev_done, bad[1].time_s)
                deliver(log[: bad[0]])
                if behind is not None:
                    behind.drain()
                raise bad[1]
            deliver(log)
            if progress is not None:
                progress(k1 * P.dt_s, total)
        if s[S.sq_active] == 1 and x[X.sq_tail_s] >= 0.0:
            _aot.call(K.emit_shift_quality, ev, x, s, P.t0_s + c.n_steps * P.dt_s)  # the run ended inside a shift's window
            deliver(np.empty((0, ncols)))
        if behind is not None:
            behind.drain()
    finally:
        if behind is not None:
            behind.close()
    n_ev = int(s[S.n_events])
    res = SimResult(c, x0, x, s, acc, ev[:n_ev].copy(), int(s[S.events_dropped]), c.n_steps * P.dt_s)
    if sink is None:
        res.log = np.concatenate(kept) if kept else np.empty((0, ncols))
    return res


class _SinkThread:
    """A sink called on a thread of its own, at most one segment behind the caller (so at most two
    segments' rows are held), in the order of ``submit``."""

    def __init__(self, sink: LogSink):
        self.sink = sink
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="hdpt-log-sink")
        self.pending: Future[None] | None = None

    def submit(self, rows: np.ndarray, events: np.ndarray) -> None:
        self.drain()  # the previous segment's call has ended (and raised here if it failed)
        self.pending = self.pool.submit(self.sink, rows, events)

    def drain(self) -> None:
        pending, self.pending = self.pending, None
        if pending is not None:
            pending.result()

    def close(self) -> None:
        """Wait for a call still running (an interrupt or fault of the caller: its error is the one
        raised, the sink's is dropped) and end the thread."""
        if self.pending is not None:
            wait([self.pending])
        self.pool.shutdown(wait=True)


def nonfinite_fault(c: Compiled, x: np.ndarray, s: np.ndarray, acc: np.ndarray, log: np.ndarray, t_end_s: float) -> tuple[int, SimulationFault] | None:
    """After a kernel call that returned OK: ``None`` if the state and the totals are finite, else the number of
    the call's log rows before the first one that is not, and the fault to raise.

    The kernel checks the speeds and the engine torque at every step; a NaN or inf elsewhere (a piston pushed by
    a subnormal spring, a total: division is IEEE's, hdpt._jit.ERROR_MODEL) is caught here, once per call. The
    fault's time is that of the first log row holding it, else the call's end; the bad state slots are named.
    """
    if np.isfinite(acc).all() and np.isfinite(x).all():
        return None
    bad = ~np.isfinite(log).all(axis=1)
    first = int(np.argmax(bad)) if bad.any() else len(log)
    t_bad = float(log[first, LOG.time_s]) if first < len(log) else t_end_s
    where = " (first in the log at this time)" if first < len(log) else " by this time"
    names = [_state_name(c, int(i)) for i in np.flatnonzero(~np.isfinite(x))]
    detail = "a state or an accumulated total became NaN or infinite" + where + (f": {', '.join(names)}" if names else "")
    return first, SimulationFault("nan", t_bad, state_dict(x, s), detail)


def _state_name(c: Compiled, i: int) -> str:
    """The name of slot ``i`` of the continuous state ``x`` (a clutch's slots named with its clutch)."""
    if i < len(X):
        return X(i).name
    clutch, slot = divmod(i - len(X), len(XC))
    return f"clutch {c.clutch_names[clutch]} {XC(slot).name}"


def state_dict(x: np.ndarray, s: np.ndarray) -> dict[str, float]:
    return {
        "spd_engine_rpm": radps_to_rpm(x[X.spd_engine]),
        "trq_engine_nm": x[X.trq_engine],
        "spd_turbine_rpm": radps_to_rpm(x[X.spd_turbine]),
        "spd_vehicle_mps": x[X.spd_vehicle],
        "gear": float(s[S.gear] + 1),
        "shift_phase": float(s[S.phase]),
    }


def drop_events_after(s: np.ndarray, ev: np.ndarray, first: int, t_s: float) -> None:
    """Forget the events from ``ev[first]`` on that the kernel raised after ``t_s`` (it ran on past a fault that
    ``nonfinite_fault`` found only after the call): ``s[S.n_events]`` ends at the last one at or before it."""
    n = int(s[S.n_events])
    s[S.n_events] = first + int(np.searchsorted(ev[first:n, 0], t_s, side="right"))


def fault(c: Compiled, status: int, k: int, x: np.ndarray, s: np.ndarray) -> SimulationFault:
    t = c.params.t0_s + (k + 1) * c.params.dt_s
    kind, detail = {
        K.FAULT_NAN: ("nan", "a state became NaN or infinite"),
        K.FAULT_STALL: ("engine_stall", f"engine speed fell below the stall speed {radps_to_rpm(c.params.eng.spd_stall_radps):.0f} rpm"),
        K.FAULT_UNSTABLE: ("unstable", "a speed ran away beyond physical limits (unstable step or parameters)"),
        K.FAULT_MAP: ("fuel_map_outside", "the operating point left the fuel map's grid (--strict)"),
        K.FAULT_SHIFT: (
            "shift_not_locking",
            f"a shift (or a slipping gear) did not lock within {K.SHIFT_TIMEOUT_S:g} s: the "
            "on-coming clutch's pressure (gearbox.shift_profiles, line_pressure_bar) gives too little capacity "
            "for the turbine torque, or its piston fills too slowly (piston_damping_n_s_per_m)",
        ),
    }[status]
    return SimulationFault(kind, t, state_dict(x, s), detail)
