"""J1939 codec of hdpt's controller-in-the-loop platform: the shipped DBC (``j1939.dbc``), SI on both sides.

The plant (hdpt's engine, torque converter, automatic gearbox and vehicle) broadcasts on one side of a CAN bus, a
powertrain controller (throttle table, idle governor, shift schedule; hdpt's own or a real ECU/TCU) sends its
requests on the other. This module turns SI values into J1939 frames and back, in one place: the dataclasses carry
SI (rad/s, N·m, m/s, fractions), the J1939 units (rpm, %, km/h) exist only in the DBC and here.

Messages (the DBC carries the same facts as ``CM_`` comments; identifiers are 29-bit ``priority << 26 | PGN << 8 |
SA``, for the PDU1 messages TSC1 and TC1 the PS byte is the destination address; ids with the default addresses)::

    name   PGN             sender → receiver               prio  period  id (default)
    EEC1   61444 (0xF004)  engine 0x00 → all               3     10 ms   0x0CF00400
    EEC2   61443 (0xF003)  engine 0x00 → all               3     50 ms   0x0CF00300
    ETC1   61442 (0xF002)  transmission 0x03 → all         3     10 ms   0x0CF00203
    ETC2   61445 (0xF005)  transmission 0x03 → all         6     100 ms  0x18F00503
    CCVS1  65265 (0xFEF1)  engine 0x00 → all               6     100 ms  0x18FEF100
    TSC1   0     (0x0000)  controller 0x5A → engine 0x00   3     10 ms   0x0C00005A
    TC1    256   (0x0100)  controller 0x5A → trans. 0x03   3     50 ms   0x0C01035A

J1939DA gives EEC1 and EEC2 "fixed rate of 10 to 50 ms or engine speed dependent"; hdpt sends EEC1 every 10 ms and
EEC2 every 50 ms. J1939DA names no sender for CCVS1 (the engine, the instrument cluster or a vehicle controller send
it in practice); hdpt sends it as the engine (``ccvs1_sa``, default the engine's address).

Addresses. Engine #1 is 0x00 and transmission #1 is 0x03 (J1939 preferred addresses). The controller uses 0x5A
(90), "Powertrain Control Module" in the global preferred address table (J1939DA table B2): it is a separate ECU that
commands both the engine (TSC1) and the transmission (TC1), which is what that entry is for. Tables of older J1939
revisions end at 89; for a controller that must use one of those, "Management Computer #1" (0x27) is the usual
choice: pass ``controller_sa=0x27`` to both sides.

Reference torque. Every torque travels as a percentage of the engine's reference torque (SPN 544, sent in EC1,
PGN 65251). EC1 is 40 bytes and needs the transport protocol (BAM), which hdpt does not implement: both sides are
configured with the same reference torque from the vehicle file instead, ``J1939(ref_torque_nm=...)`` (e.g. the peak
of the full-load curve). J1939 defines the engine torques as indicated torque; hdpt sends the engine torque of its own
model (its full-load and motoring curves), consistently on both sides.

Resolution. Torques in EEC1 (actual) and TSC1 (request) use the 1 %/bit byte plus its 0.125 %/bit fractional modifier
(SPN 4154, SPN 4191): they are quantised to 0.125 % of the reference torque. Driver's demand and engine demand torque
have 1 %/bit, speeds 0.125 rpm/bit, vehicle speed 1/256 km/h per bit, pedal and clutch slip 0.4 %/bit, load 1 %/bit,
gear ratio 0.001/bit, gears 1 gear/bit (1-based forward gears, 0 = neutral, negative = reverse).

Encoding (sender). A value is converted to J1939 units, clamped into the signal's range (the DBC's minimum and
maximum) and rounded to the nearest step. ``None`` (and NaN or ±inf) is sent as not available: all ones. Bits no
signal covers, and the signals hdpt does not use (e.g. SPN 70 parking brake), are all ones too.

Decoding (receiver), :meth:`J1939.decode`. Never raises on any frame. Ignored whole and counted in
:attr:`J1939.stats`: error frames (``error_frame``), remote frames (``remote_frame``), 11-bit ids and every PGN other
than these seven (``unknown_id``), a length other than 8 (``wrong_dlc``), a sender other than the configured one
(``wrong_source``), TSC1/TC1 to another destination (``wrong_destination``), a TSC1 whose checksum does not match
(``bad_checksum``) or whose counter repeats, skips or is reserved (``bad_counter``). In an accepted frame each signal of
the receiver views is checked on its own: for 1-byte fields 0xFE is an error indicator and 0xFF not available, for
2-byte fields 0xFE00-0xFEFF and 0xFF00-0xFFFF, for 2-bit states 10b and 11b, for 4-bit fields 1110b and 1111b
(``error_value``, ``not_available``); 0xFB-0xFD and 0xFB00-0xFDFF (reserved, parameter-specific) and values beyond the
signal's range count as ``out_of_range``. Such a signal is ignored: the view keeps its last valid value, which expires
by its timeout. Exceptions to the generic rule (from J1939DA): SPN 695/696/897/3349/3350 have no invalid state; SPN
899 has no error code (1110b is the mode "other"); in the source-address fields (SPN 1482, 1483) 0-253 are all
addresses, 254 (the null address) counts as an error value and 255 as not available; the fractional torques are not available when their MSB is set
(not counted: they only refine SPN 513 and SPN 518); SPN 525 accepts its operational range -64 to 64 (its selector
indicators 0xDF-0xFD are not used). TSC1 with counter and checksum both not available is accepted, as J1939DA
requires for compatibility, and counted as ``unprotected``.

TSC1 protection (J1939DA, SPN 4206 and 4207): the sender counts 0 to 7 and wraps; the checksum is
``c = bytes 1-7 + (counter & 0x0F) + the four bytes of the 29-bit identifier``,
``checksum = (((c >> 6) & 0x03) + (c >> 3) + c) & 0x07`` (:func:`tsc1_checksum`), in byte 8 bits 5-8 above the
counter. The receiver ignores a frame whose counter repeats the last one or skips ahead (it resynchronises on it:
after a lost frame the next one in sequence is accepted again), or is reserved (8-14); after a silence longer than the
timeout any counter starts a new sequence.

Timeouts. J1939DA asks the receiver of TSC1 to fall back "after a defined timeout" and to adjust that timeout to the
transmission rate announced in SPN 3349, without a number. hdpt's choice, for every message: a value is stale when it
is older than ``timeout_factor`` (default 3) times the message's period; for TSC1 the period is the one in the last
accepted TSC1's SPN 3349 (111b, the standard rate, is 10 ms). So with the defaults: EEC1, ETC1, TSC1 30 ms, EEC2, TC1
150 ms, ETC2, CCVS1 300 ms (:meth:`J1939.timeout_s`). A stale value reads as ``None`` (a stale TSC1 reads as
override disabled) and counts once as ``stale`` until a new value arrives.

Use (one ``J1939`` per side; both sides must agree on ``ref_torque_nm`` and the addresses)::

    bus = can.Bus(interface="virtual", channel="hil")
    plant = J1939(ref_torque_nm=1574.0)
    for t_s in ticks:                                   # every 10 ms of simulated time
        for msg in bus_drain(bus):                      # the controller's frames
            plant.decode(msg, t_s)
        req = plant.requests(t_s)                       # Requests in SI; None where stale or missing
        ...                                             # step hdpt with req.trq_request_nm, req.gear_request
        for msg in plant.plant_frames(PlantSignals(...), t_s):
            bus.send(msg)

    ctrl = J1939(ref_torque_nm=1574.0)                  # on the controller's side
    ...
    ctrl.decode(msg, t_s); sig = ctrl.plant(t_s)        # PlantSignals, None where stale or missing
    for msg in ctrl.controller_frames(Requests(trq_request_nm=600.0, gear_request=3), t_s):
        bus.send(msg)

Sources: the J1939DA (2018) spreadsheet export (PGN and SPN rows: positions, lengths, resolutions, offsets, ranges,
rates, priorities, the TSC1 counter and checksum); the J1939 preferred address table (J1939DA table B2). The module
and the DBC were written for hdpt from those definitions.
"""

