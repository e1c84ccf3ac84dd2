"""The best any gear choice can do on a cycle: a quasi-static backward model and dynamic programming
over the gear sequence (docs/model.md §13).

The backward model asks, second by second, what the trace needs at the wheels and what it costs in
each gear: the road loads and the acceleration of the trace give the wheel torque; the final drive
and the gear (power-flow aware, as in the kernel) give the turbine's speed and torque; the converter,
solved in steady state, gives the engine speed and the pump torque; with the accessories' torque the
engine's torque; the fuel map the fuel. What the engine cannot give at any speed is infeasible in that
gear. The brakes may take any surplus (the engine idling against a stalled converter at a stop).

The dynamic programme then finds the gear sequence of least fuel plus a cost per shift, under the
rules a schedule obeys: a minimum time in gear, no upshift into a gear whose input would turn below
idle, no downshift into one above the engine's highest speed, a given gear at standstill. Its
minimum is a bound: no schedule driving the same trace through the same quasi-static model burns
less (``sequence_fuel`` prices any sequence). The dynamic kernel then replays the sequence (a
``gear_sequence`` schedule) for the fuel a real shift of the same gears costs.

Everything here is numpy on the flat SI arrays of ``hdpt.compile``: FTP-75 solves in well under a
second.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hdpt import stop
from hdpt.compile import converter_params, engine_params, gearbox_params, vehicle_params
from hdpt.config import Cycle, Schedule, Vehicle
from hdpt.errors import UsageError
from hdpt.units import GRAM

N_ENGINE_GRID = 241  # engine speeds tried between idle and high idle (the exact root is interpolated)
PENALTY_SHORT_KGPS = 0.1  # DP penalty on a point whose gear falls short of the trace (more than any fuel flow)
PENALTY_OVERSPEED_KGPS = 1.0  # ... and on one whose gear would overspeed the engine
BLOCK_CELLS = 2**20  # (interval, gear, engine speed) cells priced at once: about 8 MB per temporary array
MAX_DP_BYTES = 256 * 2**20  # the DP's back-pointers: refuse a cycle × rules that would need more
STANDSTILL_MPS = 0.05  # an interval with both ends below this is spent standing


@dataclass(frozen=True)
class GearRules:
    """The rules the gear sequence must obey, and the price of a shift."""

    min_time_in_gear_s: float = 2.0
    shift_cost_g: float = 1.0  # fuel a shift is charged with: the interruption and the clutch's slip
    allow_skips: bool = False
    standstill_gear: int = 1  # gear while standing (1-based; 0 = any)
    dt_s: float = 1.0  # the trace's resampling interval

    def suffix(self) -> str:
        """What an output name adds for rules other than the defaults (so they never overwrite each other)."""
        d = GearRules()
        parts = []
        if self.min_time_in_gear_s != d.min_time_in_gear_s:
            parts.append(f"-mt{self.min_time_in_gear_s:g}s")
        if self.shift_cost_g != d.shift_cost_g:
            parts.append(f"-sc{self.shift_cost_g:g}g")
        if self.allow_skips:
            parts.append("-skips")
        if self.standstill_gear != d.standstill_gear:
            parts.append(f"-ss{self.standstill_gear}")
        if self.dt_s != d.dt_s:
            parts.append(f"-dt{self.dt_s:g}s")
        return "".join(parts)

    def check(self, n_gears: int) -> None:
        if not (math.isfinite(self.min_time_in_gear_s) and 0 <= self.min_time_in_gear_s <= 60):
            raise UsageError(f"minimum time in gear {self.min_time_in_gear_s:g} s: must lie within 0–60 s")
        if not (math.isfinite(self.shift_cost_g) and 0 <= self.shift_cost_g <= 1000):
            raise UsageError(f"shift cost {self.shift_cost_g:g} g: must lie within 0–1000 g")
        if not (math.isfinite(self.dt_s) and 0.05 <= self.dt_s <= 10):
            raise UsageError(f"interval {self.dt_s:g} s: must lie within 0.05–10 s")
        if not 0 <= self.standstill_gear <= n_gears:
            raise UsageError(f"standstill gear {self.standstill_gear}: the vehicle has gears 1..{n_gears} (0 = any)")


@dataclass
class Costs:
    """What each interval of the trace costs in each gear (quasi-static, steady converter)."""

    t_s: np.ndarray  # interval start times (K,)
    dt_s: float
    v_mps: np.ndarray  # mean speed of each interval (K,)
    a_mps2: np.ndarray  # acceleration of each interval (K,)
    fuel_kgps: np.ndarray  # (K, G): quasi-static fuel flow (flat out where the gear falls short; 0 where it overspeeds)
    penalty_kgps: np.ndarray  # (K, G): added to the fuel in the DP's objective (0 where the gear drives the trace)
    short: np.ndarray  # (K, G) bool: the gear cannot give what the trace asks
    overspeed: np.ndarray  # (K, G) bool: the gear's input would turn above high idle
    spd_engine_radps: np.ndarray  # (K, G)
    trq_engine_nm: np.ndarray  # (K, G)
    spd_turbine_radps: np.ndarray  # (K, G)
    up_ok: np.ndarray  # (K, G) bool: an upshift into this gear is allowed at the interval's start
    down_ok: np.ndarray  # (K, G) bool: a downshift into this gear is allowed


@dataclass
class Solution:
    """The DP's answer: the gear per interval (1-based), its fuel and shifts."""

    gears: np.ndarray  # (K,) 1-based
    fuel_kg: float  # quasi-static fuel of the sequence (without the shift costs)
    cost_kg: float  # the DP's objective: fuel + shift costs
    shift_count: int
    rules: GearRules
    costs: Costs = field(repr=False)
    short_s: float = 0.0  # time the sequence's gear could not give what the trace asks (no gear could, mostly)
    overspeed_s: float = 0.0  # time it would overspeed the engine (0 unless the rules leave no other way)

    def schedule(self, vehicle: Vehicle, cycle: Cycle, lead_s: float = 0.0) -> Schedule:
        """The sequence as a ``gear_sequence`` schedule (only the changes), for the dynamic kernel.
        ``lead_s`` commands each shift this much earlier (a real shift takes time)."""
        g = self.gears
        idx = [0] + [k for k in range(1, len(g)) if g[k] != g[k - 1]]
        t0 = float(self.costs.t_s[0])
        times = [t0] + [max(t0 + 1e-3 * k, float(self.costs.t_s[k]) - lead_s) for k in idx[1:]]
        for k in range(1, len(times)):  # keep strictly increasing after the lead
            times[k] = max(times[k], times[k - 1] + 1e-3)
        return Schedule(
            schema_version=1,
            name=f"{vehicle.name}-{cycle.name}-dp",
            description=f"The fuel-optimal gear sequence of {vehicle.name} on {cycle.name} (dynamic programming, quasi-static model)",
            source="hdpt optimal-gears",
            kind="gear_sequence",
            gear_sequence={"time_s": [round(t, 6) for t in times], "gear": [int(g[k]) for k in idx]},
            derivation={
                "method": "dynamic programming over the gear sequence (docs/model.md §13)",
                "vehicle": vehicle.name,
                "cycle": cycle.name,
                "note": f"a gear sequence for cycle {cycle.name} only: on another cycle its gears come at the wrong times",
                "quasi_static_fuel_kg": self.fuel_kg,
                "shift_count": self.shift_count,
                "min_time_in_gear_s": self.rules.min_time_in_gear_s,
                "shift_cost_g": self.rules.shift_cost_g,
                "lead_s": lead_s,
            },
        )


