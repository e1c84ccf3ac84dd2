"""Diesel engine: full-load and motoring curves, torque lag, fuel map (docs/model.md §2)."""

from collections import namedtuple

from hdpt._jit import inlined
from hdpt.model.interp import at, segment_hint

EngineParams = namedtuple(
    "EngineParams",
    [
        "spd_axis_radps",  # common speed axis of the three curves below
        "trq_full_nm",  # full-load torque on spd_axis
        "trq_motor_nm",  # motoring (zero-fuel) torque on spd_axis, <= 0
        "tau_s",  # torque lag time constant on spd_axis (eq 29)
        "aux_pwr_w",  # accessory power on spd_axis (T_aux of eq 1 = this / speed)
        "inertia_kgm2",
        "spd_idle_radps",
        "spd_stall_radps",
        "spd_max_radps",  # high idle: full load reaches 0 here
        "fm_spd_radps",  # fuel-map speed axis
        "fm_trq_nm",  # fuel-map torque axis, starts at 0
        "fm_fuel_kgps",  # fuel mass flow grid [speed, torque]
        "lhv_jpkg",
        "fm_tol_spd_radps",  # a point counts as outside the map only beyond these margins
        "fm_tol_trq_nm",
        "lag_on_decrease",  # 1: eq 29 also slows torque decreases
    ],
)


@inlined
def curves(spd_axis, trq_full, trq_motor, tau, aux_pwr, spd_radps, hint):
    """Full-load torque, motoring torque, lag time constant and accessory power at one speed, and
    the table index.

    The arrays are EngineParams' spd_axis_radps, trq_full_nm, trq_motor_nm, tau_s and aux_pwr_w.
    ``hint`` is the index found at the previous step (speeds change slowly, so the search is O(1)).
    """
    i, f = segment_hint(spd_axis, spd_radps, hint)
    return at(trq_full, i, f), at(trq_motor, i, f), at(tau, i, f), at(aux_pwr, i, f), i


@inlined
def accessory_torque(aux_pwr_w, spd_radps, spd_idle_radps):
    """T_aux of eq 1: the accessories' power over the crankshaft speed (held below half idle,
    where a real belt drive slips and the engine is stalling anyway)."""
    w = spd_radps if spd_radps > 0.5 * spd_idle_radps else 0.5 * spd_idle_radps
    return aux_pwr_w / w


@inlined
def torque_step(trq_nm, trq_cmd_nm, tau_s, dt_s, lag_on_decrease):
    """Actual torque after one step of eq 29: τ·dT/dt = T_c − T, for rises (and falls if asked)."""
    if trq_cmd_nm < trq_nm and lag_on_decrease == 0:
        return trq_cmd_nm
    return trq_nm + (trq_cmd_nm - trq_nm) * dt_s / tau_s


@inlined
def fuel_rate(ax_n, ax_t, g, tol_n, tol_t, spd_radps, trq_nm, trq_motor_nm, hint_n, hint_t):
    """Fuel flow in kg/s, whether the point lies outside the map's grid, and the two table indices.

    The arrays are EngineParams' fm_spd_radps, fm_trq_nm and fm_fuel_kgps; ``tol_n`` and ``tol_t``
    are the margins beyond the grid that still count as inside (clamping there is negligible,
    e.g. an idle governor dipping a few rpm below the map's idle row). Between the motoring torque
    and 0 N·m the flow falls linearly from the zero-torque value to 0
    (as VECTO interpolates between motoring and map points).
    """
    nn = ax_n.shape[0]
    nt = ax_t.shape[0]
    outside = spd_radps < ax_n[0] - tol_n or spd_radps > ax_n[nn - 1] + tol_n or trq_nm > ax_t[nt - 1] + tol_t
    i, fi = segment_hint(ax_n, spd_radps, hint_n)
    if trq_nm <= 0.0:
        q0 = g[i, 0] + fi * (g[i + 1, 0] - g[i, 0])
        if trq_motor_nm >= 0.0:
            return q0, outside, i, hint_t
        w = (trq_nm - trq_motor_nm) / (-trq_motor_nm)
        if w < 0.0:
            w = 0.0
        return q0 * w, outside, i, hint_t
    j, fj = segment_hint(ax_t, trq_nm, hint_t)
    q00 = g[i, j]
    q01 = g[i, j + 1]
    q10 = g[i + 1, j]
    q11 = g[i + 1, j + 1]
    return (1 - fi) * ((1 - fj) * q00 + fj * q01) + fi * ((1 - fj) * q10 + fj * q11), outside, i, j
