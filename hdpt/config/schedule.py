"""The shift-schedule file: fixed, engine-speed (Table 2), speed–throttle (Figures 13–14) or a gear sequence."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from hdpt.config.base import Spec, at_key, same_length, strictly_increasing


class FixedGear(Spec):
    """Stay in one gear (manual mode, used by schedule derivation)."""

    gear: int = Field(..., ge=1, le=12, description="The gear to hold")


class EngineSpeedSchedule(Spec):
    """Shift on a shaft speed: upshift g→g+1 above upshift_rpm[g-1], downshift below downshift_rpm[g-2]."""

    signal: Literal["turbine", "engine"] = Field("turbine", description="Speed compared with the thresholds: gearbox input (default) or engine (literal paper)")
    upshift_rpm: list[float] = Field(..., min_length=1, description="Upshift speed for 1→2, 2→3, …, rpm")
    downshift_rpm: list[float] = Field(..., min_length=1, description="Downshift speed for 2→1, 3→2, …, rpm")

    @model_validator(mode="after")
    def _check(self):
        same_length({"upshift_rpm": self.upshift_rpm, "downshift_rpm": self.downshift_rpm})
        for g, (u, d) in enumerate(zip(self.upshift_rpm, self.downshift_rpm), start=1):
            if not d < u:
                raise ValueError(f"downshift_rpm for {g + 1}→{g} ({d:g}) must be below upshift_rpm for {g}→{g + 1} ({u:g})")
        return self


class ShiftLine(Spec):
    """Up- and downshift lines of one gear pair in the (pedal, vehicle speed) plane."""

    from_gear: int = Field(..., ge=1, le=11, description="Lower gear of the pair (the line shifts from_gear ↔ from_gear+1)")
    pedal_pct: list[float] = Field(..., min_length=2, description="Pedal axis, %, strictly increasing within 0–100")
    upshift_speed_mph: list[float] = Field(..., min_length=2, description="Upshift above this vehicle speed, mph")
    downshift_speed_mph: list[float] | None = Field(
        None, description="Downshift below this vehicle speed, mph; absent = upshift line minus the schedule's hysteresis"
    )

    @model_validator(mode="after")
    def _check(self):
        same_length({"pedal_pct": self.pedal_pct, "upshift_speed_mph": self.upshift_speed_mph, "downshift_speed_mph": self.downshift_speed_mph})
        strictly_increasing(self.pedal_pct, "pedal_pct")
        if self.pedal_pct[0] < 0 or self.pedal_pct[-1] > 100:
            raise ValueError("pedal_pct must lie within 0–100")
        if min(self.upshift_speed_mph) <= 0:
            raise ValueError("upshift_speed_mph must be > 0")
        if self.downshift_speed_mph is not None:
            for p, u, d in zip(self.pedal_pct, self.upshift_speed_mph, self.downshift_speed_mph):
                if not d < u:
                    raise ValueError(f"downshift line ({d:g} mph) must lie below the upshift line ({u:g} mph) at pedal {p:g} %")
        return self


class SpeedThrottleSchedule(Spec):
    """The paper's proposed schedule: piecewise-linear lines per gear pair."""

    hysteresis_mph: float = Field(3.0, ge=0, le=30, description="Downshift line = upshift line − this, where no downshift line is given, mph")
    lines: list[ShiftLine] = Field(..., min_length=1, description="One entry per gear pair, from_gear 1, 2, …")

    @model_validator(mode="after")
    def _check(self):
        for k, line in enumerate(self.lines, start=1):
            if line.from_gear != k:
                raise ValueError(f"lines[{k - 1}] has from_gear {line.from_gear}; expected {k} (one line per pair, in order)")
            if line.downshift_speed_mph is None and min(line.upshift_speed_mph) - self.hysteresis_mph <= 0:
                raise ValueError(f"gear pair {k}↔{k + 1}: upshift line minus hysteresis reaches 0 mph")
        return self


MAX_SEQUENCE = 1_000_000  # gear commands in one sequence (a 1 Hz command over 277 h of cycle)


class GearSequence(Spec):
    """A time-indexed gear command: gear[i] from time_s[i] on (a DP replay, or a test bench's programme).

    Before time_s[0] the gear the run starts in (1st) is held. The schedule's other rules
    (minimum time in gear, idle and maximum speed) are not applied: the sequence is obeyed as
    given, within what the gearbox can do (a command changes only between shifts).
    """

    time_s: list[float] = Field(..., min_length=1, max_length=MAX_SEQUENCE, description="When each command starts, s, strictly increasing")
    gear: list[int] = Field(..., min_length=1, max_length=MAX_SEQUENCE, description="Gear commanded from that time on, 1-based")

    @model_validator(mode="after")
    def _check(self):
        same_length({"time_s": self.time_s, "gear": self.gear})
        strictly_increasing(self.time_s, "time_s")
        bad = [k for k, g in enumerate(self.gear) if not 1 <= g <= 12]
        if bad:
            raise at_key(f"gear.{bad[0]}", f"gear {self.gear[bad[0]]} is outside 1–12")
        return self


class Schedule(Spec):
    """A shift schedule file."""

    schema_version: Literal[1] = Field(..., description="File format version")
    name: str = Field(..., min_length=1, pattern=r"^[A-Za-z0-9_.-]+$", description="Short name used in output file names")
    description: str = Field("", description="What this schedule is")
    source: str = Field("", description="Where the schedule comes from")
    kind: Literal["fixed", "engine_speed", "speed_throttle", "gear_sequence"] = Field(..., description="Which rule decides shifts")
    min_time_in_gear_s: float = Field(2.0, ge=0, le=60, description="Anti-hunting: no shift sooner than this after the last one, s")
    min_upshift_speed_mph: float = Field(0.0, ge=0, le=100, description="Never upshift below this vehicle speed, mph")
    allow_skips: bool = Field(False, description="Allow shifts of more than one gear at a time")
    upshift_force_reserve_pct: float = Field(
        10.0,
        ge=0,
        le=200,
        description="Grade logic: no upshift unless the next gear's full-load tractive force exceeds the "
        "present road load (grade + rolling + aero) by this margin, %",
    )
    fixed: FixedGear | None = Field(None, description="Parameters of kind fixed")
    engine_speed: EngineSpeedSchedule | None = Field(None, description="Parameters of kind engine_speed")
    speed_throttle: SpeedThrottleSchedule | None = Field(None, description="Parameters of kind speed_throttle")
    gear_sequence: GearSequence | None = Field(None, description="Parameters of kind gear_sequence")
    derivation: dict | None = Field(None, description="Provenance of a derived schedule (α, vehicle hash, method, points, fit)")

    @model_validator(mode="after")
    def _check(self):
        if getattr(self, self.kind) is None:
            raise at_key("kind", f"kind {self.kind} needs a {self.kind}: section")
        for k in ("fixed", "engine_speed", "speed_throttle", "gear_sequence"):
            if k != self.kind and getattr(self, k) is not None:
                raise at_key(k, f"section {k} does not belong to kind {self.kind}")
        return self
