"""What the kernel runs on: the flat SI parameters of one run, and the limits of its step.

``SimParams`` is the one argument the kernel reads its configuration from (numba compiles the
named tuple's fields as constants of their types). ``hdpt.compile`` builds it from validated
configuration; nothing here knows of files.
"""

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass

import numpy as np

SimParams = namedtuple(
    "SimParams",
    [
        "eng",
        "ctl",
        "tc",
        "gb",
        "veh",
        "drv",
        "sch",
        "cyc_t_s",
        "cyc_v_mps",
        "cyc_grade",
        "cyc_sin",
        "cyc_cos",
        "env_t0_s",
        "env_dt_s",
        "env_lo_mps",
        "env_hi_mps",  # ±2 mph / ±1 s trace tolerance band
        "dt_s",
        "t0_s",
        "log_every",
        "lockup_enabled",
        "strict_map",  # 1: leaving the fuel map's grid is a fault, not a reported clamp
        "adaptive",  # 1: adaptive (multirate) stepping
        "coarse_steps",  # adaptive: a long step spans this many fine steps dt_s
        "busy_steps",  # adaptive: while anything fast happens, a step spans this many fine steps (explicit, as the fine step)
        "external",  # 1: the controller is outside the kernel (hdpt.plant): torque and gear come as requests
    ],
)


@dataclass(frozen=True)
class Compiled:
    params: SimParams
    n_steps: int
    clutch_names: tuple[str, ...]
    gear_count: int


@dataclass(frozen=True)
class StepLimit:
    parameter: str
    max_dt_s: float
    why: str


def step_limits(P: SimParams) -> list[StepLimit]:
    """Largest stable explicit step of each fast mode (docs/model.md §11).

    The clutch pistons are integrated exactly (flow-limited, first order), so they set no limit.
    """
    out = []
    tau_min = float(np.min(P.eng.tau_s))
    out.append(StepLimit("engine.torque_time_constant", tau_min, f"smallest torque lag τ = {tau_min:g} s"))
    lam_e, lam_t = converter_stiffness(P)
    out.append(StepLimit("engine.inertia_kgm2", _explicit_limit(lam_e), f"converter load on the engine, |∂T_p/∂ω_p| / J_e up to {lam_e:.3g} 1/s"))
    out.append(
        StepLimit(
            "torque_converter.turbine_inertia_kgm2",
            _explicit_limit(lam_t),
            f"converter torque on the free turbine during a shift, |∂T_t/∂ω_t| / J_1 up to {lam_t:.3g} 1/s",
        )
    )
    return out


def _explicit_limit(lam: float) -> float:
    """The step for a mode of rate ``lam`` (1/s): STEP_MARGIN × explicit Euler's bound 2/λ; none for a mode
    of rate 0 (a converter that carries nothing)."""
    return 2.0 / lam * STEP_MARGIN if lam > 0 else math.inf


DT_LONG_S = 0.05  # adaptive stepping's default long step (bench/bench_kernel.py measures the trade-off)
STEP_MARGIN = 0.5  # a step at half the explicit Euler stability bound 2/λ


def converter_stiffness(P: SimParams, n: int = 2001) -> tuple[float, float]:
    """Largest |∂T_p/∂ω_p|/J_e and |∂T_t/∂ω_t|/J_1 of the converter over the speeds it can meet.

    T_p = C(i)·ω_p², T_t = K(i)·C(i)·ω_p² with i = ω_t/ω_p, so ∂T_p/∂ω_p = ω_p·(2C − i·C') and
    ∂T_t/∂ω_t = ω_p·(KC)'. Neither shaft runs above high idle (the shift controller keeps the
    input there), so ω_p ≤ ω_max·min(1, 1/i).
    """
    tc = P.tc
    i = np.linspace(0.0, float(tc.ratio_axis[-1]), n)
    c = np.interp(i, tc.ratio_axis, tc.capacity_nms2)
    kc = np.interp(i, tc.ratio_axis, tc.torque_ratio * tc.capacity_nms2)
    dc = np.gradient(c, i)
    dkc = np.gradient(kc, i)
    w_p = P.eng.spd_max_radps * np.minimum(1.0, 1.0 / np.maximum(i, 1e-9))
    lam_e = float(np.max(np.abs(w_p * (2 * c - i * dc)))) / P.eng.inertia_kgm2
    lam_t = float(np.max(np.abs(w_p * dkc))) / tc.turbine_inertia_kgm2
    return lam_e, lam_t
