"""Fast solver: Dormand-Prince 5(4) with dense output and event location, compiled by numba.

The end stops are modes (``model``), so the only stiffness left while the injector works is
the working chamber's pressure time constant (tens of microseconds) and the needle on its
hydraulic spring; an explicit method at that step size beats an implicit one, whose
Jacobians and LU decompositions cost more than the extra steps. The closed injector's stiff
refill tail is cut by the SETTLED mode.

Events are found by sign change of ``model.event_values`` over an accepted step and located
on the step's 4th-order continuous extension by the Illinois method.
"""

from __future__ import annotations

import math

import numpy as np

from vinjector.physics import model
from vinjector.physics._jit import jit
from vinjector.physics.solvers import base, injection
from vinjector.physics.solvers.base import N_TRACE, SolverOutput

# Butcher tableau and dense-output matrix of Dormand-Prince 5(4) (Dormand & Prince 1980;
# dense output with Shampine's optimum c6, 1986), written as scipy's RK45 writes them (a
# test keeps them equal): importing scipy.integrate for them cost every process start-up
# about a third of a second.
_C = np.array([0, 1/5, 3/10, 4/5, 8/9, 1], dtype=np.float64)
_A = np.array([
    [0, 0, 0, 0, 0],
    [1/5, 0, 0, 0, 0],
    [3/40, 9/40, 0, 0, 0],
    [44/45, -56/15, 32/9, 0, 0],
    [19372/6561, -25360/2187, 64448/6561, -212/729, 0],
    [9017/3168, -355/33, 46732/5247, 49/176, -5103/18656]], dtype=np.float64)
_B = np.array([35/384, 0, 500/1113, 125/192, -2187/6784, 11/84], dtype=np.float64)
_E = np.array([-71/57600, 0, 71/16695, -71/1920, 17253/339200, -22/525, 1/40],
              dtype=np.float64)
_P = np.array([
    [1, -8048581381/2820520608, 8663915743/2820520608, -12715105075/11282082432],
    [0, 0, 0, 0],
    [0, 131558114200/32700410799, -68118460800/10900136933, 87487479700/32700410799],
    [0, -1754552775/470086768, 14199869525/1410260304, -10690763975/1880347072],
    [0, 127303824393/49829197408, -318862633887/49829197408, 701980252875/199316789632],
    [0, -282668133/205662961, 2019193451/616988883, -1453857185/822651844],
    [0, 40617522/29380423, -110615467/29380423, 69997945/29380423]], dtype=np.float64)

RTOL = 1e-5          # the default of fast_solver_relative_tolerance_fraction
MAX_STEPS = 200_000

N_SUMMARY = 10
(S_T_END, S_SOI, S_EOI, S_PEAK, S_STEPS, S_REJECTED, S_EVENTS, S_AT_REST,
 S_SAMPLES, S_RESTARTS) = range(N_SUMMARY)

# Restart points: (t, state, modes) rows written along the way, at most this far apart in
# simulated time, after every event and where the shot comes to rest, so that a later pulse of the same injector can
# continue from the nearest one instead of re-running the whole shot.
RESTART_INTERVAL_S = 25e-6
MAX_RESTARTS = 2048


@jit
def _keep_restart(restarts, k, t, s, modes):
    if k >= restarts.shape[0]:
        return k
    restarts[k, 0] = t
    for j in range(s.shape[0]):
        restarts[k, 1 + j] = s[j]
    for j in range(modes.shape[0]):
        restarts[k, 1 + s.shape[0] + j] = modes[j]
    return k + 1


@jit
def _dense(s0, h, Q, theta, out):
    t1 = theta
    t2 = t1 * theta
    t3 = t2 * theta
    t4 = t3 * theta
    for j in range(s0.shape[0]):
        out[j] = s0[j] + h * (Q[j, 0] * t1 + Q[j, 1] * t2 + Q[j, 2] * t3 + Q[j, 3] * t4)


