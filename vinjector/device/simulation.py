"""Where the device's shots are computed: in its own threads, or in child processes.

``ThreadBackend`` keeps the device's injectors (``DeviceInjector``) in the device process.
The integration itself runs without the GIL (the fast solver is compiled ``nogil``), so
the receiver (and an in-process ECU) run on the other core meanwhile; what holds the GIL is
the Python around it, which ``DeviceInjector`` keeps short. ``ProcessBackend`` runs the
injectors of one worker in a child process instead: the worker thread only waits on a
pipe, and several workers use several cores. Start-up costs one interpreter per worker
(about a second each, loading numba's cache).

Both offer ``fire(index, start_time_s, energizing_time_s, rail_pressure_pa, **kwargs)`` ->
the shot (a ``DeviceShot`` or a ``ShotResult``: the same attributes; ``full_result`` gives
the ``ShotResult``), ``reset(index)`` and ``close()``; errors from the model come back as
``ValueError`` with its message.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
import threading
from typing import Any, Sequence

import numpy as np

from vinjector.physics.result import InjectionTimes

BACKENDS = ("thread", "process")

# How many engine states (rail pressure, supply voltage, fuel temperature) an injector keeps
# the shot's constants for; an ECU that varies its rail pressure continuously misses and
# derives them again (a few microseconds).
SETUP_CACHE_SIZE = 64

# How many shots from rest an injector keeps, to answer the same pulse again without
# integrating it. A shot that starts at rest and unpowered is a function of the energizing
# time and the engine state alone, so the kept shot is the one the integration would give,
# bit for bit; a scripted run (steady operating points, sweeps revisited) answers most of
# its commands from here. An ECU whose rail pressure varies continuously misses (one dict
# look-up). About 2-13 kB per kept shot (its restart points); 0 = keep none.
SHOT_MEMO_SIZE = 128


def check_shot_memo(shot_memo: Any) -> int:
    """``shot_memo`` as a whole number of shots 0..100000, else ValueError naming it."""
    if isinstance(shot_memo, bool) or not isinstance(shot_memo, int) \
            or not 0 <= shot_memo <= 100_000:
        raise ValueError(f"shot_memo = {shot_memo} is outside the allowed range "
                         "0..100000 shots")
    return shot_memo


class DeviceShot(InjectionTimes):
    """One shot of a ``DeviceInjector``: what the device answers with (quantity, hydraulic
    delay, injection duration, end of injection), read straight from the solver's buffers;
    everything else of the ``ShotResult`` ``simulate_shot`` gives for the same inputs
    (``result()``, ``to_dict()``, ``inputs``, ``final_state``) is built on first use.
    The restart points stay with the injector (``result().restart_points`` is None)."""

    __slots__ = ("quantity_mg", "start_of_injection_s", "end_of_injection_s",
                 "peak_rate_mg_per_ms", "end_time_s", "at_rest", "steps", "solver",
                 "from_memo", "_state", "_modes", "_args", "_initial", "_result")

    trace = None
    restart_points = None

    def __init__(self, quantity_mg: float, start_of_injection_s: float | None,
                 end_of_injection_s: float | None, peak_rate_mg_per_ms: float,
                 end_time_s: float, at_rest: bool, steps: int, state: np.ndarray,
                 modes: np.ndarray, args: tuple, initial: tuple | None,
                 solver: str, from_memo: bool = False) -> None:
        self.quantity_mg = quantity_mg
        self.start_of_injection_s = start_of_injection_s
        self.end_of_injection_s = end_of_injection_s
        self.peak_rate_mg_per_ms = peak_rate_mg_per_ms
        self.end_time_s = end_time_s
        self.at_rest = at_rest
        self.steps = steps
        self.solver = solver
        self.from_memo = from_memo   # answered from the injector's memo (not integrated)
        self._state = state          # the final state vector and modes (copies)
        self._modes = modes
        self._args = args            # (energizing time, rail pressure, volts, fuel temperature)
        self._initial = initial      # InjectorState's fields, or None
        self._result = None

    def __reduce__(self):
        # (to the device from a ProcessBackend's child: plain values, no ShotResult)
        return (DeviceShot, (self.quantity_mg, self.start_of_injection_s,
                             self.end_of_injection_s, self.peak_rate_mg_per_ms,
                             self.end_time_s, self.at_rest, self.steps, self._state,
                             self._modes, self._args, self._initial, self.solver,
                             self.from_memo))

    def final_state_fields(self) -> tuple:
        """The final state as ``InjectorState``'s fields (as ``from_arrays`` reads them)."""
        s, m = self._state, self._modes
        return (float(s[0]), float(s[1]), float(s[2]), float(s[3]), float(s[4]),
                float(s[5]), int(m[0]), int(m[1]), bool(m[2]))

    def result(self):
        """The ``ShotResult`` (without restart points), built once."""
        if self._result is None:
            from vinjector.physics.result import InjectorState, ShotResult

            et, pl, volts, fuel_c = self._args
            initial = self._initial
            inputs = {
                "energizing_time_s": et, "rail_pressure_pa": pl, "supply_voltage_v": volts,
                "fuel_temperature_c": fuel_c, "fault": None,
                "initial_state": (None if initial is None
                                  else InjectorState(*initial).to_dict()),
                "duration_s": None, "sample_interval_s": None, "solver": self.solver,
            }
            self._result = ShotResult(
                quantity_mg=self.quantity_mg, start_of_injection_s=self.start_of_injection_s,
                end_of_injection_s=self.end_of_injection_s,
                peak_rate_mg_per_ms=self.peak_rate_mg_per_ms, end_time_s=self.end_time_s,
                at_rest=self.at_rest,
                final_state=InjectorState.from_arrays(self._state, self._modes),
                inputs=inputs, solver=self.solver, trace=None, steps=self.steps,
                restart_points=None)
        return self._result

    @property
    def final_state(self):
        return self.result().final_state

    @property
    def inputs(self) -> dict[str, Any]:
        return self.result().inputs

    def to_dict(self) -> dict[str, Any]:
        return self.result().to_dict()


