"""The paper's studies on the shipped vehicle: derivation, sweep, comparison, plots."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from hdpt.cli import main
from hdpt.config import load_schedule, load_vehicle
from hdpt.study.derive import DeriveSettings, derive, max_upshift_mph, min_upshift_mph
from hdpt.study.runner import DRIVABILITY_KEYS
from tests.conftest import HD16T, ROOT

VEH = load_vehicle(HD16T)


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HDPT_CACHE_DIR", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def derivations():
    return {(m, a): derive(VEH, a, DeriveSettings(method=m)) for m in ("dynamic", "quasi_static") for a in (40.0, 65.0)}


@pytest.mark.parametrize("alpha, max_mph, mean_mph", [(40.0, 5.0, 1.5), (65.0, 1.5, 0.7)])
def test_dynamic_and_quasi_static_agree_on_shift_speeds(derivations, alpha, max_mph, mean_mph):
    """Stated tolerance (README): the upshift lines agree within 5 mph everywhere at α = 40° and within
    1.5 mph at 65°, and within 1.5 / 0.7 mph on average over the pedal grid and gear pairs. The
    difference is physical: on a ramp in a low gear the engine's own inertia is accelerated too,
    which steady operating points leave out."""
    dyn = derivations[("dynamic", alpha)].schedule.speed_throttle.lines
    qs = derivations[("quasi_static", alpha)].schedule.speed_throttle.lines
    diff = np.abs(np.array([a.upshift_speed_mph for a in dyn]) - np.array([b.upshift_speed_mph for b in qs]))
    assert diff.max() < max_mph and diff.mean() < mean_mph
    for m in ("dynamic", "quasi_static"):
        assert all(f["n_points"] >= 3 for f in derivations[(m, alpha)].fits)


@pytest.mark.parametrize("key", [("dynamic", 40.0), ("dynamic", 65.0), ("quasi_static", 65.0)])
def test_derived_schedule_respects_limits(derivations, key):
    d = derivations[key]
    for line in d.schedule.speed_throttle.lines:
        g = line.from_gear
        # values are written with 4 decimals
        assert min(line.upshift_speed_mph) >= min_upshift_mph(VEH, g + 1, DeriveSettings()) - 1e-4
        assert max(line.upshift_speed_mph) <= max_upshift_mph(VEH, g) + 1e-4
        assert all(0 < dn < up for dn, up in zip(line.downshift_speed_mph, line.upshift_speed_mph))
    # the shift points themselves: higher gear pairs shift at higher speeds at the same pedal
    lines = d.schedule.speed_throttle.lines
    for lo, hi in zip(lines, lines[1:]):
        assert all(a < b for a, b in zip(lo.upshift_speed_mph, hi.upshift_speed_mph))


def test_derive_schedule_cli_writes_a_valid_schedule_and_plots(tmp_path):
    out = tmp_path / "hd16t_alpha65.yaml"
    r = CliRunner().invoke(main, ["derive-schedule", str(HD16T), "--alpha", "65", "-o", str(out), "--method", "quasi-static"])
    assert r.exit_code == 0, r.output
    s = load_schedule(out)
    assert s.kind == "speed_throttle"
    d = s.derivation
    assert d["alpha_deg"] == 65 and d["method"] == "quasi_static" and len(d["vehicle_sha256"]) == 64
    assert d["points"] and len(d["fit"]) == 3
    assert (tmp_path / "hd16t_alpha65.fuel_rate.png").stat().st_size > 10_000
    assert (tmp_path / "hd16t_alpha65.shift_map.png").stat().st_size > 10_000
    # the written schedule drives a cycle
    r = CliRunner().invoke(main, ["run", str(HD16T), "--cycle", "nycc", "--schedule", str(out), "--alpha", "65", "--no-log", "--out", str(tmp_path / "runs")])
    assert r.exit_code == 0, r.output


SHORT = ROOT / "cycles" / "nycc.yaml"


def test_sweep_json_plots_and_parallel_equals_serial(tmp_path):
    args = ["sweep-alpha", str(HD16T), "--cycles", f"{SHORT},hd_udds", "--alpha", "30,60", "--method", "quasi-static"]
    r1 = CliRunner().invoke(main, [*args, "--out", str(tmp_path / "serial"), "--jobs", "1"])
    r2 = CliRunner().invoke(main, [*args, "--out", str(tmp_path / "par"), "--jobs", "2"])
    assert r1.exit_code == 0 and r2.exit_code == 0, r1.output + r2.output
    s1 = json.loads((tmp_path / "serial" / "sweep.json").read_text())
    s2 = json.loads((tmp_path / "par" / "sweep.json").read_text())
    assert s1 == s2
    assert s1["alpha_deg"] == [30, 60] and set(s1["cycles"]) == {"nycc", "hd_udds"}
    for c in s1["cycles"].values():
        assert len(c["fuel_kg"]) == 2 and max(c["fuel_rel"]) == 1.0
        assert c["best_alpha_deg"] == [30, 60][int(np.argmin(c["fuel_kg"]))]
        assert c["fuel_rel"] == pytest.approx([f / max(c["fuel_kg"]) for f in c["fuel_kg"]])
        assert len(c["shift_count"]) == 2 and len(c["speed_error_rms_mps"]) == 2
    assert (tmp_path / "serial" / "sweep.png").stat().st_size > 10_000
    assert (tmp_path / "serial" / "sweep.csv").read_text().startswith("alpha_deg,cycle,fuel_kg,fuel_rel")


def test_compare_json_and_definitions(tmp_path):
    r = CliRunner().invoke(
        main,
        [
            "compare-schedules",
            str(HD16T),
            "--cycles",
            str(SHORT),
            "--method",
            "quasi-static",
            "--baseline",
            "alpha=40,schedule=baseline_engine_speed",
            "--candidate",
            "alpha=40,schedule=derived",
            "--candidate",
            "alpha=65,schedule=hd16t_speed_throttle",
            "--out",
            str(tmp_path),
            "--jobs",
            "2",
            "--log",
        ],
    )
    assert r.exit_code == 0, r.output
    c = json.loads((tmp_path / "compare.json").read_text())
    assert c["baseline"]["name"] == "a40_baseline_engine_speed"
    assert [row["name"] for row in c["rows"]] == ["a40_derived", "a65_hd16t_speed_throttle"]
    b = c["baseline"]["cycles"]["nycc"]
    for row in c["rows"]:
        assert set(row) == {
            "cycle",
            "name",
            "alpha_deg",
            "schedule",
            "fuel_kg",
            "fuel_l_per_100km",
            "fuel_saving_pct",
            "fuel_economy_gain_pct",
            "shift_count",
            "speed_error_rms_mps",
            "trace_violation_s",
            "tracks_as_well_as_baseline",
            *DRIVABILITY_KEYS,
        }
        assert row["pedal_handovers"] > 0 and row["slip_energy_total_kj"] > 0  # drivability beside fuel
        assert row["fuel_saving_pct"] == pytest.approx(100 * (1 - row["fuel_kg"] / b["fuel_kg"]))
    assert (tmp_path / "compare.png").stat().st_size > 10_000
    assert len(list((tmp_path / "logs").glob("*.mcap"))) == 3
    assert "a40_derived" in r.output and "fuel saving" in r.output and "drivability" in r.output


# bad study arguments (exit 2, nothing written): tests/integration/test_hostile.py::test_bad_arguments,
# bad α text: tests/unit/test_study_fit.py::test_bad_alpha_text_is_refused


@pytest.mark.slow
def test_plot_command_writes_four_figures(tmp_path):
    from hdpt.api import load_inputs, run

    out = run(load_inputs(HD16T, cycle=SHORT), out_dir=tmp_path)
    r = CliRunner().invoke(main, ["plot", str(out.mcap_path), "--out", str(tmp_path / "png")])
    assert r.exit_code == 0, r.output
    names = sorted(p.name.split(".", 1)[1] for p in (tmp_path / "png").iterdir())
    assert names == ["fuel_rate.png", "gear_slip.png", "operating_points.png", "speed.png"]
    # two logs: one overlay on simulated time
    other = run(load_inputs(HD16T, cycle=SHORT), alpha_deg=65, out_dir=tmp_path)
    r = CliRunner().invoke(main, ["plot", str(out.mcap_path), str(other.mcap_path), "--out", str(tmp_path / "ov"), "--units", "mph"])
    assert r.exit_code == 0, r.output
    (png,) = (tmp_path / "ov").iterdir()
    assert png.name.endswith(".overlay.png") and "-a65" in png.name and png.stat().st_size > 20_000
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    r = CliRunner().invoke(main, ["plot", str(bad)])
    assert r.exit_code == 2 and "cannot plot" in r.stderr


def _stop_on_second(x):
    if x == 2:
        raise KeyboardInterrupt
    return x


def test_study_interruption_reports_what_finished():
    from hdpt.errors import Interrupted
    from hdpt.study.runner import pool_map

    with pytest.raises(Interrupted, match="1 of 3 simulations of this stage had finished"):
        pool_map(_stop_on_second, [1, 2, 3], jobs=1)