from __future__ import annotations

import functools
import importlib.resources
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Final, NamedTuple

import can
from cantools.database.can import Database, Signal
from cantools.database.can import Message as DbcMessage

from hdpt.units import frac_to_pct, kmh_to_mps, mps_to_kmh, pct_to_frac, radps_to_rpm, rpm_to_radps

# ----------------------------------------------------------------------------- addresses and constants

ENGINE_SA: Final = 0x00  # Engine #1
TRANSMISSION_SA: Final = 0x03  # Transmission #1
CONTROLLER_SA: Final = 0x5A  # Powertrain Control Module (J1939DA table B2, address 90)
GLOBAL_ADDRESS: Final = 0xFF

# SPN 695, Engine Override Control Mode (``Requests.control_mode``)
OVERRIDE_DISABLED: Final = 0
SPEED_CONTROL: Final = 1
TORQUE_CONTROL: Final = 2
SPEED_TORQUE_LIMIT: Final = 3

# constant TSC1 fields the controller sends
TSC1_SPEED_CONTROL_CONDITIONS: Final = 0b00  # SPN 696: transient optimized (the governor characteristic of speed control)
TSC1_OVERRIDE_PRIORITY: Final = 0b11  # SPN 897: low priority, below a transmission's shift interventions and the brakes
TSC1_TRANSMISSION_RATE: Final = 0b111  # SPN 3349: the standard rate (10 ms to the engine)
TSC1_CONTROL_PURPOSE: Final = 0b11111  # SPN 3350: P32, temporary powertrain control (the purpose of the 10 ms rate)
# SPN 3349: the period each value announces, s
TSC1_RATES_S: Final = {0: 1.0, 1: 0.75, 2: 0.5, 3: 0.25, 4: 0.1, 5: 0.05, 6: 0.02, 7: 0.01}

TICK_S: Final = 0.010  # the scheduling tick: every period is a multiple of it

PLANT_MESSAGES: Final = ("EEC1", "EEC2", "ETC1", "ETC2", "CCVS1")
CONTROLLER_MESSAGES: Final = ("TSC1", "TC1")

STAT_KEYS: Final = (
    "unknown_id",
    "error_frame",
    "remote_frame",
    "fd_frame",
    "wrong_dlc",
    "wrong_source",
    "wrong_destination",
    "bad_checksum",
    "bad_counter",
    "unprotected",
    "not_available",
    "error_value",
    "out_of_range",
    "stale",
    "internal_error",
)

# ----------------------------------------------------------------------------- the DBC


@functools.cache
def database() -> Database:
    """The shipped J1939 DBC, loaded once with cantools (``strict=True``: signals fit and do not overlap)."""
    text = importlib.resources.files("hdpt.can").joinpath("j1939.dbc").read_text(encoding="utf-8")
    db = Database(strict=True)
    db.add_dbc_string(text)
    return db


