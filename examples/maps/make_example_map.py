"""Writes example-map.csv: a synthetic ECU-style table (energizing time for given quantities
at given rail pressures), computed by the model for an injector of the passenger-car kind
that differs from the ``passenger-car`` preset in seven parameters, three of which no
default fit frees.

    .venv/bin/python examples/maps/make_example_map.py

Synthetic: no measurement is in it. It shows the format and what a fit to a map whose
injector the free parameters cannot fully describe looks like (docs/calibration.md).
"""

from pathlib import Path

from vinjector import InjectorParameters
from vinjector.physics.map_fit import MapRow, model_ecu_table, write_map_csv

RAIL_PRESSURES_BAR = (300, 500, 700, 900, 1200, 1500)
QUANTITIES_MG = (1, 2, 4, 8, 15, 25, 40, 60, 80)
MAX_ENERGIZING_TIME_US = 3000.0                # the table's axis ends here, as an ECU's does
CHANGES = {                                    # factor on the passenger-car preset's value
    "nozzle_hole_diameter_m": 1.08,
    "inlet_orifice_diameter_m": 0.92,
    "valve_seat_diameter_m": 1.06,
    "armature_spring_preload_n": 0.9,
    "needle_spring_preload_n": 1.25,           # not free by default
    "coil_inductance_h": 0.9,                  # not free by default
    "nozzle_flow_coefficient": 0.95,           # not free by default (the holes' diameter is)
}


def main() -> None:
    preset = InjectorParameters.preset("passenger-car")
    injector = preset.replace(**{n: getattr(preset, n) * f for n, f in CHANGES.items()})
    rows = model_ecu_table(injector, RAIL_PRESSURES_BAR, QUANTITIES_MG)
    # An ECU table holds energizing times to 0.1 us.
    rows = [MapRow(r.rail_pressure_bar, round(r.energizing_time_us, 1), r.quantity_mg)
            for r in rows if r.energizing_time_us <= MAX_ENERGIZING_TIME_US]
    write_map_csv(Path(__file__).with_name("example-map.csv"), rows)


if __name__ == "__main__":
    main()
