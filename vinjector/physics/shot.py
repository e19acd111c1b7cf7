"""``simulate_shot``: the one door into the physics, and ``Injector``, its stateful form."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from vinjector.errors import ModelRangeError
from vinjector.physics import model
from vinjector.physics.parameters import InjectorParameters, default_parameters
from vinjector.physics.result import InjectorFault, InjectorState, ShotResult, ShotTrace
from vinjector.physics.solvers import SOLVERS, get_solver

ENERGIZING_TIME_RANGE_S = (0.0, 20e-3)
RAIL_PRESSURE_RANGE_PA = (10e5, 2000e5)     # the fuel correlations hold to 200 MPa
SUPPLY_VOLTAGE_RANGE_V = (0.0, 400.0)
FUEL_TEMPERATURE_RANGE_C = (-40.0, 150.0)
SAMPLE_INTERVAL_RANGE_S = (0.1e-6, 1e-3)
DURATION_RANGE_S = (0.0, 1.0)
# Longest a shot is followed after the pulse ends before it is reported as not at rest
# (only a needle stuck open, or a parameter set that never closes, gets there).
SETTLE_WINDOW_S = 20e-3
MAX_TRACE_ROWS = 2_000_000


def _check(name: str, value: Any, bounds: tuple[float, float], unit: str,
           low_open: bool = False) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} is not a number") from None
    low, high = bounds
    ok = math.isfinite(x) and (low < x if low_open else low <= x) and x <= high
    if not ok:
        bracket = "(" if low_open else "["
        raise ModelRangeError(
            f"{name} = {x:g} {unit} is outside the model's range "
            f"{bracket}{low:g}, {high:g}] {unit}")
    return x


def simulate_shot(
    energizing_time_s: float,
    rail_pressure_pa: float,
    params: InjectorParameters | None = None,
    *,
    solver: str = "fast",
    sample_interval_s: float | None = None,
    supply_voltage_v: float | None = None,
    fuel_temperature_c: float | None = None,
    fault: InjectorFault | dict | None = None,
    initial_state: InjectorState | dict | None = None,
    duration_s: float | None = None,
    restart_points: bool = False,
    _drive_phase: int | None = None,
    _drive_elapsed_s: float = 0.0,
) -> ShotResult:
    """Simulate one injection: a square pulse of ``energizing_time_s`` at ``rail_pressure_pa``.

    Times in the result run from the start of energizing. Without ``duration_s`` the shot is
    followed until everything is at rest again (at most ``SETTLE_WINDOW_S`` after the
    pulse); with it, exactly that long (``final_state`` is then the state at
    ``duration_s``, for continuing with the next pulse). ``sample_interval_s`` asks for the
    full trace. ``restart_points`` keeps states along the way in the result (fast solver),
    from which ``Injector`` continues a later pulse; it changes nothing else. Inputs outside
    the model's range raise ``ValueError`` naming the value.

    ``_drive_phase`` and ``_drive_elapsed_s`` are ``Injector``'s: a continuation from inside
    a peak-and-hold pulse starts in that drive phase, its clock (the peak's end) already
    ``_drive_elapsed_s`` on.
    """
    if solver not in SOLVERS:
        raise ValueError(f"solver = {solver!r} is not one of {', '.join(SOLVERS)}")
    params = default_parameters() if params is None else params
    if not isinstance(params, InjectorParameters):
        raise ValueError(f"params = {params!r} is not an InjectorParameters")
    et = _check("energizing_time_s", energizing_time_s, ENERGIZING_TIME_RANGE_S, "s")
    pl = _check("rail_pressure_pa", rail_pressure_pa, RAIL_PRESSURE_RANGE_PA, "Pa")
    volts = params.supply_voltage_v if supply_voltage_v is None else _check(
        "supply_voltage_v", supply_voltage_v, SUPPLY_VOLTAGE_RANGE_V, "V")
    fuel_c = params.fuel_reference_temperature_c if fuel_temperature_c is None else _check(
        "fuel_temperature_c", fuel_temperature_c, FUEL_TEMPERATURE_RANGE_C, "degC")
    dt = 0.0 if sample_interval_s is None else _check(
        "sample_interval_s", sample_interval_s, SAMPLE_INTERVAL_RANGE_S, "s")
    if duration_s is not None:
        duration_s = _check("duration_s", duration_s, DURATION_RANGE_S, "s", low_open=True)
    if isinstance(fault, dict):
        fault = InjectorFault.from_dict(fault)
    if isinstance(initial_state, dict):
        initial_state = InjectorState.from_dict(initial_state)
    fault = fault if fault is not None and fault.any else None
    f = fault or InjectorFault()

    lock = {None: model.LOCK_NONE, "closed": model.LOCK_CLOSED,
            "open": model.LOCK_OPEN}[f.needle_stuck]
    coil_c = params.coil_temperature_c if f.coil_temperature_c is None else f.coil_temperature_c
    c = model.derive_constants(
        params, energizing_time_s=et, rail_pressure_pa=pl, supply_voltage_v=volts,
        fuel_temperature_c=fuel_c, coil_temperature_c=coil_c, coil_open=f.coil_open,
        coil_short=f.coil_short, needle_lock=lock,
        nozzle_flow_loss_fraction=f.nozzle_flow_loss_pct / 100.0)

    state = initial_state if initial_state is not None else InjectorState.at_rest(pl)
    s0 = state.state_vector()
    # No pulse: the coil is off (the paper: short-circuited; peak-and-hold: clamped to zero).
    off = model.PULSE_QUENCH if params.drive_peak_current_a > 0.0 else model.PULSE_OFF
    modes0 = np.array([state.armature_mode, state.needle_mode, int(state.chamber_settled),
                       model.PULSE_ON if et > 0.0 else off], dtype=np.int64)
    if _drive_phase is not None and et > 0.0:
        modes0[model.M_PULSE] = _drive_phase
        c[model.C_TPEAK] = max(params.drive_peak_time_s - _drive_elapsed_s, 0.0)
    if modes0[model.M_SETTLED]:
        if modes0[model.M_ARM] == model.SEAT:
            s0[model.I_PW] = pl      # a refilled chamber follows the rail
        else:
            modes0[model.M_SETTLED] = 0   # an open one relaxes to its new balance
    if f.coil_open:
        s0[model.I_CURRENT] = 0.0
    if lock == model.LOCK_CLOSED:
        s0[model.I_Y], s0[model.I_VY], modes0[model.M_NEEDLE] = 0.0, 0.0, model.SEAT
    elif lock == model.LOCK_OPEN:
        s0[model.I_Y], s0[model.I_VY] = params.needle_stroke_m, 0.0
        modes0[model.M_NEEDLE], modes0[model.M_SETTLED] = model.TOP, 0

    t_stop = duration_s if duration_s is not None else et + SETTLE_WINDOW_S
    if dt and t_stop / dt > MAX_TRACE_ROWS:
        raise ModelRangeError(
            f"sample_interval_s = {dt:g} s gives {t_stop / dt:.0f} trace rows over "
            f"{t_stop:g} s; at most {MAX_TRACE_ROWS} are allowed")
    out = get_solver(solver)(c, s0, modes0, t_stop, dt, trace_to_rest=duration_s is None,
                             restart_points=restart_points)

    trace = None
    if out.trace is not None:
        rows = out.trace
        if duration_s is None:
            # Trace until rest (plus one sample), not to the end of the settle window.
            keep = int(math.ceil(out.end_time_s / dt)) + 1
            rows = rows[: min(len(rows), keep)]
        trace = ShotTrace.from_array(rows)

    soi = out.start_of_injection_s
    eoi = out.end_of_injection_s
    if math.isnan(soi):
        soi = math.nan
        eoi = math.nan
    elif not math.isnan(eoi) and eoi < soi:
        eoi = math.nan
    if initial_state is None and lock == model.LOCK_OPEN:
        soi = 0.0
    final_modes = out.modes.copy()
    inputs = {
        "energizing_time_s": et,
        "rail_pressure_pa": pl,
        "supply_voltage_v": volts,
        "fuel_temperature_c": fuel_c,
        "fault": fault.to_dict() if fault is not None else None,
        "initial_state": initial_state.to_dict() if initial_state is not None else None,
        "duration_s": duration_s,
        "sample_interval_s": sample_interval_s,
        "solver": solver,
    }
    return ShotResult(
        quantity_mg=out.quantity_kg * 1e6,
        start_of_injection_s=None if math.isnan(soi) else soi,
        end_of_injection_s=None if math.isnan(eoi) else eoi,
        peak_rate_mg_per_ms=out.peak_rate_kg_per_s * 1e3,
        end_time_s=out.end_time_s,
        at_rest=out.at_rest,
        final_state=InjectorState.from_arrays(out.state, final_modes),
        inputs=inputs,
        solver=solver,
        trace=trace,
        steps=out.steps,
        restart_points=out.restart_points,
    )


def rest_current(shot: Any, dt_s: float) -> tuple[float, float] | None:
    """``(t, current_a)`` of a shot that came to rest, from which its coil current decays
    in closed form up to ``dt_s`` (s after its start): the current where it came to rest
    (its last restart point, kept there by the fast solver), else the final state's at the
    end of its window when ``dt_s`` is not before that; None when neither applies (the
    caller continues the shot instead). The final state is the state at the end of the
    window, so decaying it from the time of rest counted the decay in between twice."""
    points = shot.restart_points
    if points is not None and len(points) and points[-1, 0] == shot.end_time_s:
        return float(points[-1, 0]), float(points[-1, 1 + model.I_CURRENT])
    duration_s = shot.inputs["duration_s"]
    t_final = max(shot.inputs["energizing_time_s"] + SETTLE_WINDOW_S if duration_s is None
                  else duration_s, shot.end_time_s)
    if dt_s >= t_final:
        return t_final, shot.final_state.current_a
    return None


class Injector:
    """One injector with a memory: a pulse that starts before the previous one has come to
    rest continues from the state the previous one left (pilot-main interaction).

    ``fire`` takes the pulse's start of energizing on the caller's clock (seconds); the
    result's quantity counts fuel from this pulse's start of energizing on. Pulses must come
    in time order.
    """

    def __init__(self, params: InjectorParameters | None = None, solver: str = "fast"):
        self.params = default_parameters() if params is None else params
        self.solver = solver
        self._last_start_s: float | None = None
        self._last: ShotResult | None = None

    def state_at(self, time_s: float, rail_pressure_pa: float) -> InjectorState | None:
        """The state at ``time_s``; None when the injector is at rest and unpowered."""
        if self._last is None or self._last_start_s is None:
            return None
        dt = time_s - self._last_start_s
        if dt < 0:
            raise ValueError(
                f"start_time_s = {time_s!r} s is before the previous pulse's start "
                f"{self._last_start_s!r} s; pulses must come in time order")
        last = self._last
        rest = rest_current(last, dt) if last.at_rest and dt >= last.end_time_s else None
        if rest is not None:
            # Closed form past rest: only the coil current still decays (exp(-t R / L)).
            t_ref, current_ref_a = rest
            fault = InjectorFault.from_dict(last.inputs["fault"]) or InjectorFault()
            p = self.params
            coil_c = p.coil_temperature_c if fault.coil_temperature_c is None \
                else fault.coil_temperature_c
            resistance = (0.0 if fault.coil_short else p.coil_resistance_20c_ohm) * (
                1.0 + p.coil_temperature_coefficient_per_k * (coil_c - 20.0)
            ) + p.series_resistance_ohm
            current = current_ref_a * math.exp(-(dt - t_ref) * resistance
                                               / p.coil_inductance_h)
            if abs(current) < 1e-6:
                return None
            return InjectorState.at_rest(rail_pressure_pa).__class__(
                current, 0.0, 0.0, float(rail_pressure_pa), 0.0, 0.0)
        if not last.at_rest and dt >= last.end_time_s:
            # The previous shot was followed to the end of its window without coming to
            # rest (a needle stuck open): what it reached there is a steady flow, and the
            # next pulse starts from it.
            return last.final_state
        inputs = dict(last.inputs, duration_s=max(dt, 1e-12), sample_interval_s=None)
        points = last.restart_points
        if points is not None and len(points):
            # Continue from the last restart point at or before dt rather than re-running the
            # whole previous shot (a few steps instead of hundreds).
            k = int(np.searchsorted(points[:, 0], dt, side="right")) - 1
            if k >= 0:
                row = points[k]
                t_k = float(row[0])
                n = model.N_STATE
                state = InjectorState.from_arrays(row[1:1 + n], row[1 + n:].astype(np.int64))
                if dt - t_k <= 0.0:
                    return state
                phase = int(row[1 + n + model.M_PULSE])
                pulse_on = model.PULSE_ON <= phase <= model.PULSE_HOLD
                et = last.inputs["energizing_time_s"]
                inputs.update(initial_state=state, duration_s=dt - t_k,
                              energizing_time_s=max(et - t_k, 0.0) if pulse_on else 0.0)
                if pulse_on:
                    # Inside the pulse: the drive goes on in its phase, on its own clock.
                    inputs.update(_drive_phase=phase, _drive_elapsed_s=t_k)
        return simulate_shot(params=self.params, **inputs).final_state

    def fire(self, start_time_s: float, energizing_time_s: float, rail_pressure_pa: float,
             **kwargs: Any) -> ShotResult:
        state = self.state_at(start_time_s, rail_pressure_pa)
        result = simulate_shot(energizing_time_s, rail_pressure_pa, self.params,
                               solver=self.solver, initial_state=state,
                               restart_points=True, **kwargs)
        self._last_start_s = float(start_time_s)
        self._last = result
        return result

    def reset(self) -> None:
        self._last_start_s = None
        self._last = None
