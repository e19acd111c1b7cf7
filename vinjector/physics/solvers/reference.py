"""Reference solver: ``scipy.integrate.solve_ivp`` with a stiff method (Radau), event by event.

Each stretch between two events (or the pulse edge) is one ``solve_ivp`` call with the
model's event functions as terminal events; at an event the mode changes
(``model.apply_event``) and the next stretch starts from the located state. Slow, simple
and independent of the fast solver's stepping: the test suite holds the two together.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from vinjector.physics import model
from vinjector.physics.solvers import base, injection
from vinjector.physics.solvers.base import N_TRACE, SolverOutput

METHOD = "Radau"
RTOL = 1e-9
ATOL_SCALE = 1e-2      # the shared absolute tolerances, tightened
MAX_STRETCHES = 10_000


def solve(c: np.ndarray, s0: np.ndarray, modes0: np.ndarray, t_stop: float,
          sample_interval_s: float = 0.0, trace_to_rest: bool = False,
          restart_points: bool = False, rtol: float = RTOL) -> SolverOutput:
    # trace_to_rest: the whole trace is filled; the caller cuts it. restart_points: none are
    # returned; a continuation re-runs the shot (both allowed by the contract).
    s = np.asarray(s0, dtype=np.float64).copy()
    modes = np.asarray(modes0, dtype=np.int64).copy()
    et = c[model.C_ET]
    atol = base.ABS_TOL * ATOL_SCALE
    rows = 0 if sample_interval_s <= 0 else int(math.floor(t_stop / sample_interval_s + 1e-9)) + 1
    trace = np.zeros((rows, N_TRACE))
    row = 0
    if rows:
        base.write_trace_row(trace, 0, 0.0, s, c, modes, False)
        row = 1

    t = 0.0
    eoi = math.nan
    peak = model.injection_rate_kg_per_s(s, c)
    steps = 0
    events_count = 0
    at_rest = False
    soi, flight_max = injection.begin(s, modes, c)
    first_step = None
    g = np.empty(model.N_EVENTS)
    ds = np.empty(model.N_STATE)

    def fun(tt, y):
        model.rhs(tt, y, modes, c, ds)
        return ds.copy()

    def make_event(k):
        def event(tt, y):
            model.event_values(y, modes, c, g)
            return g[k]
        event.terminal = True
        event.direction = -1
        return event

    events = [make_event(k) for k in range(model.N_EVENTS)]

    for _ in range(MAX_STRETCHES):
        if model.at_rest_after_pulse(modes):
            at_rest = True
            break
        if t >= t_stop:
            break
        if t >= model.next_breakpoint_s(modes, c):
            model.switch_at_breakpoint(t, s, modes, c)
            continue
        t_end = min(model.next_breakpoint_s(modes, c), t_stop)
        # Only events whose function is positive now can fire (a body that has just left
        # a stop starts at g = 0 and must first open its gap).
        model.event_values(s, modes, c, g)
        g_start = g.copy()
        sol = solve_ivp(fun, (t, t_end), s, method=METHOD, rtol=rtol, atol=atol,
                        dense_output=True, events=events, first_step=first_step,
                        max_step=model.max_step_s(modes))
        if sol.status < 0:
            raise RuntimeError(f"reference solver failed at t = {t:g} s: {sol.message}")
        steps += sol.t.size - 1
        # Which event ended this stretch, if any: the earliest one.
        kind = -1
        t_event = sol.t[-1]
        for k in range(model.N_EVENTS):
            if sol.t_events[k].size:
                te = sol.t_events[k][0]
                if te <= t_event:
                    t_event, kind = te, k
        t_new = t_event if kind >= 0 else sol.t[-1]
        if rows:
            while row < rows and row * sample_interval_s <= t_new:
                ts = row * sample_interval_s
                base.write_trace_row(trace, row, ts, np.asarray(sol.sol(ts), dtype=np.float64),
                                     c, modes, ts >= et)
                row += 1
        for tt in sol.t:
            peak = max(peak, model.injection_rate_kg_per_s(sol.sol(tt), c))
        if modes[model.M_NEEDLE] == model.FREE:
            flight_max = max(flight_max, float(sol.y[model.I_Y].max()))
        if kind < 0:
            t = t_new
            s = sol.y[:, -1].copy()
            first_step = None
            continue
        s = np.asarray(sol.y_events[kind][0], dtype=np.float64).copy()
        # The root finder may stop a hair before the crossing; take the first point past
        # it, so that a released body's force really points away from its stop.
        for nudge in (0.0, 1e-14, 1e-13, 1e-12, 1e-11, 1e-10):
            y = np.asarray(sol.sol(t_new + nudge), dtype=np.float64)
            model.event_values(y, modes, c, g)
            if g[kind] <= 0.0:
                s = y.copy()
                t_new = t_new + nudge
                break
        restick = (t_new == t and g_start[kind] == 0.0
                   and kind in (model.EV_ARMATURE, model.EV_NEEDLE))
        t = t_new
        events_count += 1
        soi, eoi, flight_max, tiny_step = injection.event(kind, restick, t, s, modes, c,
                                                          soi, eoi, flight_max)
        peak = max(peak, model.injection_rate_kg_per_s(s, c))
        first_step = 1e-9 if tiny_step else None
    else:
        raise RuntimeError(f"reference solver needed more than {MAX_STRETCHES} stretches")

    state = s.copy()
    if at_rest:
        if rows:
            trace[row:, base.T_TIME] = np.arange(row, rows) * sample_interval_s
            base.fill_at_rest(trace, row, t, s, c)
        state = base.state_after_rest(t, s, max(t_stop, t), c)
    return SolverOutput(
        end_time_s=float(t), at_rest=at_rest, start_of_injection_s=float(soi),
        end_of_injection_s=float(eoi), peak_rate_kg_per_s=float(peak), state=state,
        modes=modes.copy(), quantity_kg=float(s[model.I_MASS]),
        trace=trace if rows else None, steps=steps, rejected_steps=0, events=events_count)
