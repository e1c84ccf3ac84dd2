"""hdpt's reference powertrain controller, run outside the plant (controller in the loop).

The fused kernel calls the controller's pieces inside its step (phase 2: the α throttle table and
the idle governor; phase 5: the shift schedule). Here the same functions run on the plant's
measurements (the ``M`` layout), once per control tick, with their own state (``CTL``), so the
controller can sit on the far side of a Python loop or a CAN bus (``hdpt.plant``, ``hdpt ecu``).
At a 1 ms tick the requests equal what the fused kernel computes, step for step.
"""

from hdpt._jit import compiled
from hdpt.model.engine import curves
from hdpt.model.engine_control import torque_command
from hdpt.model.vehicle import road_load
from hdpt.sim.kernel import wanted_gear
from hdpt.sim.layout import CTL, M


@compiled
def controller_step(P, c, m, dt):
    """One tick of the reference controller. Returns (T_request, T_governor, requested gear 1-based).

    ``c`` is the controller's state (``CTL``), ``m`` the plant's measurement (``M``; a NaN road load
    means "not measured": the controller estimates it on a level road), ``dt`` the tick.
    ``T_governor`` is the idle governor's part of the request, which the engine delivers without
    the boost lag; a controller that cannot tell the plant so sends it inside T_request.
    During a shift the request is the shift's target (a held request, as a TCU's), so the plant
    does not shift back when the gear locks between two ticks.
    """
    eng = P.eng
    veh = P.veh
    w_e = m[M.spd_engine]
    t_full, t_mot, _, _, h = curves(eng.spd_axis_radps, eng.trq_full_nm, eng.trq_motor_nm, eng.tau_s, eng.aux_pwr_w, w_e, int(c[CTL.h_eng]))
    c[CTL.h_eng] = h
    t_cmd, t_gov, c[CTL.int_governor] = torque_command(P.ctl, m[M.pedal_throttle], w_e, t_full, t_mot, c[CTL.int_governor], dt)
    shifting = m[M.shift_in_process] == 1.0
    if c[CTL.was_shifting] == 1.0 and not shifting:
        c[CTL.time_in_gear] = 0.0 + dt  # the gear locked within the last tick (the kernel: 0, then + dt)
    c[CTL.was_shifting] = 1.0 if shifting else 0.0
    gear = int(m[M.gear]) - 1
    req = int(m[M.gear_target]) - 1
    f_road = m[M.frc_road]
    if f_road != f_road:  # NaN: not measured; the controller's own estimate on a level road
        f_grade, f_roll, f_aero = road_load(veh, m[M.spd_vehicle], 0.0, 1.0)
        f_road = f_grade + f_roll + f_aero
    if not shifting:
        req = wanted_gear(P, gear, m[M.spd_vehicle], m[M.pedal_throttle], m[M.spd_turbine], w_e, c[CTL.time_in_gear], f_road, m[M.time_s])
    c[CTL.time_in_gear] += dt
    return t_cmd, t_gov, req + 1
