"""Calibration to a user's injector map: read MAP.csv, fit the physics to it, report.

A map is rows of ``(rail_pressure_bar, energizing_time_us, quantity_mg)``: a bench
measurement (quantity at given energizing times) and an ECU calibration table (energizing
time for given quantities) are both just such rows.

- ``read_map_csv(path)``: the rows, or ``ValueError`` naming ``file:line``, the value and
  what was expected, before anything is simulated.
- ``default_free_parameters(params)``: what ``fit_map`` fits unless told otherwise.
- ``identifiability(rows, params, names)``: how well a map tells those parameters apart.
- ``fit_map(rows, start, free)``: ``scipy.optimize.least_squares`` on the quantity residuals,
  every shot of an evaluation spread over all cores; returns a ``MapFit``.
- ``map_report(rows, params)``: per row the model's quantity at the row's energizing time and
  the model's energizing time for the row's quantity (what an ECU map is judged by), with
  errors; RMS, worst, median, 90th percentile; minimum energizing time per pressure.
- ``model_map`` / ``model_ecu_table``: synthetic maps from a parameter set (tests, examples).

Residuals are relative: ``(model - map) / max(map, QUANTITY_FLOOR_MG)``, so a 1 mg pilot
counts as much as a 60 mg main, and a row the map gives no fuel does not divide by zero.
"""

from __future__ import annotations

import csv
import math
import os
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from scipy.optimize import brentq, least_squares

from vinjector.physics.parameters import InjectorParameters, parameter_info, parameter_names
from vinjector.physics.shot import (ENERGIZING_TIME_RANGE_S, RAIL_PRESSURE_RANGE_PA,
                                    simulate_shot)

COLUMNS = ("rail_pressure_bar", "energizing_time_us", "quantity_mg")
RANGES = {   # what a map row may hold: the model's input range, and any plausible quantity
    "rail_pressure_bar": (RAIL_PRESSURE_RANGE_PA[0] / 1e5, RAIL_PRESSURE_RANGE_PA[1] / 1e5),
    "energizing_time_us": (ENERGIZING_TIME_RANGE_S[0] * 1e6, ENERGIZING_TIME_RANGE_S[1] * 1e6),
    "quantity_mg": (0.0, 5000.0),
}
UNITS = {"rail_pressure_bar": "bar", "energizing_time_us": "us", "quantity_mg": "mg"}

QUANTITY_FLOOR_MG = 0.5      # relative residuals, but never divided by less than this
MIN_QUANTITY_MG = 0.1        # "the first 0.1 mg": the minimum energizing time, and the
#                              smallest quantity a row's energizing time is inverted for
START_FACTOR = (0.5, 2.0)    # each free parameter within this factor of its start (and
#                              within its range)
DIFF_STEPS = (1e-2, 1e-3)    # relative steps of the finite-difference Jacobian, in turn: the
#                              wide one sees past the kinks of the characteristic (1e-3 alone
#                              left a 6 x 10 passenger-car bench map at 2.5 % RMS, 6 % off),
#                              the narrow one then converges (1e-2 alone stopped the 16 x 20
#                              bench at 0.5 % RMS, 0.7 % off; both: exact)
ET_TOLERANCE_S = 1e-9        # brentq's tolerance on an inverted energizing time
RESTARTS = 4                 # least_squares restarted from where it stopped, at most
RESTART_GAIN = 0.01          # ... while a run lowers the cost by more than this fraction
ONSET_QUANTITY_MG = 2.0      # the fit's second start: a fit without the rows below this; at the
#                              onset the quantity is a rough function of the parameters (the
#                              armature's ballistic launch, bounces, a needle that just lifts
#                              or not), and a trust region started there stops in a local
#                              minimum (passenger-car 16 x 20 bench map: 3.9 % RMS, parameters
#                              5-6 % off; started from a fit to the rest: exact)
ONSET_ROWS_PER_FREE = 2      # ... when at least this many rows per free parameter remain