def full_result(shot: Any):
    """The ``ShotResult`` of a shot a backend's ``fire`` returned."""
    return shot.result() if isinstance(shot, DeviceShot) else shot


class DeviceInjector:
    """``vinjector.Injector`` for the device: the same shots, bit for bit
    (``tests/device/test_device_injector_fast_path.py``), with less Python around the
    integration for the device's usual shot (fast solver, no fault, no trace).

    It fires on the fast solver's lower-level door (``fast.integrate``, which ``solve``
    and so ``simulate_shot`` are built on) with the constants derived once per engine state
    and the buffers allocated once, and returns a ``DeviceShot``. Everything else (a fault,
    a trace, another solver) goes through ``simulate_shot`` as ``Injector.fire`` does, and
    returns its ``ShotResult``; either continues from the other's state. One thread at a
    time per injector (the device's worker for it).
    """

    def __init__(self, params: Any, solver: str = "fast",
                 shot_memo: int = SHOT_MEMO_SIZE) -> None:
        from vinjector.physics import Injector, model
        from vinjector.physics import shot as door
        from vinjector.physics.solvers import base, fast

        self.params = params
        self.solver = solver
        self._general = Injector(params, solver=solver)
        self._m = model
        self._door = door               # simulate_shot's range checks
        self._base = base
        self._fast = fast if solver == "fast" else None
        p = params
        self._off = model.PULSE_QUENCH if p.drive_peak_current_a > 0.0 else model.PULSE_OFF
        # The closed form past rest (Injector.state_at), without a fault.
        self._resistance_ohm = p.coil_resistance_20c_ohm * (
            1.0 + p.coil_temperature_coefficient_per_k * (p.coil_temperature_c - 20.0)
        ) + p.series_resistance_ohm
        self._setups: dict[tuple, tuple] = {}
        self._c = np.empty(model.N_CONSTANTS)
        self._s0 = np.empty(model.N_STATE)
        self._modes0 = np.empty(model.N_MODES, dtype=np.int64)
        if self._fast is not None:
            self._buffers = fast.Buffers(restart_points=True)    # the last shot's
            self._spare = fast.Buffers(restart_points=True)      # the next one's
            self._short = fast.Buffers()                         # continuations
        self._last: Any = None          # DeviceShot or ShotResult
        self._last_start_s: float | None = None
        self._points = np.empty((0, 1 + model.N_STATE + model.N_MODES))  # the last shot's
        memo = check_shot_memo(shot_memo)
        self.shot_memo = memo if self._fast is not None else 0   # (the fast solver's shots)
        # (et, rail Pa, volts, fuel degC) -> (the shot's DeviceShot arguments, restart points)
        self._memo: dict[tuple, tuple] = {}
        self.memo_hits = 0

    def reset(self) -> None:
        self._last = None
        self._last_start_s = None
        self._general.reset()

    # ---- the constants of one engine state ----------------------------------------------
    def _setup(self, rail_pressure_pa: Any, supply_voltage_v: Any,
               fuel_temperature_c: Any) -> tuple:
        key = (rail_pressure_pa, supply_voltage_v, fuel_temperature_c)
        setup = self._setups.get(key)
        if setup is None:
            door = self._door
            p = self.params
            pl = door._check("rail_pressure_pa", rail_pressure_pa,
                             door.RAIL_PRESSURE_RANGE_PA, "Pa")
            volts = p.supply_voltage_v if supply_voltage_v is None else door._check(
                "supply_voltage_v", supply_voltage_v, door.SUPPLY_VOLTAGE_RANGE_V, "V")
            fuel_c = (p.fuel_reference_temperature_c if fuel_temperature_c is None
                      else door._check("fuel_temperature_c", fuel_temperature_c,
                                       door.FUEL_TEMPERATURE_RANGE_C, "degC"))
            # As simulate_shot derives them without a fault; the energizing time is the
            # one constant that changes from shot to shot (set per shot).
            c = self._m.derive_constants(
                p, energizing_time_s=0.0, rail_pressure_pa=pl, supply_voltage_v=volts,
                fuel_temperature_c=fuel_c, coil_temperature_c=p.coil_temperature_c,
                coil_open=False, coil_short=False, needle_lock=self._m.LOCK_NONE,
                nozzle_flow_loss_fraction=0.0)
            c.setflags(write=False)
            if len(self._setups) >= SETUP_CACHE_SIZE:
                self._setups.clear()
            setup = self._setups[key] = (c, pl, volts, fuel_c)
        return setup

    def _integrate(self, c0: np.ndarray, et: float, pl: float, state: tuple | None,
                   t_stop: float, buffers: Any, drive_phase: int | None = None,
                   drive_elapsed_s: float = 0.0) -> np.ndarray:
        """simulate_shot's set-up of s0 and the modes, without a fault, and the
        integration into ``buffers``."""
        m = self._m
        c = self._c
        c[:] = c0
        c[m.C_ET] = et
        s0, modes0 = self._s0, self._modes0
        if state is None:
            s0[:] = 0.0
            s0[m.I_PW] = pl
            modes0[0], modes0[1], modes0[2] = m.SEAT, m.SEAT, 1
        else:
            s0[0], s0[1], s0[2], s0[3], s0[4], s0[5], s0[6] = (*state[:6], 0.0)
            modes0[0], modes0[1], modes0[2] = state[6], state[7], int(state[8])
        modes0[m.M_PULSE] = m.PULSE_ON if et > 0.0 else self._off
        if drive_phase is not None and et > 0.0:
            modes0[m.M_PULSE] = drive_phase
            c[m.C_TPEAK] = max(self.params.drive_peak_time_s - drive_elapsed_s, 0.0)
        if modes0[m.M_SETTLED]:
            if modes0[m.M_ARM] == m.SEAT:
                s0[m.I_PW] = pl      # a refilled chamber follows the rail
            else:
                modes0[m.M_SETTLED] = 0
        return self._fast.integrate(c, s0, modes0, t_stop, 0.0, buffers)

    def _final_state(self, summary: np.ndarray, buffers: Any, t_stop: float) -> np.ndarray:
        """The state at ``t_stop`` (as ``solve``: past rest only the current decays)."""
        s = buffers.state
        if summary[self._fast.S_AT_REST]:
            t_end = summary[self._fast.S_T_END]
            return self._base.state_after_rest(t_end, s, max(t_stop, t_end), self._c)
        return s.copy()

    # ---- Injector's contract ------------------------------------------------------------
    def state_at(self, time_s: float, rail_pressure_pa: float) -> tuple | None:
        """The state at ``time_s`` as ``InjectorState``'s fields; None when at rest and
        unpowered (``Injector.state_at``)."""
        last = self._last
        if last is None or self._last_start_s is None:
            return None
        if not isinstance(last, DeviceShot):
            st = self._general.state_at(time_s, rail_pressure_pa)
            return None if st is None else (
                st.current_a, st.armature_lift_m, st.armature_velocity_m_per_s,
                st.chamber_pressure_pa, st.needle_lift_m, st.needle_velocity_m_per_s,
                st.armature_mode, st.needle_mode, st.chamber_settled)
        dt = time_s - self._last_start_s
        if dt < 0:
            raise ValueError(
                f"start_time_s = {time_s!r} s is before the previous pulse's start "
                f"{self._last_start_s!r} s; pulses must come in time order")
        m, fast = self._m, self._fast
        n = m.N_STATE
        points = self._points
        ref = None
        if last.at_rest and dt >= last.end_time_s:
            # (Injector.state_at's closed form, from the current where the shot came to rest:
            # its last restart point; the final state is at the end of the window)
            if len(points) and points[-1, 0] == last.end_time_s:
                ref = float(points[-1, 0]), float(points[-1, 1 + m.I_CURRENT])
            else:   # no room was left for restart points: from the window's end, if past it
                t_final = max(last._args[0] + self._door.SETTLE_WINDOW_S, last.end_time_s)
                if dt >= t_final:
                    ref = t_final, float(last._state[0])
        if ref is not None:
            current = ref[1] * math.exp(
                -(dt - ref[0]) * self._resistance_ohm / self.params.coil_inductance_h)
            if abs(current) < 1e-6:
                return None
            return (current, 0.0, 0.0, float(rail_pressure_pa), 0.0, 0.0, m.SEAT, m.SEAT,
                    True)
        if not last.at_rest and dt >= last.end_time_s:
            return last.final_state_fields()
        # Inside the last shot: continue from its last restart point at or before dt.
        k = int(np.searchsorted(points[:, 0], dt, side="right")) - 1
        row = points[k]
        t_k = float(row[0])
        modes = row[1 + n:].astype(np.int64)
        state = (float(row[1]), float(row[2]), float(row[3]), float(row[4]), float(row[5]),
                 float(row[6]), int(modes[m.M_ARM]), int(modes[m.M_NEEDLE]),
                 bool(modes[m.M_SETTLED]))
        if dt - t_k <= 0.0:
            return state
        phase = int(row[1 + n + m.M_PULSE])
        pulse_on = m.PULSE_ON <= phase <= m.PULSE_HOLD
        et0, pl, volts, fuel_c = last._args
        et = max(et0 - t_k, 0.0) if pulse_on else 0.0
        door = self._door
        duration = door._check("duration_s", dt - t_k, door.DURATION_RANGE_S, "s",
                               low_open=True)
        c0 = self._setup(pl, volts, fuel_c)[0]
        buffers = self._short
        summary = self._integrate(c0, et, pl, state, duration, buffers,
                                  phase if pulse_on else None, t_k)
        s = self._final_state(summary, buffers, duration)
        mo = buffers.modes
        return (float(s[0]), float(s[1]), float(s[2]), float(s[3]), float(s[4]),
                float(s[5]), int(mo[0]), int(mo[1]), bool(mo[2]))

    def fire(self, start_time_s: float, energizing_time_s: float, rail_pressure_pa: float,
             *, supply_voltage_v: Any = None, fuel_temperature_c: Any = None,
             fault: Any = None, sample_interval_s: Any = None, **kwargs: Any):
        if (self._fast is None or sample_interval_s is not None or kwargs
                or (fault is not None and (isinstance(fault, dict) or fault.any))):
            return self._fire_general(start_time_s, energizing_time_s, rail_pressure_pa,
                                      supply_voltage_v=supply_voltage_v,
                                      fuel_temperature_c=fuel_temperature_c, fault=fault,
                                      sample_interval_s=sample_interval_s, **kwargs)
        door, fast = self._door, self._fast
        # (in Injector.fire's order: the pulse's time first, then simulate_shot's checks)
        state = self.state_at(start_time_s, rail_pressure_pa)
        et = door._check("energizing_time_s", energizing_time_s, door.ENERGIZING_TIME_RANGE_S,
                         "s")
        c0, pl, volts, fuel_c = self._setup(rail_pressure_pa, supply_voltage_v,
                                            fuel_temperature_c)
        key = (et, pl, volts, fuel_c) if state is None and self.shot_memo else None
        kept = None if key is None else self._memo.get(key)
        if kept is not None:
            fields, self._points = kept
            self.memo_hits += 1
            shot = DeviceShot(*fields, True)
        else:
            buffers = self._spare
            t_stop = et + door.SETTLE_WINDOW_S
            summary = self._integrate(c0, et, pl, state, t_stop, buffers)
            final = self._final_state(summary, buffers, t_stop)
            values = summary.tolist()            # Python floats, as float() of each gives
            soi, eoi = values[fast.S_SOI], values[fast.S_EOI]
            # (as simulate_shot: no closing without an opening, none before it)
            if soi != soi:
                eoi = math.nan
            elif eoi == eoi and eoi < soi:
                eoi = math.nan
            fields = (float(buffers.state[self._m.I_MASS]) * 1e6, None if soi != soi else soi,
                      None if eoi != eoi else eoi, values[fast.S_PEAK] * 1e3,
                      values[fast.S_T_END], bool(values[fast.S_AT_REST]),
                      int(values[fast.S_STEPS]), final, buffers.modes.copy(),
                      (et, pl, volts, fuel_c), state, self.solver)
            self._spare, self._buffers = self._buffers, buffers
            self._points = buffers.restarts[: int(values[fast.S_RESTARTS])]
            if key is not None:
                if len(self._memo) >= self.shot_memo:
                    del self._memo[next(iter(self._memo))]      # the oldest kept
                self._memo[key] = (fields, self._points.copy())
            shot = DeviceShot(*fields)
        self._last = shot
        self._last_start_s = float(start_time_s)
        return shot

    def _fire_general(self, start_time_s: float, energizing_time_s: float,
                      rail_pressure_pa: float, **kwargs: Any):
        """``Injector.fire``, from this injector's state."""
        from vinjector.physics import InjectorState, simulate_shot

        state = self.state_at(start_time_s, rail_pressure_pa)
        result = simulate_shot(energizing_time_s, rail_pressure_pa, self.params,
                               solver=self.solver,
                               initial_state=None if state is None else InjectorState(*state),
                               restart_points=True, **kwargs)
        self._last = result
        self._last_start_s = self._general._last_start_s = float(start_time_s)
        self._general._last = result
        return result


