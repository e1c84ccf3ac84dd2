"""Gearbox and clutches: piston dynamics (eq 8–11), friction capacity (eq 12–13), gear losses.

Per-clutch constants sit in one 2-D array ``cl[clutch, CL_*]`` so that the kernel's hot loop
passes plain arrays (no per-field reference counting).
"""

from collections import namedtuple

import numpy as np
from numba import njit

CL_AREA, CL_MASS, CL_DAMP, CL_SPRING, CL_PRELOAD, CL_STROKE, CL_TRQ_PER_CLAMP, CL_RATIO_IN = range(8)
CL_COLS = 8

GearboxParams = namedtuple(
    "GearboxParams",
    [
        "ratio",  # per gear, input/output speed
        "efficiency",  # per gear
        "clutch_mask",  # [gear, clutch] 1 where the gear engages the clutch
        "cl",  # [clutch, CL_*]: piston area m², mass kg, damping N·s/m, spring N/m, preload N,
        #        stroke m, μ_d·n_F·R_F (N·m per N of clamp force), torque ratio to the input shaft
        "prof_time_s",  # [clutch, k] pressure profile, padded beyond its length
        "prof_pressure_pa",
        "prof_len",
        "apply_delay_s",
        "lock_slip_radps",
        "cos_c3",
        "cos_c4_per_radps",
    ],
)


@njit(cache=True, _nrt=False)
def profile_pressure(prof_t, prof_p, prof_len, c, t_since_s):
    """P_ctrl(t) of clutch c: piecewise linear, held at the last value after the profile ends."""
    n = prof_len[c]
    if t_since_s >= prof_t[c, n - 1]:
        return prof_p[c, n - 1]
    if t_since_s <= prof_t[c, 0]:
        return prof_p[c, 0]
    i = 0
    while prof_t[c, i + 1] <= t_since_s:
        i += 1
    f = (t_since_s - prof_t[c, i]) / (prof_t[c, i + 1] - prof_t[c, i])
    return prof_p[c, i] + f * (prof_p[c, i + 1] - prof_p[c, i])


@njit(cache=True, _nrt=False)
def piston_step(cl, c, pressure_pa, pos_m, vel_mps, dt_s):
    """One semi-implicit Euler step of m ẍ + B ẋ = F_O − F_S between the hard stops 0 and stroke."""
    force = pressure_pa * cl[c, CL_AREA] - (cl[c, CL_PRELOAD] + cl[c, CL_SPRING] * pos_m)
    stroke = cl[c, CL_STROKE]
    if vel_mps == 0.0 and ((pos_m >= stroke and force >= 0.0) or (pos_m <= 0.0 and force <= 0.0)):
        return pos_m, 0.0  # resting on a stop and pushed into it
    acc = (force - cl[c, CL_DAMP] * vel_mps) / cl[c, CL_MASS]
    vel_mps += acc * dt_s
    pos_m += vel_mps * dt_s
    if pos_m >= stroke:
        return stroke, 0.0
    if pos_m <= 0.0:
        return 0.0, 0.0
    return pos_m, vel_mps


@njit(cache=True, _nrt=False)
def clamp_force(cl, c, pressure_pa, pos_m):
    """Plate clamp force F_F (eq 11): zero until the piston touches the plates."""
    if pos_m < cl[c, CL_STROKE]:
        return 0.0
    f = pressure_pa * cl[c, CL_AREA] - (cl[c, CL_PRELOAD] + cl[c, CL_SPRING] * cl[c, CL_STROKE])
    return f if f > 0.0 else 0.0


@njit(cache=True, _nrt=False)
def capacity_in_nm(cl, c, clamp_n):
    """Static friction capacity of clutch c referred to the gearbox input shaft (eq 12)."""
    return clamp_n * cl[c, CL_TRQ_PER_CLAMP] / cl[c, CL_RATIO_IN]


@njit(cache=True, _nrt=False)
def slip_factor(c3, c4_per_radps, slip_radps):
    """coS of eq 13 for a slipping clutch: 1 at zero slip, falling to 0.95 + (c3 → 0)."""
    return 0.95 + c3 * np.exp(c4_per_radps * abs(slip_radps))


@njit(cache=True, _nrt=False)
def through(trq_in, spd_in, ratio, eff):
    """Torque out of a ratio stage, losses by power-flow direction (η forwards, 1/η backwards)."""
    if trq_in * spd_in >= 0.0:
        return trq_in * ratio * eff
    return trq_in * ratio / eff
