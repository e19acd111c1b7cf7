"""Working chamber: mass balance with pressure-dependent bulk modulus (paper eq. 7).

(V / beta) dP_W/dt = Q_in - Q_out + S2 dy/dt,   V = V0 - S2 y

written here with mass flows, each orifice carrying the density of its upstream side:

dP_W/dt = beta(P_W) / V * ( (m_in - m_out) / rho(P_W) + S2 dy/dt )

The inlet orifice S0 joins the rail; the outlet orifice S1 is opened in proportion to the
armature lift x / x_max (the paper's assumption). A lifting needle pushes the control piston
into the chamber (V falls), so the piston term raises the pressure.
"""

import math

from vinjector.physics._jit import jit


@jit
def orifice_mass_flow_kg_per_s(flow_area_m2, density_kg_per_m3, pressure_drop_pa,
                               transition_pa):
    """m = K S sqrt(2 rho dp), regularised near dp = 0 (parameters.md pitfall 1).

    dp / (dp^2 + dpt^2)^(1/4) equals sign(dp) sqrt(|dp|) for |dp| >> dpt and is linear
    (finite slope) below it; ``flow_area_m2`` is the flow coefficient times the area.
    """
    return (flow_area_m2 * math.sqrt(2.0 * density_kg_per_m3) * pressure_drop_pa
            / math.sqrt(math.sqrt(pressure_drop_pa * pressure_drop_pa
                                  + transition_pa * transition_pa)))


@jit
def chamber_volume_m3(dead_volume_m3, piston_area_m2, needle_lift_m):
    return dead_volume_m3 - piston_area_m2 * needle_lift_m


@jit
def pressure_derivative_pa_per_s(bulk_modulus, density, volume_m3, mass_in_kg_per_s,
                                 mass_out_kg_per_s, piston_area_m2, needle_velocity_m_per_s):
    return bulk_modulus / volume_m3 * ((mass_in_kg_per_s - mass_out_kg_per_s) / density
                                       + piston_area_m2 * needle_velocity_m_per_s)