# What sets a characteristic, in the order a fit can tell them apart (docs/calibration.md,
# "What is fitted", has the measured sensitivities and correlations behind this choice):
# the spray holes set the slope (flow at full lift), the inlet orifice how fast the working
# chamber refills (closing delay), the armature preload when the valve opens and closes
# against the magnet force, and the control valve's outflow passage how fast the chamber
# empties (opening delay).
BASE_FREE_PARAMETERS = (
    "nozzle_hole_diameter_m",
    "inlet_orifice_diameter_m",
    "outlet_orifice_diameter_m",
    "armature_spring_preload_n",
)
# The outflow passage is whichever of the two limits the flow: the outlet orifice, or, for a
# ball-seat valve whose curtain (pi d_seat x) stays the narrower passage over (nearly) the
# whole stroke, the seat. The valve law is min(orifice, curtain): a passage that does not
# limit has no effect at all (sensitivity 0 on the heavy-duty preset), and one that limits
# only over the last few um of the stroke loses its effect as soon as the fit moves it by a
# few % (on passenger-car the curtain reaches the orifice at 0.050 of 0.055 mm: an orifice
# 10 % larger is never the limit, and a fit freeing it wanders to its bound). The seat
# moves the curtain on either side of that crossing, so it stays identifiable.
CURTAIN_LIMITED_RATIO = 1.25     # curtain at full stroke below this times the orifice area
CURTAIN_FREE_PARAMETER = "valve_seat_diameter_m"
# No drive current by default. On an ECU table (1-60 mg at 400-1600 bar) the hold current's
# sensitivity is 1-2 % of the others' on every preset (0.02 on the paper's armature with a
# 19 A peak, 0.09 passenger-car, 0.2 heavy-duty, against 1-28): the pulses that matter end
# in the peak phase or the armature drops in the same time from any hold current. The peak
# current is almost indistinguishable from the preload. Both are the ECU's power-stage
# settings, which the user knows; --free frees them.
# A short armature stroke (modern ballistic control valves): the control-chamber volume sets
# how fast the chamber pressure falls, so when the needle lifts; with it the table is the
# best conditioned of the sets measured.
SHORT_STROKE_M = 0.1e-3
SHORT_STROKE_FREE_PARAMETERS = ("chamber_dead_volume_m3",)


def curtain_limited(params: InjectorParameters) -> bool:
    """A ball-seat valve whose curtain at full stroke is below ``CURTAIN_LIMITED_RATIO``
    times the outlet orifice's area: the curtain sets the outflow over (nearly) the whole
    stroke, the orifice at most over its last part."""
    if params.valve_curtain_flow_coefficient <= 0.0:
        return False
    curtain = (params.valve_curtain_flow_coefficient * math.pi * params.valve_seat_diameter_m
               * params.armature_stroke_m)
    orifice = (params.outlet_flow_coefficient * math.pi / 4
               * params.outlet_orifice_diameter_m ** 2)
    return curtain < CURTAIN_LIMITED_RATIO * orifice


@dataclass(frozen=True)
class MapRow:
    """One row of a map; ``line`` is its line in the file (0 for generated rows)."""

    rail_pressure_bar: float
    energizing_time_us: float
    quantity_mg: float
    line: int = 0

    def to_dict(self) -> dict[str, float]:
        return {"rail_pressure_bar": self.rail_pressure_bar,
                "energizing_time_us": self.energizing_time_us,
                "quantity_mg": self.quantity_mg, "line": self.line}


# ---------------------------------------------------------------------------------------
# MAP.csv

