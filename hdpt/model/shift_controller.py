"""Shift controller: fixed gear, engine-speed schedule (Table 2), speed–throttle lines (§8), gear sequence.

Scalars come in ``ScheduleParams``; its tables are passed as plain arrays (``tables`` below:
up_radps, down_radps, line_pedal, line_up_mps, line_down_mps, line_len, seq_t_s, seq_gear).
"""

from collections import namedtuple

from hdpt._jit import inlined
from hdpt.model.interp import at, segment

KIND_FIXED = 0
KIND_ENGINE_SPEED = 1
KIND_SPEED_THROTTLE = 2
KIND_GEAR_SEQUENCE = 3

ScheduleParams = namedtuple(
    "ScheduleParams",
    [
        "kind",
        "fixed_gear",  # 0-based
        "signal_engine",  # engine_speed kind: 1 = engine speed, 0 = turbine speed
        "up_radps",  # engine_speed: per gear pair k (k -> k+1)
        "down_radps",  # engine_speed: per gear pair k (k+1 -> k)
        "line_pedal",  # speed_throttle: [pair, k] pedal fraction axis, padded
        "line_up_mps",  # [pair, k] upshift speed
        "line_down_mps",  # [pair, k] downshift speed
        "line_len",
        "seq_t_s",  # gear_sequence: command start times
        "seq_gear",  # gear_sequence: commanded gear from each time on, 0-based
        "min_time_in_gear_s",
        "min_upshift_mps",
        "allow_skips",
        "n_gears",
        "spd_idle_radps",  # never upshift into a gear whose input speed is below idle
        "spd_max_radps",  # never downshift into a gear whose input speed is above high idle
        "force_reserve",  # grade logic: the next gear's full-load force must exceed road load × (1 + this)
    ],
)


@inlined
def line_speed(pedal_axis, speeds, row, n, pedal):
    """Vehicle speed of a shift line (row of a padded table) at a pedal position, clamped."""
    if pedal <= pedal_axis[row, 0]:
        return speeds[row, 0]
    if pedal >= pedal_axis[row, n - 1]:
        return speeds[row, n - 1]
    i = 0
    while pedal_axis[row, i + 1] <= pedal:
        i += 1
    f = (pedal - pedal_axis[row, i]) / (pedal_axis[row, i + 1] - pedal_axis[row, i])
    return speeds[row, i] + f * (speeds[row, i + 1] - speeds[row, i])


@inlined
def sequence_gear(seq_t, seq_g, t_s, gear):
    """The gear a time-indexed sequence commands at ``t_s`` (``gear`` before its first command)."""
    n = seq_t.shape[0]
    if n == 0 or t_s < seq_t[0]:
        return gear
    lo = 0
    hi = n
    while hi - lo > 1:  # the last command that has started
        mid = (lo + hi) >> 1
        if seq_t[mid] <= t_s:
            lo = mid
        else:
            hi = mid
    return seq_g[lo]


@inlined
def can_hold(p, fl_axis, fl_trq, ratio_next, eff_next, wheel_factor, spd_in_next_radps, frc_road_n):
    """Grade logic (docs/model.md §8): can the next gear hold the present speed?

    Its full-load tractive force at the input speed it would have (converter near coupling, so the
    engine turns at about the turbine speed) must exceed the present road load (grade + rolling +
    aero) with the reserve. ``wheel_factor`` is i_f·η_f/r.
    """
    i, f = segment(fl_axis, spd_in_next_radps)
    frc = at(fl_trq, i, f) * ratio_next * eff_next * wheel_factor
    return frc > (1.0 + p.force_reserve) * frc_road_n


@inlined
def _wants_up(p, up, l_pedal, l_up, l_len, g, spd_mps, pedal, spd_signal_radps, spd_in_next_radps):
    if g >= p.n_gears - 1 or spd_mps < p.min_upshift_mps or spd_in_next_radps < p.spd_idle_radps:
        return False
    if p.kind == KIND_ENGINE_SPEED:
        return spd_signal_radps > up[g]
    return spd_mps > line_speed(l_pedal, l_up, g, l_len[g], pedal)


@inlined
def _wants_down(p, down, l_pedal, l_down, l_len, g, spd_mps, pedal, spd_signal_radps, spd_in_prev_radps):
    if g <= 0 or spd_in_prev_radps > p.spd_max_radps:
        return False
    if p.kind == KIND_ENGINE_SPEED:
        return spd_signal_radps < down[g - 1]
    return spd_mps < line_speed(l_pedal, l_down, g - 1, l_len[g - 1], pedal)


@inlined
def target_gear(
    p,
    up,
    down,
    l_pedal,
    l_up,
    l_down,
    l_len,
    seq_t,
    seq_g,
    t_s,
    gear,
    spd_mps,
    pedal,
    spd_turbine_radps,
    spd_engine_radps,
    time_in_gear_s,
    spd_out_radps,
    ratios,
    effs,
    fl_axis,
    fl_trq,
    wheel_factor,
    frc_road_n,
):
    """The gear to shift to (0-based), or ``gear`` to stay, at time ``t_s``. ``spd_out_radps`` is the
    gearbox output speed.

    ``effs``, ``fl_axis``, ``fl_trq``, ``wheel_factor`` and ``frc_road_n`` feed the grade logic
    (``can_hold``): no upshift into a gear that cannot hold the present speed.
    """
    if p.kind == KIND_FIXED:
        return p.fixed_gear
    if p.kind == KIND_GEAR_SEQUENCE:
        return sequence_gear(seq_t, seq_g, t_s, gear)
    if time_in_gear_s < p.min_time_in_gear_s:
        return gear
    sig = spd_engine_radps if p.signal_engine == 1 else spd_turbine_radps
    # one step from ``gear``; with skips allowed, keep stepping in the same direction while the
    # gear reached would itself shift on, at the speed it will have. Written as one loop so that
    # each rule appears once (the kernel inlines this function: its size is compile time)
    g = gear
    step = 0
    while True:
        sig_g = sig if g == gear else sig * ratios[g] / ratios[gear]
        if step >= 0 and g + 1 < p.n_gears and _wants_up(p, up, l_pedal, l_up, l_len, g, spd_mps, pedal, sig_g, spd_out_radps * ratios[g + 1]):
            if not can_hold(p, fl_axis, fl_trq, ratios[g + 1], effs[g + 1], wheel_factor, spd_out_radps * ratios[g + 1], frc_road_n):
                break  # wanted, but the next gear could not hold the speed: no upshift (and no downshift)
            step = 1
            g += 1
        elif step <= 0 and g > 0 and _wants_down(p, down, l_pedal, l_down, l_len, g, spd_mps, pedal, sig_g, spd_out_radps * ratios[g - 1]):
            step = -1
            g -= 1
        else:
            break
        if p.allow_skips == 0:
            break
    return g