# nogil: the device's receive thread (and other workers) run while a shot is computed.
@jit(nogil=True)
def _integrate(c, s0, modes0, t_stop, sample_dt, trace, rtol, atol, A, B, Cn, E, P, max_steps,
               s_out, modes_out, summary, restarts):
    n = s0.shape[0]
    n_stages = 7
    s = s0.copy()
    modes = modes0.copy()
    K = np.zeros((n_stages, n))
    s_new = np.empty(n)
    tmp = np.empty(n)
    s_ev = np.empty(n)
    Q = np.empty((n, 4))
    g_old = np.empty(model.N_EVENTS)
    g_new = np.empty(model.N_EVENTS)
    g_tmp = np.empty(model.N_EVENTS)
    et = c[model.C_ET]

    t = 0.0
    eoi = math.nan
    peak = model.injection_rate_kg_per_s(s, c)
    steps = 0
    rejected = 0
    events = 0
    n_rows = trace.shape[0]
    row = 0
    sampling = sample_dt > 0.0
    if sampling and n_rows > 0:
        base.write_trace_row(trace, 0, 0.0, s, c, modes, False)
        row = 1

    soi, flight_max = injection.begin(s, modes, c)
    model.rhs(t, s, modes, c, K[0])
    model.event_values(s, modes, c, g_old)
    h = 1e-6
    at_rest = False
    n_restarts = _keep_restart(restarts, 0, t, s, modes)
    t_restart = t

    while steps < max_steps:
        if model.at_rest_after_pulse(modes):
            at_rest = True
            # The state at rest is a restart point too: past it only the coil current
            # decays, from its value here (the closed form of Injector.state_at).
            if n_restarts == 0 or restarts[n_restarts - 1, 0] != t:
                n_restarts = _keep_restart(restarts, n_restarts, t, s, modes)
            break
        if t >= t_stop:
            break
        t_target = min(t_stop, model.next_breakpoint_s(modes, c))
        h_cap = model.max_step_s(modes)
        if h > h_cap:
            h = h_cap
        hit_target = False
        if t + h >= t_target:
            h = t_target - t
            hit_target = True
        if h <= 0.0:
            # Already on the breakpoint: the drive's phase changes there.
            model.switch_at_breakpoint(t, s, modes, c)
            model.rhs(t, s, modes, c, K[0])
            model.event_values(s, modes, c, g_old)
            h = 1e-6
            continue

        # --- one Dormand-Prince step ---
        for stage in range(1, 6):
            for j in range(n):
                acc = 0.0
                for q in range(stage):
                    acc += A[stage, q] * K[q, j]
                tmp[j] = s[j] + h * acc
            model.rhs(t + Cn[stage] * h, tmp, modes, c, K[stage])
        for j in range(n):
            acc = 0.0
            for q in range(6):
                acc += B[q] * K[q, j]
            s_new[j] = s[j] + h * acc
        model.rhs(t + h, s_new, modes, c, K[6])
        err = 0.0
        for j in range(n):
            acc = 0.0
            for q in range(n_stages):
                acc += E[q] * K[q, j]
            scale = atol[j] + rtol * max(abs(s[j]), abs(s_new[j]))
            r = h * acc / scale
            err += r * r
        err = math.sqrt(err / n)
        steps += 1

        if err > 1.0:
            rejected += 1
            h *= max(0.2, 0.9 * err ** -0.2)
            continue

        # --- accepted: events, dense output where needed ---
        model.event_values(s_new, modes, c, g_new)
        need_dense = sampling and row < n_rows and row * sample_dt <= t + h
        for e in range(model.N_EVENTS):
            if g_old[e] >= 0.0 and g_new[e] <= 0.0:
                need_dense = True
        if need_dense:
            for j in range(n):
                for m in range(4):
                    acc = 0.0
                    for q in range(n_stages):
                        acc += K[q, j] * P[q, m]
                    Q[j, m] = acc
        theta_ev = 2.0
        kind = -1
        restick = False
        for e in range(model.N_EVENTS):
            if (g_old[e] == 0.0 and g_new[e] < 0.0 and e != model.EV_SETTLE
                    and e != model.EV_CURRENT):
                # A body released from a stop went straight back into it: its force did
                # not really point away (round-off at equilibrium). It stays on the stop.
                theta_ev = 0.0
                kind = e
                restick = True
                break
            if g_old[e] > 0.0 and g_new[e] <= 0.0:
                # Illinois on theta in [0, 1]
                a, fa = 0.0, g_old[e]
                b, fb = 1.0, g_new[e]
                side = 0
                for _ in range(60):
                    x = (a * fb - b * fa) / (fb - fa)
                    _dense(s, h, Q, x, s_ev)
                    model.event_values(s_ev, modes, c, g_tmp)
                    fx = g_tmp[e]
                    if fx > 0.0:
                        a, fa = x, fx
                        if side == -1:
                            fb *= 0.5
                        side = -1
                    else:
                        b, fb = x, fx
                        if side == 1:
                            fa *= 0.5
                        side = 1
                    if (b - a) * h < 1e-12:
                        break
                if b < theta_ev:
                    theta_ev = b
                    kind = e

        t_end_step = t + h
        if kind >= 0:
            t_end_step = t + theta_ev * h
        # samples inside the (possibly shortened) step
        if sampling:
            while row < n_rows:
                ts = row * sample_dt
                if ts > t_end_step:
                    break
                theta = (ts - t) / h
                _dense(s, h, Q, theta, s_ev)
                base.write_trace_row(trace, row, ts, s_ev, c, modes, ts >= et)
                row += 1

        if kind >= 0:
            _dense(s, h, Q, theta_ev, s_ev)
            t = t_end_step
            for j in range(n):
                s[j] = s_ev[j]
            events += 1
            soi, eoi, flight_max, tiny_step = injection.event(kind, restick, t, s, modes, c,
                                                              soi, eoi, flight_max)
            model.rhs(t, s, modes, c, K[0])
            model.event_values(s, modes, c, g_old)
            rate = model.injection_rate_kg_per_s(s, c)
            if rate > peak:
                peak = rate
            if tiny_step:
                # Start tiny: a body just off its stop (released, or rebounding) must see
                # its gap open (g > 0) before a step can be long enough to carry it back.
                h = 1e-9
            else:
                h = max(theta_ev * h, 1e-9)
            n_restarts = _keep_restart(restarts, n_restarts, t, s, modes)
            t_restart = t
            continue

        t = t_end_step
        for j in range(n):
            s[j] = s_new[j]
            K[0, j] = K[6, j]
        for e in range(model.N_EVENTS):
            g_old[e] = g_new[e]
        rate = model.injection_rate_kg_per_s(s, c)
        if rate > peak:
            peak = rate
        if modes[model.M_NEEDLE] == model.FREE and s[model.I_Y] > flight_max:
            flight_max = s[model.I_Y]
        if hit_target and t >= t_target and model.switch_at_breakpoint(t, s, modes, c):
            model.rhs(t, s, modes, c, K[0])
            model.event_values(s, modes, c, g_old)
        if t - t_restart >= RESTART_INTERVAL_S:
            n_restarts = _keep_restart(restarts, n_restarts, t, s, modes)
            t_restart = t
        factor = 10.0 if err == 0.0 else min(10.0, max(0.2, 0.9 * err ** -0.2))
        h *= factor

    for j in range(n):
        s_out[j] = s[j]
    for j in range(modes.shape[0]):
        modes_out[j] = modes[j]
    summary[S_T_END] = t
    summary[S_SOI] = soi
    summary[S_EOI] = eoi
    summary[S_PEAK] = peak
    summary[S_STEPS] = steps
    summary[S_REJECTED] = rejected
    summary[S_EVENTS] = events
    summary[S_AT_REST] = 1.0 if at_rest else 0.0
    summary[S_SAMPLES] = row
    summary[S_RESTARTS] = n_restarts


