"""PI driver with anti-windup on accelerator and brake, never both at once (MODEL.md §7, eq 24)."""

from collections import namedtuple

from numba import njit

DriverParams = namedtuple(
    "DriverParams",
    [
        "thr_kp",  # pedal per m/s
        "thr_ki",  # pedal per m
        "brk_kp",
        "brk_ki",
        "preview_s",
        "feedforward_s2pm",  # pedal per m/s² of target acceleration
        "standstill_brake",
        "standstill_spd_mps",
    ],
)


@njit(cache=True, _nrt=False, inline="always")
def pedals(p, spd_target_mps, acc_target_mps2, spd_mps, int_thr, int_brk, dt_s):
    """Accelerator and brake pedal in [0, 1]; returns (throttle, brake, int_thr, int_brk).

    The throttle PI acts while the error asks for traction; once it is saturated at zero and the
    vehicle is still too fast, the brake PI takes over. Integrators are clamped (anti-windup) and
    only integrate while their own output is not saturated in the error's direction.
    """
    err = spd_target_mps - spd_mps
    if spd_target_mps <= 0.0 and spd_mps < p.standstill_spd_mps:
        return 0.0, p.standstill_brake, 0.0, 0.0  # hold the vehicle at a stop
    ff = p.feedforward_s2pm * acc_target_mps2
    thr = p.thr_kp * err + int_thr + ff
    if (thr < 1.0 or err < 0.0) and (thr > 0.0 or err > 0.0):
        int_thr += p.thr_ki * err * dt_s
    if int_thr < 0.0:
        int_thr = 0.0
    if int_thr > 1.0:
        int_thr = 1.0
    thr = p.thr_kp * err + int_thr + ff
    if thr > 1.0:
        thr = 1.0
    if thr > 0.0:
        return thr, 0.0, int_thr, 0.0
    # too fast with the throttle closed: brake PI on the negative error
    brk = -(p.brk_kp * err) + int_brk - ff
    if (brk < 1.0 or err > 0.0) and (brk > 0.0 or err < 0.0):
        int_brk -= p.brk_ki * err * dt_s
    if int_brk < 0.0:
        int_brk = 0.0
    if int_brk > 1.0:
        int_brk = 1.0
    brk = -(p.brk_kp * err) + int_brk - ff
    if brk < 0.0:
        brk = 0.0
    if brk > 1.0:
        brk = 1.0
    return 0.0, brk, int_thr, int_brk