def _message(name: str) -> DbcMessage:
    return database().get_message_by_name(name)


RATES_S: Final[dict[str, float]] = {m.name: (m.cycle_time or 0) / 1000.0 for m in database().messages}
"""Each message's period, s, from the DBC's ``GenMsgCycleTime``: EEC1, ETC1, TSC1 0.010; EEC2, TC1 0.050; ETC2, CCVS1 0.100."""


# ----------------------------------------------------------------------------- identifiers and checksum


@dataclass(frozen=True)
class J1939Id:
    """The fields of a 29-bit J1939 identifier. ``da`` is the destination address of a PDU1 PGN (PF < 240), else None."""

    priority: int
    pgn: int
    sa: int
    da: int | None


def make_can_id(priority: int, pgn: int, sa: int, da: int | None = None) -> int:
    """``priority << 26 | PGN << 8 | SA``; for a PDU1 PGN (PF < 240) the PS byte carries ``da`` (default global)."""
    pgn &= 0x3FFFF
    if (pgn >> 8) & 0xFF < 240:
        pgn = (pgn & 0x3FF00) | ((GLOBAL_ADDRESS if da is None else da) & 0xFF)
    return ((priority & 0x7) << 26) | (pgn << 8) | (sa & 0xFF)


@functools.lru_cache(maxsize=4096)  # a bus carries a few dozen identifiers; a hostile one cannot grow this
def parse_can_id(can_id: int) -> J1939Id:
    """Split a 29-bit identifier into priority, PGN (PS cleared for PDU1), source and destination address."""
    pgn = (can_id >> 8) & 0x3FFFF
    da: int | None = None
    if (pgn >> 8) & 0xFF < 240:
        da = pgn & 0xFF
        pgn &= 0x3FF00
    return J1939Id(priority=(can_id >> 26) & 0x7, pgn=pgn, sa=can_id & 0xFF, da=da)


def tsc1_checksum(can_id: int, data: bytes | bytearray, counter: int) -> int:
    """SPN 4207 of J1939DA: bytes 1-7, the counter's low nibble and the 4 bytes of the identifier, folded to 0-7."""
    c = sum(data[:7]) + (counter & 0x0F) + sum((can_id >> shift) & 0xFF for shift in (0, 8, 16, 24))
    return (((c >> 6) & 0x03) + (c >> 3) + c) & 0x07


# ----------------------------------------------------------------------------- the SI dataclasses


@dataclass
class PlantSignals:
    """What the plant broadcasts, in SI. On the sender a None is sent as not available; on the receiver
    (:meth:`J1939.plant`) None means never received, stale, or the sender's value was not valid.

    Gears are 1-based forward gears, 0 = neutral, negative = reverse. Fractions are 0-1 (load up to 2.5)."""

    spd_engine_radps: float | None  # EEC1 SPN 190
    trq_actual_nm: float | None  # EEC1 SPN 513 + SPN 4154 (0.125 % of ref)
    trq_driver_demand_nm: float | None  # EEC1 SPN 512
    trq_demand_nm: float | None  # EEC1 SPN 2432
    torque_mode: int | None  # EEC1 SPN 899, 0-14 (0 low idle governor/no request, 1 pedal, 6 transmission, ...)
    controlling_sa: int | None  # EEC1 SPN 1483: source address of the device controlling the engine
    pedal_frac: float | None  # EEC2 SPN 91
    load_frac: float | None  # EEC2 SPN 92
    spd_input_radps: float | None  # ETC1 SPN 161 (turbine speed)
    spd_output_radps: float | None  # ETC1 SPN 191
    shift_in_process: bool | None  # ETC1 SPN 574
    lockup_engaged: bool | None  # ETC1 SPN 573
    driveline_engaged: bool | None  # ETC1 SPN 560
    clutch_slip_frac: float | None  # ETC1 SPN 522
    gear_selected: int | None  # ETC2 SPN 524
    gear_current: int | None  # ETC2 SPN 523
    ratio_actual: float | None  # ETC2 SPN 526
    spd_vehicle_mps: float | None  # CCVS1 SPN 84
    brake_switch: bool | None  # CCVS1 SPN 597
    trans_controlling_sa: int | None = None  # ETC1 SPN 1482: source address of the device controlling the transmission


@dataclass
class Requests:
    """What the controller sends, in SI. None = not requested (sent as not available).

    ``control_mode`` is SPN 695: 0 override disabled, 1 speed control (``spd_request_radps``), 2 torque control
    (``trq_request_nm``), 3 speed/torque limit. On the receiver (:meth:`J1939.requests`) a missing or stale TSC1
    reads as ``control_mode=0`` with no torque and speed request, a missing or stale TC1 as ``gear_request=None``.
    The torque request is quantised to 0.125 % of the reference torque; the gear request is -64 to 64."""

    trq_request_nm: float | None  # TSC1 SPN 518 + SPN 4191
    gear_request: int | None  # TC1 SPN 525
    control_mode: int = TORQUE_CONTROL  # TSC1 SPN 695
    spd_request_radps: float | None = None  # TSC1 SPN 898


class Stamped(NamedTuple):
    """A receiver view's entry: the last valid value of a signal and the time it arrived, s."""

    value: float | int | bool
    t_s: float


