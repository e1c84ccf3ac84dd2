"""Converter, clutch, road load, driver and gear-loss functions against hand-computed values."""

import math

import numpy as np
import pytest

from hdpt.compile import RPM, converter_capacity_nms2, converter_params, gearbox_params
from hdpt.config.vehicle import TorqueConverter
from hdpt.model.driver import FOOT_BRAKE, FOOT_THROTTLE, DriverParams, pedals
from hdpt.model.gearbox import capacity_in_nm, clamp_force, contact_fraction, piston_step, profile_pressure, slip_factor, through
from hdpt.model.torque_converter import torques, torques_pump_slope, turbine_torque_slope
from hdpt.model.vehicle import VehicleParams, advance, road_load
from tests.conftest import make_vehicle

TC_TABLE = dict(speed_ratio=[0.0, 0.5, 1.0, 1.5], torque_ratio=[2.0, 1.5, 1.0, 1.0])
T_REF = [400.0, 300.0, 0.0, -200.0]


def tc(**kw):
    return TorqueConverter(**{**TC_TABLE, **kw})


def tc_torques(conv, n_pump_rpm, n_turbine_rpm):
    return torques(conv.ratio_axis, conv.torque_ratio, conv.capacity_nms2, conv.has_overrun, n_pump_rpm * RPM, n_turbine_rpm * RPM, 0)


def _params(spec):
    from hdpt.model.torque_converter import ConverterParams

    cap = converter_capacity_nms2(spec)
    return ConverterParams(np.array(spec.speed_ratio), np.array(spec.torque_ratio), cap, int(spec.speed_ratio[-1] > 1), 0.5, np.zeros(4, np.int64), 2.0, 1e9)


def test_converter_torque_at_known_ratio():
    conv = _params(tc(capacity_form="reference_torque", input_torque_at_reference_nm=T_REF, reference_speed_rpm=1000.0))
    # n_p = 2000 rpm, n_t = 1000 rpm: i = 0.5, T_p = 300 N·m × (2000/1000)² = 1200 N·m, T_t = 1.5 × T_p
    t_p, t_t, i, _ = tc_torques(conv, 2000, 1000)
    assert i == pytest.approx(0.5)
    assert t_p == pytest.approx(1200.0)
    assert t_t == pytest.approx(1800.0)
    # over-run row: i = 1.25 interpolates T_ref = −100 N·m; at n_p = 1000 rpm T_p = −100, T_t = −100
    t_p, t_t, i, _ = tc_torques(conv, 1000, 1250)
    assert (t_p, t_t) == (pytest.approx(-100.0), pytest.approx(-100.0))


@pytest.mark.parametrize("table", ["with_overrun_rows", "mirrored"])
def test_converter_slopes_are_the_derivatives_of_its_torques(table):
    """``turbine_torque_slope`` and ``torques_pump_slope`` against central differences of ``torques``
    away from the table's knots, in drive, coupling and over-run (mutation: a dropped product-rule
    term, or the mirrored branch's sign, fails it)."""
    if table == "mirrored":
        three = dict(speed_ratio=[0.0, 0.5, 1.0], torque_ratio=[2.0, 1.5, 1.0])
        spec = tc(capacity_form="reference_torque", input_torque_at_reference_nm=T_REF[:3], reference_speed_rpm=1000.0, **three)
    else:
        spec = tc(capacity_form="reference_torque", input_torque_at_reference_nm=T_REF, reference_speed_rpm=1000.0)
    conv = _params(spec)
    args = (conv.ratio_axis, conv.torque_ratio, conv.capacity_nms2, conv.has_overrun)
    h = 1e-5
    for w_p, w_t in ((150.0, 30.0), (150.0, 110.0), (100.0, 130.0), (80.0, 150.0), (120.0, 80.0)):
        d_t = (torques(*args, w_p, w_t + h, 0)[1] - torques(*args, w_p, w_t - h, 0)[1]) / (2 * h)
        d_p = (torques(*args, w_p + h, w_t, 0)[0] - torques(*args, w_p - h, w_t, 0)[0]) / (2 * h)
        assert turbine_torque_slope(*args, w_p, w_t) == pytest.approx(d_t, rel=1e-6, abs=1e-9), (w_p, w_t)
        t_p, t_t, slope = torques_pump_slope(*args, w_p, w_t, 0)
        assert (t_p, t_t) == torques(*args, w_p, w_t, 0)[:2]
        assert slope == pytest.approx(d_p, rel=1e-6, abs=1e-9), (w_p, w_t)


