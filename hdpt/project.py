"""``hdpt init``: a new project folder with a vehicle, its schedule and cycle, and the schemas.

The folder has the layout of hdpt's own data (``vehicles/``, ``cycles/``, ``schedules/``,
``schemas/``), so the ``$schema`` references of the copied files resolve in an editor, and stems
given on the command line (``--cycle ftp75``) find the project's copies before the shipped ones.
"""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass
from pathlib import Path

from hdpt.config import load_cycle, load_vehicle, resolve_file
from hdpt.config.files import shipped_dir
from hdpt.errors import OutputError, UsageError

JOBS = """\
# yaml-language-server: $schema=schemas/jobs.schema.json
# hdpt batch jobs.yaml: every combination below is one run; one row per run in runs/<name>/runs.parquet and .csv
schema_version: 1
name: {name}-fleet
matrix:
  vehicles:
    - {name}                                   # vehicles/{name}.yaml of this project
    - vehicle: {name}
      variants: [{{name: laden, payload_kg: 8000}}]
    - citybus                                  # a shipped vehicle
  cycles: [{cycle}, udds, us06]                # this project's cycles/, then the shipped ones
  alpha_deg: [30, 40, 65]
# schedules: [baseline_engine_speed, derived]  # absent: each vehicle's default_schedule
"""
NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


@dataclass(frozen=True)
class Project:
    folder: Path
    vehicle: Path
    schedule: Path
    cycle: Path
    files: list[Path]


def _csv_refs(text: str) -> list[str]:
    return re.findall(r"^\s*csv:\s*['\"]?([^'\"\s#]+)", text, flags=re.M)


def init_project(folder: str | Path, *, template: str = "hd16t", name: str | None = None) -> Project:
    """Copy the vehicle ``template`` (a shipped stem or a file), renamed to the folder's name, with
    its default schedule and cycle and the three schemas into ``folder`` (new, or empty)."""
    dest = Path(folder)
    name = name or dest.resolve().name
    if not NAME.match(name) or name in (".", ".."):
        raise UsageError(f"project name {name!r}: 1–64 letters, digits, '_', '.' or '-' (it becomes the vehicle's name and file name)")
    if dest.exists() and (not dest.is_dir() or any(dest.iterdir())):
        raise OutputError(f"{dest} exists and is not an empty folder; hdpt init writes only into a new or empty one")
    vsrc = resolve_file(template, "vehicle")
    veh = load_vehicle(vsrc)  # the template must be valid before anything is written
    ssrc = resolve_file(veh.default_schedule, "schedule", vsrc)
    csrc = resolve_file(veh.default_cycle, "cycle", vsrc)
    load_cycle(csrc)
    tmp = dest.with_name(f".{dest.name}.partial-init")
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        written: list[Path] = []
        for sub in ("vehicles", "cycles", "schedules", "schemas"):
            (tmp / sub).mkdir(parents=True)
        vtext = re.sub(r"^name:.*$", f"name: {name}", vsrc.read_text(), count=1, flags=re.M)
        vtext = re.sub(r"^default_cycle:.*$", f"default_cycle: {csrc.stem}", vtext, count=1, flags=re.M)
        vtext = re.sub(r"^default_schedule:.*$", f"default_schedule: {ssrc.stem}", vtext, count=1, flags=re.M)
        (tmp / "vehicles" / f"{name}.yaml").write_text(vtext)
        written.append(Path("vehicles") / f"{name}.yaml")
        for src, sub in ((vsrc, "vehicles"), (ssrc, "schedules"), (csrc, "cycles")):
            if src is not vsrc:
                shutil.copyfile(src, tmp / sub / src.name)
                written.append(Path(sub) / src.name)
            for ref in _csv_refs(src.read_text()):
                shutil.copyfile(src.parent / ref, tmp / sub / ref)
                written.append(Path(sub) / ref)
        (tmp / "jobs.yaml").write_text(JOBS.format(name=name, cycle=csrc.stem))
        written.append(Path("jobs.yaml"))
        for schema in sorted(shipped_dir("schema").glob("*.schema.json")):
            shutil.copyfile(schema, tmp / "schemas" / schema.name)
            written.append(Path("schemas") / schema.name)
        if dest.exists():
            dest.rmdir()
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp.rename(dest)
    except OSError as exc:
        raise OutputError(f"cannot create the project {dest}: {exc.strerror or exc}") from None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return Project(dest, dest / written[0], dest / "schedules" / ssrc.name, dest / "cycles" / csrc.name, [dest / w for w in written])