@dataclass(frozen=True)
class Decoded:
    """One accepted frame: the message name, the identifier's fields, the arrival time, and every signal of the
    message in J1939 units (rpm, %, km/h, gear values, states) for logging: ``signals`` holds None where the raw
    value is not available, an error indicator or out of range; ``raw`` the undecoded integers."""

    name: str
    pgn: int
    sa: int
    da: int | None
    t_s: float
    raw: dict[str, int]

    @property
    def signals(self) -> dict[str, float | None]:
        """Every signal in J1939 units, None where not valid (computed when asked: the loops need only the views)."""
        out: dict[str, float | None] = {}
        for sp in _specs(self.name):
            r = self.raw[sp.name]
            out[sp.name] = r * sp.scale + sp.offset if sp.state(r) == "ok" else None
        return out


# ----------------------------------------------------------------------------- the field tables


@dataclass(frozen=True)
class _Field:
    """One SI field of PlantSignals or Requests and the DBC signal that carries it."""

    name: str
    message: str
    signal: str
    kind: str  # speed (rad/s <-> rpm), torque (N·m <-> % of ref), frac (<-> %), vehicle_speed (m/s <-> km/h), bool, int, float
    frac: str | None = None  # a 0.125 %/bit fractional modifier signal added to this one


PLANT_FIELDS: Final = (
    _Field("spd_engine_radps", "EEC1", "EngSpeed", "speed"),
    _Field("trq_actual_nm", "EEC1", "ActualEngPercentTorque", "torque", frac="ActualEngPercentTorqueFrac"),
    _Field("trq_driver_demand_nm", "EEC1", "DriversDemandEngPercentTorque", "torque"),
    _Field("trq_demand_nm", "EEC1", "EngDemandPercentTorque", "torque"),
    _Field("torque_mode", "EEC1", "EngTorqueMode", "int"),
    _Field("controlling_sa", "EEC1", "SrcAddrssOfCtrllngDvcForEngCtrl", "int"),
    _Field("pedal_frac", "EEC2", "AccelPedalPos1", "frac"),
    _Field("load_frac", "EEC2", "EngPercentLoadAtCurrentSpeed", "frac"),
    _Field("spd_input_radps", "ETC1", "TransInputShaftSpeed", "speed"),
    _Field("spd_output_radps", "ETC1", "TransOutputShaftSpeed", "speed"),
    _Field("shift_in_process", "ETC1", "TransShiftInProcess", "bool"),
    _Field("lockup_engaged", "ETC1", "TorqueConverterLockupEngaged", "bool"),
    _Field("driveline_engaged", "ETC1", "TransDrivelineEngaged", "bool"),
    _Field("clutch_slip_frac", "ETC1", "PercentClutchSlip", "frac"),
    _Field("trans_controlling_sa", "ETC1", "SrcAddrssOfCtrllngDvcForTransCtrl", "int"),
    _Field("gear_selected", "ETC2", "TransSelectedGear", "int"),
    _Field("gear_current", "ETC2", "TransCurrentGear", "int"),
    _Field("ratio_actual", "ETC2", "TransActualGearRatio", "float"),
    _Field("spd_vehicle_mps", "CCVS1", "WheelBasedVehicleSpeed", "vehicle_speed"),
    _Field("brake_switch", "CCVS1", "BrakeSwitch", "bool"),
)
"""Which DBC signal carries each PlantSignals field (in PlantSignals order but for ``trans_controlling_sa``)."""

REQUEST_FIELDS: Final = (
    _Field("control_mode", "TSC1", "EngOverrideCtrlMode", "int"),
    _Field("spd_request_radps", "TSC1", "EngRqedSpeed_SpeedLimit", "speed"),
    _Field("trq_request_nm", "TSC1", "EngRqedTorque_TorqueLimit", "torque", frac="EngRqedTorqueFrac"),
    _Field("gear_request", "TC1", "TransRequestedGear", "int"),
)
"""Which DBC signal carries each Requests field."""

_FIELDS_OF: Final = {m: tuple(f for f in (*PLANT_FIELDS, *REQUEST_FIELDS) if f.message == m) for m in (*PLANT_MESSAGES, *CONTROLLER_MESSAGES)}

# constant raw values of signals no SI field carries (all others: all ones, not available / take no action)
_CONSTANT_RAW: Final = {
    "TSC1": {
        "EngRqedSpeedCtrlConditions": TSC1_SPEED_CONTROL_CONDITIONS,
        "OverrideCtrlModePriority": TSC1_OVERRIDE_PRIORITY,
        "TSC1TransmissionRate": TSC1_TRANSMISSION_RATE,
        "TSC1ControlPurpose": TSC1_CONTROL_PURPOSE,
    },
}

# validity exceptions to the generic rule by field length (J1939DA)
_ALL_STATES_VALID: Final = frozenset(
    {"EngOverrideCtrlMode", "EngRqedSpeedCtrlConditions", "OverrideCtrlModePriority", "TSC1TransmissionRate", "TSC1ControlPurpose"}
)
_NOT_AVAILABLE_ONLY: Final = frozenset({"EngTorqueMode", "MessageChecksum"})  # 4 bits: 1111b not available, no error code
_FRACTIONAL: Final = frozenset({"ActualEngPercentTorqueFrac", "EngRqedTorqueFrac"})  # MSB set = not available
# source addresses: 0-253 all valid (251 data logger, 252 experimental, 253 OEM); 254 (null) error, 255 not available
_ADDRESSES: Final = frozenset({"SrcAddrssOfCtrllngDvcForEngCtrl", "SrcAddrssOfCtrllngDvcForTransCtrl"})


