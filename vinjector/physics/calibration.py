"""Fitting the free parameters to the paper's Table 1, and checking the fit.

The paper prints no parameter values, so four are fitted (``scipy.optimize.least_squares``):
the spray-hole diameter sets the full-open flow, i.e. Table 1's slope; the inlet orifice and
the armature preload set how late the needle opens and how soon it closes, i.e. the
intercept; the outlet orifice sets the working-chamber pressure with the valve open, held to
the paper's ~40 bar (Fig. 5) by a weak extra residual.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from importlib import resources
from typing import Any, Sequence

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

import numpy as np
from scipy.optimize import least_squares

from vinjector.physics.parameters import InjectorParameters
from vinjector.physics.shot import simulate_shot

FREE_PARAMETERS = (
    "nozzle_hole_diameter_m",
    "inlet_orifice_diameter_m",
    "outlet_orifice_diameter_m",
    "armature_spring_preload_n",
)
OPEN_CHAMBER_TARGET_PA = 40e5     # the paper's Fig. 5
OPEN_CHAMBER_WEIGHT = 0.1         # 10 % off 40 bar costs as much as 1 % off a Table 1 row
BOUNDS_FACTOR = (0.3, 3.0)        # each free parameter within this factor of its start


def validation_data() -> dict[str, Any]:
    """The paper's published figures (a copy of shared/reference/validation.toml)."""
    with resources.as_file(resources.files("vinjector") / "data" / "validation.toml") as path:
        with open(path, "rb") as fh:
            return tomllib.load(fh)


@dataclass(frozen=True)
class TableRow:
    pulse_s: float
    measured_mg: float
    paper_model_mg: float


def table1() -> list[TableRow]:
    return [TableRow(r["pulse_ms"] * 1e-3, r["measured_mg"], r["paper_model_mg"])
            for r in validation_data()["table1"]]


def bench_rail_pressure_pa() -> float:
    return validation_data()["bench"]["rail_pressure_bar"] * 1e5


def open_chamber_pressure_pa(params: InjectorParameters, solver: str = "fast") -> float:
    """Lowest working-chamber pressure during the paper's 5 ms shot at 500 bar."""
    result = simulate_shot(5e-3, bench_rail_pressure_pa(), params, solver=solver,
                           sample_interval_s=5e-6)
    return float(result.trace.chamber_pressure_pa.min())


@dataclass
class CalibrationResult:
    params: InjectorParameters
    values: dict[str, float]
    residuals_pct: list[float]          # per calibration row, model vs measured
    open_chamber_pressure_pa: float
    evaluations: int
    rows: list[TableRow]


def calibrate(rows: Sequence[TableRow] | None = None,
              start: InjectorParameters | None = None,
              free: Sequence[str] = FREE_PARAMETERS) -> CalibrationResult:
    rows = list(table1() if rows is None else rows)
    start = InjectorParameters() if start is None else start
    rail = bench_rail_pressure_pa()
    x0 = np.array([getattr(start, name) for name in free])

    def params_of(z: np.ndarray) -> InjectorParameters:
        return start.replace(**{n: float(v * s) for n, v, s in zip(free, z, x0)})

    def residuals(z: np.ndarray) -> np.ndarray:
        p = params_of(z)
        r = [simulate_shot(row.pulse_s, rail, p).quantity_mg / row.measured_mg - 1.0
             for row in rows]
        r.append(OPEN_CHAMBER_WEIGHT * (open_chamber_pressure_pa(p) / OPEN_CHAMBER_TARGET_PA
                                        - 1.0))
        return np.array(r)

    fit = least_squares(residuals, np.ones(len(free)), diff_step=1e-3,
                        bounds=BOUNDS_FACTOR, x_scale=1.0)
    params = params_of(fit.x)
    return CalibrationResult(
        params=params,
        values={n: getattr(params, n) for n in free},
        residuals_pct=[100.0 * r for r in fit.fun[: len(rows)]],
        open_chamber_pressure_pa=open_chamber_pressure_pa(params),
        evaluations=int(fit.nfev),
        rows=rows,
    )


def leave_one_out(start: InjectorParameters | None = None) -> list[dict[str, float]]:
    """Calibrate on three pulses, predict the fourth, for each of the four."""
    rows = table1()
    rail = bench_rail_pressure_pa()
    out = []
    for k, held in enumerate(rows):
        fitted = calibrate([r for j, r in enumerate(rows) if j != k], start=start)
        predicted = simulate_shot(held.pulse_s, rail, fitted.params).quantity_mg
        out.append({"pulse_ms": held.pulse_s * 1e3, "measured_mg": held.measured_mg,
                    "predicted_mg": predicted,
                    "error_pct": 100.0 * (predicted / held.measured_mg - 1.0)})
    return out
