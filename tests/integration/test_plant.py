"""The plant/controller boundary (hdpt.plant): the split path against the fused kernel of ``hdpt run``."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hdpt.api import load_inputs, run
from hdpt.compile import compile_run
from hdpt.errors import UsageError
from hdpt.plant import Measurement, Plant, ReferenceController, Requests, run_split
from hdpt.sim.layout import LOG, XC, M, S, X
from hdpt.sim.params import Compiled
from hdpt.sim.run import simulate

VEH = "vehicles/hd16t.yaml"


def _compiled(cycle: str, seconds: float | None = None, log_rate_hz: float = 50.0) -> tuple[Compiled, object]:
    inputs = load_inputs(VEH, cycle=cycle)
    c = compile_run(
        inputs.vehicle,
        inputs.cycle,
        inputs.schedule,
        dt_s=1e-3,
        log_rate_hz=log_rate_hz,
        alpha_deg=inputs.vehicle.engine_controller.alpha_deg,
        schedule_file=str(inputs.schedule_path),
        vehicle_file=str(inputs.vehicle_path),
    )
    if seconds is not None:
        c = replace(c, n_steps=int(round(seconds / c.params.dt_s)))
    return c, inputs


def test_a_nan_in_a_piston_stops_the_plant_with_a_fault(tmp_path):
    """The plant stepped from Python checks its whole state after each tick as ``hdpt run`` does after each
    segment: a subnormal clutch spring rate (which validates) makes clutch CH's piston NaN when it is first
    applied; the tick that did it raises a ``nan`` fault naming the slot, at the first log row holding it,
    and the plant refuses to go on."""
    from hdpt.errors import SimulationFault
    from tests.conftest import make_vehicle

    inputs = load_inputs(VEH, cycle="nycc")
    vehicle = make_vehicle(lambda d: d["gearbox"]["clutches"]["CH"].update(spring_rate_n_per_m=5e-324, spring_preload_n=0.0))
    c = compile_run(vehicle, inputs.cycle, inputs.schedule, dt_s=1e-3, log_rate_hz=100.0)
    plant = Plant(c, tick_s=0.01, inputs=inputs)
    with pytest.raises(SimulationFault) as e:
        run_split(plant)
    assert e.value.kind == "nan" and "clutch CH piston_pos" in str(e.value)
    assert 50 < e.value.time_s < 70
    with pytest.raises(UsageError, match="stopped with a fault"):
        plant.step()


def test_a_nan_fault_keeps_no_event_from_after_it():
    """A tick runs on past a NaN the kernel does not check at each step (to the tick's end); the events it raised
    after the fault are dropped, as ``hdpt run`` drops a segment's: the result ends at the fault. The NaN is put
    into an idle clutch's piston at the start of a 100 ms tick in which the kernel raises an event."""
    from hdpt.errors import SimulationFault
    from hdpt.sim.kernel import N_X, N_XC

    inputs = load_inputs(VEH, cycle="nycc")
    c = compile_run(inputs.vehicle, inputs.cycle, inputs.schedule, dt_s=1e-3, log_rate_hz=100.0)
    healthy = run_split(Plant(c, tick_s=0.1, inputs=inputs)).result.events
    t_ev = next(t for t in healthy[3:, 0] if t % 0.1 > 0.02)  # an event well inside a tick, after three others
    k_poison = int(t_ev / 0.1) * 100
    plant = Plant(c, tick_s=0.1, inputs=inputs)
    idle = next(i for i in range(len(c.clutch_names)) if plant.x[N_X + N_XC * i + XC.piston_pos] == 0.0)
    real = plant._run_segment

    def poisoned(P, x, s, acc, k0, k1, *rest):
        if k0 == k_poison:
            x[N_X + N_XC * idle + XC.piston_pos] = np.nan
        return real(P, x, s, acc, k0, k1, *rest)

    plant._run_segment = poisoned
    with pytest.raises(SimulationFault) as e:
        run_split(plant)
    assert e.value.kind == "nan" and e.value.time_s == pytest.approx(k_poison * 1e-3)
    ev = plant.result().events
    assert ev.shape[0] >= 3 and ev[:, 0].max() <= e.value.time_s < t_ev  # the events before it kept, none after


def test_split_at_1ms_equals_the_fused_kernel():
    """The first 150 s of FTP-75 (launches, eight shifts, lock-up, braking to rest) at a 1 ms tick:
    every accumulator, event and log row equal to the fused kernel's, bit for bit."""
    c, inputs = _compiled("ftp75", 150.0)
    fused = simulate(c)
    split = run_split(Plant(c, tick_s=1e-3, inputs=inputs)).result
    assert fused.events.shape[0] > 20 and np.any(fused.events[:, 1] == 1)  # shifts happened
    np.testing.assert_array_equal(split.acc, fused.acc)
    np.testing.assert_array_equal(split.events, fused.events)
    assert fused.log is not None and split.log is not None
    np.testing.assert_array_equal(split.log, fused.log)
    controller_slots = {X.int_governor, X.req_trq_nm, X.req_trq_governor_nm}  # the controller's, outside the plant
    plant_slots = [i for i in range(len(fused.x)) if i not in controller_slots]
    np.testing.assert_array_equal(split.x[plant_slots], fused.x[plant_slots])


@pytest.mark.slow
def test_split_at_10ms_is_within_half_a_percent_of_hdpt_run():
    """The whole FTP-75 with the controller ticking every 10 ms (the CAN rate of TSC1)."""
    inputs = load_inputs(VEH, cycle="ftp75")
    fused = run(inputs, write_log=False).summary
    split = run_split(Plant.from_files(VEH, cycle="ftp75", tick_s=0.01, log_rate_hz=0)).summary
    assert abs(split["fuel_kg"] / fused["fuel_kg"] - 1) < 0.005
    assert abs(split["shift_count"] - fused["shift_count"]) <= 0.05 * fused["shift_count"]
    assert split["speed_error_rms_mps"] < 1.2 * fused["speed_error_rms_mps"] + 0.01


def test_a_custom_controller_drives_the_plant():
    """A controller of one's own: the reference torque, but never above second gear."""
    plant = Plant.from_files(VEH, cycle="ftp75", tick_s=0.01, log_rate_hz=10)
    ref = ReferenceController(plant)
    gears = set()
    while plant.time_s < 120.0:
        m = plant.measure()
        req = ref.update(m)
        plant.step(Requests(req.trq_engine_nm, gear=min(req.gear or 1, 2), trq_governor_nm=req.trq_governor_nm))
        gears.add(m.gear)
    assert gears == {1, 2}
    out = plant.result()
    assert out.log is not None and out.log[:, LOG.gear].max() == 2
    assert out.duration_s == pytest.approx(120.0)


def test_measurement_names_its_layout_and_round_trips():
    plant = Plant.from_files(VEH, cycle="ftp75")
    m = plant.measure()
    assert isinstance(m, Measurement)
    np.testing.assert_array_equal(m.to_array(), plant.m)
    assert m.time_s == 0.0 and m.gear == 1 and not m.shift_in_process
    assert m.spd_engine_radps == pytest.approx(plant.P.eng.spd_idle_radps)
    assert m.trq_motoring_nm < 0 < m.trq_full_load_nm
    assert plant.m[M.spd_engine] == m.spd_engine_radps


def test_requests_are_checked_and_bad_gears_held():
    plant = Plant.from_files(VEH, cycle="ftp75", tick_s=0.01)
    with pytest.raises(UsageError, match="finite"):
        plant.set_requests(float("nan"), 1)
    plant.set_requests(0.0, 99)  # no such gear: held
    assert plant.s[S.req_gear] == plant.s[S.gear] == 0
    for _ in range(5):
        plant.step(Requests(200.0, gear=0))  # gear 0 (neutral) is not a gear of this box: held too
    assert plant.measure().gear == 1
    with pytest.raises(UsageError, match="whole number"):
        Plant.from_files(VEH, cycle="ftp75", tick_s=0.0015)


def test_stepping_past_the_end_is_a_usage_error():
    c, inputs = _compiled("ftp75", 0.05, log_rate_hz=0.0)
    plant = Plant(c, tick_s=0.01, inputs=inputs)
    ctl = ReferenceController(plant)
    while not plant.done:
        plant.step(ctl.update(plant.measure()))
    assert plant.time_s == pytest.approx(0.05)
    with pytest.raises(UsageError, match="over"):
        plant.step()
    assert plant.finish().summary["duration_s"] == pytest.approx(0.05)


def test_misuse_of_the_api_is_a_usage_error_never_a_silent_wrong_result():
    plant = Plant.from_files(VEH, cycle="ftp75", tick_s=0.01, log_rate_hz=0)
    for bad in (-100, 0, 1.5, True):
        with pytest.raises(UsageError, match="n_ticks"):
            plant.step(None, n_ticks=bad)
    for gear in (2.7, float("nan"), float("inf"), "x"):
        with pytest.raises(UsageError, match="gear|numbers"):
            plant.set_requests(100.0, gear)
    with pytest.raises(UsageError, match="numbers"):
        plant.step(Requests(None))  # type: ignore[arg-type]
    with pytest.raises(UsageError, match="tick"):
        Plant.from_files(VEH, cycle="ftp75", tick_s="fast")  # type: ignore[arg-type]
    with pytest.raises(UsageError, match="step"):
        Plant.from_files(VEH, cycle="ftp75", dt_s=0)
    with pytest.raises(UsageError, match="ReferenceController"):
        ReferenceController(None)  # type: ignore[arg-type]
    with pytest.raises(UsageError, match="tick"):
        ReferenceController(plant, tick_s=float("nan"))
    assert plant.time_s == 0.0  # nothing above moved the clock
    from hdpt.errors import SimulationFault

    with pytest.raises(SimulationFault, match="stall"):
        while True:
            plant.step(Requests(-1e4, gear=1))  # motoring torque at standstill: the engine stalls
    with pytest.raises(UsageError, match="fault"):
        plant.step(Requests(100.0, gear=1))
    with pytest.raises(UsageError, match="fault"):
        plant.finish()
