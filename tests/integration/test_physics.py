"""Physics of whole runs: energy closure, step convergence, shifts from the log, standstill."""

import math

import numpy as np
import pytest

from hdpt.api import run
from hdpt.compile import compile_run
from hdpt.errors import UsageError
from hdpt.sim.layout import LOG
from hdpt.sim.run import simulate
from tests.conftest import CYCLES, HD16T, VEHICLES, inputs_with, make_cycle, make_vehicle, shipped_case, shipped_run

RPM = math.pi / 30


# the same runs (with the vehicle's own schedule) as the golden tests (tests/regression/test_golden.py)
@pytest.mark.parametrize("vehicle, cycle", [shipped_case(v, c) for v in VEHICLES for c in CYCLES])
def test_energy_audit_closes_every_vehicle_and_cycle(vehicle, cycle):
    out = shipped_run(vehicle, cycle)
    e = out.summary["energy_audit"]
    assert abs(e["residual_frac"]) < 1e-6  # "well under 1 %": the audit closes to round-off
    assert e["engine_work_positive_j"] > 0 and e["fuel_energy_j"] > e["engine_work_positive_j"]
    for k in (
        "converter_loss_j",
        "gearbox_loss_j",
        "final_drive_loss_j",
        "clutch_slip_loss_j",
        "brake_j",
        "rolling_resistance_j",
        "aero_drag_j",
        "accessory_j",
    ):
        assert e[k] >= -1e-6, k  # losses never create energy
    # ... and not at any single step either: every dissipative power is >= 0 up to round-off
    bad = {k: v for k, v in out.summary["loss_sign_check"].items() if v["negative_steps"]}
    assert not bad, bad
    s = out.summary
    assert s["fuel_kg"] > 0 and s["distance_km"] > 0
    # heavy vehicles fall behind on US06 (80 mph) but never by much, and never run ahead
    assert 0.85 * s["target_distance_km"] < s["distance_km"] < 1.01 * s["target_distance_km"] + 0.01


def test_ftp75_uses_engine_braking_and_fuel_cut(hd16t_inputs):
    out = run(hd16t_inputs, log_rate_hz=10)
    assert out.summary["energy_audit"]["engine_work_negative_j"] < -1e5
    assert out.result.log[:, LOG.fuel_cut].max() == 1.0


def test_halving_the_step_changes_ftp75_fuel_by_under_half_a_percent():
    f1 = shipped_run(HD16T, dt_s=1e-3).summary["fuel_kg"]
    f05 = shipped_run(HD16T, dt_s=5e-4).summary["fuel_kg"]
    assert abs(f1 - f05) / f05 < 0.005


def test_a_5_ms_step_runs_and_a_10_ms_step_is_refused_for_the_converter(hd16t_inputs):
    # the pistons are integrated exactly, so they no longer limit the step: 5 ms runs, within 0.5 %
    f5 = shipped_run(HD16T, dt_s=5e-3).summary["fuel_kg"]
    f1 = shipped_run(HD16T, dt_s=1e-3).summary["fuel_kg"]
    assert abs(f5 - f1) / f1 < 0.005
    with pytest.raises(UsageError, match=r"turbine_inertia_kgm2.*largest stable step is 7\.\d+ ms") as e:
        run(hd16t_inputs, dt_s=1e-2, write_log=False)
    assert "piston" not in str(e.value)


