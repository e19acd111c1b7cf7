"""The model against the paper's published figures: Table 1, the 5 ms figures, and a
leave-one-out check of the calibration."""

from __future__ import annotations

from dataclasses import dataclass

from vinjector.physics.calibration import (bench_rail_pressure_pa, leave_one_out, table1,
                                           validation_data)
from vinjector.physics.parameters import InjectorParameters
from vinjector.physics.shot import simulate_shot

TABLE1_TOLERANCE_PCT = 1.5       # issue 2's target; the paper's own model: 1.6-2.8 %
LEAVE_ONE_OUT_TOLERANCE_PCT = 3.0
FIGURE_TOLERANCE_PCT = 10.0      # the figure values are read off plots


@dataclass
class Check:
    name: str
    target: float
    ours: float
    error_pct: float
    tolerance_pct: float
    paper_model: float | None = None

    @property
    def ok(self) -> bool:
        return abs(self.error_pct) <= self.tolerance_pct

    def to_dict(self) -> dict:
        return {"name": self.name, "target": self.target, "ours": self.ours,
                "error_pct": self.error_pct, "tolerance_pct": self.tolerance_pct,
                "paper_model": self.paper_model, "ok": self.ok}


def _err(ours: float, target: float) -> float:
    return 100.0 * (ours / target - 1.0)


def table1_checks(params: InjectorParameters, solver: str = "fast") -> list[Check]:
    rail = bench_rail_pressure_pa()
    out = []
    for row in table1():
        q = simulate_shot(row.pulse_s, rail, params, solver=solver).quantity_mg
        out.append(Check(f"{row.pulse_s * 1e3:g} ms", row.measured_mg, q,
                         _err(q, row.measured_mg), TABLE1_TOLERANCE_PCT, row.paper_model_mg))
    return out


def figure_checks(params: InjectorParameters, solver: str = "fast") -> list[Check]:
    fig = validation_data()["figures_5ms"]
    rail = bench_rail_pressure_pa()
    r = simulate_shot(5e-3, rail, params, solver=solver, sample_interval_s=2e-6,
                      duration_s=fig["time_axis_ms"] * 1e-3)
    tr = r.trace
    values = [
        ("solenoid lift max (mm)", fig["solenoid_lift_max_mm"], tr.armature_lift_m.max() * 1e3),
        ("working chamber closed (bar)", fig["working_chamber_closed_bar"],
         tr.chamber_pressure_pa.max() / 1e5),
        ("working chamber open (bar)", fig["working_chamber_open_bar"],
         tr.chamber_pressure_pa.min() / 1e5),
        ("needle lift max (mm)", fig["needle_lift_max_mm"], tr.needle_lift_m.max() * 1e3),
        ("peak injection rate (mg/ms)", fig["injection_rate_peak_mg_per_ms"],
         r.peak_rate_mg_per_ms),
        ("quantity (mg)", fig["quantity_mg"], r.quantity_mg),
    ]
    return [Check(n, t, o, _err(o, t), FIGURE_TOLERANCE_PCT) for n, t, o in values]


def leave_one_out_checks(params: InjectorParameters) -> list[Check]:
    return [Check(f"{row['pulse_ms']:g} ms (fitted on the other three)", row["measured_mg"],
                  row["predicted_mg"], row["error_pct"], LEAVE_ONE_OUT_TOLERANCE_PCT)
            for row in leave_one_out(start=params)]
