"""Needle and control piston force balance (paper eq. 8).

m2 d2y/dt2 = P_L (S_guide - S_seat) + P_sac S_seat - P_W S2 - (F2_preload + k2 y) - m2 g - f2 dy/dt

Departure from the equation as printed (docs/model.md): the paper uses one pressure area
S_N for the needle whether seated or open. Here rail pressure acts on the needle's annulus
(guide minus seat area) and the sac pressure on the seat area; the sac pressure is the
nozzle's (``nozzle.sac_pressure_pa``): the back pressure while seated, close to rail pressure
once the seat passage is wide open. This is what makes a real needle snap open.
"""

from vinjector.physics._jit import jit

GRAVITY_M_PER_S2 = 9.80665


@jit
def net_force_n(rail_pressure_pa, sac_pressure_pa, chamber_pressure_pa, lift_m,
                velocity_m_per_s, guide_area_m2, seat_area_m2, piston_area_m2, mass_kg,
                spring_rate_n_per_m, spring_preload_n, damping_n_s_per_m):
    return (rail_pressure_pa * (guide_area_m2 - seat_area_m2)
            + sac_pressure_pa * seat_area_m2
            - chamber_pressure_pa * piston_area_m2
            - (spring_preload_n + spring_rate_n_per_m * lift_m)
            - mass_kg * GRAVITY_M_PER_S2
            - damping_n_s_per_m * velocity_m_per_s)