def read_map_csv(path: str | Path) -> list[MapRow]:
    """The rows of MAP.csv: a header naming ``COLUMNS`` (any order, other columns ignored),
    then one row per line (blank lines skipped). Everything is checked before anything is
    returned: a missing column, a non-number, NaN, a negative or out-of-range value raises
    ``ValueError`` naming ``file:line``, the value and what was expected."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")     # a spreadsheet's BOM is not a name
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not UTF-8 text; expected a CSV file with the columns "
                         f"{', '.join(COLUMNS)}") from None
    lines = text.splitlines()
    header_at = next((k for k, line in enumerate(lines) if line.strip()), None)
    if header_at is None:
        raise ValueError(f"{path}: empty; expected a header line with {', '.join(COLUMNS)} "
                         "and at least one row")
    delimiter = ";" if ";" in lines[header_at] and "," not in lines[header_at] else ","
    reader = csv.reader(lines, delimiter=delimiter)
    rows: list[MapRow] = []
    index: dict[str, int] = {}
    for number, cells in enumerate(reader, start=1):
        if not any(c.strip() for c in cells):
            continue
        if not index:
            names = [c.strip() for c in cells]
            missing = [c for c in COLUMNS if c not in names]
            if missing:
                raise ValueError(
                    f"{path}:{number}: missing column {', '.join(missing)}; expected a header "
                    f"with {', '.join(COLUMNS)} (found: {', '.join(names)})")
            index = {c: names.index(c) for c in COLUMNS}
            width = len(names)
            continue
        if len(cells) < width:
            raise ValueError(f"{path}:{number}: {len(cells)} values, expected {width} as in "
                             "the header")
        values = [_cell(path, number, c, cells[index[c]]) for c in COLUMNS]
        rows.append(MapRow(*values, line=number))
    if not rows:
        raise ValueError(f"{path}: no rows after the header; expected at least one row of "
                         f"{', '.join(COLUMNS)}")
    return rows


def _cell(path: Path, line: int, column: str, text: str) -> float:
    low, high = RANGES[column]
    unit = UNITS[column]
    expected = f"expected {unit} in [{low:g}, {high:g}]"
    try:
        value = float(text.strip())
    except ValueError:
        raise ValueError(f"{path}:{line}: {column} = {text.strip()!r} is not a number; "
                         f"{expected}") from None
    if not math.isfinite(value):
        raise ValueError(f"{path}:{line}: {column} = {text.strip()} is not a finite number; "
                         f"{expected}")
    if value < 0:
        raise ValueError(f"{path}:{line}: {column} = {value:g} is negative; {expected}")
    if not low <= value <= high:
        raise ValueError(f"{path}:{line}: {column} = {value:g} is out of range; {expected}")
    return value


def write_map_csv(path: str | Path, rows: Sequence[MapRow]) -> None:
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(COLUMNS)
        for r in rows:
            writer.writerow([f"{r.rail_pressure_bar:g}", f"{r.energizing_time_us:.2f}",
                             f"{r.quantity_mg:.4f}"])


# ---------------------------------------------------------------------------------------
# free parameters

def default_free_parameters(params: InjectorParameters) -> tuple[str, ...]:
    """The parameters ``fit_map`` fits by default for this parameter set: spray holes, inlet
    orifice, the outflow passage that limits (outlet orifice, or the valve seat of a
    curtain-limited ball valve), armature preload; and the control-chamber volume for a
    short-stroke armature. No drive current (see above)."""
    free = list(BASE_FREE_PARAMETERS)
    if curtain_limited(params):
        free[free.index("outlet_orifice_diameter_m")] = CURTAIN_FREE_PARAMETER
    if params.armature_stroke_m <= SHORT_STROKE_M:
        free += SHORT_STROKE_FREE_PARAMETERS
    return tuple(free)


def check_free_parameters(names: Sequence[str]) -> tuple[str, ...]:
    """``names`` as a tuple, or ``ValueError`` naming the closest parameter to a wrong one."""
    import difflib

    known = parameter_names()
    out: list[str] = []
    for name in names:
        if name not in known:
            close = difflib.get_close_matches(name, known, n=1, cutoff=0.0)
            raise ValueError(f"--free {name!r} is not a parameter name; the closest is "
                             f"{close[0]!r} (docs/parameters.md lists them)")
        if name in out:
            raise ValueError(f"--free {name!r} is named twice")
        out.append(name)
    if not out:
        raise ValueError("--free names no parameter; expected NAME,NAME,...")
    return tuple(out)


# ---------------------------------------------------------------------------------------
# evaluating shots on all cores

def _quantities(job: tuple[InjectorParameters, list[tuple[float, float]]]) -> list[float]:
    params, points = job
    return [simulate_shot(et_s, rail_pa, params).quantity_mg for et_s, rail_pa in points]


class _Shots:
    """Quantities for many (parameter set, point) pairs, spread over worker processes in
    fixed chunks (same inputs, same chunks, same results)."""

    def __init__(self, workers: int | None, progress: Callable[[int], None] | None):
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.progress = progress
        self.pool: Executor | None = None
        self.shots = 0

    def __enter__(self) -> "_Shots":
        if self.workers > 1:
            self.pool = ProcessPoolExecutor(max_workers=self.workers)
        return self

    def __exit__(self, *exc) -> None:
        if self.pool is not None:
            self.pool.shutdown(cancel_futures=True)

    def map(self, fn, jobs: list, sizes: list[int]) -> list:
        out = []
        results = self.pool.map(fn, jobs) if self.pool is not None else map(fn, jobs)
        for result, size in zip(results, sizes):
            out.append(result)
            self.shots += size
            if self.progress:
                self.progress(size)
        return out

    def quantities(self, param_sets: Sequence[InjectorParameters],
                   points: Sequence[tuple[float, float]]) -> np.ndarray:
        """(len(param_sets), len(points)) quantities in mg."""
        # About four jobs per worker in all, so that uneven shots even out.
        per_set = -(-4 * self.workers // max(1, len(param_sets))) if self.workers > 1 else 1
        n_chunks = max(1, min(len(points), per_set))
        bounds = np.linspace(0, len(points), n_chunks + 1).round().astype(int)
        jobs, sizes = [], []
        for p in param_sets:
            for a, b in zip(bounds[:-1], bounds[1:]):
                jobs.append((p, list(points[a:b])))
                sizes.append(int(b - a))
        flat = [q for chunk in self.map(_quantities, jobs, sizes) for q in chunk]
        return np.array(flat, dtype=float).reshape(len(param_sets), len(points))


def _points(rows: Sequence[MapRow]) -> list[tuple[float, float]]:
    return [(r.energizing_time_us * 1e-6, r.rail_pressure_bar * 1e5) for r in rows]


# ---------------------------------------------------------------------------------------
# the characteristic, inverted

def _et_grid_s(max_et_s: float) -> np.ndarray:
    """Energizing times the characteristic is scanned on before ``brentq`` refines a
    crossing: 5 us steps over the first 0.5 ms (where pilots and the steep onset are), then
    steps of 1/150 of the range."""
    top = min(ENERGIZING_TIME_RANGE_S[1], max(1.5 * max_et_s, 1e-3))
    fine = np.arange(0.0, 0.5e-3, 5e-6)
    coarse = np.linspace(0.5e-3, top, max(2, int(math.ceil((top - 0.5e-3) / (top / 150)))))
    return np.concatenate([fine, coarse])


def _crossing_s(q_of, grid_s: np.ndarray, grid_q: np.ndarray, target_mg: float,
                near_s: float | None = None) -> float | None:
    """An energizing time where the characteristic delivers ``target_mg``: the first one, or
    with ``near_s`` the one nearest to it (a characteristic that dips crosses a quantity
    more than once; judging a map row by a crossing far from its own energizing time would
    count the dip against a model that matches the row)."""
    d = grid_q - target_mg
    # grid intervals over which the characteristic reaches or passes the target
    ks = np.nonzero((d[:-1] < 0) & (d[1:] >= 0) | (d[:-1] >= 0) & (d[1:] < 0))[0] + 1
    exact = np.nonzero(d == 0)[0]           # touching it counts (a dip's bottom)
    if d[0] >= 0:
        ks = np.concatenate([[0], ks])
    ks = np.union1d(ks, exact).astype(int)
    if len(ks) == 0:
        return None
    if near_s is None:
        k = int(ks[0])
    else:
        mid = np.where(ks > 0, 0.5 * (grid_s[ks - 1] + grid_s[ks]), grid_s[0])
        k = int(ks[np.argmin(np.abs(mid - near_s))])
    if k == 0 or d[k] == 0:
        return float(grid_s[k])
    return float(brentq(lambda t: q_of(t) - target_mg, grid_s[k - 1], grid_s[k],
                        xtol=ET_TOLERANCE_S, rtol=1e-12))


def _invert_pressure(job) -> dict[str, Any]:
    """Per rail pressure: the scanned curve, the first-0.1-mg energizing time, and the
    energizing time of each target quantity (nearest to its hint, when it has one)."""
    params, rail_pa, targets, max_et_s, solver = job
    shots = [0]

    def q_of(t: float) -> float:
        shots[0] += 1
        return simulate_shot(float(t), rail_pa, params, solver=solver).quantity_mg

    # The rows' own energizing times join the scan: on a characteristic that dips, a
    # crossing narrower than the grid's step is still found where the row is.
    hints = [near for _, near in targets if near is not None]
    grid = np.unique(np.concatenate([_et_grid_s(max_et_s), hints]))
    curve = np.array([q_of(t) for t in grid])
    if targets and max(q for q, _ in targets) > curve.max():
        grid = np.append(grid, ENERGIZING_TIME_RANGE_S[1])   # the longest pulse there is
        curve = np.append(curve, q_of(grid[-1]))
    min_et = _crossing_s(q_of, grid, curve, MIN_QUANTITY_MG)
    ets = [_crossing_s(q_of, grid, curve, q, near) if q >= MIN_QUANTITY_MG else None
           for q, near in targets]
    return {"curve_et_s": grid, "curve_mg": curve, "min_et_s": min_et, "et_s": ets,
            "shots": shots[0]}


# ---------------------------------------------------------------------------------------
# the report

@dataclass
class RowReport:
    row: MapRow
    model_quantity_mg: float               # at the row's energizing time
    quantity_error_mg: float
    quantity_error_pct: float              # relative to max(map, QUANTITY_FLOOR_MG)
    model_energizing_time_us: float | None  # for the row's quantity, the crossing nearest
    #                                         the row's energizing time (None: < 0.1 mg, or
    energizing_time_error_us: float | None  # beyond the model's reach)
    energizing_time_error_pct: float | None

    def to_dict(self) -> dict[str, Any]:
        return {**self.row.to_dict(), "model_quantity_mg": self.model_quantity_mg,
                "quantity_error_mg": self.quantity_error_mg,
                "quantity_error_pct": self.quantity_error_pct,
                "model_energizing_time_us": self.model_energizing_time_us,
                "energizing_time_error_us": self.energizing_time_error_us,
                "energizing_time_error_pct": self.energizing_time_error_pct}


@dataclass
class PressureReport:
    rail_pressure_bar: float
    map_min_energizing_time_us: float | None     # first 0.1 mg, interpolated in the map
    map_min_method: str                          # "interpolated" | "extrapolated" | "none"
    model_min_energizing_time_us: float | None
    curve_energizing_time_us: np.ndarray         # the model's characteristic (plots)
    curve_quantity_mg: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        return {"rail_pressure_bar": self.rail_pressure_bar,
                "map_min_energizing_time_us": self.map_min_energizing_time_us,
                "map_min_method": self.map_min_method,
                "model_min_energizing_time_us": self.model_min_energizing_time_us}


@dataclass
class MapReport:
    rows: list[RowReport]
    pressures: list[PressureReport]
    shots: int

    @property
    def quantity_errors_pct(self) -> np.ndarray:
        return np.array([r.quantity_error_pct for r in self.rows])

    @property
    def energizing_time_errors_pct(self) -> np.ndarray:
        return np.array([r.energizing_time_error_pct for r in self.rows
                         if r.energizing_time_error_pct is not None])

    def summary(self) -> dict[str, Any]:
        q = self.quantity_errors_pct
        et = self.energizing_time_errors_pct
        worst_q = int(np.argmax(np.abs(q)))
        out: dict[str, Any] = {
            "rows": len(self.rows),
            "rms_quantity_error_pct": float(np.sqrt(np.mean(q ** 2))),
            "worst_quantity_error_pct": float(q[worst_q]),
            "worst_quantity_line": self.rows[worst_q].row.line,
            "rows_with_energizing_time": int(len(et)),
        }
        if len(et):
            with_et = [r for r in self.rows if r.energizing_time_error_pct is not None]
            worst_et = int(np.argmax(np.abs(et)))
            out.update({
                "rms_energizing_time_error_pct": float(np.sqrt(np.mean(et ** 2))),
                "worst_energizing_time_error_pct": float(et[worst_et]),
                "worst_energizing_time_line": with_et[worst_et].row.line,
                "median_abs_energizing_time_error_pct": float(np.median(np.abs(et))),
                "p90_abs_energizing_time_error_pct": float(np.percentile(np.abs(et), 90)),
            })
        out["unreached_rows"] = sum(1 for r in self.rows if r.row.quantity_mg >=
                                    MIN_QUANTITY_MG and r.model_energizing_time_us is None)
        return out

    def within(self, tolerance_pct: float) -> bool:
        """The ECU criterion (``vinjector validate --map --tolerance``): every row with
        fuel has the model's energizing time for its quantity within ``tolerance_pct``;
        every row without fuel (below 0.1 mg) is not reached by the model before
        ``(1 - tolerance_pct / 100)`` times its energizing time."""
        return all(self.row_ok(r, tolerance_pct) for r in self.rows)

    def row_ok(self, r: RowReport, tolerance_pct: float) -> bool:
        if r.row.quantity_mg >= MIN_QUANTITY_MG:
            return (r.energizing_time_error_pct is not None
                    and abs(r.energizing_time_error_pct) <= tolerance_pct)
        p = next(p for p in self.pressures if p.rail_pressure_bar == r.row.rail_pressure_bar)
        first = p.model_min_energizing_time_us
        return first is None or first >= r.row.energizing_time_us * (1 - tolerance_pct / 100)

    def to_dict(self, tolerance_pct: float | None = None) -> dict[str, Any]:
        rows = [r.to_dict() for r in self.rows]
        if tolerance_pct is not None:
            for d, r in zip(rows, self.rows):
                d["ok"] = self.row_ok(r, tolerance_pct)
        return {"summary": self.summary(), "rows": rows,
                "pressures": [p.to_dict() for p in self.pressures], "shots": self.shots}


def _map_min_et_us(rows: Sequence[MapRow]) -> tuple[float | None, str]:
    """Where the map reaches 0.1 mg: interpolated between its rows, extrapolated from its
    two shortest rows when all of them have more, none when it cannot be told."""
    pts = sorted((r.energizing_time_us, r.quantity_mg) for r in rows)
    for (t0, q0), (t1, q1) in zip(pts, pts[1:]):
        if q0 < MIN_QUANTITY_MG <= q1:
            return t0 + (MIN_QUANTITY_MG - q0) * (t1 - t0) / (q1 - q0), "interpolated"
    if len(pts) >= 2 and pts[0][1] >= MIN_QUANTITY_MG:
        (t0, q0), (t1, q1) = pts[0], pts[1]
        if q1 > q0 and t1 > t0:
            t = t0 - (q0 - MIN_QUANTITY_MG) * (t1 - t0) / (q1 - q0)
            if t >= 0:
                return t, "extrapolated"
    return None, "none"


def _quantity_error_pct(model_mg: np.ndarray, map_mg: np.ndarray) -> np.ndarray:
    return 100.0 * (model_mg - map_mg) / np.maximum(map_mg, QUANTITY_FLOOR_MG)


def map_report(rows: Sequence[MapRow], params: InjectorParameters, *,
               workers: int | None = None, solver: str = "fast",
               progress: Callable[[int], None] | None = None,
               _shots: _Shots | None = None) -> MapReport:
    """The model against the map, row by row and per rail pressure (no fitting)."""
    rows = list(rows)
    if _shots is None:
        with _Shots(workers, progress) as shots:
            return map_report(rows, params, solver=solver, _shots=shots)
    shots = _shots
    if solver == "fast":
        q_model = shots.quantities([params], _points(rows))[0]
    else:
        jobs = [(params, [p]) for p in _points(rows)]
        q_model = np.array([q[0] for q in shots.map(
            _reference_quantities, jobs, [1] * len(jobs))])
    rails = sorted({r.rail_pressure_bar for r in rows})
    by_rail = {rail: [k for k, r in enumerate(rows) if r.rail_pressure_bar == rail]
               for rail in rails}
    max_et_s = max(r.energizing_time_us for r in rows) * 1e-6
    jobs = [(params, rail * 1e5, [(rows[k].quantity_mg, rows[k].energizing_time_us * 1e-6)
                                  for k in by_rail[rail]], max_et_s, solver)
            for rail in rails]
    # The progress bar counts the scan (grid) shots; brentq's few are counted afterwards.
    sizes = [len(_et_grid_s(max_et_s))] * len(jobs)
    inverted = shots.map(_invert_pressure, jobs, sizes)
    et_model: list[float | None] = [None] * len(rows)
    pressures = []
    for rail, inv in zip(rails, inverted):
        shots.shots += inv["shots"] - len(_et_grid_s(max_et_s))
        for k, et in zip(by_rail[rail], inv["et_s"]):
            et_model[k] = et
        map_min, method = _map_min_et_us([rows[k] for k in by_rail[rail]])
        pressures.append(PressureReport(
            rail, map_min, method,
            None if inv["min_et_s"] is None else inv["min_et_s"] * 1e6,
            inv["curve_et_s"] * 1e6, inv["curve_mg"]))
    map_q = np.array([r.quantity_mg for r in rows])
    q_err_pct = _quantity_error_pct(q_model, map_q)
    out = []
    for k, r in enumerate(rows):
        et_us = None if et_model[k] is None else et_model[k] * 1e6
        et_err = None if et_us is None else et_us - r.energizing_time_us
        et_pct = (None if et_err is None or r.energizing_time_us <= 0
                  else 100.0 * et_err / r.energizing_time_us)
        out.append(RowReport(r, float(q_model[k]), float(q_model[k] - r.quantity_mg),
                             float(q_err_pct[k]), et_us, et_err, et_pct))
    return MapReport(out, pressures, shots.shots)


def _reference_quantities(job) -> list[float]:
    params, points = job
    return [simulate_shot(et_s, rail_pa, params, solver="reference").quantity_mg
            for et_s, rail_pa in points]


# ---------------------------------------------------------------------------------------
# identifiability

IDENTIFIABILITY_STEP = 0.01      # relative step of the central differences: wide enough to
#                                  see past a kink (a body reaching its stop or not)


@dataclass
class Identifiability:
    """How well a map tells the parameters ``names`` apart at ``params``: the Jacobian of
    the fit's relative residuals with respect to log parameters (central differences)."""

    names: tuple[str, ...]
    sensitivity: np.ndarray          # RMS over rows of d residual / d ln parameter
    singular_value_ratio: float      # smallest / largest of the unit-column Jacobian
    correlation: np.ndarray          # of the fitted parameters, from (J^T J)^-1

    def max_abs_correlation(self) -> float:
        off = np.abs(self.correlation - np.eye(len(self.names)))
        return float(np.nanmax(off)) if len(self.names) > 1 else 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"names": list(self.names), "sensitivity": self.sensitivity.tolist(),
                "singular_value_ratio": self.singular_value_ratio,
                "correlation": self.correlation.tolist(),
                "max_abs_correlation": self.max_abs_correlation()}