def trace_rows(t_stop: float, sample_interval_s: float) -> int:
    if sample_interval_s <= 0.0:
        return 0
    return int(math.floor(t_stop / sample_interval_s + 1e-9)) + 1


class Buffers:
    """What ``_integrate`` writes for one shot, allocated once and reused shot after shot
    (``integrate``): a caller that fires many shots (the device, one per injector) saves the
    allocations; ``solve`` makes fresh ones per call. One shot at a time per instance."""

    __slots__ = ("state", "modes", "summary", "restarts", "trace")

    def __init__(self, restart_points: bool = False, trace_rows: int = 0) -> None:
        self.state = np.empty(model.N_STATE)
        self.modes = np.empty(model.N_MODES, dtype=np.int64)
        self.summary = np.empty(N_SUMMARY)
        # empty, not zeros: a shot touches only the rows it writes (the pages of the rest
        # are never faulted in)
        self.restarts = np.empty((MAX_RESTARTS if restart_points else 0,
                                  1 + model.N_STATE + model.N_MODES))
        self.trace = np.empty((trace_rows, N_TRACE))


def integrate(c: np.ndarray, s0: np.ndarray, modes0: np.ndarray, t_stop: float,
              sample_interval_s: float, buffers: Buffers, rtol: float | None = None,
              max_steps: int = MAX_STEPS) -> np.ndarray:
    """The fast solver's integration of one shot into ``buffers``; what ``solve`` is built
    on (``solve`` adds the part past rest, the trace's tail and its ``SolverOutput``).

    ``s0`` (float64) and ``modes0`` (int64) are read, not changed. Afterwards
    ``buffers.state``/``buffers.modes`` hold the state where the integration stopped (at
    rest or at ``t_stop``), ``buffers.restarts[:summary[S_RESTARTS]]`` the restart points
    (when the buffers have room for them), ``buffers.trace[:summary[S_SAMPLES]]`` the
    samples; returns the summary (indices ``S_*``). Bit for bit what ``solve`` computes.
    """
    rtol = float(c[model.C_RTOL]) if rtol is None else rtol
    summary = buffers.summary
    _integrate(c, s0, modes0, t_stop, sample_interval_s, buffers.trace, rtol, base.ABS_TOL,
               _A, _B, _C, _E, _P, max_steps, buffers.state, buffers.modes, summary,
               buffers.restarts)
    if summary[S_STEPS] >= max_steps:
        raise RuntimeError(f"fast solver took more than {max_steps} steps for one shot")
    return summary


