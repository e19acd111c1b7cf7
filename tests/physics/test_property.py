"""Any input in range gives a finite, physical answer, and the injector comes to rest."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from vinjector import default_parameters, simulate_shot

P = default_parameters()
SCATTERED = ("force_constant_n_per_a", "armature_spring_preload_n", "inlet_orifice_diameter_m",
             "outlet_orifice_diameter_m", "nozzle_hole_diameter_m", "needle_spring_preload_n",
             "chamber_dead_volume_m3", "coil_inductance_h")


@settings(max_examples=60, deadline=None)
@given(et=st.floats(0.0, 20e-3), rail=st.floats(10e5, 2000e5), volts=st.floats(8.0, 30.0),
       fuel_c=st.floats(-20.0, 120.0),
       scatter=st.lists(st.floats(0.95, 1.05), min_size=len(SCATTERED),
                        max_size=len(SCATTERED)))
def test_any_shot_in_range_is_finite_and_comes_to_rest(et, rail, volts, fuel_c, scatter):
    params = P.replace(**{n: getattr(P, n) * f for n, f in zip(SCATTERED, scatter)})
    r = simulate_shot(et, rail, params, supply_voltage_v=volts, fuel_temperature_c=fuel_c)
    assert math.isfinite(r.quantity_mg) and r.quantity_mg >= 0.0
    assert r.at_rest
    if r.injected:
        assert 0.0 <= r.start_of_injection_s < r.end_of_injection_s <= r.end_time_s
        assert r.quantity_mg > 0.0
    else:
        assert r.quantity_mg == 0.0