def identifiability(rows: Sequence[MapRow], params: InjectorParameters,
                    names: Sequence[str], *, workers: int | None = None) -> Identifiability:
    """Sensitivities, the singular-value ratio and the parameter correlations of a fit of
    ``names`` to ``rows`` at ``params``. A sensitivity near 0 is a parameter the map does not
    see; a ratio near 0 or a correlation near +-1, parameters it cannot tell apart."""
    names = check_free_parameters(names)
    rows = list(rows)
    map_q = np.array([r.quantity_mg for r in rows])
    weight = 1.0 / np.maximum(map_q, QUANTITY_FLOOR_MG)
    h = IDENTIFIABILITY_STEP
    sets = ([params.replace(**{n: getattr(params, n) * (1 + h)}) for n in names]
            + [params.replace(**{n: getattr(params, n) * (1 - h)}) for n in names])
    with _Shots(workers, None) as shots:
        q = shots.quantities(sets, _points(rows))
    k = len(names)
    jac = ((q[:k] - q[k:]) / (2 * h) * weight).T
    norms = np.linalg.norm(jac, axis=0)
    unit = jac / np.where(norms > 0, norms, 1.0)
    sv = np.linalg.svd(unit, compute_uv=False)
    with np.errstate(all="ignore"):
        cov = np.linalg.pinv(jac.T @ jac)
        d = np.sqrt(np.diag(cov))
        corr = cov / np.outer(d, d)
    return Identifiability(names, norms / math.sqrt(len(rows)),
                           float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0, corr)