def test_three_capacity_forms_agree():
    ref = converter_capacity_nms2(
        tc(
            capacity_form="reference_torque",
            input_torque_at_reference_nm=[400.0, 300.0, 10.0, 0.0],
            speed_ratio=[0.0, 0.5, 0.9, 1.0],
            torque_ratio=[2.0, 1.5, 1.05, 1.0],
        )
    )
    kf = [1000 / math.sqrt(t) for t in T_REF[:2]] + [1000 / math.sqrt(10.0)]
    k_form = converter_capacity_nms2(tc(capacity_form="k_factor", k_factor_rpm_per_sqrt_nm=kf, speed_ratio=[0.0, 0.5, 0.9], torque_ratio=[2.0, 1.5, 1.05]))
    assert k_form == pytest.approx(ref[:3], rel=1e-12)
    rho, d = 860.0, 0.4
    lam = [t / (rho * 9.81 * 1000.0**2 * d**5) for t in (400.0, 300.0, 10.0)]  # T = λ ρ g n² D⁵, n in rpm
    pf = converter_capacity_nms2(
        tc(
            capacity_form="performance_factor",
            performance_factor=lam,
            oil_density_kg_per_m3=rho,
            diameter_m=d,
            speed_ratio=[0.0, 0.5, 0.9],
            torque_ratio=[2.0, 1.5, 1.05],
        )
    )
    assert pf == pytest.approx(ref[:3], rel=1e-12)


def test_overrun_without_rows_mirrors_and_dissipates():
    conv = _params(
        tc(capacity_form="reference_torque", input_torque_at_reference_nm=[400.0, 300.0, 0.0], speed_ratio=[0.0, 0.5, 1.0], torque_ratio=[2.0, 1.5, 1.0])
    )
    # i = 2: T_p = T_t = −C(1/i)·ω_t², C(0.5) = 300 N·m at 1000 rpm; ω_t = 2000 rpm
    t_p, t_t, i, _ = tc_torques(conv, 1000, 2000)
    assert i == pytest.approx(2.0)
    assert t_p == pytest.approx(-1200.0) and t_t == pytest.approx(-1200.0)
    loss = t_p * 1000 * RPM - t_t * 2000 * RPM
    assert loss > 0


@pytest.mark.parametrize(
    "bad, msg",
    [
        (dict(torque_ratio=[2.0, 2.1, 1.0, 1.0]), "efficiency K·i = 1.0500 exceeds 1"),
        (dict(speed_ratio=[0.0, 0.6, 0.5, 1.5]), "strictly increasing"),
        (dict(input_torque_at_reference_nm=[400.0, 300.0, 0.0, 50.0]), "over-run capacity must be <= 0"),
        # every row is fine, but K rises from 0.95 at coupling: K·i < 1 just above i = 1 creates energy
        (dict(torque_ratio=[2.0, 1.5, 0.95, 1.0]), r"interpolated curve creates energy: efficiency K·i = 0\.9\d+ is below 1"),
    ],
)
def test_converter_table_rejected(bad, msg):
    with pytest.raises(ValueError, match=msg):
        tc(**{"capacity_form": "reference_torque", "input_torque_at_reference_nm": T_REF, **bad})


def test_clutch_capacity_eq12():
    gb = gearbox_params(make_vehicle(), 1e-3)
    c = 3  # C1 of hd16t: area 0.025 m², preload 2500 N, 2e5 N/m × 2 mm, μ 0.12, 16 surfaces, R 0.14 m, ratio 2
    p_pa = 13e5
    clamp = clamp_force(gb.cl, c, p_pa, 0.002)
    assert clamp == pytest.approx(13e5 * 0.025 - (2500 + 2e5 * 0.002))  # 29,600 N (eq 11)
    assert capacity_in_nm(gb.cl, c, clamp) == pytest.approx(0.12 * 29600 * 16 * 0.14 / 2.0)  # eq 12 / ratio
    assert clamp_force(gb.cl, c, p_pa, 0.0019) == 0.0  # plates not yet touched: no torque
    assert slip_factor(0.05, -0.01 / RPM, 0.0) == pytest.approx(1.0)
    assert slip_factor(0.05, -0.01 / RPM, 1e4) == pytest.approx(0.95)


