"""The kernel's array layouts, each declared once.

Every array the kernel indexes has one enum here whose members are its slots, in order, with
their unit and meaning. Offsets come from the enum (numba compiles ``x[X.spd_engine]`` to a
constant index), sizes from ``len()``, and the MCAP channels and JSON schemas of the log from
``LOG``'s metadata (hdpt.io.mcap_log). A slot cannot alias another, and a log column cannot be
out of order with its channel, because there is nothing to keep in step by hand.

Arrays with a block per clutch, per loss term or per gear declare the block's fields in their
own enum; ``block(base, per, i, field)`` gives the slot.

To add a logged quantity: add one member to ``LOG`` (with its topic, unit and description) and
write it in the kernel's phase that computes it (``w[LOG.name] = value``). The log schema, the
MCAP channel and the Python API's column names follow.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Any


class Slots(IntEnum):
    """An IntEnum whose members number themselves 0, 1, 2 … in declaration order and carry metadata.

    Each member is declared as ``name = unit, description`` (state, accumulators) or, for log
    columns, ``name = topic, unit, description[, options]``.
    """

    unit: str
    description: str

    def __new__(cls, *meta: Any) -> Slots:
        value = len(cls.__members__)
        obj = int.__new__(cls, value)
        obj._value_ = value
        return obj

    def __init__(self, *meta: Any) -> None:
        self.unit = meta[0]
        self.description = meta[1]


class LogSlots(IntEnum):
    """Log columns: ``name = topic, unit, description`` plus optional ``{"json": …, "kind": …, "also": …}``."""

    topic: str
    unit: str
    description: str
    json_name: str
    kind: str  # "number" or "integer" in the JSON schema
    also: tuple[str, ...]  # further topics that repeat this column

    def __new__(cls, *meta: Any) -> LogSlots:
        value = len(cls.__members__)
        obj = int.__new__(cls, value)
        obj._value_ = value
        return obj

    def __init__(self, topic: str, unit: str, description: str, options: dict | None = None) -> None:
        opts = options or {}
        self.topic = topic
        self.unit = unit
        self.description = description
        self.json_name = opts.get("json", self.name)
        self.kind = opts.get("kind", "number")
        self.also = tuple(opts.get("also", ()))


def block(base: int, per: int, i: int, field: int) -> int:
    """Slot of ``field`` in the ``i``-th block of ``per`` slots starting at ``base`` (Python side;
    the kernel writes the same sum inline)."""
    return base + per * i + field


# ---------------------------------------------------------------------------------------- x
class X(Slots):
    """Continuous state (float64)."""

    spd_engine = "rad/s", "crankshaft speed"
    trq_engine = "N·m", "actual brake torque (after the lag of eq 29)"
    spd_turbine = "rad/s", "turbine (gearbox input) speed"
    spd_vehicle = "m/s", "vehicle speed"
    dist = "m", "distance driven"
    int_governor = "N·m", "idle governor integrator"
    int_driver = "1", "driver's signed-demand integrator, pedal fractions"
    pedal_throttle = "1", "accelerator pedal"
    pedal_brake = "1", "brake pedal"
    time_in_gear = "s", "time since the last gear locked"
    time_in_phase = "s", "time in the current shift phase (release: since the off-going clutch opened)"
    time_shift_start = "s", "time the current shift (or breakaway) began"
    acc_filt1 = "m/s²", "vehicle acceleration through the first first-order stage"
    acc_filt2 = "m/s²", "... and the second (the 4 Hz shift-quality filter's output)"
    sq_acc0 = "m/s²", "shift quality: filtered acceleration when the shift began"
    sq_open_s = "s", "shift quality: time with the torque path open"
    sq_slip_j = "J", "shift quality: energy dissipated by clutch slip"
    sq_dacc_max = "m/s²", "shift quality: largest |Δa| from sq_acc0"
    sq_jerk_max = "m/s³", "shift quality: largest |jerk|"
    sq_tail_s = "s", "shift quality: time left in the window after lock (< 0: not running)"
    sq_duration_s = "s", "shift quality: command to lock"
    fine_until = "s", "adaptive stepping: fine steps until this time (a transient just happened)"
    req_trq_nm = "N·m", "external control: the requested engine torque (held until the next request)"
    req_trq_governor_nm = "N·m", "external control: the idle governor's torque, which acts without the boost lag (0: none)"


class XC(Slots):
    """Continuous state per clutch, after ``X``."""

    piston_pos = "m", "piston travel from the released stop"
    time_since_fill = "s", "time since the clutch was commanded to apply"


class M(Slots):
    """What the plant measures for an external controller at the start of a control tick (hdpt.plant).

    The driver has acted for the step about to be taken (its pedals are in), the rest is the state
    at the step's start.
    """

    time_s = "s", "simulation time"
    pedal_throttle = "1", "accelerator pedal"
    pedal_brake = "1", "brake pedal"
    spd_engine = "rad/s", "crankshaft speed"
    trq_engine = "N·m", "actual brake torque"
    trq_full_load = "N·m", "full-load torque at the crankshaft speed"
    trq_motoring = "N·m", "motoring (zero-fuel) torque at the crankshaft speed"
    spd_turbine = "rad/s", "gearbox input (turbine) speed"
    spd_output = "rad/s", "gearbox output speed"
    spd_vehicle = "m/s", "vehicle speed"
    gear = "1", "engaged gear, 1-based (the from-gear during a shift)"
    gear_target = "1", "target gear, 1-based"
    shift_in_process = "bool", "a shift (or a slipping gear) is under way"
    lockup = "bool", "lock-up clutch engaged"
    frc_road = "N", "road load: grade + rolling + aero (the grade logic's input)"
    grade = "1", "road grade, rise/run"


class CTL(Slots):
    """State of hdpt's reference controller (hdpt.sim.control) when it runs outside the plant."""

    int_governor = "N·m", "idle governor integrator"
    time_in_gear = "s", "time since the last gear locked, as the controller counts it"
    was_shifting = "bool", "the previous measurement showed a shift under way"
    h_eng = "index", "engine-curve table index of the previous tick"