# ---------------------------------------------------------------------------------------
# the fit

@dataclass
class MapFit:
    params: InjectorParameters            # the start with the fitted values
    start: InjectorParameters
    free: tuple[str, ...]
    values: dict[str, float]              # fitted value of each free parameter
    bounds: dict[str, tuple[float, float]]
    at_bound: list[str]                   # free parameters that ended on a bound
    evaluations: int                      # residual evaluations (Jacobians not counted)
    jacobians: int
    shots: int                            # shots simulated by the fit
    rms_quantity_error_pct: float
    status: str                           # least_squares' message
    report: MapReport | None = None
    stages: int = 1                       # 2: also fitted from a fit to the map's body

    def to_dict(self) -> dict[str, Any]:
        return {
            "free": {n: {"start": getattr(self.start, n), "fitted": self.values[n],
                         "change_pct": 100.0 * (self.values[n] / getattr(self.start, n) - 1)
                         if getattr(self.start, n) else None,
                         "bounds": list(self.bounds[n]), "at_bound": n in self.at_bound}
                     for n in self.free},
            "evaluations": self.evaluations, "jacobians": self.jacobians,
            "shots": self.shots, "rms_quantity_error_pct": self.rms_quantity_error_pct,
            "status": self.status, "stages": self.stages,
            "report": None if self.report is None else self.report.to_dict(),
        }