def _fill(dt_s, pressure_pa, steps, x=0.0):
    gb = gearbox_params(make_vehicle(), dt_s)
    out = []
    for _ in range(steps):
        x = piston_step(gb.cl, 0, pressure_pa, x, 1)
        out.append(x)
    return np.array(out)


def test_a_piston_step_of_several_fine_steps_is_exact():
    gb = gearbox_params(make_vehicle(), 1e-3)
    one = _fill(1e-3, 2.5e5, 7, x=0.0005)[-1]
    assert piston_step(gb.cl, 0, 2.5e5, 0.0005, 7) == pytest.approx(one, rel=1e-12)
    assert piston_step(gb.cl, 0, 2.5e5, 0.0005, 400) == 0.002  # clamped at the plates


def test_a_bite_within_a_long_step_counts_from_the_touch():
    """``contact_fraction``: the piston of hd16t's test clutch at 2.5 bar touches after 0.1585 s (the
    hand computation below); a 20 ms step from 0.15 s has it on the plates for the last 11.5 ms."""
    gb = gearbox_params(make_vehicle(), 1e-3)
    x = _fill(1e-3, 2.5e5, 150)[-1]  # 0.15 s into the fill
    x1 = piston_step(gb.cl, 0, 2.5e5, x, 20)
    assert x1 == 0.002
    t_touch = 1.405 * math.log(18.75 / 16.75)
    assert contact_fraction(gb.cl, 0, 2.5e5, x, x1, 20) == pytest.approx((0.17 - t_touch) / 0.02, rel=2e-3)
    assert contact_fraction(gb.cl, 0, 2.5e5, 0.002, 0.002, 20) == 1.0  # on the plates all along
    assert contact_fraction(gb.cl, 0, 2.5e5, x, piston_step(gb.cl, 0, 2.5e5, x, 2), 2) == 0.0  # not there yet


def test_flow_limited_piston_fills_in_the_hand_computed_time_and_returns():
    # hd16t's CL: B = 281,000 N·s/m, k = 2e5 N/m, preload 2500 N, A = 0.025 m², stroke 2 mm. At 2.5 bar,
    # x_eq = (2.5e5·0.025 − 2500)/2e5 = 18.75 mm and τ = B/k = 1.405 s, so the stroke takes
    # τ·ln(18.75/16.75) = 0.1585 s; back at 0 bar, x_eq = −12.5 mm: τ·ln(14.5/12.5) = 0.2085 s
    x = _fill(1e-3, 2.5e5, 400)
    t_fill = (np.argmax(x >= 0.002) + 1) * 1e-3
    assert t_fill == pytest.approx(1.405 * math.log(18.75 / 16.75), abs=1.5e-3)
    assert x[49] == pytest.approx(0.01875 * (1 - math.exp(-0.05 / 1.405)), rel=1e-9)  # the exact solution
    assert np.all(np.diff(x) >= 0) and x[-1] == 0.002  # held at the plates
    back = _fill(1e-3, 0.0, 400, x=0.002)
    t_back = (np.argmax(back <= 0.0) + 1) * 1e-3
    assert t_back == pytest.approx(1.405 * math.log(14.5 / 12.5), abs=1.5e-3)
    assert back[-1] == 0.0


def test_piston_is_exact_for_any_step():
    # the step only samples the exact solution: 5 steps of 10 ms land where 50 steps of 1 ms do
    assert _fill(1e-2, 2.5e5, 5)[-1] == pytest.approx(_fill(1e-3, 2.5e5, 50)[-1], rel=1e-9)
    assert _fill(0.1, 2.5e5, 2)[-1] == 0.002  # a step longer than the fill cannot overshoot the stop


