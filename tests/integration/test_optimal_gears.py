"""The gear-choice bound end to end: the DP against real schedules, the gear_sequence kind, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from hdpt.api import run
from hdpt.cli import main
from hdpt.config import Schedule, load_cycle, load_schedule, resolve_file
from hdpt.sim.layout import LOG
from hdpt.study import optimal as O
from tests.conftest import ROOT, inputs_with, make_cycle


@pytest.fixture(scope="module")
def udds300():
    """The first 300 s of UDDS: launches, a hill of speed, stops."""
    c = load_cycle(resolve_file("udds", "cycle"))
    n = next(k for k, t in enumerate(c.time_s) if t >= 300)
    return make_cycle(c.time_s[: n + 1], c.speed_si()[: n + 1], name="udds300")


def _gears_of_run(inputs, costs):
    out = run(inputs, log_rate_hz=10)
    log = out.result.log
    return out.summary, O.gears_of_log(costs, log[:, LOG.time_s], log[:, LOG.gear])


def test_the_bound_is_below_every_schedule_on_the_same_trace_and_the_replay_follows_it(udds300):
    base = inputs_with(cycle=udds300)
    rules = O.GearRules()
    sol = O.optimal_gears(base.vehicle, udds300, rules)
    qs = {}
    for stem in ("baseline_engine_speed", "hd16t_speed_throttle"):
        sched = load_schedule(resolve_file(stem, "schedule"))
        summary, gears = _gears_of_run(inputs_with(cycle=udds300, schedule=sched), sol.costs)
        qs[stem] = O.sequence_fuel(sol.costs, gears)
        assert sol.fuel_kg <= qs[stem] + 1e-12, stem  # no schedule's gears burn less in the same model
    assert sol.fuel_kg < min(qs.values())  # and the DP finds a strictly better sequence here
    # the replay: the dynamic kernel obeys the sequence (each gear within a shift's time of its command)
    replay = sol.schedule(base.vehicle, udds300)
    assert replay.kind == "gear_sequence"
    Schedule.model_validate(replay.model_dump())  # it is a valid schedule file's content
    summary, gears = _gears_of_run(inputs_with(cycle=udds300, schedule=replay), sol.costs)
    assert summary["shift_count"] == sol.shift_count
    agree = np.mean(gears == sol.gears)
    assert agree > 0.97, agree
    assert summary["trace_violation_s"] <= 1.0


def test_a_gear_sequence_schedule_commands_the_gears_at_its_times():
    cyc = make_cycle([0, 40], [10.0, 10.0])
    sched = Schedule(schema_version=1, name="seq", kind="gear_sequence", gear_sequence={"time_s": [0, 10, 25], "gear": [2, 3, 2]})
    out = run(inputs_with(cycle=cyc, schedule=sched), log_rate_hz=10)
    log = out.result.log
    t, g = log[:, LOG.time_s], log[:, LOG.gear]
    assert g[t < 9.9].max() == 2 and g[(t > 12) & (t < 24.9)].min() == 3 and g[t > 27].max() == 2
    assert out.summary["shift_count"] == 2


def test_optimal_gears_cli_writes_a_schedule_that_validates_and_runs(tmp_path, udds300):
    cyc = tmp_path / "udds300.yaml"
    cyc.write_text(yaml.safe_dump(udds300.model_dump(mode="json", exclude_none=True)))
    r = CliRunner().invoke(main, ["optimal-gears", str(ROOT / "vehicles" / "hd16t.yaml"), "--cycle", str(cyc), "--out", str(tmp_path / "og"), "--json"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.output)
    assert res["bound"]["fuel_kg"] < res["replay"]["fuel_kg"]
    sched = tmp_path / "og" / "hd16t-udds300-dp.yaml"
    assert CliRunner().invoke(main, ["validate", str(sched)]).exit_code == 0
    r = CliRunner().invoke(
        main, ["run", str(ROOT / "vehicles" / "hd16t.yaml"), "--cycle", str(cyc), "--schedule", str(sched), "--no-log", "--json", "--out", str(tmp_path)]
    )
    assert r.exit_code == 0, r.output
    assert json.loads(r.output[: r.output.rindex("}") + 1])["fuel_kg"] == pytest.approx(res["replay"]["fuel_kg"], rel=1e-12)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--min-time-in-gear-s", "-1"], "minimum time in gear"),
        (["--shift-cost-g", "nan"], "shift cost"),
        (["--standstill-gear", "7"], "standstill gear 7"),
        (["--lead-s", "inf"], "--lead-s"),
        (["--cycle", "nosuchcycle"], "nosuchcycle"),
    ],
)
def test_optimal_gears_cli_refuses_bad_options_with_exit_2(tmp_path, args, needle):
    r = CliRunner().invoke(main, ["optimal-gears", "hd16t", "--out", str(tmp_path / "og"), *args])
    assert r.exit_code == 2, r.output
    assert needle in r.output
    assert not (tmp_path / "og").exists() or not any((tmp_path / "og").iterdir())


def test_a_gear_sequence_naming_a_missing_gear_is_a_config_error(tmp_path):
    p = tmp_path / "seq.yaml"
    p.write_text("schema_version: 1\nname: seq\nkind: gear_sequence\ngear_sequence:\n  time_s: [0, 5]\n  gear: [1, 6]\n")
    r = CliRunner().invoke(main, ["run", "hd16t", "--schedule", str(p), "--no-log", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "gear_sequence.gear.1" in r.output and "seq.yaml" in r.output, r.output
    p.write_text("schema_version: 1\nname: seq\nkind: gear_sequence\ngear_sequence:\n  time_s: [0, 5, 5]\n  gear: [1, 2, 3]\n")
    r = CliRunner().invoke(main, ["validate", str(p)])
    assert r.exit_code == 2 and "time_s" in r.output, r.output


def test_gear_commands_after_the_cycles_end_are_named(tmp_path, udds300):
    cyc = tmp_path / "udds300.yaml"
    cyc.write_text(yaml.safe_dump(udds300.model_dump(mode="json", exclude_none=True)))
    p = tmp_path / "seq.yaml"
    p.write_text("schema_version: 1\nname: seq\nkind: gear_sequence\ngear_sequence:\n  time_s: [0, 20, 400, 900]\n  gear: [1, 2, 3, 2]\n")
    r = CliRunner().invoke(main, ["run", "hd16t", "--cycle", str(cyc), "--schedule", str(p), "--no-log", "--stepping", "adaptive", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert "2 of the 4 gear commands of schedule seq come at or after the end of cycle" in r.output and "the first at 400 s" in r.output


def test_rules_other_than_the_defaults_get_their_own_output_names(tmp_path, udds300):
    cyc = tmp_path / "udds300.yaml"
    cyc.write_text(yaml.safe_dump(udds300.model_dump(mode="json", exclude_none=True)))
    for extra in ([], ["--shift-cost-g", "3", "--allow-skips"]):
        r = CliRunner().invoke(main, ["optimal-gears", "hd16t", "--cycle", str(cyc), "--no-replay", "--out", str(tmp_path / "og"), *extra])
        assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (tmp_path / "og").iterdir()) == [
        "hd16t-udds300-dp-sc3g-skips.json",
        "hd16t-udds300-dp-sc3g-skips.yaml",
        "hd16t-udds300-dp.json",
        "hd16t-udds300-dp.yaml",
    ]
    seq = load_schedule(tmp_path / "og" / "hd16t-udds300-dp.yaml")
    assert seq.derivation["cycle"] == "udds300" and len(seq.derivation["vehicle_sha256"]) == 64
    # driven on another cycle, run warns
    r = CliRunner().invoke(
        main, ["run", "hd16t", "--cycle", "udds", "--schedule", str(tmp_path / "og" / "hd16t-udds300-dp.yaml"), "--no-log", "--out", str(tmp_path)]
    )
    assert r.exit_code == 0 and "a gear sequence for cycle udds300" in r.output, r.output


def test_one_alpha_only_where_one_is_used(tmp_path):
    r = CliRunner().invoke(main, ["optimal-gears", "hd16t", "--alpha", "40,50", "--out", str(tmp_path / "og")])
    assert r.exit_code == 2 and "one value of α" in r.output, r.output
    r = CliRunner().invoke(main, ["compare-schedules", "hd16t", "--cycles", "udds", "--candidate", "alpha=65:70:5,schedule=dp", "--out", str(tmp_path / "c")])
    assert r.exit_code == 2 and "one α per configuration" in r.output, r.output
    r = CliRunner().invoke(main, ["compare-schedules", "hd16t", "--cycles", "udds", "--candidate", "alpha=65,schedule=dp,name=", "--out", str(tmp_path / "c")])
    assert r.exit_code == 2 and "name= is empty" in r.output, r.output


def test_input_warnings_name_a_sequence_for_another_cycle_and_its_unreached_commands(udds300):
    from dataclasses import replace

    from hdpt.api import input_warnings, load_inputs

    base = load_inputs("hd16t")
    assert input_warnings(replace(base, cycle=udds300)) == []  # not a gear sequence
    commands = {"time_s": [0, 10, 300, 900], "gear": [1, 2, 3, 2]}
    seq = Schedule(schema_version=1, name="seq", kind="gear_sequence", gear_sequence=commands, derivation={"cycle": "ftp75"})
    text = input_warnings(replace(base, cycle=udds300, schedule=seq))
    assert text == [
        "schedule seq is a gear sequence for cycle ftp75, driven here on udds300",
        "2 of the 4 gear commands of schedule seq come at or after the end of cycle udds300 (300 s; the first at 300 s): never reached",
    ]
