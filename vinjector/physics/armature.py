"""Armature (solenoid plunger) dynamics (paper eq. 6).

m1 d2x/dt2 = F(x, i) + F_hyd - (F1_preload + k1 x) - m1 g - f1 dx/dt

Departures from the equation as printed (docs/model.md):
- the spring is written k1 (x0 + x): it is compressed further as the armature lifts (the
  printed k1 (x0 - x) would make the spring help the magnet);
- the hydraulic force is the working-chamber pressure (not the line pressure P_L) on the
  valve seat (a parameter of its own: with the outlet orifice's area it would push the valve
  open by itself above ~1500 bar), and it fades as the valve opens ("inversely proportional to the
  plunger movement", the paper's assumption, read as falling linearly to zero at full lift).
"""

from vinjector.physics._jit import jit

GRAVITY_M_PER_S2 = 9.80665


@jit
def hydraulic_force_n(chamber_pressure_pa, return_pressure_pa, outlet_area_m2, lift_m,
                      stroke_m):
    s = lift_m / stroke_m
    if s > 1.0:
        s = 1.0
    return (chamber_pressure_pa - return_pressure_pa) * outlet_area_m2 * (1.0 - s)


@jit
def net_force_n(magnetic_force_n, hydraulic_force, lift_m, velocity_m_per_s, mass_kg,
                spring_rate_n_per_m, spring_preload_n, damping_n_s_per_m):
    """Right-hand side of eq. 6 (lift measured upward, away from the seat)."""
    return (magnetic_force_n + hydraulic_force
            - (spring_preload_n + spring_rate_n_per_m * lift_m)
            - mass_kg * GRAVITY_M_PER_S2
            - damping_n_s_per_m * velocity_m_per_s)
