"""Engine controller: the throttle table with slope angle α (eq 25–28) and the idle governor."""

from collections import namedtuple

from hdpt._jit import inlined

ControllerParams = namedtuple(
    "ControllerParams",
    [
        "tan_alpha_nms",  # tan α in SI: N·m per rad/s (= tan α [N·m/rpm] × scale × 30/π)
        "spd_max_radps",  # n_max of eq 25: where the 100 % line meets zero torque
        "spd_idle_radps",
        "gov_kp_nms",  # idle governor gain, N·m per rad/s
        "gov_ki_nm",  # N·m per rad
        "gov_max_nm",
    ],
)


@inlined
def throttle_torque(p, pedal, spd_radps):
    """Requested torque T_r of the throttle table before clipping (eq 26 and eq 28, middle)."""
    spd_basic = p.spd_idle_radps + (p.spd_max_radps - p.spd_idle_radps) * pedal
    return p.tan_alpha_nms * (spd_basic - spd_radps)


@inlined
def torque_command(p, pedal, spd_radps, trq_full_nm, trq_motor_nm, gov_int_nm, dt_s):
    """Clipped torque command T_c (eq 28) with the idle governor.

    Returns (T_c, governor torque, new integrator). The governor torque is returned separately
    because it acts without the boost lag of eq 29 (see hdpt.sim.kernel, phase 2).
    """
    trq = throttle_torque(p, pedal, spd_radps)
    if trq > trq_full_nm:
        trq = trq_full_nm
    if trq < trq_motor_nm:
        trq = trq_motor_nm
    err = p.spd_idle_radps - spd_radps
    gov_int_nm += p.gov_ki_nm * err * dt_s
    if gov_int_nm < 0.0:
        gov_int_nm = 0.0
    if gov_int_nm > p.gov_max_nm:
        gov_int_nm = p.gov_max_nm
    trq_gov = p.gov_kp_nms * err + gov_int_nm
    if trq_gov > p.gov_max_nm:
        trq_gov = p.gov_max_nm
    if trq_gov > trq_full_nm:
        trq_gov = trq_full_nm
    if trq_gov < 0.0:
        trq_gov = 0.0
    if trq_gov > 0.0 and trq_gov > trq:  # the governor only ever adds torque below idle
        trq = trq_gov
    return trq, trq_gov, gov_int_nm