def parameter_bounds(params: InjectorParameters, name: str,
                     factor: tuple[float, float] = START_FACTOR) -> tuple[float, float]:
    """A free parameter's bounds: its allowed range, narrowed to ``factor`` around its start
    (a start of 0 keeps the whole range)."""
    low, high = parameter_info()[name]["range"]
    x0 = getattr(params, name)
    if x0 > 0:
        low, high = max(low, factor[0] * x0), min(high, factor[1] * x0)
    return float(low), float(high)


def fit_map(rows: Sequence[MapRow], start: InjectorParameters,
            free: Sequence[str] | None = None, *, workers: int | None = None,
            progress: Callable[[int], None] | None = None, report: bool = True,
            max_evaluations: int = 100) -> MapFit:
    """Fit ``free`` (default ``default_free_parameters(start)``) to the map's quantities.

    ``scipy.optimize.least_squares`` (trust region, bounds from ``parameter_bounds``) on
    the relative residuals; the Jacobian is forward differences, all its shots in one batch
    over the workers. Fitted to all rows from the start, and (when the map has rows below
    ``ONSET_QUANTITY_MG`` and enough above) also from where a fit to the rows above ended;
    the lower cost wins. Each fit runs with the Jacobian steps ``DIFF_STEPS`` in turn;
    ``max_evaluations`` is per step. Deterministic: the same rows, start and free give the
    same fit.
    """
    rows = list(rows)
    free = check_free_parameters(default_free_parameters(start) if free is None else free)
    if len(rows) < len(free):
        raise ValueError(f"the map has {len(rows)} rows for {len(free)} free parameters; "
                         "expected at least one row per free parameter")
    x0 = np.array([getattr(start, n) for n in free], dtype=float)
    scale = np.where(x0 > 0, x0, [np.diff(parameter_info()[n]["range"])[0] / 10 for n in free])
    bounds = {n: parameter_bounds(start, n) for n in free}
    lb = np.array([bounds[n][0] for n in free]) / scale
    ub = np.array([bounds[n][1] for n in free]) / scale
    body = [r for r in rows if r.quantity_mg >= ONSET_QUANTITY_MG]
    stages = [body, rows] if ONSET_ROWS_PER_FREE * len(free) <= len(body) < len(rows) \
        else [rows]

    def params_of(z: np.ndarray) -> InjectorParameters:
        return start.replace(**{n: float(v * s) for n, v, s in zip(free, z, scale)})

    counts = {"fun": 0, "jac": 0}

    with _Shots(workers, progress) as shots:
        def solve(stage_rows: list[MapRow], z: np.ndarray):
            points = _points(stage_rows)
            map_q = np.array([r.quantity_mg for r in stage_rows])
            weight = 1.0 / np.maximum(map_q, QUANTITY_FLOOR_MG)
            cache: dict[bytes, np.ndarray] = {}

            def residuals_of(zs: list[np.ndarray]) -> list[np.ndarray]:
                missing = [z for z in zs if z.tobytes() not in cache]
                if missing:
                    q = shots.quantities([params_of(z) for z in missing], points)
                    for z, qz in zip(missing, q):
                        cache[z.tobytes()] = (qz - map_q) * weight
                return [cache[z.tobytes()] for z in zs]

            def fun(z: np.ndarray) -> np.ndarray:
                counts["fun"] += 1
                return residuals_of([z])[0]

            def jac(z: np.ndarray) -> np.ndarray:
                counts["jac"] += 1
                steps = step[0] * np.maximum(1.0, np.abs(z))
                steps = np.where(z + steps > ub, -steps, steps)   # stay inside the bounds
                moved = []
                for k, h in enumerate(steps):
                    zk = z.copy()
                    zk[k] += h
                    moved.append(zk)
                f0, *fk = residuals_of([z] + moved)
                return np.column_stack([(f - f0) / h for f, h in zip(fk, steps)])

            # A trust region that collapsed on a kink of the characteristic (a body reaching
            # its stop or not) stops the solver early; a restart from where it stopped, with
            # a fresh radius, goes on while that still lowers the cost noticeably.
            step = [DIFF_STEPS[0]]
            for step[0] in DIFF_STEPS:
                used = counts["fun"]
                for _ in range(RESTARTS + 1):
                    fit = least_squares(fun, z, jac=jac, bounds=(lb, ub), x_scale="jac",
                                        ftol=1e-10, xtol=1e-8, gtol=1e-10,
                                        max_nfev=max(1, max_evaluations
                                                     - (counts["fun"] - used)))
                    improved = fit.cost < (1.0 - RESTART_GAIN) * float(
                        0.5 * np.sum(residuals_of([z])[0] ** 2))
                    z = fit.x
                    if not improved or counts["fun"] - used >= max_evaluations:
                        break
            return fit

        # Two starts for the fit to all rows: the start itself, and where a fit to the
        # body of the map (the rows of ONSET_QUANTITY_MG or more) ended. The one with the
        # lower cost wins (the first on a tie): either can stop in a local minimum that the
        # other avoids (the body alone may not tell the parameters apart; the onset may
        # trap a start far from the answer).
        z0 = np.clip(x0 / scale, lb, ub)
        fit = solve(rows, z0)
        if len(stages) > 1:
            body_fit = solve(stages[0], z0)
            other = solve(rows, body_fit.x)
            if other.cost < fit.cost:
                fit = other
        params = params_of(fit.x)
        at_bound = [n for n, z, a, b in zip(free, fit.x, lb, ub)
                    if math.isclose(z, a, rel_tol=1e-6) or math.isclose(z, b, rel_tol=1e-6)]
        rms = float(100.0 * np.sqrt(np.mean(fit.fun ** 2)))
        result = MapFit(params=params, start=start, free=free,
                        values={n: getattr(params, n) for n in free}, bounds=bounds,
                        at_bound=at_bound, evaluations=counts["fun"],
                        jacobians=counts["jac"], shots=shots.shots,
                        rms_quantity_error_pct=rms, status=str(fit.message),
                        stages=len(stages))
        if report:
            result.report = map_report(rows, params, _shots=shots)
    return result


