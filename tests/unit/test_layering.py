"""The imports flow one way (README, "Layout of the code"); an import against the direction fails here."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[2] / "hdpt"
BASE = {"errors", "units", "_jit", "_jit_cache", "_aot", "stop", "__version__"}  # importable from anywhere
# each part of the package and what it may import besides BASE: cli → api → config, io → compile → sim → model
ALLOWED = {
    "model": set(),
    "sim": {"model"},
    "config": set(),
    "compile": {"config", "model", "sim"},
    "summary": {"sim"},
    "io": {"sim"},
    "api": {"compile", "config", "io", "sim", "summary"},
    "study": {"api", "compile", "config", "io", "sim", "summary"},
    "plant": {"api", "compile", "sim", "summary"},  # the plant stepped from outside (public API)
    "can": set(),  # the J1939 messages: bytes and SI, nothing of the simulator
    "hil": {"api", "can", "compile", "config", "io", "plant", "sim", "summary"},  # hdpt hil / hdpt ecu over a CAN bus
    "project": {"config", "io"},  # hdpt init: a new project folder from the shipped data
    "vecto": {"config", "io"},  # hdpt import vecto: VECTO's files as an hdpt vehicle
    "fastsim_import": {"config", "vecto"},  # hdpt import fastsim: a FASTSim vehicle, written as vecto's imports are
    "cli": {"api", "config", "fastsim_import", "hil", "io", "plant", "project", "study", "summary", "vecto"},
    "__main__": {"cli"},
    "_aot_build": {"compile", "config", "sim"},  # the ahead-of-time build (setup.py): samples of the kernel's arguments
}
PURE = ("model", "sim")  # the physics and the kernel: nothing of files, YAML, MCAP, CAN or click
FOREIGN_TO_PURE = {"yaml", "mcap", "click", "pydantic", "can", "cantools", "json", "csv"}


def part(module: str) -> str:
    parts = module.split(".")
    return "hdpt" if len(parts) == 1 else parts[1]


def imports(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            if node.module == "hdpt":
                out += [(node.lineno, f"hdpt.{a.name}") for a in node.names]
            else:
                out.append((node.lineno, node.module))
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
    return out


def modules():
    for p in sorted(PKG.rglob("*.py")):
        rel = p.relative_to(PKG.parent).with_suffix("")
        name = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
        yield name, p


@pytest.mark.parametrize(("name", "path"), list(modules()), ids=lambda v: v if isinstance(v, str) else "")
def test_imports_flow_one_way(name, path):
    own = part(name)
    if own in BASE or own == "hdpt":
        allowed = BASE
    else:
        assert own in ALLOWED, f"{name}: a new part of the package; declare what it may import in ALLOWED"
        allowed = ALLOWED[own] | BASE | {own}
    for line, target in imports(path):
        if target.startswith("hdpt"):
            assert part(target) in allowed, f"{path.name}:{line}: {name} imports {target} against the declared direction"
        elif own in PURE:
            assert target.split(".")[0] not in FOREIGN_TO_PURE, f"{path.name}:{line}: the pure core imports {target}"


def test_the_check_sees_a_wrong_import(tmp_path):
    """The walk above finds imports inside functions too (a lazy import against the direction counts)."""
    f = tmp_path / "m.py"
    f.write_text("def g():\n    from hdpt.api import run\n    return run\n")
    assert imports(f) == [(2, "hdpt.api")]
    assert part("hdpt.api") not in ALLOWED["sim"] | BASE | {"sim"}