def solve(c: np.ndarray, s0: np.ndarray, modes0: np.ndarray, t_stop: float,
          sample_interval_s: float = 0.0, trace_to_rest: bool = False,
          restart_points: bool = False, rtol: float | None = None,
          max_steps: int = MAX_STEPS) -> SolverOutput:
    rows = trace_rows(t_stop, sample_interval_s)
    buffers = Buffers(restart_points, rows)
    summary = integrate(c, np.asarray(s0, dtype=np.float64),
                        np.asarray(modes0, dtype=np.int64), float(t_stop),
                        float(sample_interval_s), buffers, rtol, max_steps)
    trace, s_out, modes_out, restarts = (buffers.trace, buffers.state, buffers.modes,
                                         buffers.restarts)
    t_end = summary[S_T_END]
    at_rest = bool(summary[S_AT_REST])
    filled = int(summary[S_SAMPLES])
    state = s_out
    if at_rest:
        if rows and trace_to_rest:
            # A shot followed to rest is cut one sample past it: filling the whole settle
            # window first cost more than the shot (20 ms at 10 us is 2,000 rows).
            rows = min(rows, int(math.ceil(t_end / sample_interval_s)) + 1)
            trace = trace[:rows]
        if rows:
            trace[filled:, 0] = np.arange(filled, rows) * sample_interval_s
            base.fill_at_rest(trace, filled, t_end, s_out, c)
        state = base.state_after_rest(t_end, s_out, max(t_stop, t_end), c)
    elif filled < rows:
        trace[filled:] = 0.0
    return SolverOutput(
        end_time_s=float(t_end), at_rest=at_rest,
        start_of_injection_s=float(summary[S_SOI]), end_of_injection_s=float(summary[S_EOI]),
        peak_rate_kg_per_s=float(summary[S_PEAK]), state=state, modes=modes_out,
        quantity_kg=float(s_out[model.I_MASS]), trace=trace if rows else None,
        steps=int(summary[S_STEPS]), rejected_steps=int(summary[S_REJECTED]),
        events=int(summary[S_EVENTS]),
        restart_points=restarts[: int(summary[S_RESTARTS])].copy() if restart_points else None)