# ---------------------------------------------------------------------------------------
# synthetic maps

def model_map(params: InjectorParameters, rail_pressures_bar: Sequence[float],
              energizing_times_us: Sequence[float], *, workers: int | None = None
              ) -> list[MapRow]:
    """A bench-style map from a parameter set: the model's quantity at every rail pressure
    and energizing time."""
    pts = [(float(r), float(e)) for r in rail_pressures_bar for e in energizing_times_us]
    with _Shots(workers, None) as shots:
        q = shots.quantities([params], [(e * 1e-6, r * 1e5) for r, e in pts])[0]
    return [MapRow(r, e, float(qk)) for (r, e), qk in zip(pts, q)]


def model_ecu_table(params: InjectorParameters, rail_pressures_bar: Sequence[float],
                    quantities_mg: Sequence[float], *, workers: int | None = None
                    ) -> list[MapRow]:
    """An ECU-style table from a parameter set: the model's energizing time for every rail
    pressure and quantity, the first energizing time that delivers it (quantities the
    model does not reach below 20 ms are left out)."""
    quantities = [float(q) for q in quantities_mg]
    jobs = [(params, float(r) * 1e5, [(q, None) for q in quantities], 3e-3, "fast")
            for r in rail_pressures_bar]
    with _Shots(workers, None) as shots:
        inverted = shots.map(_invert_pressure, jobs, [0] * len(jobs))
    return [MapRow(float(r), et * 1e6, q)
            for r, inv in zip(rail_pressures_bar, inverted)
            for q, et in zip(quantities, inv["et_s"]) if et is not None]
