"""Longitudinal vehicle: grade, rolling, aero, brakes, and no backward creep (docs/model.md §6)."""

from collections import namedtuple

from hdpt._jit import inlined

VehicleParams = namedtuple(
    "VehicleParams",
    [
        "mass_kg",
        "crr",
        "cda_m2",
        "rho_air",
        "wheel_radius_m",
        "wheel_inertia_kgm2",
        "brake_max_n",  # service brake force at full pedal
        "gravity_mps2",
        "final_ratio",  # i_p · i_s
        "final_eff",
    ],
)


@inlined
def road_load(p, spd_mps, sin_theta, cos_theta):
    """Grade force (signed, eq 19), rolling-resistance magnitude (eq 20), aero drag (signed, eq 21).

    The road angle comes as sin θ and cos θ (precomputed from the cycle's grade = tan θ).
    """
    mg = p.mass_kg * p.gravity_mps2
    return mg * sin_theta, mg * p.crr * cos_theta, 0.5 * p.rho_air * p.cda_m2 * spd_mps * abs(spd_mps)


@inlined
def advance(spd_mps, frc_drive_n, frc_friction_n, mass_eff_kg, dt_s):
    """Advance the speed with friction forces (rolling + brake) that can only oppose or stop motion.

    ``frc_drive_n`` is tractive force minus grade and aero; ``frc_friction_n`` >= 0 is the magnitude
    available to rolling resistance and brakes. Returns (new speed, friction force actually acting,
    signed against the motion). A stopped vehicle moves only when the drive force exceeds friction.
    """
    if spd_mps == 0.0:
        if abs(frc_drive_n) <= frc_friction_n:
            return 0.0, frc_drive_n  # static: friction balances the drive force exactly
        fric = frc_friction_n if frc_drive_n > 0.0 else -frc_friction_n
        return (frc_drive_n - fric) / mass_eff_kg * dt_s, fric
    fric = frc_friction_n if spd_mps > 0.0 else -frc_friction_n
    new = spd_mps + (frc_drive_n - fric) / mass_eff_kg * dt_s
    if new * spd_mps < 0.0:
        # the motion would reverse: the vehicle stops within this step. The friction that stops it
        # exactly acts against the motion; if the drive force (a grade) alone would stop it, friction
        # does nothing and the vehicle comes to rest all the same (the next step decides what holds)
        fric = frc_drive_n + mass_eff_kg * spd_mps / dt_s
        if fric * spd_mps < 0.0:
            fric = 0.0
        return 0.0, fric
    return new, fric
