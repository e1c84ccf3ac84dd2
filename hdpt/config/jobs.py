"""The batch job file (``hdpt batch jobs.yaml``): a matrix of vehicles × variants × cycles × schedules × α, and/or a list of runs.

```yaml
schema_version: 1
name: fleet
matrix:
  vehicles:
    - hd16t                                  # a stem (the project's vehicles/, then the shipped ones) or a path
    - vehicle: citybus
      variants: [{name: empty, payload_kg: 0}, {name: laden, payload_kg: 4000}]
  cycles: [ftp75, us06, udds]
  schedules: [baseline_engine_speed, derived]  # absent: each vehicle's default_schedule
  alpha_deg: [40, 65]                          # absent: each vehicle's α
runs:                                          # single runs besides the matrix
  - {vehicle: hd16t, cycle: hwfet, schedule: derived, alpha_deg: 55, mass_kg: 20000}
```

Paths are relative to the job file's folder; stems are looked up in that folder's ``vehicles/``,
``cycles/`` and ``schedules/``, then in the current folder's, then among the shipped files.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from hdpt.config.base import Spec

NAME = r"^[A-Za-z0-9_.=-]{1,64}$"
MAX_RUNS = 10_000


class Variant(Spec):
    """A mass variant of a vehicle: a payload added to the file's test mass, or a test mass instead of it."""

    name: str = Field(..., pattern=NAME, description="Variant name, part of the run's name (letters, digits, _ . = -)")
    payload_kg: float | None = Field(None, ge=0, lt=60000, description="Payload added to body.mass_kg, kg")
    mass_kg: float | None = Field(None, gt=500, lt=100000, description="Test mass replacing body.mass_kg, kg")

    @model_validator(mode="after")
    def _one(self):
        if (self.payload_kg is None) == (self.mass_kg is None):
            raise ValueError("give exactly one of payload_kg and mass_kg")
        return self


class VehicleEntry(Spec):
    """A vehicle of the matrix, with its mass variants (none: the file's mass only)."""

    vehicle: str = Field(..., min_length=1, max_length=4096, description="Vehicle file (relative to the job file) or stem")
    variants: list[Variant] = Field(default_factory=list, max_length=100, description="Mass variants; each is a run of its own")

    @model_validator(mode="after")
    def _distinct(self):
        names = [v.name for v in self.variants]
        if len(set(names)) != len(names):
            raise ValueError("variant names must be distinct")
        return self


class Matrix(Spec):
    """Every combination of the lists below is one run."""

    vehicles: list[VehicleEntry | str] = Field(..., min_length=1, max_length=100, description="Vehicles: stems, paths, or {vehicle, variants}")
    cycles: list[str] = Field(..., min_length=1, max_length=100, description="Cycle files or stems")
    schedules: list[str] = Field(
        default_factory=list, max_length=100, description="Schedule files, stems, or 'derived' (derived for each α); empty: each vehicle's default_schedule"
    )
    alpha_deg: list[float] = Field(default_factory=list, max_length=90, description="Throttle slope angles α, degrees; empty: each vehicle's own")

    @model_validator(mode="after")
    def _check(self):
        for i, a in enumerate(self.alpha_deg):
            if not 0 < a < 90:
                raise ValueError(f"[alpha_deg.{i}] α must lie strictly between 0 and 90 degrees, got {a:g}")
        return self


class RunEntry(Spec):
    """One run outside the matrix."""

    vehicle: str = Field(..., min_length=1, max_length=4096, description="Vehicle file (relative to the job file) or stem")
    cycle: str = Field(..., min_length=1, max_length=4096, description="Cycle file or stem")
    schedule: str | None = Field(None, min_length=1, max_length=4096, description="Schedule file, stem or 'derived'; absent: the vehicle's default_schedule")
    alpha_deg: float | None = Field(None, gt=0, lt=90, description="Throttle slope angle α, degrees; absent: the vehicle's")
    variant: str | None = Field(None, pattern=NAME, description="Name of the mass variant (default: 'payload…' or 'mass…' from the value)")
    payload_kg: float | None = Field(None, ge=0, lt=60000, description="Payload added to body.mass_kg, kg")
    mass_kg: float | None = Field(None, gt=500, lt=100000, description="Test mass replacing body.mass_kg, kg")

    @model_validator(mode="after")
    def _check(self):
        if self.payload_kg is not None and self.mass_kg is not None:
            raise ValueError("give at most one of payload_kg and mass_kg")
        return self


class JobFile(Spec):
    """A batch of runs, their settings and what to write of each."""

    schema_version: Literal[1] = Field(..., description="File format version")
    name: str = Field(..., pattern=NAME, description="Batch name")
    description: str = Field("", max_length=10000, description="What the batch is for")
    matrix: Matrix | None = Field(None, description="Runs as every combination of vehicles × variants × cycles × schedules × α")
    runs: list[RunEntry] = Field(default_factory=list, max_length=MAX_RUNS, description="Runs given one by one (besides the matrix)")
    stepping: Literal["fixed", "adaptive"] = Field("fixed", description="Stepping of every run (README, Adaptive stepping)")
    dt_ms: float = Field(1.0, gt=0, le=100, description="Fine time step, ms")
    log: bool = Field(False, description="Also write each run's MCAP log (into logs/ of the output folder)")
    log_rate_hz: float = Field(50.0, gt=0, le=1000, description="Log rate of the MCAP logs, Hz")
    derive_method: Literal["dynamic", "quasi_static"] = Field("dynamic", description="How 'derived' schedules are derived (README, derive-schedule)")

    @model_validator(mode="after")
    def _some_runs(self):
        if self.matrix is None and not self.runs:
            raise ValueError("the batch has no runs: give a matrix, runs, or both")
        return self