def _all_ones(sig: Signal) -> int:
    return (1 << sig.length) - 1


# validity rules of raw values (J1939DA), one per signal, chosen once (``_spec``)
_R_FRAC, _R_COUNTER, _R_ALL, _R_ADDR, _R_NA_ONLY, _R_2, _R_4, _R_8, _R_16, _R_OTHER = range(10)


class _Spec:
    """What the codec needs of one DBC signal, read from cantools once: the receiver classifies and scales every
    field of every frame, 10 ms after 10 ms, so nothing here looks a signal up or converts its attributes again."""

    __slots__ = ("enc_hi", "enc_lo", "hi", "lo", "mask", "name", "offset", "raw_hi", "raw_lo", "rule", "scale", "start")

    def __init__(self, sig: Signal) -> None:
        name, n = sig.name, sig.length
        self.name, self.start, self.mask = name, sig.start, (1 << n) - 1
        self.scale, self.offset = float(sig.scale), float(sig.offset)
        self.lo = -math.inf if sig.minimum is None else float(sig.minimum)  # the range, J1939 units
        self.hi = math.inf if sig.maximum is None else float(sig.maximum)
        if name in _FRACTIONAL:
            self.rule = _R_FRAC
        elif name == "MessageCounter":
            self.rule = _R_COUNTER
        elif name in _ALL_STATES_VALID:
            self.rule = _R_ALL
        elif name in _ADDRESSES:
            self.rule = _R_ADDR
        elif name in _NOT_AVAILABLE_ONLY:
            self.rule = _R_NA_ONLY
        else:
            self.rule = {2: _R_2, 4: _R_4, 8: _R_8, 16: _R_16}.get(n, _R_OTHER)
        # the encoder's clamp: the range, or the raw span where the DBC gives none
        self.enc_lo = float(sig.minimum) if sig.minimum is not None else self.offset
        self.enc_hi = float(sig.maximum) if sig.maximum is not None else self.mask * self.scale + self.offset
        self.raw_lo = math.ceil((self.enc_lo - self.offset) / self.scale - 1e-9)
        self.raw_hi = math.floor((self.enc_hi - self.offset) / self.scale + 1e-9)

    def state(self, raw: int) -> str:
        """``ok``, ``not_available``, ``error_value`` or ``out_of_range`` (see :func:`raw_state`)."""
        rule = self.rule
        if rule == _R_FRAC:
            return "not_available" if raw & 0x8 else "ok"
        if rule == _R_COUNTER:
            return "not_available" if raw == 0xF else ("out_of_range" if raw > 7 else "ok")
        if rule == _R_8:
            if raw > 0xFA:
                return "not_available" if raw == 0xFF else "error_value" if raw == 0xFE else "out_of_range"
        elif rule == _R_16:
            hi = raw >> 8
            if hi > 0xFA:
                return "not_available" if hi == 0xFF else "error_value" if hi == 0xFE else "out_of_range"
        elif rule == _R_2 or rule == _R_4:
            if raw >= self.mask - 1:
                return "not_available" if raw == self.mask else "error_value"
        elif rule == _R_ADDR:
            if raw >= 0xFE:
                return "not_available" if raw == 0xFF else "error_value"
        elif rule == _R_NA_ONLY or rule == _R_OTHER:
            if raw == self.mask:
                return "not_available"
        x = raw * self.scale + self.offset
        if not self.lo - 1e-9 <= x <= self.hi + 1e-9:
            return "out_of_range"
        return "ok"

    def raw_of(self, value: float) -> int:
        """The raw value nearest to ``value`` after clamping it into the signal's range (half rounds up)."""
        v = min(max(value, self.enc_lo), self.enc_hi)
        raw = math.floor((v - self.offset) / self.scale + 0.5)
        return min(max(raw, self.raw_lo), self.raw_hi)


@functools.cache
def _spec_of(sig: Signal) -> _Spec:
    return _Spec(sig)


@functools.cache
def _spec(message: str, signal: str) -> _Spec:
    return _spec_of(_message(message).get_signal_by_name(signal))


@functools.cache
def _field_specs(message: str) -> tuple[tuple[_Field, _Spec, _Spec | None], ...]:
    """The SI fields a message carries, each with its signal's spec and its fractional modifier's."""
    return tuple((f, _spec(message, f.signal), None if f.frac is None else _spec(message, f.frac)) for f in _FIELDS_OF[message])


@functools.cache
def _specs(message: str) -> tuple[_Spec, ...]:
    return tuple(_spec_of(sig) for sig in _message(message).signals)


def raw_state(sig: Signal, raw: int) -> str:
    """Classify a raw value by J1939's reserved ranges and the signal's range: ``ok``, ``not_available``,
    ``error_value`` or ``out_of_range``. The fractional torque modifiers are not available with their MSB set;
    the TSC1 counter is valid 0-7; the override and rate fields have no reserved values; source addresses are
    valid 0-253 (254 error, 255 not available); 4-bit states without an error code (torque mode, checksum) are
    not available at 1111b; otherwise by length: 2 bits 10b error / 11b not available, 4 bits 1110b / 1111b,
    8 bits 0xFB-0xFD reserved / 0xFE / 0xFF, 16 bits the same in the high byte, others all ones not available."""
    return _spec_of(sig).state(raw)