def test_shift_type_profiles():
    gb = gearbox_params(make_vehicle(), 1e-3)
    from hdpt.model.gearbox import ST_COAST_DOWN, ST_POWER_ON_UP

    # power-on upshift: 2.5 bar fill for 0.16 s, then 3 → 7 bar over 0.17–0.8 s, held after
    assert profile_pressure(gb.prof_time_s, gb.prof_pressure_pa, gb.prof_len, ST_POWER_ON_UP, 0.1) == pytest.approx(2.5e5)
    assert profile_pressure(gb.prof_time_s, gb.prof_pressure_pa, gb.prof_len, ST_POWER_ON_UP, 0.485) == pytest.approx(5e5)
    assert profile_pressure(gb.prof_time_s, gb.prof_pressure_pa, gb.prof_len, ST_POWER_ON_UP, 5.0) == pytest.approx(7e5)
    # coast downshift: same fill, then a low, slow ramp 1.5 → 3.5 bar
    assert profile_pressure(gb.prof_time_s, gb.prof_pressure_pa, gb.prof_len, ST_COAST_DOWN, 0.17) == pytest.approx(1.5e5)
    assert profile_pressure(gb.prof_time_s, gb.prof_pressure_pa, gb.prof_len, ST_COAST_DOWN, 5.0) == pytest.approx(3.5e5)
    assert gb.line_pressure_pa == 13e5


def test_power_flow_aware_efficiency():
    assert through(100.0, 10.0, 3.0, 0.9) == pytest.approx(270.0)  # driving: T·i·η
    assert through(-100.0, 10.0, 3.0, 0.9) == pytest.approx(-100.0 * 3.0 / 0.9)  # coasting: T·i/η


VEH = VehicleParams(16000.0, 0.007, 5.6, 1.188, 0.488, 38.0, 94176.0, 9.81, 3.9, 0.97)


def test_road_load_hand_computed():
    f_g, f_r, f_a = road_load(VEH, 20.0, 0.0, 1.0)
    assert f_a == pytest.approx(0.5 * 1.188 * 5.6 * 400)  # 1330.56 N
    assert f_r == pytest.approx(16000 * 9.81 * 0.007)  # 1098.72 N
    assert f_g == 0.0
    th = math.atan(0.05)
    f_g, f_r, _ = road_load(VEH, 20.0, math.sin(th), math.cos(th))
    assert f_g == pytest.approx(16000 * 9.81 * 0.05 / math.sqrt(1 + 0.05**2))  # 7838.2 N
    assert f_r == pytest.approx(16000 * 9.81 * 0.007 / math.sqrt(1 + 0.05**2))


def test_friction_never_moves_a_stopped_vehicle():
    # stopped, brake and rolling resistance larger than the drive force: stays put
    assert advance(0.0, 500.0, 2000.0, 16000.0, 1e-3) == (0.0, 500.0)
    # moving slowly with strong braking: stops exactly at zero, never reverses
    v, fric = advance(0.001, 0.0, 50000.0, 16000.0, 1e-3)
    assert v == 0.0 and 0 < fric < 50000.0
    # only a drive force above friction (here a grade pulling back) moves it
    v, _ = advance(0.0, -3000.0, 2000.0, 16000.0, 1e-3)
    assert v == pytest.approx(-1000.0 / 16000.0 * 1e-3)
    # a grade alone stops it within the step: friction does no (negative) work, the vehicle rests
    assert advance(0.001, -50000.0, 100.0, 16000.0, 1e-3) == (0.0, 0.0)


# gains, preview 0, feed-forward 0, standstill brake 0.3 below 0.1 m/s, pedal rates 100 /s, band 0.05, hill hold
DRV = DriverParams(0.6, 0.15, 0.4, 0.1, 0.0, 0.0, 0.3, 0.1, 100.0, 100.0, 0.05, 1)
DT = 1e-3


def test_pi_driver_hand_computed_and_antiwindup():
    thr, brk, integ, foot = pedals(DRV, 11.0, 0.0, 10.0, 0.0, FOOT_THROTTLE, 0.0, 0.0, DT)  # error 1 m/s
    assert integ == pytest.approx(0.15 * 1.0 * DT)
    assert thr == pytest.approx(0.1) and brk == 0.0 and foot == FOOT_THROTTLE  # 0.6 + integ, rate-limited to 100/s
    thr, _, integ, _ = pedals(DRV, 11.0, 0.0, 10.0, integ, FOOT_THROTTLE, 0.6, 0.0, DT)
    assert thr == pytest.approx(0.6 + 2 * 0.15e-3)
    # large error: the throttle saturates and the integrator does not wind up
    integ, thr = 0.0, 0.0
    for _ in range(5000):
        thr, brk, integ, foot = pedals(DRV, 30.0, 0.0, 10.0, integ, FOOT_THROTTLE, thr, 0.0, DT)
    assert thr == 1.0 and integ == 0.0


