"""Nozzle flow (paper eq. 9) and injected quantity (eq. 10).

Eq. 9:  q = K_I S_I (y / Y_max) sqrt(2 (P_L - P_W) / rho)
Eq. 10: Q = integral of q dt

Departures (docs/model.md): the nozzle sprays from the rail-fed needle chamber into the
back pressure P_b, so the drop is P_L - P_b (P_W is the working chamber, not on this flow
path). The opening area is the seat passage (a cone ring, proportional to y) in series with
the spray holes, rather than the holes scaled by y / Y_max: the two agree at small lift, and
at full lift the holes limit the flow as they do in a real nozzle. The series pair also
gives the sac pressure that acts on the needle's seat area (``needle.py``).
"""

import math

from vinjector.physics._jit import jit


@jit
def seat_flow_area_m2(lift_m, seat_flow_area_per_lift_m):
    """K_I pi d_seat y sin(half angle): the flow area of the opened seat ring."""
    if lift_m <= 0.0:
        return 0.0
    return seat_flow_area_per_lift_m * lift_m


@jit
def effective_flow_area_m2(seat_area_m2, holes_area_m2):
    """Two orifices in series: 1 / A^2 = 1 / A_seat^2 + 1 / A_holes^2."""
    if seat_area_m2 <= 0.0:
        return 0.0
    return seat_area_m2 * holes_area_m2 / math.sqrt(seat_area_m2 * seat_area_m2
                                                    + holes_area_m2 * holes_area_m2)


@jit
def sac_pressure_pa(rail_pressure_pa, back_pressure_pa, seat_area_m2, holes_area_m2):
    """Pressure between seat and holes from continuity through the two orifices."""
    a2 = seat_area_m2 * seat_area_m2
    h2 = holes_area_m2 * holes_area_m2
    return back_pressure_pa + (rail_pressure_pa - back_pressure_pa) * a2 / (a2 + h2)


@jit
def mass_flow_kg_per_s(effective_area_m2, density_kg_per_m3, rail_pressure_pa,
                       back_pressure_pa):
    """Eq. 9 as a mass flow (the quantity of eq. 10 is its integral)."""
    drop = rail_pressure_pa - back_pressure_pa
    if drop <= 0.0 or effective_area_m2 <= 0.0:
        return 0.0
    return effective_area_m2 * math.sqrt(2.0 * density_kg_per_m3 * drop)
