"""Gearbox and clutches: piston dynamics (eq 8–11), friction capacity (eq 12–13), gear losses.

Per-clutch constants sit in one 2-D array ``cl[clutch, CL_*]`` so that the kernel's hot loop
passes plain arrays (no per-field reference counting).
"""

import math
from collections import namedtuple

import numpy as np

from hdpt._jit import compiled

CL_AREA, CL_DAMP, CL_SPRING, CL_PRELOAD, CL_STROKE, CL_TRQ_PER_CLAMP, CL_RATIO_IN, CL_DECAY = range(8)
CL_COLS = 8

# shift types (docs/model.md §8): each has its own on-coming apply profile
ST_POWER_ON_UP, ST_COAST_UP, ST_POWER_ON_DOWN, ST_COAST_DOWN = range(4)
N_SHIFT_TYPES = 4
SHIFT_TYPE_NAMES = ("power_on_upshift", "coast_upshift", "power_on_downshift", "coast_downshift")  # by ST_*
PROFILE_LINE = -1  # a clutch held at line pressure (in gear), not following a profile

GearboxParams = namedtuple(
    "GearboxParams",
    [
        "ratio",  # per gear, input/output speed
        "efficiency",  # per gear
        "clutch_mask",  # [gear, clutch] 1 where the gear engages the clutch
        "cl",  # [clutch, CL_*]: piston area m², flow restriction N·s/m, spring N/m, preload N, stroke m,
        #        μ_d·n_F·R_F (N·m per N of clamp force), torque ratio to the input shaft, exp(−k·dt/B)
        "prof_time_s",  # [shift type, k] on-coming pressure profile, padded beyond its length
        "prof_pressure_pa",
        "prof_len",
        "line_pressure_pa",  # on the engaged clutches once a shift has locked
        "power_on_min_pedal",  # pedal fraction at or above which a shift is power-on
        "apply_delay_s",
        "lock_slip_radps",
        "cos_c3",
        "cos_c4_per_radps",
    ],
)


@compiled
def profile_pressure(prof_t, prof_p, prof_len, c, t_since_s):
    """P_ctrl(t) of profile row c (a shift type): piecewise linear, held at the last value after it ends."""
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


@compiled
def piston_step(cl, c, pressure_pa, pos_m, steps):
    """Flow-limited piston (docs/model.md §5) over ``steps`` fine steps, exactly, between the stops 0 and stroke.

    With m_P/B_O of microseconds the piston is the over-damped limit of eq 10,
    B_O·ẋ = P·A − (F_0 + k·x): first order towards x_eq = (P·A − F_0)/k with time constant B_O/k,
    so x(t+dt) = x_eq + (x − x_eq)·exp(−k·dt/B_O) (``cl[c, CL_DECAY]``, fixed with the fine step; its
    power ``steps`` for a longer one), then clamped at the stops. Stable for any step; the fill time is
    B_O's, not the step's.
    """
    stroke = cl[c, CL_STROKE]
    x_eq = (pressure_pa * cl[c, CL_AREA] - cl[c, CL_PRELOAD]) / cl[c, CL_SPRING]
    if (pos_m >= stroke and x_eq >= stroke) or (pos_m <= 0.0 and x_eq <= 0.0):
        return pos_m  # resting on a stop and pushed into it
    decay = cl[c, CL_DECAY] if steps == 1 else cl[c, CL_DECAY] ** steps
    pos_m = x_eq + (pos_m - x_eq) * decay
    if pos_m >= stroke:
        return stroke
    if pos_m <= 0.0:
        return 0.0
    return pos_m


@compiled
def contact_fraction(cl, c, pressure_pa, pos0_m, pos1_m, steps):
    """The part of a step of ``steps`` fine steps for which the piston rests on the plates: 1 if it was
    there from the start, 0 if it is not at the end, else the time after it touches (from the exact
    solution of ``piston_step``) over the step, so that a bite within a long step is not booked as
    if it had happened at the step's start."""
    stroke = cl[c, CL_STROKE]
    if pos1_m < stroke:
        return 0.0
    if pos0_m >= stroke or steps == 1:
        return 1.0
    x_eq = (pressure_pa * cl[c, CL_AREA] - cl[c, CL_PRELOAD]) / cl[c, CL_SPRING]
    decay = cl[c, CL_DECAY]
    if x_eq <= stroke or pos0_m >= x_eq or decay <= 0.0 or decay >= 1.0:
        return 1.0
    n_touch = math.log((x_eq - stroke) / (x_eq - pos0_m)) / math.log(decay)  # fine steps until contact
    f = 1.0 - n_touch / steps
    return 0.0 if f < 0.0 else (1.0 if f > 1.0 else f)


@compiled
def clamp_force(cl, c, pressure_pa, pos_m):
    """Plate clamp force F_F (eq 11): zero until the piston touches the plates."""
    if pos_m < cl[c, CL_STROKE]:
        return 0.0
    f = pressure_pa * cl[c, CL_AREA] - (cl[c, CL_PRELOAD] + cl[c, CL_SPRING] * cl[c, CL_STROKE])
    return f if f > 0.0 else 0.0


@compiled
def capacity_in_nm(cl, c, clamp_n):
    """Static friction capacity of clutch c referred to the gearbox input shaft (eq 12)."""
    return clamp_n * cl[c, CL_TRQ_PER_CLAMP] / cl[c, CL_RATIO_IN]


@compiled
def slip_factor(c3, c4_per_radps, slip_radps):
    """coS of eq 13 for a slipping clutch: 1 at zero slip, falling to 0.95 + (c3 → 0)."""
    return 0.95 + c3 * np.exp(c4_per_radps * abs(slip_radps))


@compiled
def through(trq_in, spd_in, ratio, eff):
    """Torque out of a ratio stage, losses by power-flow direction (η forwards, 1/η backwards)."""
    if trq_in * spd_in >= 0.0:
        return trq_in * ratio * eff
    return trq_in * ratio / eff