# ---------------------------------------------------------------------------------------- s
class S(Slots):
    """Discrete state (int64)."""

    gear = "index", "engaged gear, 0-based (the from-gear during a shift)"
    target = "index", "target gear, 0-based"
    phase = "PHASE_*", "shift phase"
    lockup = "bool", "lock-up clutch engaged"
    cyc_hint = "index", "trace table index at the current time"
    pv_hint = "index", "trace table index at the preview time"
    n_events = "count", "event rows written"
    events_dropped = "count", "events lost to a full event table"
    fault_step = "index", "step of the fault"
    outside = "bool", "operating point outside the fuel map at the previous step"
    h_eng = "index", "engine-curve table index of the previous step"
    h_fmn = "index", "fuel-map speed index of the previous step"
    h_fmt = "index", "fuel-map torque index of the previous step"
    h_tc = "index", "converter table index of the previous step"
    foot = "FOOT_*", "pedal the driver's foot is on"
    hill_hold = "bool", "the brake holds the stopped vehicle on the grade"
    brake_on = "bool", "brake pedal pressed at the previous step"
    shift_type = "ST_*", "type of the current (or last) shift"
    sq_active = "bool", "a shift-quality window is open"
    sq_from = "index", "shift quality: from gear"
    sq_to = "index", "shift quality: to gear"
    ff_hint_lo = "index", "trace index half a feed-forward span before the preview time"
    ff_hint_hi = "index", "... and after it"
    steps = "count", "kernel steps taken (fewer than fine steps under adaptive stepping)"
    req_gear = "index", "external control: the requested gear, 0-based (−1: none, hold the gear)"
    driver_done = "bool", "the driver phase of the next step has run already (hdpt.plant measured before the controller acted)"


class SC(Slots):
    """Discrete state per clutch, after ``S``."""

    cmd = "bool", "1 commanded to apply, 0 released"
    profile = "ST_* or PROFILE_LINE", "pressure profile the clutch follows"


