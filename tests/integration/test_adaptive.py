"""Adaptive stepping against the 1 ms fixed step on the paper's cycles (README, "Adaptive stepping").

Targets: fuel within 0.3 %, the same shifts, the trace followed as well, per-type shift quality
(p50 of duration, slip energy, |Δa|, jerk) close, the energy audit closed and no negative loss, in
a small fraction of the steps. The fixed runs are the ones the golden tests simulate (shared).
"""

from __future__ import annotations

import numpy as np
import pytest

from hdpt.summary import SHIFT_METRICS
from tests.conftest import CYCLES, HD16T, shipped_case, shipped_run

PAPER = [c for c in CYCLES if c.stem in ("ftp75", "udds", "us06")]


@pytest.mark.parametrize("vehicle, cycle", [shipped_case(HD16T, c) for c in PAPER])
def test_adaptive_stepping_matches_the_fixed_step(vehicle, cycle):
    fixed = shipped_run(vehicle, cycle).summary
    adapt = shipped_run(vehicle, cycle, stepping="adaptive").summary
    assert adapt["fuel_kg"] == pytest.approx(fixed["fuel_kg"], rel=3e-3)
    assert adapt["shift_count"] == fixed["shift_count"]
    assert adapt["trace_violation_s"] <= fixed["trace_violation_s"] + 1.0
    assert adapt["speed_error_rms_mps"] == pytest.approx(fixed["speed_error_rms_mps"], rel=0.02)
    for kind, q in fixed["shift_quality"].items():
        if not isinstance(q, dict) or q.get("count", 0) < 10:
            continue  # a median of a handful of shifts moves with any one of them
        for m in SHIFT_METRICS:
            assert adapt["shift_quality"][kind][m]["p50"] == pytest.approx(q[m]["p50"], rel=0.05, abs=1e-9), (kind, m)
    assert abs(adapt["energy_audit"]["residual_frac"]) < 1e-5
    assert all(v["negative_steps"] == 0 for v in adapt["loss_sign_check"].values())
    steps = adapt["stepping"]["kernel_steps"]
    assert adapt["stepping"]["mode"] == "adaptive" and steps < 0.05 * fixed["duration_s"] / fixed["dt_s"]


def test_adaptive_stepping_takes_busy_steps_through_every_shift():
    """Every shift, from its command to its lock, runs on 5 ms busy steps (compile.DT_BUSY_S)."""
    from hdpt.api import load_inputs, run
    from hdpt.sim.layout import LOG

    out = run(load_inputs(HD16T, cycle="udds"), stepping="adaptive", log_rate_hz=1000)  # no out_dir: the rows stay in memory
    log = out.result.log
    step = log[:, LOG.step_s]
    in_shift = log[:, LOG.shift_phase] != 0
    assert in_shift.any() and np.all(step[in_shift] <= 5e-3 + 1e-12)
    assert np.mean(step > 5e-3) > 0.8  # and most of the cycle on long steps


def test_study_logs_carry_the_stepping_in_their_names(tmp_path):
    """Fixed and adaptive studies written into one folder must not overwrite each other's logs."""
    from click.testing import CliRunner

    from hdpt.cli import main

    args = ["compare-schedules", str(HD16T), "--cycles", "nycc", "--candidate", "alpha=65,schedule=baseline_engine_speed", "--log"]
    for stepping in ("fixed", "adaptive"):
        r = CliRunner().invoke(main, [*args, "--stepping", stepping, "--out", str(tmp_path)])
        assert r.exit_code == 0, r.output
    names = sorted(p.name for p in (tmp_path / "logs").glob("*.summary.json"))
    assert names == ["hd16t-nycc-a40_baseline_engine_speed-adaptive.summary.json", "hd16t-nycc-a40_baseline_engine_speed.summary.json",
                     "hd16t-nycc-a65_baseline_engine_speed-adaptive.summary.json", "hd16t-nycc-a65_baseline_engine_speed.summary.json"]  # fmt: skip
