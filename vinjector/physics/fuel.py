"""Diesel fuel properties against pressure (paper, "System Identification").

The paper makes density a second-order polynomial in pressure and the bulk modulus a
function of pressure [its ref. 3]; the coefficients come from a published diesel table
(see ``parameters.py`` for the source of each).
"""

from vinjector.physics._jit import jit


@jit
def bulk_modulus_pa(pressure_pa, c0_pa, c1, c2_per_pa):
    """beta(P) = c0 + c1 P + c2 P^2."""
    return c0_pa + (c1 + c2_per_pa * pressure_pa) * pressure_pa


@jit
def density_kg_per_m3(pressure_pa, c0, c1, c2, temperature_factor):
    """rho(P) = (c0 + c1 P + c2 P^2) * temperature_factor.

    ``temperature_factor`` = 1 - alpha (T - T_ref) carries the fuel temperature, which the
    paper leaves out (its density depends on pressure only).
    """
    return (c0 + (c1 + c2 * pressure_pa) * pressure_pa) * temperature_factor
