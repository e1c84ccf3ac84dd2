"""docs/tutorial.md, run as written: every sh and python block, in order, in a fresh folder."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT


def tutorial_script() -> str:
    text = (ROOT / "docs" / "tutorial.md").read_text()
    parts = ["set -euo pipefail"]
    for lang, body in re.findall(r"```(sh|python)\n(.*?)```", text, flags=re.S):
        parts.append(body if lang == "sh" else f"python - <<'PYTHON_BLOCK'\n{body}PYTHON_BLOCK\n")
    return "\n".join(parts)


def test_the_tutorial_has_the_steps_it_promises():
    script = tutorial_script()
    for step in (
        "hdpt init",
        "hdpt validate",
        "hdpt run",
        "hdpt plot",
        "hdpt layout",
        "hdpt derive-schedule",
        "hdpt compare-schedules",
        "hdpt batch",
        "hdpt diff",
        "read_parquet",
    ):
        assert step in script, step


@pytest.mark.slow
def test_the_tutorial_runs_as_written(tmp_path):
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"  # hdpt and python of this environment
    r = subprocess.run(["bash", "-c", tutorial_script()], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, (r.stdout[-3000:], r.stderr[-3000:])
    proj = tmp_path / "depot-truck"
    assert (proj / "runs" / "depot-truck-depot-baseline_engine_speed.timeseries.parquet").is_file()
    assert (proj / "runs" / "compare" / "compare.json").is_file() and (proj / "runs" / "payloads" / "runs.parquet").is_file()
    assert "fuel_kg" in r.stdout and "Traceback" not in r.stderr