# ---------------------------------------------------------------------------------------- acc
class A(Slots):
    """Accumulators (float64), each the time integral of what its name says."""

    fuel_kg = "kg", "fuel burned"
    e_engine_pos = "J", "engine brake work, positive part"
    e_engine_neg = "J", "engine brake work, negative part (motoring)"
    e_converter = "J", "hydrodynamic loss"
    e_gearbox = "J", "gear-mesh and bearing loss of the gearbox"
    e_final_drive = "J", "final-drive loss"
    e_clutch = "J", "clutch slip and lock-snap loss"
    e_brake = "J", "service brake"
    e_rolling = "J", "rolling resistance"
    e_aero = "J", "aerodynamic drag"
    e_grade = "J", "work against the grade (signed)"
    e_accessory = "J", "accessories"
    err_sq = "m²/s", "∫ (target − actual speed)² dt"
    err_max = "m/s", "largest |target − actual speed|"
    viol_s = "s", "time outside the trace tolerance band"
    time_s = "s", "simulated time (weights the RMS error)"
    shifts = "count", "shifts commanded"
    out_s = "s", "time outside the fuel map's grid"
    out_worst = "mixed", "largest distance outside the map"
    out_w = "rad/s", "engine speed at that point"
    out_t = "N·m", "engine torque at that point"
    handovers = "count", "driver's foot hand-overs between the pedals"
    brake_toggles = "count", "brake pressed or released"


# per-step sign check of every dissipative term (docs/model.md §10); after A: a block of counts of
# negative steps, then a block of the most negative powers, then the time in each gear
LOSS_TERMS = ("converter", "clutch_slip", "gearbox", "final_drive", "brake", "rolling", "accessory")
LS_CONV, LS_CLUTCH, LS_GEAR, LS_FINAL, LS_BRAKE, LS_ROLL, LS_AUX = range(len(LOSS_TERMS))
A_NEG_N0 = len(A)
A_NEG_MIN0 = A_NEG_N0 + len(LOSS_TERMS)
A_TGEAR0 = A_NEG_MIN0 + len(LOSS_TERMS)


def acc_size(gear_count: int) -> int:
    return A_TGEAR0 + gear_count


# ---------------------------------------------------------------------------------------- log
_I = {"kind": "integer"}


