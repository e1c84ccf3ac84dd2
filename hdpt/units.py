"""Engineering units at hdpt's boundaries: the YAML files, the plots and the summary.

Inside, hdpt computes in SI (rad/s, m/s, Pa, W, J, kg, s, fractions). Each constant is the SI
value of one unit, as in ``scipy.constants`` (``v_mps = v_mph * MPH``, ``v_mph = v_mps / MPH``);
each function converts one way. The functions compute exactly as the code they replaced did
(``n * π / 30``, ``v / 3.6``, ``x / 100``): they give the same bits, and agree with multiplying
by the constant to within a rounding. They take floats or numpy arrays.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, TypeVar

if TYPE_CHECKING:
    import numpy as np

X = TypeVar("X", float, "np.ndarray")

# ----------------------------------------------------------------------------- SI value of one unit

RPM = math.pi / 30.0  # rad/s: one revolution per minute
MPH = 0.44704  # m/s: one mile (1609.344 m, exact) per hour
KMH = 1.0 / 3.6  # m/s
BAR = 1e5  # Pa
KW = 1e3  # W
KWH = 3.6e6  # J
PERCENT = 0.01  # fraction
DEGREE = math.pi / 180.0  # rad (math.radians multiplies by this)
HOUR = 3600.0  # s
MS = 1e-3  # s
KM = 1e3  # m
GRAM = 1e-3  # kg
G_PER_KWH = GRAM / KWH  # kg/J: brake-specific fuel consumption

# ratios of non-SI units to each other, exact by definition
KM_PER_MILE = 1.609344
L_PER_US_GALLON = 3.785411784  # 231 in³


# ----------------------------------------------------------------------------- conversions


def rpm_to_radps(n: X) -> X:
    return n * math.pi / 30.0


def radps_to_rpm(w: X) -> X:
    return w * 30.0 / math.pi


def mph_to_mps(v: X) -> X:
    return v * MPH


def mps_to_mph(v: X) -> X:
    return v / MPH


def kmh_to_mps(v: X) -> X:
    return v / 3.6


def mps_to_kmh(v: X) -> X:
    return v * 3.6


def bar_to_pa(p: X) -> X:
    return p * BAR


def pa_to_bar(p: X) -> X:
    return p / BAR


def kw_to_w(p: X) -> X:
    return p * KW


def w_to_kw(p: X) -> X:
    return p / KW


def j_to_kj(e: X) -> X:
    return e / 1000.0


def j_to_kwh(e: X) -> X:
    return e / KWH


def kwh_to_j(e: X) -> X:
    return e * KWH


def pct_to_frac(x: X) -> X:
    return x / 100.0


def frac_to_pct(x: X) -> X:
    return x * 100.0


def deg_to_rad(a: X) -> X:
    return a * DEGREE


def rad_to_deg(a: X) -> X:
    return a * (180.0 / math.pi)


def per_s_to_per_h(rate: X) -> X:
    """A rate per second as a rate per hour (fuel kg/s to kg/h)."""
    return rate * HOUR


def per_h_to_per_s(rate: X) -> X:
    return rate / HOUR


def s_to_ms(t: X) -> X:
    return t * 1e3


def ms_to_s(t: X) -> X:
    return t / 1e3


def m_to_km(d: X) -> X:
    return d / KM


def km_to_m(d: X) -> X:
    return d * KM


def kg_to_g(m: X) -> X:
    return m * 1000.0


def g_to_kg(m: X) -> X:
    return m / 1000.0


def g_per_kwh_to_kg_per_j(b: X) -> X:
    return b * G_PER_KWH


def kg_per_j_to_g_per_kwh(b: X) -> X:
    return b / G_PER_KWH


def km_to_miles(d: X) -> X:
    return d / KM_PER_MILE


def l_to_us_gallons(v: X) -> X:
    return v / L_PER_US_GALLON
