"""Throttle table with slope angle α (docs/model.md, eq 25–28), checked against hand-computed values."""

import math

import pytest

from hdpt.compile import RPM, controller_params, throttle_n_max_rpm
from hdpt.model.engine_control import throttle_torque, torque_command
from tests.conftest import make_vehicle

# A simple full-load curve: peak torque 1500 N·m at 1000 rpm, rated point 1200 N·m at 2000 rpm
# (power 251.3 kW, the curve's maximum), high idle 2400 rpm.
FL_RPM = [600.0, 1000.0, 2000.0, 2400.0]
FL_NM = [1000.0, 1500.0, 1200.0, 0.0]


def simple_vehicle(alpha_deg, scale=1.0):
    def change(d):
        e = d["engine"]
        e["full_load"] = {"speed_rpm": FL_RPM, "torque_nm": FL_NM}
        e["rated_speed_rpm"] = 2000.0
        e["rated_power_kw"] = 1200 * 2000 * math.pi / 30 / 1000
        d["engine_controller"]["alpha_deg"] = alpha_deg
        d["engine_controller"]["alpha_scale_nm_per_rpm"] = scale

    return make_vehicle(change)


@pytest.mark.parametrize(
    "alpha_deg, n_max_rpm",
    [
        # eq 25: n_max = max(n_Tmax + T_max/tan α, n_P + T_P/tan α)
        (10.0, 1000 + 1500 / math.tan(math.radians(10))),  # 9506.8: the peak-torque branch
        (45.0, 2000 + 1200 / 1.0),  # 3200: the rated-power branch
        (80.0, 2000 + 1200 / math.tan(math.radians(80))),  # 2211.6
    ],
)
def test_eq25_n_max(alpha_deg, n_max_rpm):
    assert throttle_n_max_rpm(simple_vehicle(alpha_deg)) == pytest.approx(n_max_rpm, rel=1e-12)


def test_alpha_scale_acts_like_a_steeper_slope():
    # tan α is read in N·m/rpm times the scale: α = 45° with scale 2 has slope 2 N·m/rpm
    assert throttle_n_max_rpm(simple_vehicle(45.0, scale=2.0)) == pytest.approx(2000 + 1200 / 2.0)


@pytest.mark.parametrize(
    "alpha_deg, pedal, n_rpm",
    [(10.0, 0.3, 900.0), (45.0, 0.5, 1000.0), (45.0, 1.0, 3000.0), (80.0, 0.2, 700.0), (65.0, 0.0, 1500.0)],
)
def test_eq26_eq28_requested_torque(alpha_deg, pedal, n_rpm):
    v = simple_vehicle(alpha_deg)
    p = controller_params(v)
    tan_a = math.tan(math.radians(alpha_deg))
    n_max = throttle_n_max_rpm(v)
    n_basic = 600 + (n_max - 600) * pedal  # eq 26
    expected = tan_a * (n_basic - n_rpm)  # eq 28 middle
    assert throttle_torque(p, pedal, n_rpm * RPM) == pytest.approx(expected, rel=1e-9)


def test_eq28_clipping_and_full_pedal_line_covers_both_points():
    v = simple_vehicle(45.0)
    p = controller_params(v)
    # at full pedal the 100 % line passes on or above the peak-torque and the rated point
    assert throttle_torque(p, 1.0, 1000 * RPM) >= 1500 - 1e-9
    assert throttle_torque(p, 1.0, 2000 * RPM) == pytest.approx(1200, rel=1e-9)
    # clipped to full load above, to motoring below (governor off: speed above idle)
    t, gov, _ = torque_command(p, 1.0, 1000 * RPM, 1500.0, -100.0, 0.0, 1e-3)
    assert t == 1500.0 and gov == 0.0
    t, _, _ = torque_command(p, 0.0, 2000 * RPM, 1200.0, -150.0, 0.0, 1e-3)
    assert t == -150.0  # 1 N·m/rpm × (600 − 2000) = −1400, clipped to motoring


def test_idle_governor_adds_torque_below_idle_only():
    v = simple_vehicle(5.0)
    g = v.engine_controller.idle_governor
    p = controller_params(v)
    _, gov_above, integ = torque_command(p, 0.0, 700 * RPM, 1000.0, -80.0, 0.0, 1e-3)
    assert gov_above == 0.0 and integ == 0.0
    # 50 rpm below idle: P part = kp × 50 rpm, I part = ki × 50 rpm × dt after one step
    t, gov, integ = torque_command(p, 0.0, 550 * RPM, 1000.0, -80.0, 0.0, 1e-3)
    assert integ == pytest.approx(g.ki_nm_per_rpm_s * 50 * 1e-3)
    assert gov == pytest.approx(min(g.kp_nm_per_rpm * 50 + integ, g.max_torque_nm))
    assert t == pytest.approx(gov)