class ThreadBackend:
    """Injectors in this process."""

    def __init__(self, parameters: Sequence[Any], solver: str,
                 shot_memo: int = SHOT_MEMO_SIZE) -> None:
        self._injectors = [DeviceInjector(p, solver=solver, shot_memo=shot_memo)
                           for p in parameters]

    def fire(self, index: int, start_time_s: float, energizing_time_s: float,
             rail_pressure_pa: float, **kwargs: Any):
        return self._injectors[index].fire(start_time_s, energizing_time_s, rail_pressure_pa,
                                           **kwargs)

    def reset(self, index: int) -> None:
        self._injectors[index].reset()

    def close(self) -> None:
        pass


def _child(conn, parameters, solver, trace_interval_s,
           shot_memo) -> None:  # pragma: no cover - child
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)     # the parent decides when to stop
    from vinjector.physics import simulate_shot

    injectors = {i: DeviceInjector(p, solver=solver, shot_memo=shot_memo)
                 for i, p in parameters.items()}
    if injectors:
        first = next(iter(injectors.values()))
        simulate_shot(1e-3, 500e5, first.params, solver=solver)
        if trace_interval_s:
            simulate_shot(1e-3, 500e5, first.params, solver=solver,
                          sample_interval_s=trace_interval_s)
    conn.send(("ready", None))
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return
        if request is None:
            return
        kind, index, args, kwargs = request
        try:
            if kind == "reset":
                injectors[index].reset()
                conn.send(("ok", None))
            else:
                shot = injectors[index].fire(*args, **kwargs)
                # the restart points stay with the child's injector; the parent needs none
                conn.send(("ok", shot if isinstance(shot, DeviceShot)
                           else dataclasses.replace(shot, restart_points=None)))
        except ValueError as exc:
            conn.send(("ValueError", str(exc)))
        except Exception as exc:  # noqa: BLE001
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


