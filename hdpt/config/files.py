"""Finding configuration files: a path, or the stem of a file shipped beside the vehicle's folder."""

from __future__ import annotations

from pathlib import Path

from hdpt.errors import UsageError


def resolve_file(ref: str | Path, kind: str, near: Path) -> Path:
    """A path, or the stem of a shipped file: ``us06`` -> ``<project>/cycles/us06.yaml``."""
    p = Path(ref)
    if p.suffix in (".yaml", ".yml") or len(p.parts) > 1:
        return p
    folder = {"cycle": "cycles", "schedule": "schedules", "vehicle": "vehicles"}[kind]
    candidates = [near.parent.parent / folder / f"{ref}.yaml", Path.cwd() / folder / f"{ref}.yaml"]
    for c in candidates:
        if c.exists():
            return c
    known = sorted({q.stem for c in candidates if c.parent.is_dir() for q in c.parent.glob("*.yaml")})
    raise UsageError(f"unknown {kind} {ref!r}: not a path and no {folder}/{ref}.yaml" + (f" (shipped: {', '.join(known)})" if known else ""))