@functools.cache
def _layout(name: str) -> tuple[tuple[str, int, int], ...]:
    """(signal, start bit, mask) of a message's signals. Every J1939 signal is little-endian and unsigned, so a
    frame is the sum of its raw values shifted to their start bits (cantools packs the same; a test compares)."""
    out = []
    for s in _message(name).signals:
        if s.byte_order != "little_endian" or s.is_signed:
            raise ValueError(f"{name}.{s.name}: the J1939 packer handles little-endian unsigned signals only")
        out.append((s.name, s.start, (1 << s.length) - 1))
    return tuple(out)


@functools.cache
def _start_raw(name: str) -> dict[str, int]:
    """A message's raw values before its fields are filled in: all ones (not available), and the constants."""
    return {s.name: _all_ones(s) for s in _message(name).signals} | _CONSTANT_RAW.get(name, {})


@functools.cache
def _padding(name: str) -> int:
    """The bits of message ``name`` no signal covers (J1939 sends them as ones)."""
    used = 0
    for _, start, mask in _layout(name):
        used |= mask << start
    return ~used & 0xFFFF_FFFF_FFFF_FFFF


def pack(name: str, raw: dict[str, int]) -> bytes:
    """The 8 data bytes of message ``name`` from raw signal values (missing signals: all ones)."""
    word = _padding(name)
    for sig, start, mask in _layout(name):
        word |= (raw.get(sig, mask) & mask) << start
    return word.to_bytes(8, "little")


def unpack(name: str, data: bytes) -> dict[str, int]:
    """Raw signal values of message ``name`` from its 8 data bytes."""
    word = int.from_bytes(data[:8], "little")
    return {sig: (word >> start) & mask for sig, start, mask in _layout(name)}


# ----------------------------------------------------------------------------- the codec