def test_a_shift_interrupts_torque_and_the_slip_goes_to_zero(hd16t_inputs):
    c = compile_run(hd16t_inputs.vehicle, make_cycle([0, 30, 60], [0, 12, 12]), hd16t_inputs.schedule, log_rate_hz=1000)
    log = simulate(c).log
    gear, tgt, phase = log[:, LOG.gear], log[:, LOG.gear_target], log[:, LOG.shift_phase]
    start = int(np.argmax(tgt != gear))  # first shift (1 -> 2)
    assert gear[start] == 1 and tgt[start] == 2
    end = start + int(np.argmax(phase[start:] == 0))
    during = slice(start, end)
    t_in = log[during, LOG.trq_gearbox_in_nm]
    # torque interruption: the path is open (zero clutch torque) while the on-coming clutch fills
    open_rows = np.flatnonzero(t_in == 0.0)
    assert len(open_rows) >= 40  # ≥ 40 ms at 1 kHz: release + apply delay + fill
    assert log[start + open_rows[0], LOG.trq_gearbox_out_nm] == 0.0
    # then the on-coming clutch slips with growing capacity until the slip is gone
    slip = np.abs(log[during, LOG.spd_slip_radps])
    assert slip.max() > 10 * RPM
    # at lock the slip is within the threshold or crossed zero during the last step
    assert slip[-1] < 0.05 * slip.max()
    assert np.all(np.diff(slip[-20:]) < 0)  # synchronising: the slip falls steadily to the lock
    assert gear[end] == 2 and tgt[end] == 2 and log[end + 5, LOG.spd_slip_radps] == 0.0
    # the turbine speed is tied to the wheels again after lock
    g = c.params.gb.ratio[1] * c.params.veh.final_ratio / c.params.veh.wheel_radius_m
    assert log[end + 5, LOG.spd_turbine_radps] == pytest.approx(g * log[end + 5, LOG.spd_vehicle_mps], rel=1e-9)


def test_stands_still_with_the_brake_held(hd16t_inputs):
    out = run(inputs_with(cycle=make_cycle([0, 120], [0, 0])), log_rate_hz=10)
    log = out.result.log
    assert out.summary["distance_km"] == 0.0
    assert np.all(log[:, LOG.spd_vehicle_mps] == 0.0) and np.all(log[:, LOG.pedal_brake_frac] > 0)
    # the converter creeps (turbine stalled, pump loaded) but the engine holds idle
    assert log[-1, LOG.spd_engine_radps] == pytest.approx(600 * RPM, rel=0.02)


@pytest.mark.slow  # FTP-75 logged at every step
def test_never_rolls_back_on_flat_ground(hd16t_inputs):
    out = run(hd16t_inputs, log_rate_hz=1000)
    assert out.result.log[:, LOG.spd_vehicle_mps].min() >= 0.0


def test_holds_on_a_grade_only_with_brake(hd16t_inputs):
    # 10 % uphill, at rest, driver holds the brake: static friction holds it
    hill = make_cycle([0, 30], [0, 0], grade_frac=[0.1, 0.1])
    out = run(inputs_with(cycle=hill), log_rate_hz=10)
    assert out.summary["distance_km"] == 0.0
    # without the brake (and without hill hold), 10 % grade (15.6 kN) beats converter creep plus static
    # rolling resistance
    no_brake = make_vehicle(lambda d: d["driver"].update(standstill_brake=0.0, hill_hold=False))
    log = run(inputs_with(vehicle=no_brake, cycle=hill), log_rate_hz=10).result.log
    assert log[:, LOG.spd_vehicle_mps].min() < -0.1


def test_more_mass_more_fuel(hd16t_inputs):
    cyc = make_cycle(*zip(*[(t, v) for t, v in zip(hd16t_inputs.cycle.time_s[:600], hd16t_inputs.cycle.speed_si()[:600])]))
    base = run(inputs_with(cycle=cyc), write_log=False).summary["fuel_kg"]
    heavy = make_vehicle(lambda d: d["body"].update(mass_kg=24000.0))
    assert run(inputs_with(vehicle=heavy, cycle=cyc), write_log=False).summary["fuel_kg"] > base * 1.1


# an engine stall (a fault with time and state; exit 3 and only a fault log from the command line):
# tests/integration/test_cli_and_log.py::test_engine_stall_is_a_fault_with_time_and_state


def test_lockup_engages_and_audit_still_closes():
    veh = make_vehicle(lambda d: d["torque_converter"].update(lockup={"gears": [3, 4], "min_speed_ratio": 0.85, "min_engine_speed_rpm": 1000.0}))
    out = run(inputs_with(vehicle=veh), log_rate_hz=10)
    assert out.result.log[:, LOG.lockup].max() == 1.0
    assert abs(out.summary["energy_audit"]["residual_frac"]) < 1e-6
    base = shipped_run(HD16T).summary["energy_audit"]["converter_loss_j"]
    assert out.summary["energy_audit"]["converter_loss_j"] < base
