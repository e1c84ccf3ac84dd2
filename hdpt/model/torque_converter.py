"""Hydrodynamic torque converter (docs/model.md §4, eq 2–6) and optional lock-up clutch."""

from collections import namedtuple

from hdpt._jit import inlined
from hdpt.model.interp import at, segment, segment_hint

ConverterParams = namedtuple(
    "ConverterParams",
    [
        "ratio_axis",  # speed ratio i = ω_t/ω_p, from 0
        "torque_ratio",  # K(i)
        "capacity_nms2",  # C(i) in N·m/(rad/s)², negative for over-run rows
        "has_overrun",  # 1 when the table has rows above i = 1
        "turbine_inertia_kgm2",  # J_1, turbine + gearbox input axis
        "lockup_gear_mask",  # 1 for gears with lock-up allowed (index = gear - 1)
        "lockup_min_ratio",
        "lockup_min_spd_radps",
    ],
)


@inlined
def torques(ratio_axis, torque_ratio, capacity, has_overrun, spd_pump_radps, spd_turbine_radps, hint):
    """Pump torque T_p (load on the engine), turbine torque T_t, the speed ratio and the table index.

    The arrays are ConverterParams' ratio_axis, torque_ratio and capacity_nms2.

    Over-run without table rows above i = 1 uses a mirrored converter (documented extension):
    the turbine drives the pump with torque ratio 1 and capacity C(1/i) on the turbine speed,
    T_p = T_t = −C(1/i)·ω_t², which is continuous at i = 1 when C(1) = 0 and always dissipates.
    """
    w_p = spd_pump_radps if spd_pump_radps > 1e-3 else 1e-3
    ratio = spd_turbine_radps / w_p
    if ratio < 0.0:
        ratio = 0.0
    if ratio > 1.0 and has_overrun == 0:
        i, f = segment(ratio_axis, 1.0 / ratio)
        trq = -at(capacity, i, f) * spd_turbine_radps * spd_turbine_radps
        return trq, trq, ratio, hint
    i, f = segment_hint(ratio_axis, ratio, hint)
    trq_pump = at(capacity, i, f) * w_p * w_p
    return trq_pump, at(torque_ratio, i, f) * trq_pump, ratio, i


@inlined
def torques_pump_slope(ratio_axis, torque_ratio, capacity, has_overrun, spd_pump_radps, spd_turbine_radps, hint):
    """``torques``' T_p and T_t with ∂T_p/∂ω_p at fixed turbine speed, N·m/(rad/s): ω_p·(2C − i·C')
    inside the table, −C'(1/i)·ω_t on the mirrored over-run (the long step's Newton solve of the
    engine speed needs all three; one table look-up gives them)."""
    w_p = spd_pump_radps if spd_pump_radps > 1e-3 else 1e-3
    ratio = spd_turbine_radps / w_p
    if ratio < 0.0:
        ratio = 0.0
    if ratio > 1.0 and has_overrun == 0:
        u = 1.0 / ratio
        i, f = segment(ratio_axis, u)
        trq = -at(capacity, i, f) * spd_turbine_radps * spd_turbine_radps
        inside = u > ratio_axis[0] and u < ratio_axis[ratio_axis.shape[0] - 1]
        dc = (capacity[i + 1] - capacity[i]) / (ratio_axis[i + 1] - ratio_axis[i]) if inside else 0.0
        return trq, trq, -dc * spd_turbine_radps
    i, f = segment_hint(ratio_axis, ratio, hint)
    c = at(capacity, i, f)
    trq_pump = c * w_p * w_p
    inside = ratio > ratio_axis[0] and ratio < ratio_axis[ratio_axis.shape[0] - 1]
    dc = (capacity[i + 1] - capacity[i]) / (ratio_axis[i + 1] - ratio_axis[i]) if inside else 0.0
    return trq_pump, at(torque_ratio, i, f) * trq_pump, w_p * (2.0 * c - ratio * dc)


@inlined
def turbine_torque_slope(ratio_axis, torque_ratio, capacity, has_overrun, spd_pump_radps, spd_turbine_radps):
    """∂T_t/∂ω_t of ``torques`` at fixed pump speed, N·m/(rad/s): ω_p·(K·C)'(i) inside the table,
    C'(1/i)·ω_p − 2·C(1/i)·ω_t on the mirrored over-run; 0 where the speed ratio is clamped at 0.

    Negative where the converter holds the turbine back (the free turbine's stiff mode during a
    shift, docs/model.md §11), which a step may then treat implicitly.
    """
    w_p = spd_pump_radps if spd_pump_radps > 1e-3 else 1e-3
    ratio = spd_turbine_radps / w_p
    if ratio <= 0.0:
        return 0.0
    if ratio > 1.0 and has_overrun == 0:
        u = 1.0 / ratio
        i, f = segment(ratio_axis, u)
        dc = (capacity[i + 1] - capacity[i]) / (ratio_axis[i + 1] - ratio_axis[i])
        return dc * w_p - 2.0 * at(capacity, i, f) * spd_turbine_radps
    if ratio <= ratio_axis[0] or ratio >= ratio_axis[ratio_axis.shape[0] - 1]:
        return 0.0  # the table is clamped there: flat
    i, f = segment(ratio_axis, ratio)
    di = ratio_axis[i + 1] - ratio_axis[i]
    dk = (torque_ratio[i + 1] - torque_ratio[i]) / di
    dc = (capacity[i + 1] - capacity[i]) / di
    return w_p * (dk * at(capacity, i, f) + at(torque_ratio, i, f) * dc)
