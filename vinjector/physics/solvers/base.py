"""The solver contract.

A solver integrates the hybrid system of ``vinjector.physics.model`` for one shot:

``solve(c, s0, modes0, t_stop, sample_interval_s, trace_to_rest=False, restart_points=False)
-> SolverOutput``

- ``c``: derived constants (``model.derive_constants``); ``s0``/``modes0``: the state and
  modes at the start of energizing (t = 0).
- It integrates ``model.rhs`` between events; at a zero crossing of ``model.event_values``
  (from > 0 to <= 0) it locates the crossing, calls ``model.handle_event`` (the mode
  change and what follows from it at the same instant) and goes on from there. It steps exactly onto t = energizing
  time and switches the PULSE mode off there.
- It stops at ``t_stop`` or as soon as ``model.at_rest_after_pulse`` holds; past that point
  the state is known in closed form (only the coil current decays, as exp(-R t / L)), and
  the solver fills the rest of the trace and the final state at ``t_stop`` with it. With
  ``trace_to_rest`` a solver may end the trace at the first sample at or past rest instead
  of filling it to ``t_stop`` (the caller cuts it there anyway).
- With ``restart_points`` a solver may return states along the way (``restart_points`` of
  the output: time, state, modes), from which the shot can be continued exactly as from an
  initial state; ``vinjector.Injector`` uses them to find the state where a later pulse
  starts without re-running the whole shot. A solver that returns none is asked to re-run.
- It records the first needle opening (start of injection), the last closing (end of
  injection) and the peak injection rate, and samples the trace every
  ``sample_interval_s`` from its dense output (none when it is 0). Start and end of
  injection come from ``solvers.injection`` (``begin`` at t = 0, ``event`` at each event,
  which calls ``model.handle_event``), the same code in both solvers.

Both implementations obey the same contract, so their results differ only by the
integration error; the test suite compares them over a grid of shots.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vinjector.physics import model
from vinjector.physics._jit import jit
from vinjector.physics.result import TRACE_COLUMNS

# Column indices of a sampled trace (the columns are ShotTrace's fields).
T_TIME = TRACE_COLUMNS.index("time_s")
T_VOLTAGE = TRACE_COLUMNS.index("voltage_v")
T_CURRENT = TRACE_COLUMNS.index("current_a")
T_X = TRACE_COLUMNS.index("armature_lift_m")
T_PW = TRACE_COLUMNS.index("chamber_pressure_pa")
T_Y = TRACE_COLUMNS.index("needle_lift_m")
T_RATE = TRACE_COLUMNS.index("injection_rate_kg_per_s")
T_MASS = TRACE_COLUMNS.index("quantity_kg")
N_TRACE = len(TRACE_COLUMNS)


@dataclass
class SolverOutput:
    end_time_s: float                 # when at rest (or t_stop if never)
    at_rest: bool
    start_of_injection_s: float       # nan when the needle never opened
    end_of_injection_s: float         # nan when it never closed after opening
    peak_rate_kg_per_s: float
    state: np.ndarray                 # at t_stop
    modes: np.ndarray                 # at t_stop
    quantity_kg: float
    trace: np.ndarray | None          # (n, N_TRACE) or None
    steps: int
    rejected_steps: int
    events: int
    # (k, 1 + N_STATE + N_MODES) rows of (t, state, modes), in time order, or None: points
    # from which the shot can be continued (solve(..., restart_points=True); optional).
    restart_points: np.ndarray | None = None


@jit
def write_trace_row(trace, row, t, s, c, modes, pulse_over):
    """One sample of the trace at time ``t`` from state ``s`` in drive phase ``modes``;
    ``pulse_over``: the sample is at or past the end of energizing (the step that ends there
    is still in an energizing phase)."""
    trace[row, T_TIME] = t
    if pulse_over and model.pulse_on(modes):
        if c[model.C_IPEAK] > 0.0 and s[model.I_CURRENT] > 0.0:
            trace[row, T_VOLTAGE] = -c[model.C_VCLAMP]
        else:
            trace[row, T_VOLTAGE] = 0.0
    else:
        trace[row, T_VOLTAGE] = model.coil_voltage_v(s, modes, c)
    trace[row, T_CURRENT] = s[model.I_CURRENT]
    trace[row, T_X] = s[model.I_X]
    trace[row, T_PW] = s[model.I_PW]
    trace[row, T_Y] = s[model.I_Y]
    trace[row, T_RATE] = model.injection_rate_kg_per_s(s, c)
    trace[row, T_MASS] = s[model.I_MASS]


def fill_at_rest(trace: np.ndarray, start: int, t_rest: float, s_rest: np.ndarray,
                 c: np.ndarray) -> None:
    """Trace rows from ``start`` on, past the point of rest: the current decays, the rest
    holds still (voltage is off: the pulse is over)."""
    if start >= len(trace):
        return
    t = trace[start:, T_TIME]
    tau = c[model.C_L] / c[model.C_R]
    trace[start:, T_VOLTAGE] = 0.0
    trace[start:, T_CURRENT] = s_rest[model.I_CURRENT] * np.exp(-(t - t_rest) / tau)
    trace[start:, T_X] = s_rest[model.I_X]
    trace[start:, T_PW] = s_rest[model.I_PW]
    trace[start:, T_Y] = s_rest[model.I_Y]
    trace[start:, T_RATE] = 0.0
    trace[start:, T_MASS] = s_rest[model.I_MASS]


def state_after_rest(t_rest: float, s_rest: np.ndarray, t: float, c: np.ndarray) -> np.ndarray:
    s = s_rest.copy()
    tau = c[model.C_L] / c[model.C_R]
    s[model.I_CURRENT] = s_rest[model.I_CURRENT] * np.exp(-(t - t_rest) / tau)
    return s


# Error weights: absolute tolerances per state component (SI), for both solvers.
ABS_TOL = np.array([
    1e-5,     # current, A
    1e-10,    # armature lift, m
    1e-6,     # armature velocity, m/s
    1.0,      # chamber pressure, Pa
    1e-10,    # needle lift, m
    1e-6,     # needle velocity, m/s
    1e-12,    # injected mass, kg (1e-6 mg)
])
