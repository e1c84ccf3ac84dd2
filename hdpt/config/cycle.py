"""The drive-cycle file: target speed over time, optional grade."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from hdpt.config.base import CsvBacked, at_key, same_length
from hdpt.units import frac_to_pct, kmh_to_mps, mph_to_mps, pct_to_frac

MAX_CYCLE_S = 1e6  # a drive cycle longer than this is refused (the long-haul day is 83,042 s)


class Cycle(CsvBacked):
    """A drive cycle. Give the speed in exactly one unit and the grade in at most one."""

    schema_version: Literal[1] = Field(..., description="File format version")
    name: str = Field(..., min_length=1, pattern=r"^[A-Za-z0-9_.-]+$", description="Short name used in output file names")
    description: str = Field("", description="What this cycle is")
    source: str = Field("", description="Where the trace comes from")
    licence: str = Field("", description="Licence or legal status of the trace")
    csv: str | None = Field(None, description="CSV next to the YAML holding the columns below")
    time_s: list[float] = Field(..., min_length=2, description="Time, s, strictly increasing")
    speed_mps: list[float] | None = Field(None, description="Target speed, m/s")
    speed_kmh: list[float] | None = Field(None, description="Target speed, km/h")
    speed_mph: list[float] | None = Field(None, description="Target speed, mph (1 mph = 0.44704 m/s)")
    grade_frac: list[float] | None = Field(None, description="Road grade, rise/run")
    grade_pct: list[float] | None = Field(None, description="Road grade, percent")

    @model_validator(mode="after")
    def _check(self):
        speeds = [k for k in ("speed_mps", "speed_kmh", "speed_mph") if getattr(self, k) is not None]
        if len(speeds) != 1:
            raise ValueError("give the target speed in exactly one of speed_mps, speed_kmh, speed_mph")
        if self.grade_frac is not None and self.grade_pct is not None:
            raise ValueError("give the grade in at most one of grade_frac, grade_pct")
        same_length({k: getattr(self, k) for k in ("time_s", "speed_mps", "speed_kmh", "speed_mph", "grade_frac", "grade_pct")})
        t = self.time_s
        if t[-1] - t[0] > MAX_CYCLE_S:
            raise at_key(f"time_s.{len(t) - 1}", f"the cycle lasts {t[-1] - t[0]:.10g} s, over the limit of {MAX_CYCLE_S:.10g} s (about 11.6 days)")
        for i, (a, b) in enumerate(zip(t, t[1:])):
            if not b > a:
                raise at_key(f"time_s.{i + 1}", f"time runs backwards or stands still at row {i + 1}: {b:g} s follows {a:g} s")
        sp = getattr(self, speeds[0])
        if min(sp) < 0:
            raise at_key(f"{speeds[0]}.{sp.index(min(sp))}", f"{speeds[0]} must be >= 0 (the cycles drive forwards)")
        top = {"speed_mps": 70.0, "speed_kmh": 252.0, "speed_mph": 156.6}[speeds[0]]
        if max(sp) > top:
            raise at_key(f"{speeds[0]}.{sp.index(max(sp))}", f"{max(sp):g} is above {top:g}, beyond any road vehicle's speed")
        if t[-1] - t[0] < 1.0:
            raise at_key(f"time_s.{len(t) - 1}", f"the cycle lasts {t[-1] - t[0]:g} s; a cycle must last at least 1 s")
        g = self.grade_frac if self.grade_frac is not None else [pct_to_frac(x) for x in (self.grade_pct or [])]
        if g and max(abs(x) for x in g) > 0.3:
            i = max(range(len(g)), key=lambda k: abs(g[k]))
            key = "grade_frac" if self.grade_frac is not None else "grade_pct"
            raise at_key(f"{key}.{i}", f"grade {frac_to_pct(g[i]):g} % at row {i} is outside this model's range (|grade| <= 30 %)")
        return self

    def speed_si(self) -> list[float]:
        if self.speed_mps is not None:
            return list(self.speed_mps)
        if self.speed_kmh is not None:
            return [kmh_to_mps(v) for v in self.speed_kmh]
        assert self.speed_mph is not None  # the validator requires exactly one speed column
        return [mph_to_mps(v) for v in self.speed_mph]

    def grade_si(self) -> list[float]:
        if self.grade_frac is not None:
            return list(self.grade_frac)
        if self.grade_pct is not None:
            return [pct_to_frac(g) for g in self.grade_pct]
        return [0.0] * len(self.time_s)