def test_hand_over_has_hysteresis_and_no_jump():
    # slightly too fast: demand −0.03, inside the band: the truck coasts, the foot stays on the accelerator
    thr, brk, integ, foot = pedals(DRV, 10.0, 0.0, 10.05, 0.0, FOOT_THROTTLE, 0.0, 0.0, DT)
    assert (thr, brk, foot) == (0.0, 0.0, FOOT_THROTTLE)
    # demand −0.06 < −band: the foot moves to the brake and the demand carries over unchanged
    err = -0.1
    integ0 = 0.6 * 0.1 - 0.06 - 0.15 * err * DT  # so that u = 0.6·err + integ after integrating = −0.06
    thr, brk, integ, foot = pedals(DRV, 10.0, 0.0, 10.1, integ0, FOOT_THROTTLE, 0.0, 0.0, DT)
    assert foot == FOOT_BRAKE and thr == 0.0 and brk == pytest.approx(0.06)
    assert 0.4 * err + integ == pytest.approx(-0.06)  # bumpless: the brake gains see the same demand
    # a demand back above −band but below +band keeps the foot on the brake (now released): no chatter
    thr, brk, integ, foot = pedals(DRV, 10.0, 0.0, 10.0, 0.03, FOOT_BRAKE, 0.0, brk, DT)
    assert foot == FOOT_BRAKE and thr == 0.0 and brk == 0.0


def test_pedals_move_at_finite_rates_and_one_at_a_time():
    slow = DRV._replace(thr_rate_per_s=2.0, brk_rate_per_s=4.0)
    thr, brk, _, _ = pedals(slow, 20.0, 0.0, 10.0, 0.0, FOOT_THROTTLE, 0.5, 0.0, DT)
    assert thr == pytest.approx(0.502)
    # wanting throttle while the brake is still pressed: the brake is released first
    thr, brk, _, foot = pedals(slow, 20.0, 0.0, 10.0, 0.0, FOOT_BRAKE, 0.0, 0.2, DT)
    assert foot == FOOT_THROTTLE and thr == 0.0 and brk == pytest.approx(0.196)


def test_holds_the_brake_at_a_stop():
    thr, brk, _, foot = pedals(DRV, 0.0, 0.0, 0.05, 0.3, FOOT_THROTTLE, 0.0, 0.0, DT)
    assert (thr, foot) == (0.0, FOOT_BRAKE) and brk == pytest.approx(0.1)  # towards 0.3 at 100 /s
    thr, brk, _, _ = pedals(DRV, 0.0, 0.0, 0.0, 0.0, FOOT_BRAKE, 0.0, 0.3, DT)
    assert (thr, brk) == (0.0, 0.3)


@pytest.mark.parametrize("err", np.linspace(-5, 5, 41))
@pytest.mark.parametrize("foot", [FOOT_THROTTLE, FOOT_BRAKE])
def test_never_both_pedals(err, foot):
    for thr0, brk0 in ((0.2, 0.0), (0.0, 0.2), (0.0, 0.0)):
        thr, brk, _, _ = pedals(DRV, 10.0 + err, 0.0, 10.0, 0.2, foot, thr0, brk0, DT)
        assert thr * brk == 0.0 and 0.0 <= thr <= 1.0 and 0.0 <= brk <= 1.0


def test_converter_params_from_shipped_vehicle_scale_stall():
    v = make_vehicle()
    c = converter_params(v)
    # capacity at stall: 1,550 rpm full-throttle stall means C(0)·ω² = T_full(1550 rpm)
    t_full = np.interp(1550.0, v.engine.full_load.speed_rpm, v.engine.full_load.torque_nm)
    assert c.capacity_nms2[0] * (1550 * RPM) ** 2 == pytest.approx(t_full, rel=1e-4)
