"""Properties that must hold for any valid vehicle and cycle (hypothesis), and a YAML fuzz test."""

import random

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hdpt.api import run
from hdpt.cli import main
from hdpt.sim.layout import LOG
from tests.conftest import HD16T, ROOT, inputs_with, make_cycle, make_vehicle

SETTINGS = settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)


@st.composite
def vehicles(draw):
    """Realistic variations of hd16t: mass, ratios, final drive, engine size (with converter size)."""
    mass = draw(st.floats(8000, 40000))
    ratio_k = draw(st.floats(0.85, 1.15))
    final = draw(st.floats(3.0, 5.5))
    trq_k = draw(st.floats(0.7, 1.3))
    crr = draw(st.floats(0.005, 0.01))
    cda = draw(st.floats(4.0, 8.0))

    def change(d):
        d["body"]["mass_kg"] = mass
        d["body"]["rolling_resistance_coefficient"] = crr
        d["body"]["drag_area_m2"] = cda
        for g in d["gearbox"]["gears"]:
            g["ratio"] *= ratio_k
        d["final_drive"]["planetary_ratio"] = 1.0
        d["final_drive"]["side_ratio"] = final
        e = d["engine"]
        e["full_load"]["torque_nm"] = [t * trq_k for t in e["full_load"]["torque_nm"]]
        e["fuel_map"]["torque_nm"] = [t * trq_k for t in e["fuel_map"]["torque_nm"]]
        e["fuel_map"]["fuel_g_per_s"] = [[q * trq_k for q in row] for row in e["fuel_map"]["fuel_g_per_s"]]
        e["rated_power_kw"] *= trq_k
        tc = d["torque_converter"]
        tc["input_torque_at_reference_nm"] = [t * trq_k for t in tc["input_torque_at_reference_nm"]]

    return make_vehicle(change)


@st.composite
def cycles(draw):
    """Piecewise-linear traces of stops, accelerations, cruises and decelerations, up to 200 s."""
    t, v = [0.0], [0.0]
    for _ in range(draw(st.integers(1, 6))):
        dt = draw(st.floats(5.0, 40.0))
        target = draw(st.sampled_from([0.0, draw(st.floats(0.0, 25.0))]))
        # keep accelerations within a heavy vehicle's reach (about 1 m/s²)
        dt = max(dt, abs(target - v[-1]) / 0.8)
        t.append(t[-1] + dt)
        v.append(target)
    grade = draw(st.sampled_from([None, draw(st.floats(-0.04, 0.04))]))
    return make_cycle(t, v, grade_frac=None if grade is None else [grade] * len(t))


def _run(vehicle, cycle):
    return run(inputs_with(vehicle=vehicle, cycle=cycle), log_rate_hz=10)


@SETTINGS
@given(vehicles(), cycles())
def test_physics_holds_for_any_valid_vehicle_and_cycle(vehicle, cycle):
    out = _run(vehicle, cycle)
    s, log = out.summary, out.result.log
    assert np.isfinite(log).all()
    assert abs(s["energy_audit"]["residual_frac"]) < 1e-6
    gears = log[:, LOG.gear]
    assert gears.min() >= 1 and gears.max() <= len(vehicle.gearbox.gears) and np.all(gears == np.round(gears))
    assert s["fuel_kg"] >= 0 and np.all(log[:, LOG.fuel_rate_kgps] >= 0)
    assert np.all(np.diff(log[:, LOG.fuel_kg]) >= 0)
    assert s["distance_km"] >= 0
    # no dissipative term is negative at any step (the constitutive laws, not the bookkeeping)
    assert all(v["negative_steps"] == 0 for v in s["loss_sign_check"].values()), s["loss_sign_check"]


@SETTINGS
@given(vehicles(), cycles())
def test_more_mass_never_less_fuel(vehicle, cycle):
    heavier = vehicle.model_copy(
        update={"body": vehicle.body.model_copy(update={"mass_kg": vehicle.body.mass_kg * 1.25})}
    )  # the brake is a deceleration capability: it scales
    assert _run(heavier, cycle).summary["fuel_kg"] >= _run(vehicle, cycle).summary["fuel_kg"]


@SETTINGS
@given(vehicles(), st.floats(5.0, 300.0))
def test_zero_target_speed_gives_zero_distance(vehicle, duration):
    s = _run(vehicle, make_cycle([0.0, duration], [0.0, 0.0])).summary
    assert s["distance_km"] == 0.0 and s["shift_count"] == 0


# ----------------------------------------------------------------------------- fuzzing the YAML

SHORT_CYCLE = ROOT / "cycles" / "nycc.yaml"
SCHEDULE = ROOT / "schedules" / "baseline_engine_speed.yaml"
JUNK = ["", "  ", "-", ":", "[", "]", "{", "}", "'", '"', "!!", "&a", "*a", "1e999", "nan", "-1", "0", "yes", "~", "\t", "é"]


def mutate(rng: random.Random, text: str) -> str:
    lines = text.splitlines(keepends=True)
    for _ in range(rng.randint(1, 3)):
        i = rng.randrange(len(lines))
        op = rng.randrange(5)
        if op == 0:
            del lines[i]
        elif op == 1:
            lines.insert(i, lines[rng.randrange(len(lines))])
        elif op == 2:  # replace a value
            head, sep, _ = lines[i].partition(":")
            lines[i] = f"{head}{sep or ':'} {rng.choice(JUNK)}\n"
        elif op == 3:  # insert junk at a random column
            j = rng.randrange(len(lines[i]) + 1)
            lines[i] = lines[i][:j] + rng.choice(JUNK) + lines[i][j:]
        else:  # scale a number
            words = lines[i].split(" ")
            for k, w in enumerate(words):
                try:
                    words[k] = repr(float(w.strip(",[]\n")) * rng.choice([-1, 0, 10, 1e6]))
                    break
                except ValueError:
                    continue
            lines[i] = " ".join(words) + ("" if lines[i].endswith("\n") else "\n")
    return "".join(lines)


FUZZED = [("vehicle", HD16T, 40), ("schedule", ROOT / "schedules" / "hd16t_speed_throttle.yaml", 15), ("schedule", SCHEDULE, 10), ("cycle", SHORT_CYCLE, 15)]
CASES = [(kind, path, seed) for kind, path, n in FUZZED for seed in range(n)]


@pytest.mark.parametrize("kind, path, seed", CASES, ids=[f"{p.stem}-{s}" for _, p, s in CASES])
def test_fuzzed_file_gives_a_run_or_a_clean_error(tmp_path, kind, path, seed):
    (tmp_path / "vehicles").mkdir()
    target = tmp_path / f"fuzz_{kind}.yaml"
    target.write_text(mutate(random.Random(seed), path.read_text()), encoding="utf-8")
    if kind == "cycle":
        (tmp_path / "nycc.csv").write_text((ROOT / "cycles" / "nycc.csv").read_text())
    files = {"vehicle": HD16T, "cycle": SHORT_CYCLE, "schedule": SCHEDULE, kind: target}
    r = CliRunner().invoke(
        main, ["run", str(files["vehicle"]), "--cycle", str(files["cycle"]), "--schedule", str(files["schedule"]), "--no-log", "--out", str(tmp_path / "o")]
    )
    # a valid run (0), bad input (2) or a reported numerical fault (3) — never a traceback
    assert r.exit_code in (0, 2, 3), r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    if r.exit_code != 0:
        assert r.stderr.startswith("error: ") and "Traceback" not in r.output