class J1939:
    """Encoder, scheduler and receiver of the seven messages, for either side of the bus.

    ``ref_torque_nm`` is the engine's reference torque (SPN 544), configured on both sides from the vehicle file
    (EC1 would need the transport protocol). ``controller_sa``, ``engine_sa``, ``transmission_sa`` and ``ccvs1_sa``
    are the source addresses (TSC1 goes to ``engine_sa``, TC1 to ``transmission_sa``). ``timeout_factor`` times a
    message's period is the age at which its values go stale.

    Sending: :meth:`plant_frames` (plant side) and :meth:`controller_frames` (controller side) return the frames due
    at a tick; :meth:`frame` builds one message regardless of the schedule. Receiving: :meth:`decode` takes any frame
    and updates :attr:`plant_view` / :attr:`request_view` (field name → :class:`Stamped`, last valid value and its
    arrival time); :meth:`plant` and :meth:`requests` read them back as dataclasses with stale values None.
    :attr:`stats` counts what was ignored and why (keys :data:`STAT_KEYS`), :attr:`rx` the accepted frames per message.
    """

    def __init__(
        self,
        ref_torque_nm: float,
        *,
        controller_sa: int = CONTROLLER_SA,
        engine_sa: int = ENGINE_SA,
        transmission_sa: int = TRANSMISSION_SA,
        ccvs1_sa: int | None = None,
        timeout_factor: float = 3.0,
    ) -> None:
        if not (math.isfinite(ref_torque_nm) and ref_torque_nm > 0.0):
            raise ValueError(f"ref_torque_nm must be a positive number, not {ref_torque_nm!r}")
        for what, sa in (("controller_sa", controller_sa), ("engine_sa", engine_sa), ("transmission_sa", transmission_sa), ("ccvs1_sa", ccvs1_sa)):
            if sa is not None and not 0 <= sa <= 253:
                raise ValueError(f"{what} must be a J1939 address 0-253, not {sa!r}")
        if not (math.isfinite(timeout_factor) and timeout_factor > 0.0):
            raise ValueError(f"timeout_factor must be a positive number, not {timeout_factor!r}")
        self.ref_torque_nm = float(ref_torque_nm)
        self.controller_sa = controller_sa
        self.engine_sa = engine_sa
        self.transmission_sa = transmission_sa
        self.ccvs1_sa = engine_sa if ccvs1_sa is None else ccvs1_sa
        self.timeout_factor = float(timeout_factor)
        self.plant_view: dict[str, Stamped] = {}
        self.request_view: dict[str, Stamped] = {}
        self.stats: dict[str, int] = dict.fromkeys(STAT_KEYS, 0)
        self.rx: dict[str, int] = dict.fromkeys((*PLANT_MESSAGES, *CONTROLLER_MESSAGES), 0)
        self._tsc1_counter_tx = 0
        self._tsc1_counter_rx: int | None = None  # the last counter received (accepted or not)
        self._tsc1_t_rx: float | None = None
        self._tsc1_period_s = RATES_S["TSC1"]
        self._stale_counted: set[str] = set()
        self._sender = {"EEC1": engine_sa, "EEC2": engine_sa, "ETC1": transmission_sa, "ETC2": transmission_sa, "CCVS1": self.ccvs1_sa}
        self._sender |= {"TSC1": controller_sa, "TC1": controller_sa}
        self._destination: dict[str, int | None] = {"TSC1": engine_sa, "TC1": transmission_sa}
        self._by_pgn = {parse_can_id(_message(name).frame_id).pgn: name for name in (*PLANT_MESSAGES, *CONTROLLER_MESSAGES)}
        self._ids = {name: self.can_id(name) for name in (*PLANT_MESSAGES, *CONTROLLER_MESSAGES)}

    # ------------------------------------------------------------------------- ids and timeouts

    def can_id(self, name: str) -> int:
        """The 29-bit identifier of a message with this instance's addresses (priority and PGN from the DBC)."""
        j = parse_can_id(_message(name).frame_id)
        return make_can_id(j.priority, j.pgn, self._sender[name], self._destination.get(name))

    def timeout_s(self, name: str) -> float:
        """The age, s, at which a message's values go stale: ``timeout_factor`` × its period (for TSC1 the period
        announced in the last accepted TSC1's SPN 3349)."""
        period_s = self._tsc1_period_s if name == "TSC1" else RATES_S[name]
        return self.timeout_factor * period_s

    # ------------------------------------------------------------------------- sending

    def plant_frames(self, sig: PlantSignals, t_s: float) -> list[can.Message]:
        """The plant's frames due at ``t_s`` (a multiple of the 10 ms tick): EEC1 and ETC1 every tick, EEC2 every 50 ms,
        ETC2 and CCVS1 every 100 ms (due when the tick number is a multiple of the period in ticks; t = 0 sends all)."""
        return [self.frame(name, sig, t_s) for name in PLANT_MESSAGES if self._due(name, t_s)]

    def controller_frames(self, req: Requests, t_s: float) -> list[can.Message]:
        """The controller's frames due at ``t_s``: TSC1 every 10 ms (counter and checksum), TC1 every 50 ms."""
        return [self.frame(name, req, t_s) for name in CONTROLLER_MESSAGES if self._due(name, t_s)]

    def frame(self, name: str, values: PlantSignals | Requests, t_s: float) -> can.Message:
        """One message ``name`` from the SI values, timestamp ``t_s``. For TSC1 this advances the message counter."""
        raw = dict(_start_raw(name))
        for f, sp, fine in _field_specs(name):
            self._encode_into(raw, f, sp, fine, getattr(values, f.name))
        can_id = self._ids[name]
        if name == "TSC1":
            counter = self._tsc1_counter_tx
            self._tsc1_counter_tx = (counter + 1) % 8
            raw["MessageCounter"] = counter
            raw["MessageChecksum"] = 0
            data = bytearray(pack(name, raw))
            raw["MessageChecksum"] = tsc1_checksum(can_id, data, counter)
        data = bytearray(pack(name, raw))
        return can.Message(timestamp=t_s, arbitration_id=can_id, is_extended_id=True, dlc=len(data), data=data)

    def _due(self, name: str, t_s: float) -> bool:
        period_ticks = max(1, round(RATES_S[name] / TICK_S))
        return round(t_s / TICK_S) % period_ticks == 0

    def _encode_into(self, raw: dict[str, int], f: _Field, sp: _Spec, fine: _Spec | None, value: float | int | bool | None) -> None:
        """Field ``f``'s raw value(s) into ``raw``; ``sp`` and ``fine`` are its signal's spec and its fractional
        modifier's (``_field_specs``)."""
        x = None if value is None else self._to_j1939(f.kind, value)
        if x is None or not math.isfinite(x):
            raw[f.signal] = sp.mask
            if f.frac is not None and fine is not None:
                raw[f.frac] = fine.mask
            return
        if f.frac is None or fine is None:
            raw[f.signal] = sp.raw_of(x)
            return
        steps = round(sp.scale / fine.scale)  # 8 fractional steps per bit of the main signal
        q = math.floor((min(max(x, sp.lo), sp.hi) - sp.offset) / fine.scale + 0.5)
        raw[f.signal], raw[f.frac] = divmod(q, steps)

    def _to_j1939(self, kind: str, value: float | int | bool) -> float:
        v = float(value)
        if kind == "speed":
            return radps_to_rpm(v)
        if kind == "torque":
            return 100.0 * v / self.ref_torque_nm
        if kind == "frac":
            return frac_to_pct(v)
        if kind == "vehicle_speed":
            return mps_to_kmh(v)
        return v

    def _from_j1939(self, kind: str, x: float) -> float | int | bool:
        if kind == "speed":
            return rpm_to_radps(x)
        if kind == "torque":
            return x * self.ref_torque_nm / 100.0
        if kind == "frac":
            return pct_to_frac(x)
        if kind == "vehicle_speed":
            return kmh_to_mps(x)
        if kind == "bool":
            return x == 1
        if kind == "int":
            return int(round(x))
        return x

    # ------------------------------------------------------------------------- receiving

    def decode(self, msg: can.Message, t_s: float | None = None) -> Decoded | None:
        """Decode any frame and update the receiver views. ``t_s`` is the arrival time on the clock that
        :meth:`plant` / :meth:`requests` are asked with (default ``msg.timestamp``). Returns None for a frame that is
        ignored whole (counted in :attr:`stats` by reason); never raises."""
        try:
            return self._decode(msg, msg.timestamp if t_s is None else t_s)
        except Exception:  # noqa: BLE001 - a frame must never stop the loop; counted, and the fuzz test keeps it at 0
            self.stats["internal_error"] += 1
            return None

    def _decode(self, msg: can.Message, t_s: float) -> Decoded | None:
        if msg.is_error_frame:
            return self._ignore("error_frame")
        if msg.is_remote_frame:
            return self._ignore("remote_frame")
        if msg.is_fd:
            return self._ignore("fd_frame")  # J1939 over classic CAN (J1939-21); FD frames belong to J1939-22
        can_id = int(msg.arbitration_id)
        if not msg.is_extended_id or not 0 <= can_id <= 0x1FFFFFFF:
            return self._ignore("unknown_id")
        j = parse_can_id(can_id)
        name = self._by_pgn.get(j.pgn)
        if name is None:
            return self._ignore("unknown_id")
        data = bytes(msg.data)
        if len(data) != 8:
            return self._ignore("wrong_dlc")
        if j.sa != self._sender[name]:
            return self._ignore("wrong_source")
        if name in self._destination and j.da != self._destination[name]:
            return self._ignore("wrong_destination")
        raw = unpack(name, data)
        if name == "TSC1" and not self._tsc1_protection_ok(can_id, data, raw, t_s):
            return None
        self.rx[name] += 1
        if name == "TSC1":
            self._tsc1_period_s = TSC1_RATES_S[raw["TSC1TransmissionRate"] & 0x7]
        view = self.plant_view if name in PLANT_MESSAGES else self.request_view
        for f, sp, fine in _field_specs(name):
            self._update(view, f, sp, fine, raw, t_s)
        return Decoded(name=name, pgn=j.pgn, sa=j.sa, da=j.da, t_s=t_s, raw=raw)

    def _ignore(self, reason: str) -> Decoded | None:
        self.stats[reason] += 1
        return None

    def _tsc1_protection_ok(self, can_id: int, data: bytes, raw: dict[str, int], t_s: float) -> bool:
        counter, checksum = raw["MessageCounter"], raw["MessageChecksum"]
        if checksum != 0xF and checksum != tsc1_checksum(can_id, data, counter):
            self.stats["bad_checksum"] += 1
            return False
        if counter == 0xF:
            if checksum == 0xF:
                self.stats["unprotected"] += 1
            return True
        if counter > 7:
            self.stats["bad_counter"] += 1
            return False
        last, last_t = self._tsc1_counter_rx, self._tsc1_t_rx
        self._tsc1_counter_rx, self._tsc1_t_rx = counter, t_s
        if last is None or last_t is None or t_s - last_t > self.timeout_s("TSC1"):
            return True  # the first frame, or the first after a silence: a new sequence
        if counter != (last + 1) % 8:  # repeated or skipped
            self.stats["bad_counter"] += 1
            return False
        return True

    def _update(self, view: dict[str, Stamped], f: _Field, sp: _Spec, fine: _Spec | None, raw: dict[str, int], t_s: float) -> None:
        r = raw[f.signal]
        state = sp.state(r)
        if state != "ok":
            self.stats[state] += 1
            return
        x = r * sp.scale + sp.offset
        if fine is not None:
            rf = raw[fine.name]
            if fine.state(rf) == "ok":
                x += rf * fine.scale + fine.offset
                if not sp.lo - 1e-9 <= x <= sp.hi + 1e-9:
                    self.stats["out_of_range"] += 1
                    return
        view[f.name] = Stamped(self._from_j1939(f.kind, x), t_s)
        self._stale_counted.discard(f.name)

    # ------------------------------------------------------------------------- the receiver views

    def plant(self, now_s: float) -> PlantSignals:
        """The plant's signals as last received, in SI; None where never received or older than the timeout."""
        return PlantSignals(**self._fresh(self.plant_view, PLANT_FIELDS, now_s))  # type: ignore[arg-type]

    def requests(self, now_s: float) -> Requests:
        """The controller's current requests, in SI; None where never received or older than the timeout. Without a
        fresh TSC1 control mode: ``control_mode=0`` (override disabled)."""
        v = self._fresh(self.request_view, REQUEST_FIELDS, now_s)
        trq, gear, mode, spd = v["trq_request_nm"], v["gear_request"], v["control_mode"], v["spd_request_radps"]
        return Requests(
            trq_request_nm=None if trq is None else float(trq),
            gear_request=None if gear is None else int(gear),
            control_mode=OVERRIDE_DISABLED if mode is None else int(mode),
            spd_request_radps=None if spd is None else float(spd),
        )

    def _fresh(self, view: dict[str, Stamped], table: Iterable[_Field], now_s: float) -> dict[str, float | int | bool | None]:
        out: dict[str, float | int | bool | None] = {}
        timeouts: dict[str, float] = {}
        for f in table:
            entry = view.get(f.name)
            if entry is None:
                out[f.name] = None
                continue
            timeout = timeouts.get(f.message)
            if timeout is None:
                timeout = timeouts[f.message] = self.timeout_s(f.message)
            if now_s - entry.t_s > timeout + 1e-9:
                out[f.name] = None
                if f.name not in self._stale_counted:
                    self._stale_counted.add(f.name)
                    self.stats["stale"] += 1
            else:
                out[f.name] = entry.value
        return out


__all__ = [
    "CONTROLLER_MESSAGES",
    "CONTROLLER_SA",
    "ENGINE_SA",
    "OVERRIDE_DISABLED",
    "PLANT_FIELDS",
    "PLANT_MESSAGES",
    "RATES_S",
    "REQUEST_FIELDS",
    "SPEED_CONTROL",
    "SPEED_TORQUE_LIMIT",
    "STAT_KEYS",
    "TICK_S",
    "TORQUE_CONTROL",
    "TRANSMISSION_SA",
    "Decoded",
    "J1939",
    "J1939Id",
    "PlantSignals",
    "Requests",
    "Stamped",
    "database",
    "make_can_id",
    "parse_can_id",
    "raw_state",
    "tsc1_checksum",
]
