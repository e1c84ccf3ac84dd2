"""hdpt optimize end to end on a short cycle: it improves on its start, is reproducible on any engine,
and writes a schedule that validates and runs."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from hdpt.cli import main
from hdpt.config import load_cycle, load_schedule, resolve_file
from hdpt.study import optimize as opt
from hdpt.study import runner
from hdpt.study.engine import DaskEngine, LocalEngine
from tests.conftest import HD16T, make_cycle

SETTINGS = opt.OptimizeSettings(budget=52, popsize=2, seed=3)


@pytest.fixture(scope="module")
def short_cycle(tmp_path_factory):
    """The first 200 s of UDDS as a cycle file."""
    c = load_cycle(resolve_file("udds", "cycle"))
    n = next(k for k, t in enumerate(c.time_s) if t >= 200)
    cyc = make_cycle(c.time_s[: n + 1], c.speed_si()[: n + 1], name="udds200")
    p = tmp_path_factory.mktemp("cyc") / "udds200.yaml"
    p.write_text(yaml.safe_dump(cyc.model_dump(mode="json", exclude_none=True)))
    return p


def _study(short_cycle, engine):
    veh = runner.load_vehicle(HD16T)
    base = runner.parse_config("alpha=40,schedule=baseline_engine_speed", veh, HD16T)
    start = runner.parse_config("alpha=40,schedule=hd16t_speed_throttle", veh, HD16T)
    try:
        return opt.run_optimization(HD16T, [short_cycle], [1.0], base, start, SETTINGS, engine)
    finally:
        engine.close()


@pytest.mark.slow
def test_the_optimiser_improves_on_its_start_the_same_on_a_pool_and_on_dask(short_cycle):
    res, best, hist = _study(short_cycle, LocalEngine(2))
    obj = res["objective"]
    assert obj["best"] < obj["start"]  # strictly better than where it started
    assert res["provenance"]["evaluations"] <= SETTINGS.budget
    assert hist.best == sorted(hist.best, reverse=True)  # the convergence history never rises
    figs = res["cycles"]["udds200"]
    assert figs["optimized"]["fuel_kg"] < figs["start"]["fuel_kg"] or figs["optimized"]["shift_count"] < figs["start"]["shift_count"]
    assert best.derivation["seed"] == SETTINGS.seed and best.derivation["vehicle_sha256"] == runner.file_sha256(HD16T)
    # the same seed on a two-worker Dask LocalCluster: the same point, the same objective
    res_d, best_d, _ = _study(short_cycle, DaskEngine("local:2"))
    assert res_d["provenance"]["x"] == res["provenance"]["x"]
    assert res_d["objective"]["best"] == obj["best"]
    assert best_d.speed_throttle == best.speed_throttle


@pytest.mark.slow
def test_optimize_cli_writes_a_schedule_that_validates_and_runs(tmp_path, short_cycle):
    out = tmp_path / "opt"
    r = CliRunner().invoke(
        main,
        [
            "optimize",
            str(HD16T),
            "--cycles",
            str(short_cycle),
            "--budget",
            "26",
            "--popsize",
            "2",
            "--start",
            "hd16t_speed_throttle",
            "--out",
            str(out),
            "--jobs",
            "2",
        ],
    )
    assert r.exit_code == 0, r.output
    sched = out / "hd16t-optimized.yaml"
    assert {p.name for p in out.iterdir()} == {"hd16t-optimized.yaml", "optimize.json", "convergence.png"}
    s = load_schedule(sched)
    assert s.kind == "speed_throttle" and s.derivation["method"].startswith("scipy.optimize.differential_evolution")
    alpha = s.derivation["alpha_deg"]
    r = CliRunner().invoke(
        main, ["run", str(HD16T), "--cycle", str(short_cycle), "--schedule", str(sched), "--alpha", str(alpha), "--no-log", "--json", "--out", str(tmp_path)]
    )
    assert r.exit_code == 0, r.output
    res = json.loads((out / "optimize.json").read_text())
    assert np.isfinite(res["objective"]["best"]) and len(res["history"]["evaluations"]) == res["provenance"]["evaluations"] == 26


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--budget", "10"], "--budget"),
        (["--budget", "30"], "first population"),
        (["--weights", "1,2"], "--weights"),
        (["--start", "baseline_engine_speed"], "speed_throttle"),
        (["--seed", "-4"], "--seed"),
        (["--cycles", "nosuch"], "nosuch"),
        (["--cycles", "udds,udds"], "more than once"),
        (["--start", "alpha=65,schedule=dp"], "cannot be start"),
        (["--baseline", "alpha=40,schedule=dp"], "cannot be baseline"),
    ],
)
def test_optimize_cli_refuses_bad_options_with_exit_2(tmp_path, args, needle):
    r = CliRunner().invoke(main, ["optimize", "hd16t", "--out", str(tmp_path / "o"), "--jobs", "1", *args])
    assert r.exit_code == 2, r.output
    assert needle in r.output
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())