def resample(cycle: Cycle, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time, speed and grade of the trace on a uniform grid of ``dt_s``."""
    t = np.asarray(cycle.time_s, dtype=float)
    n = int(math.floor((t[-1] - t[0]) / dt_s + 1e-9)) + 1
    if n < 2:
        raise UsageError(f"cycle {cycle.name} is shorter than one interval of {dt_s:g} s")
    grid = t[0] + dt_s * np.arange(n)
    return grid, np.interp(grid, t, cycle.speed_si()), np.interp(grid, t, cycle.grade_si())


def _bilinear(ax_n, ax_t, grid, w, trq):
    """The kernel's fuel-map look-up (``hdpt.model.engine.fuel_rate``), vectorised, for trq > 0."""
    i = np.clip(np.searchsorted(ax_n, w, side="right") - 1, 0, len(ax_n) - 2)
    j = np.clip(np.searchsorted(ax_t, trq, side="right") - 1, 0, len(ax_t) - 2)
    fi = np.clip((w - ax_n[i]) / (ax_n[i + 1] - ax_n[i]), 0.0, 1.0)
    fj = np.clip((trq - ax_t[j]) / (ax_t[j + 1] - ax_t[j]), 0.0, 1.0)
    return (1 - fi) * ((1 - fj) * grid[i, j] + fj * grid[i, j + 1]) + fi * ((1 - fj) * grid[i + 1, j] + fj * grid[i + 1, j + 1])


def engine_fuel_kgps(eng, w, trq):
    """Fuel flow at (speed, brake torque) as the kernel computes it: the map above 0 N·m, falling
    linearly to 0 at the motoring torque below it."""
    ax_n, ax_t, grid = eng.fm_spd_radps, eng.fm_trq_nm, eng.fm_fuel_kgps
    pos = _bilinear(ax_n, ax_t, grid, w, np.maximum(trq, 0.0))
    i = np.clip(np.searchsorted(ax_n, w, side="right") - 1, 0, len(ax_n) - 2)
    fi = np.clip((w - ax_n[i]) / (ax_n[i + 1] - ax_n[i]), 0.0, 1.0)
    q0 = grid[i, 0] + fi * (grid[i + 1, 0] - grid[i, 0])
    t_mot = np.interp(w, eng.spd_axis_radps, eng.trq_motor_nm)
    frac = np.where(t_mot < 0.0, np.clip((trq - t_mot) / np.where(t_mot < 0.0, -t_mot, 1.0), 0.0, 1.0), 1.0)
    return np.where(trq > 0.0, pos, q0 * frac)


def _converter(tc, w_p, w_t):
    """Pump and turbine torque of the converter in steady state (``torques`` of the kernel, vectorised)."""
    ratio = np.maximum(w_t / np.maximum(w_p, 1e-3), 0.0)
    if tc.has_overrun == 0:
        over = ratio > 1.0
        inv = np.where(over, 1.0 / np.maximum(ratio, 1e-12), ratio)
        c = np.interp(inv, tc.ratio_axis, tc.capacity_nms2)
        k = np.interp(ratio, tc.ratio_axis, tc.torque_ratio)
        t_p = np.where(over, -c * w_t * w_t, c * w_p * w_p)
        return t_p, np.where(over, t_p, k * t_p)
    c = np.interp(ratio, tc.ratio_axis, tc.capacity_nms2)
    k = np.interp(ratio, tc.ratio_axis, tc.torque_ratio)
    t_p = c * w_p * w_p
    return t_p, k * t_p


def _input_torque(t_out, ratio, eff):
    """Torque into a ratio stage for a torque out of it, losses by the direction of power flow
    (the inverse of ``hdpt.model.gearbox.through`` for forward speed)."""
    return np.where(t_out >= 0.0, t_out / (ratio * eff), t_out * eff / ratio)


def _price(eng, tc, w_t: np.ndarray, t_t_req: np.ndarray):
    """Fuel flow, engine speed and torque of each (interval, gear) of a block, and whether the gear
    falls short of the demand or overspeeds (arrays of shape (k, G); a (k, G, N) grid inside)."""
    w_e = np.linspace(eng.spd_idle_radps, eng.spd_max_radps, N_ENGINE_GRID)  # (N,)
    W_t = w_t[:, :, None]
    W_e = w_e[None, None, :]
    t_p, t_t = _converter(tc, W_e, W_t)
    aux_w = np.interp(w_e, eng.spd_axis_radps, eng.aux_pwr_w)
    t_aux = aux_w / np.maximum(w_e, 0.5 * eng.spd_idle_radps)
    t_e = t_p + t_aux[None, None, :]
    t_full = np.interp(w_e, eng.spd_axis_radps, eng.trq_full_nm)[None, None, :]
    t_mot = np.interp(w_e, eng.spd_axis_radps, eng.trq_motor_nm)[None, None, :]
    engine_ok = (t_e <= t_full + 1e-9) & (t_e >= t_mot - 1e-9)
    delivers = t_t >= t_t_req[:, :, None] - 1e-9
    fuel = np.where(engine_ok & delivers, engine_fuel_kgps(eng, np.broadcast_to(W_e, t_e.shape), t_e), np.inf)
    best = fuel.min(axis=2)
    j_best = fuel.argmin(axis=2)
    w_best = w_e[j_best]
    te_best = np.take_along_axis(t_e, j_best[:, :, None], axis=2)[:, :, 0]

    # the exact root where the converter delivers just what the trace needs: between the last grid
    # speed that delivers too little and the first that delivers enough (T_t rises with ω_e)
    j1 = np.argmax(delivers, axis=2)
    has = delivers.any(axis=2) & (j1 > 0)
    j0 = np.maximum(j1 - 1, 0)
    tt0 = np.take_along_axis(t_t, j0[:, :, None], 2)[:, :, 0]
    tt1 = np.take_along_axis(t_t, j1[:, :, None], 2)[:, :, 0]
    f = np.clip((t_t_req - tt0) / np.where(tt1 > tt0, tt1 - tt0, 1.0), 0.0, 1.0)
    w_root = w_e[j0] + f * (w_e[j1] - w_e[j0])
    tp_root, _ = _converter(tc, w_root, w_t)
    te_root = tp_root + np.interp(w_root, eng.spd_axis_radps, eng.aux_pwr_w) / np.maximum(w_root, 0.5 * eng.spd_idle_radps)
    tf_root = np.interp(w_root, eng.spd_axis_radps, eng.trq_full_nm)
    ok_root = has & (te_root <= tf_root + 1e-9) & (te_root >= np.interp(w_root, eng.spd_axis_radps, eng.trq_motor_nm) - 1e-9)
    fuel_root = np.where(ok_root, engine_fuel_kgps(eng, w_root, te_root), np.inf)
    use_root = fuel_root < best
    best = np.where(use_root, fuel_root, best)
    w_best = np.where(use_root, w_root, w_best)
    te_best = np.where(use_root, te_root, te_best)

    # where a gear cannot give what the trace asks, the engine goes flat out at the speed that gives
    # the most, and the point is penalised by how much of the demand it misses; a gear whose input
    # would overspeed is penalised harder. The penalties keep the programme feasible on any trace
    # (a truck that cannot follow a light-duty cycle's launches) and steer it to the gear that
    # follows best; the solution reports the time it spent on such points
    in_range = w_t <= eng.spd_max_radps
    short = ~np.isfinite(best) & in_range
    can = t_e <= t_full + 1e-9
    reach_tt = np.where(can, t_t, -np.inf)
    j_reach = reach_tt.argmax(axis=2)
    frac_met = np.clip(reach_tt.max(axis=2) / np.maximum(t_t_req, 1e-9), 0.0, 1.0)
    w_full = w_e[j_reach]
    t_fl = np.interp(w_full, eng.spd_axis_radps, eng.trq_full_nm)
    q_full = engine_fuel_kgps(eng, w_full, t_fl)
    fuel = np.where(short, q_full, np.where(in_range, best, 0.0))
    w_best = np.where(short, w_full, w_best)
    te_best = np.where(short, t_fl, te_best)
    return fuel, w_best, te_best, short, in_range, frac_met


def quasi_static_costs(vehicle: Vehicle, cycle: Cycle, rules: GearRules) -> Costs:
    """The cost of every interval of the trace in every gear (docs/model.md §13)."""
    ng = len(vehicle.gearbox.gears)
    rules.check(ng)
    eng, tc, veh = engine_params(vehicle), converter_params(vehicle), vehicle_params(vehicle)
    gb = gearbox_params(vehicle, 1e-3)
    grid_t, v, grade = resample(cycle, rules.dt_s)
    dt = rules.dt_s
    v_mid = 0.5 * (v[1:] + v[:-1])
    acc = (v[1:] - v[:-1]) / dt
    gr = 0.5 * (grade[1:] + grade[:-1])
    th = np.arctan(gr)
    moving = (v[1:] > STANDSTILL_MPS) | (v[:-1] > STANDSTILL_MPS)
    mg = veh.mass_kg * veh.gravity_mps2
    r, i_f = veh.wheel_radius_m, veh.final_ratio
    f_road = mg * np.sin(th) + np.where(moving, mg * veh.crr * np.cos(th), 0.0) + 0.5 * veh.rho_air * veh.cda_m2 * v_mid * np.abs(v_mid)
    m_v = veh.mass_kg + veh.wheel_inertia_kgm2 / (r * r)
    ratios = np.asarray(gb.ratio)
    g_sp = ratios[None, :] * i_f / r  # turbine speed per vehicle speed
    f_w = (m_v + tc.turbine_inertia_kgm2 * g_sp**2) * acc[:, None] + f_road[:, None]
    f_w = np.where(moving[:, None], f_w, np.minimum(f_w, 0.0))  # standing: the brake holds
    t_out = _input_torque(f_w * r, i_f, veh.final_eff)
    t_t_req = _input_torque(t_out, ratios[None, :], np.asarray(gb.efficiency)[None, :])  # (K, G)
    w_t = g_sp * v_mid[:, None]

    # priced in blocks of intervals: the engine-speed grid makes a (block, G, N) array per quantity
    block = max(1, BLOCK_CELLS // (ng * N_ENGINE_GRID))
    parts = []
    for k in range(0, len(w_t), block):
        stop.check()  # a stop request (SIGTERM) is honoured between blocks
        parts.append(_price(eng, tc, w_t[k : k + block], t_t_req[k : k + block]))
    fuel, w_best, te_best, short, in_range, frac_met = (np.concatenate([p[i] for p in parts]) for i in range(6))
    penalty = np.where(short, PENALTY_SHORT_KGPS * (2.0 - frac_met), np.where(in_range, 0.0, PENALTY_OVERSPEED_KGPS))
    if rules.standstill_gear > 0:
        standing = ~moving
        mask = np.zeros(ng, dtype=bool)
        mask[rules.standstill_gear - 1] = True
        penalty = np.where(standing[:, None] & ~mask[None, :], np.inf, penalty)
    # the shift rules apply at the start of each interval, to the speeds then
    w_t_start = g_sp * v[:-1, None]
    up_ok = w_t_start >= eng.spd_idle_radps
    down_ok = w_t_start <= eng.spd_max_radps
    return Costs(grid_t[:-1], dt, v_mid, acc, fuel, penalty, short, ~in_range, w_best, te_best, w_t, up_ok, down_ok)


def _min_intervals(rules: GearRules) -> int:
    return int(math.ceil(rules.min_time_in_gear_s / rules.dt_s - 1e-9))


def check_size(n_intervals: int, n_gears: int, rules: GearRules) -> None:
    """Refuse a problem whose back-pointers would not fit in MAX_DP_BYTES (before any work)."""
    need = n_intervals * n_gears * (_min_intervals(rules) + 1) * 2
    if need > MAX_DP_BYTES:
        raise UsageError(
            f"the DP over {n_intervals} intervals × {n_gears} gears × {_min_intervals(rules) + 1} time-in-gear states needs "
            f"{need / 2**20:.0f} MiB, over the limit of {MAX_DP_BYTES / 2**20:.0f} MiB: use a shorter cycle or a shorter minimum time in gear"
        )


def solve(costs: Costs, rules: GearRules, start_gear: int = 1) -> Solution:
    """Least fuel plus shift cost over all gear sequences that obey ``rules`` (forward DP).

    The state is (gear, intervals spent in it, capped at the minimum time in gear D): a shift is
    allowed from a state that has spent D intervals, into a state that has spent 1.
    """
    fuel = (costs.fuel_kgps + costs.penalty_kgps) * costs.dt_s  # (K, G) kg per interval, the objective
    K, G = fuel.shape
    D = _min_intervals(rules)
    nd = D + 1
    c_shift = rules.shift_cost_g * GRAM
    d_new = min(1, D)
    gi = np.arange(G)
    step = np.abs(gi[:, None] - gi[None, :])
    adjacent = (step == 1) if not rules.allow_skips else (step >= 1)
    V = np.full((G, nd), np.inf)
    V[start_gear - 1, D] = fuel[0, start_gear - 1]
    check_size(K, G, rules)
    back = np.zeros((K, G, nd), dtype=np.int16)  # previous state, as g * nd + d (< 12 × 61)
    idx = (gi[:, None] * nd + np.arange(nd)[None, :]).astype(np.int16)
    for k in range(1, K):
        if k % 4096 == 0:
            stop.check()
        Vn = np.full((G, nd), np.inf)
        bn = np.zeros((G, nd), dtype=np.int16)
        if D == 0:
            Vn[:, 0], bn[:, 0] = V[:, 0], idx[:, 0]
        else:
            Vn[:, 1:], bn[:, 1:] = V[:, :-1], idx[:, :-1]  # stay: one more interval in the gear
            stay_full = V[:, D] <= V[:, D - 1]
            Vn[:, D] = np.where(stay_full, V[:, D], V[:, D - 1])
            bn[:, D] = np.where(stay_full, idx[:, D], idx[:, D - 1])
        # shift g -> h at this interval's start: allowed from a state that has spent D intervals
        allowed = adjacent & np.where(gi[None, :] > gi[:, None], costs.up_ok[k][None, :], costs.down_ok[k][None, :])
        cand = np.where(allowed, V[:, D][:, None] + c_shift, np.inf)  # [from g, to h]
        g_from = cand.argmin(axis=0)
        v_shift = cand[g_from, gi]
        better = v_shift < Vn[:, d_new]
        Vn[:, d_new] = np.where(better, v_shift, Vn[:, d_new])
        bn[:, d_new] = np.where(better, g_from * nd + D, bn[:, d_new])
        Vn += fuel[k][:, None]
        V = Vn
        back[k] = bn
    end = int(np.argmin(V))
    cost = float(V.flat[end])
    if not math.isfinite(cost):
        raise UsageError("no gear sequence obeys the rules on this trace (try standstill gear 0)")
    gears = np.zeros(K, dtype=np.int64)
    s = end
    for k in range(K - 1, -1, -1):
        gears[k] = s // nd + 1
        s = int(back[k].flat[s]) if k > 0 else s
    shifts = int(np.count_nonzero(np.diff(gears)))
    at = (np.arange(K), gears - 1)
    return Solution(
        gears,
        sequence_fuel(costs, gears),
        cost,
        shifts,
        rules,
        costs,
        short_s=float(costs.short[at].sum() * costs.dt_s),
        overspeed_s=float(costs.overspeed[at].sum() * costs.dt_s),
    )


def sequence_fuel(costs: Costs, gears: np.ndarray) -> float:
    """Quasi-static fuel of any gear sequence (1-based, one per interval) on the same trace."""
    gears = np.asarray(gears, dtype=np.int64)
    return float((costs.fuel_kgps[np.arange(len(gears)), gears - 1] * costs.dt_s).sum())


def gears_of_log(costs: Costs, t_s: np.ndarray, gear: np.ndarray) -> np.ndarray:
    """The gear a dynamic run was in at each interval's middle, from its log (time, 1-based gear)."""
    mid = costs.t_s + 0.5 * costs.dt_s
    k = np.clip(np.searchsorted(t_s, mid, side="right") - 1, 0, len(t_s) - 1)
    return np.asarray(gear, dtype=np.int64)[k]


def optimal_gears(vehicle: Vehicle, cycle: Cycle, rules: GearRules | None = None) -> Solution:
    rules = rules or GearRules()
    rules.check(len(vehicle.gearbox.gears))
    check_size(int((cycle.time_s[-1] - cycle.time_s[0]) / rules.dt_s), len(vehicle.gearbox.gears), rules)
    return solve(quasi_static_costs(vehicle, cycle, rules), rules)
