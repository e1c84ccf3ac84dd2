"""Time series for analysis (run --timeseries, out.timeseries, hdpt export), hdpt diff, and --log-time."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader

from hdpt.api import load_inputs, run
from hdpt.cli import main
from hdpt.sim.layout import log_columns
from tests.conftest import HD16T


@pytest.fixture(scope="module")
def nycc_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ts")
    r = CliRunner().invoke(main, ["run", str(HD16T), "--cycle", "nycc", "--out", str(out), "--timeseries", "parquet", "--log-rate-hz", "20"])
    assert r.exit_code == 0, r.output
    return out, out / "hd16t-nycc-baseline_engine_speed"


def test_the_time_series_has_named_columns_with_units_and_matches_the_log(nycc_run):
    out, stem = nycc_run
    ts = pd.read_parquet(f"{stem}.timeseries.parquet")
    schema = pq.read_schema(f"{stem}.timeseries.parquet")
    clutches = ("CL", "CH", "CR", "C1", "C2")
    assert list(ts.columns) == [n for n, _ in log_columns(clutches)]
    assert schema.field("spd_engine_radps").metadata[b"unit"] == b"rad/s"
    assert schema.field("CL.pressure_pa").metadata[b"unit"] == b"Pa"
    assert ts["gear"].dtype == np.int64 and set(ts["gear"]) <= {1, 2, 3, 4}
    assert len(ts) == pytest.approx(598 * 20, abs=2)
    # the summary's fuel is the last row's cumulative fuel
    summary = json.loads(Path(f"{stem}.summary.json").read_text())
    assert ts["fuel_kg"].iloc[-1] == pytest.approx(summary["fuel_kg"], rel=2e-3)
    # hdpt export of the MCAP log gives the same table, to the log's 7 significant digits
    r = CliRunner().invoke(main, ["export", f"{stem}.mcap", "--format", "csv", "-o", str(out / "x.csv")])
    assert r.exit_code == 0, r.output
    ex = pd.read_csv(out / "x.csv")
    assert list(ex.columns) == list(ts.columns) and len(ex) == len(ts)
    for c in ts.columns:
        assert np.allclose(ex[c], ts[c], rtol=1e-6, atol=1e-9), c


def test_out_timeseries_in_python_without_files():
    out = run(load_inputs(HD16T, cycle="nycc"), log_rate_hz=10)
    df = out.timeseries.to_pandas()
    assert df["time_s"].is_monotonic_increasing and df["spd_vehicle_mps"].max() > 5
    assert df["time_s"].diff().iloc[1:].round(6).eq(0.1).all()


def test_a_run_with_files_and_no_timeseries_says_how_to_keep_them(tmp_path):
    from hdpt.errors import UsageError

    out = run(load_inputs(HD16T, cycle="nycc"), out_dir=tmp_path, write_log=False)
    with pytest.raises(UsageError, match="timeseries="):
        _ = out.timeseries


def test_diff_of_two_runs_figure_by_figure(nycc_run, tmp_path):
    _, stem = nycc_run
    r = CliRunner().invoke(main, ["run", str(HD16T), "--cycle", "nycc", "--alpha", "65", "--no-log", "--out", str(tmp_path)])
    assert r.exit_code == 0
    a, b = f"{stem}.summary.json", str(tmp_path / "hd16t-nycc-baseline_engine_speed-a65.summary.json")
    r = CliRunner().invoke(main, ["diff", a, b, "--json"])
    rows = {x["key"]: x for x in json.loads(r.output)}
    fa, fb = (json.loads(Path(p).read_text())["fuel_kg"] for p in (a, b))
    assert rows["fuel_kg"]["rel_change"] == pytest.approx(fb / fa - 1) and rows["alpha_deg"]["change"] == 25
    assert rows["energy_audit.fuel_energy_j"]["a"] > 0 and not rows["fuel_kg"]["same"]
    r = CliRunner().invoke(main, ["diff", a, b])
    assert r.exit_code == 0 and "fuel_kg" in r.output and "%" in r.output and "figures differ" in r.output
    assert CliRunner().invoke(main, ["diff", a, str(tmp_path / "nothing.json")]).exit_code == 2
    r = CliRunner().invoke(main, ["diff", a, a])  # the same run twice: nothing differs, no table rows
    assert r.exit_code == 0 and "0 of" in r.output, r.output


def test_log_time_is_simulated_by_default_and_wall_on_request(nycc_run, tmp_path):
    _, stem = nycc_run

    def first_ns(path):
        with open(path, "rb") as fh:
            return next(make_reader(fh).iter_messages(topics=["/vehicle"]))[2].log_time

    assert first_ns(f"{stem}.mcap") == 946_684_800 * 10**9  # sim: the cycle's t = 0 is 2000-01-01T00:00:00Z
    r = CliRunner().invoke(main, ["run", str(HD16T), "--cycle", "nycc", "--log-time", "wall", "--log-rate-hz", "1", "--out", str(tmp_path)])
    assert r.exit_code == 0
    assert first_ns(tmp_path / "hd16t-nycc-baseline_engine_speed.mcap") > 1.7e18  # after 2023, in ns


def test_channels_carry_rate_and_units_and_rpm_kph_beside_si(nycc_run):
    _, stem = nycc_run
    with open(f"{stem}.mcap", "rb") as fh:
        reader = make_reader(fh)
        chans = {c.topic: c for c in reader.get_summary().channels.values()}
    eng = chans["/engine"].metadata
    assert eng["rate_hz"] == "20" and json.loads(eng["units"])["spd_engine_rpm"] == "rpm"
    assert json.loads(chans["/gearbox"].metadata["units"])["clutches.CL.pressure_pa"] == "Pa"
    ts = pd.read_parquet(f"{stem}.timeseries.parquet")
    assert np.allclose(ts["spd_engine_rpm"], ts["spd_engine_radps"] * 30 / np.pi)
    assert np.allclose(ts["spd_vehicle_kph"], ts["spd_vehicle_mps"] * 3.6)