class ProcessBackend:
    """The injectors ``indices`` (0-based) in one child process; calls are synchronous and
    may come from one thread at a time (the worker that owns these injectors)."""

    def __init__(self, parameters: Sequence[Any], solver: str, indices: Sequence[int],
                 trace_interval_s: float | None = None, start_timeout_s: float = 120.0,
                 shot_memo: int = SHOT_MEMO_SIZE) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._conn, child_conn = ctx.Pipe()
        self._lock = threading.Lock()
        self.process = ctx.Process(
            target=_child, name="vinjector-sim",
            args=(child_conn, {i: parameters[i] for i in indices}, solver, trace_interval_s,
                  shot_memo),
            daemon=True)
        self.process.start()
        child_conn.close()
        self._start_timeout_s = start_timeout_s

    def wait_ready(self) -> None:
        """Wait until the child has loaded the model (started in ``__init__``)."""
        if not self._conn.poll(self._start_timeout_s):
            self.process.kill()
            raise RuntimeError(f"simulation process did not start within "
                               f"{self._start_timeout_s:g} s")
        try:
            self._conn.recv()
        except EOFError:
            raise RuntimeError("simulation process ended while starting "
                               f"(exit code {self.process.exitcode})") from None

    def _call(self, kind: str, index: int, args=(), kwargs=None):
        with self._lock:
            self._conn.send((kind, index, args, kwargs or {}))
            status, value = self._conn.recv()
        if status == "ok":
            return value
        if status == "ValueError":
            raise ValueError(value)
        raise RuntimeError(f"simulation process: {value}")

    def fire(self, index: int, start_time_s: float, energizing_time_s: float,
             rail_pressure_pa: float, **kwargs: Any):
        return self._call("fire", index, (start_time_s, energizing_time_s, rail_pressure_pa),
                          kwargs)

    def reset(self, index: int) -> None:
        self._call("reset", index)

    def close(self) -> None:
        try:
            with self._lock:
                self._conn.send(None)
        except (OSError, ValueError):
            pass
        self.process.join(5.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(1.0)
        self._conn.close()


class RoutedBackends:
    """One backend per worker; injector ``index`` is served by backend ``index % n``."""

    def __init__(self, backends: Sequence[Any]) -> None:
        self.backends = list(backends)

    def for_worker(self, w: int):
        return self.backends[w]

    def close(self) -> None:
        for b in self.backends:
            b.close()


def make_backends(kind: str, parameters: Sequence[Any], solver: str, workers: int,
                  trace_interval_s: float | None,
                  shot_memo: int = SHOT_MEMO_SIZE) -> RoutedBackends:
    if kind not in BACKENDS:
        raise ValueError(f"simulation = {kind!r} is not one of: {', '.join(BACKENDS)}")
    if kind == "thread":
        shared = ThreadBackend(parameters, solver, shot_memo)
        return RoutedBackends([shared] * workers)
    backends = [ProcessBackend(parameters, solver,
                               [i for i in range(len(parameters)) if i % workers == w],
                               trace_interval_s, shot_memo=shot_memo) for w in range(workers)]
    try:
        for b in backends:
            b.wait_ready()
    except BaseException:
        for b in backends:
            b.close()
        raise
    return RoutedBackends(backends)
