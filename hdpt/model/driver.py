"""Driver: one PI speed demand split into accelerator and brake without chatter (docs/model.md §7, eq 24).

The demand u = K_p·e + I + feed-forward is one continuous signal in pedal fractions: u > 0 asks
for traction, u < 0 for braking. The foot rests on one pedal at a time; it moves to the brake
only once u < −band and back to the accelerator once u > +band (hysteresis), and in between the
truck coasts. Each side has its own gains (the paper's two PI controllers, Figure 8); at the
hand-over the integrator is re-set so that u does not jump (bumpless transfer). Both pedals move
at a finite rate, and a pedal is pressed only once the other is fully released.
"""

from collections import namedtuple

from hdpt._jit import inlined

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
        "thr_rate_per_s",  # fastest pedal movements, full travel per s
        "brk_rate_per_s",
        "handover_band",  # hysteresis of the hand-over, pedal fraction
        "hill_hold",  # 1: the brake holds at a stop and at launch until the drive force does (kernel, phase 5)
    ],
)

FOOT_THROTTLE, FOOT_BRAKE = 0, 1


@inlined
def _rate_limit(prev, cmd, max_step):
    if cmd > prev + max_step:
        return prev + max_step
    if cmd < prev - max_step:
        return prev - max_step
    return cmd


@inlined
def pedals(p, spd_target_mps, acc_target_mps2, spd_mps, integ, foot, thr_prev, brk_prev, dt_s):
    """Accelerator and brake pedal in [0, 1].

    Returns (throttle, brake, integrator, foot) where foot is FOOT_THROTTLE or FOOT_BRAKE. The
    integrator is in pedal fractions of the signed demand and clamped to [−1, 1] (anti-windup: it
    also stops integrating while the pedal in use is saturated in the error's direction).
    """
    err = spd_target_mps - spd_mps
    ff = p.feedforward_s2pm * acc_target_mps2
    if spd_target_mps <= 0.0 and spd_mps < p.standstill_spd_mps:
        # hold the vehicle at a stop; the demand is parked at the held brake so launch starts from it
        thr_cmd = 0.0
        brk_cmd = p.standstill_brake
        foot = FOOT_BRAKE
        integ = -p.standstill_brake - p.brk_kp * err - ff
    else:
        if spd_mps < p.standstill_spd_mps and foot == FOOT_BRAKE and err > 0.0 and brk_prev <= p.standstill_brake:
            # launch: the trace moves off, the driver lifts the foot from the brake at once
            foot = FOOT_THROTTLE
            integ = -p.thr_kp * err - ff
        kp = p.thr_kp if foot == FOOT_THROTTLE else p.brk_kp
        ki = p.thr_ki if foot == FOOT_THROTTLE else p.brk_ki
        u = kp * err + integ + ff
        if not ((u >= 1.0 and err > 0.0) or (u <= -1.0 and err < 0.0)):
            integ += ki * err * dt_s
        if integ > 1.0:
            integ = 1.0
        if integ < -1.0:
            integ = -1.0
        u = kp * err + integ + ff
        if foot == FOOT_THROTTLE and u < -p.handover_band:
            foot = FOOT_BRAKE
            integ = u - p.brk_kp * err - ff  # bumpless: u is the same under the brake gains
        elif foot == FOOT_BRAKE and u > p.handover_band:
            foot = FOOT_THROTTLE
            integ = u - p.thr_kp * err - ff
        thr_cmd = 0.0
        brk_cmd = 0.0
        if foot == FOOT_THROTTLE and u > 0.0:
            thr_cmd = u if u < 1.0 else 1.0
        elif foot == FOOT_BRAKE and u < 0.0:
            brk_cmd = -u if u > -1.0 else 1.0
    # one pedal at a time: the other must be released first
    if brk_prev > 0.0:
        thr_cmd = 0.0
    if thr_prev > 0.0:
        brk_cmd = 0.0
    thr = _rate_limit(thr_prev, thr_cmd, p.thr_rate_per_s * dt_s)
    brk = _rate_limit(brk_prev, brk_cmd, p.brk_rate_per_s * dt_s)
    return thr, brk, integ, foot