class LOG(LogSlots):
    """Columns of a log row (float64), the step's quantities at its start. The phases write them."""

    time_s = "", "s", "simulation time"
    # driver
    spd_target_mps = "/driver", "m/s", "Cycle target speed, m/s"
    pedal_throttle_frac = "/driver", "1", "Accelerator pedal, 0–1"
    pedal_brake_frac = "/driver", "1", "Brake pedal, 0–1"
    spd_error_mps = "/driver", "m/s", "Target minus actual speed, m/s"
    foot_on_brake = "/driver", "bool", "1 while the driver's foot is on the brake side of the hand-over", _I
    # engine
    spd_engine_radps = "/engine", "rad/s", "Crankshaft speed, rad/s"
    spd_engine_rpm = "/engine", "rpm", "Crankshaft speed in rpm (spd_engine_radps for engineers' eyes)"
    trq_engine_nm = "/engine", "N·m", "Actual brake torque (after the lag), N·m"
    trq_command_nm = "/engine", "N·m", "Torque command of the throttle table and idle governor, N·m"
    trq_full_load_nm = "/engine", "N·m", "Full-load torque at the current speed, N·m"
    pwr_engine_w = "/engine", "W", "Brake power, W"
    fuel_cut = "/engine", "bool", "1 while fuel is cut (overrun)", _I
    pwr_accessory_w = "/engine", "W", "Power taken by the accessories (T_aux of eq 1), W"
    # converter
    speed_ratio = "/converter", "1", "Turbine over pump speed"
    trq_pump_nm = "/converter", "N·m", "Pump torque (load on the engine), N·m"
    trq_turbine_nm = "/converter", "N·m", "Turbine torque into the gearbox, N·m"
    spd_turbine_radps = "/converter", "rad/s", "Turbine (gearbox input) speed, rad/s"
    pwr_converter_loss_w = "/converter", "W", "Hydrodynamic loss, W", {"json": "pwr_loss_w"}
    lockup = "/converter", "bool", "1 while the lock-up clutch is engaged", _I
    # gearbox
    gear = "/gearbox", "1", "Engaged gear (the from-gear during a shift)", _I
    gear_target = "/gearbox", "1", "Target gear", _I
    shift_phase = "/gearbox", "1", "0 in gear, 1 releasing, 2 filling / slipping", _I
    shift_type = "/gearbox", "1", ("During a shift: 0 power-on upshift, 1 coast upshift, 2 power-on downshift, 3 coast downshift; −1 in gear"), _I
    trq_gearbox_in_nm = "/gearbox", "N·m", "Torque carried by the clutches, referred to the input, N·m", {"json": "trq_in_nm"}
    spd_slip_radps = "/gearbox", "rad/s", "On-coming clutch slip referred to the input, rad/s"
    trq_gearbox_out_nm = "/gearbox", "N·m", "Gearbox output torque, N·m", {"json": "trq_out_nm"}
    # vehicle
    spd_vehicle_mps = "/vehicle", "m/s", "Vehicle speed, m/s", {"also": ("/engine",)}
    spd_vehicle_kph = "/vehicle", "km/h", "Vehicle speed in km/h (spd_vehicle_mps for engineers' eyes)", {"also": ("/engine",)}
    acc_vehicle_mps2 = "/vehicle", "m/s²", "Acceleration, m/s²"
    acc_filtered_mps2 = "/vehicle", "m/s²", "Acceleration through a 4 Hz second-order filter (the driveline's first mode), m/s²"
    jerk_mps3 = "/vehicle", "m/s³", "Rate of change of the filtered acceleration, m/s³"
    dist_m = "/vehicle", "m", "Distance driven, m"
    grade_frac = "/vehicle", "1", "Road grade, rise/run"
    frc_tractive_n = "/vehicle", "N", "Tractive force at the wheels, N"
    frc_brake_n = "/vehicle", "N", "Service brake force available to hold or stop (pedal, or hill hold at rest), N"
    frc_rolling_n = "/vehicle", "N", "Rolling resistance magnitude, N"
    frc_aero_n = "/vehicle", "N", "Aerodynamic drag, N"
    frc_grade_n = "/vehicle", "N", "Grade force, N"
    # fuel
    fuel_rate_kgps = "/fuel", "kg/s", "Fuel mass flow, kg/s"
    fuel_kg = "/fuel", "kg", "Fuel used so far, kg"
    fuel_map_outside = "/fuel", "bool", "1 while the operating point is outside the fuel map's grid", {"json": "map_outside", "kind": "integer"}
    # stepping
    step_s = "/kernel", "s", "Length of the kernel step that starts here (the fixed step, or adaptive stepping's choice)"


class LOGC(LogSlots):
    """Log columns per clutch, after ``LOG`` (topic /gearbox, object ``clutches.<name>``)."""

    pressure_pa = "/gearbox", "Pa", "Control pressure, Pa"
    piston_pos_m = "/gearbox", "m", "Piston travel from the released stop, m"
    trq_capacity_in_nm = "/gearbox", "N·m", "Friction capacity referred to the input, N·m"


def log_width(n_clutches: int) -> int:
    return len(LOG) + len(LOGC) * n_clutches


def log_columns(clutches: tuple[str, ...]) -> list[tuple[str, str]]:
    """(name, unit) of every log column in order, clutch columns as ``<clutch>.<field>``."""
    cols = [(m.name, m.unit) for m in LOG]
    cols += [(f"{c}.{m.name}", m.unit) for c in clutches for m in LOGC]
    return cols


def topics() -> list[str]:
    """The log's topics in order of first appearance."""
    out: list[str] = []
    for m in LOG:
        for t in (m.topic, *m.also):
            if t and t not in out:
                out.append(t)
    return out


def channel_columns(topic: str) -> list[LOG]:
    """Log columns published on ``topic``, in column order (a repeated column last)."""
    own = [m for m in LOG if m.topic == topic]
    return own + [m for m in LOG if topic in m.also]
