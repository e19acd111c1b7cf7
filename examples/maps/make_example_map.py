"""Writes example-map.csv: a synthetic ECU-style table (energizing time for given quantities
at given rail pressures), computed by the model for an injector of the paper's kind that
differs from the ``paper`` preset in six parameters, two of which no default fit frees.

    .venv/bin/python examples/maps/make_example_map.py

Synthetic: no measurement is in it. It shows the format and what a fit to a map whose
injector the free parameters cannot fully describe looks like (docs/calibration.md).
"""

from pathlib import Path

from vinjector import InjectorParameters
from vinjector.physics.map_fit import MapRow, model_ecu_table, write_map_csv

RAIL_PRESSURES_BAR = (400, 800, 1200, 1600)
QUANTITIES_MG = (1, 3, 10, 20, 40, 60)
CHANGES = {                                    # factor on the paper preset's value
    "nozzle_hole_diameter_m": 1.12,
    "inlet_orifice_diameter_m": 0.9,
    "outlet_orifice_diameter_m": 1.1,
    "armature_spring_preload_n": 0.85,
    "needle_spring_preload_n": 1.3,            # not free by default
    "coil_inductance_h": 0.85,                 # not free by default
}


def main() -> None:
    paper = InjectorParameters.preset("paper")
    injector = paper.replace(**{n: getattr(paper, n) * f for n, f in CHANGES.items()})
    rows = model_ecu_table(injector, RAIL_PRESSURES_BAR, QUANTITIES_MG)
    # An ECU table holds energizing times to 0.1 us.
    rows = [MapRow(r.rail_pressure_bar, round(r.energizing_time_us, 1), r.quantity_mg)
            for r in rows]
    write_map_csv(Path(__file__).with_name("example-map.csv"), rows)


if __name__ == "__main__":
    main()
