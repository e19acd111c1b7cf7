"""The ECU's side of the wire, for tests: ``EcuClient``.

Sends ``ECU_EngineState`` (once, or cyclically every 10 ms), ``ECU_InjectionCmd`` and
``TEST_FaultControl`` with their E2E counter and CRC filled in, raw frames for bad-input
tests, and collects the device's ``VINJ_InjectionResult``/``VINJ_InjectionResult2`` pairs
(as ``InjectionResult``) and ``VINJ_Status``/``VINJ_Status2`` pairs (as
``DeviceStatusReport``, completed by ``VINJ_Status3``'s signals when that follows),
checking their CRC and counters.

Stable API (the scenario runner builds on it)::

    with EcuClient(interface="virtual", channel="x") as ecu:
        ecu.send_engine_state(rail_pressure_bar=500)           # or start_engine_state(...)
        cmd = ecu.send_command(cylinder=1, pulse_type="MAIN", energizing_time_us=800)
        result = ecu.await_result(cmd, timeout=1.0)             # InjectionResult
        result = ecu.inject(1, "MAIN", 800)                     # send + await
        ecu.send_fault(2, "COIL_OPEN"); ecu.clear_faults()
        ecu.send_raw(0x100, b"\\x00" * 5)                       # -> PendingCommand
        status = ecu.await_status(timeout=0.5)                  # DeviceStatusReport

Results are paired with commands by their echo: a result goes to the oldest command still
waiting with the same ``CmdCounter`` (the command's 4-bit alive counter), ``Cylinder`` and
``PulseType`` (failing that, the same counter). With more than 15 commands in flight to the
same cylinder and pulse type whose results come back out of order (OVERLOAD answers
overtaking queued commands, ``realtime`` timing with mixed start delays), pairing is
ambiguous.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import can

from vinjector.bus import ERROR, EXTENDED, REMOTE, bus_config, frame_of, message_of, open_bus
from vinjector.virtual_bus import bus_on_clock
from vinjector.wire import (
    REQUIRED_SIGNALS,
    ENGINE_STATE,
    FAULT_CONTROL,
    INJECTION_CMD,
    RESULT,
    RESULT2,
    STATUS,
    STATUS2,
    STATUS3,
    AliveCounter,
    Codec,
    CounterChecker,
    CounterStatus,
    Status,
    WireError,
)

log = logging.getLogger(__name__)

ENGINE_STATE_PERIOD_S = 0.010
ENGINE_STATE_SIGNALS = REQUIRED_SIGNALS[ENGINE_STATE]     # the order the cyclic frame packs them
# A frame on one of the device's IDs with one of these flags is not the device's.
_NOT_THE_DEVICES = EXTENDED | ERROR | REMOTE
# (read per frame: an enum member read from its class costs a metaclass lookup)
_BAD_COUNTER = CounterStatus.BAD_COUNTER
# The Status of a result by its decoded value (a choice name, or a raw value without one).
_STATUS_OF: dict[Any, Status] = {**{s.name: s for s in Status}, **{int(s): s for s in Status}}


@dataclass
class InjectionResult:
    """One command's answer: both result frames merged.

    ``signals`` holds every signal of both frames by DBC name (choice names as str);
    ``status`` is a ``Status``; times are None when the device sent NOT_INJECTED.
    ``latency_s`` is from sending the command to receiving the second frame (ECU clock).
    """

    cylinder: int
    pulse_type: str | int
    cmd_counter: int
    status: Status
    quantity_mg: float
    hydraulic_delay_us: int | None
    injection_duration_us: int | None
    signals: dict[str, Any]
    received_time: float
    latency_s: float | None = None

    @property
    def ok(self) -> bool:
        return self.status == Status.OK

    def to_dict(self) -> dict[str, Any]:
        return {"cylinder": self.cylinder, "pulse_type": self.pulse_type,
                "cmd_counter": self.cmd_counter, "status": self.status.name,
                "quantity_mg": self.quantity_mg, "hydraulic_delay_us": self.hydraulic_delay_us,
                "injection_duration_us": self.injection_duration_us,
                "latency_s": self.latency_s}


@dataclass
class DeviceStatusReport:
    """One ``VINJ_Status`` + ``VINJ_Status2`` pair; ``signals`` has both by DBC name."""

    signals: dict[str, Any]
    received_time: float

    def __getitem__(self, name: str) -> Any:
        return self.signals[name]

    @property
    def device_state(self) -> str:
        return self.signals["DeviceState"]

    @property
    def shots_simulated(self) -> int:
        return self.signals["ShotsSimulated"]

    @property
    def commands_rejected(self) -> int:
        return self.signals["CommandsRejected"]

    @property
    def overruns(self) -> int:
        return self.signals["Overruns"]

    @property
    def worst_latency_us(self) -> int:
        return self.signals["WorstLatency"]

    @property
    def frames_ignored(self) -> int:
        return self.signals["FramesIgnored"]

    @property
    def frames_lost(self) -> int | None:
        """``VINJ_Status3.FramesLost`` (None until that frame came, right after Status2)."""
        return self.signals.get("FramesLost")


@dataclass(eq=False)      # a handle is itself: found and removed by identity, not by value
class PendingCommand:
    """A command sent and not yet answered; ``await_result(handle)`` waits for it."""

    counter: int
    signals: dict[str, Any]
    sent_time: float
    data: bytes
    cylinder: int = 0
    """Raw Cylinder and PulseType of the frame sent (what the device echoes)."""
    pulse_type: int = 0
    result: InjectionResult | None = None
    _event: threading.Event | None = field(default=None, repr=False)

    @property
    def event(self) -> threading.Event:
        """Set when the result came. Made by the client on the wall clock; in virtual time
        (one thread, nothing waits on it) only when asked for."""
        if self._event is None:
            self._event = threading.Event()
            if self.result is not None:
                self._event.set()
        return self._event

    @property
    def done(self) -> bool:
        return self.result is not None

    def _complete(self, result: InjectionResult) -> None:
        self.result = result
        if self._event is not None:
            self._event.set()


class EcuClient:
    """An ECU-side test helper on a python-can bus.

    ``bus`` (not shut down by the client) or ``interface``/``channel``/``bus_kwargs`` with
    python-can's configuration as defaults (nothing configured: the in-process ``virtual``
    bus, channel ``"vinjector"``, which is also the device's default). ``dbc`` as for the
    device. ``start()`` starts the receiver thread (the context manager does it).

    ``clock``: None (the bus's: a ``VirtualTimeBus`` brings its virtual clock, any other
    bus the wall clock), ``"wall"``, ``"virtual"`` (the in-process channel's virtual
    clock, shared with a ``Device(clock="virtual")`` on the same channel) or a
    ``VirtualClock``. In virtual time there is no receiver thread: frames arrive as events
    of the clock, and every wait (``await_result``, ``await_status``, ``wait_for``,
    ``sleep``) runs the simulation forward in simulated time, on the calling thread.
    """

    def __init__(self, *, bus: can.BusABC | None = None, interface: str | None = None,
                 channel: Any = None, bus_kwargs: dict[str, Any] | None = None,
                 dbc: Any = None, codec: Codec | None = None,
                 keep_results: int = 100_000, clock: Any = None) -> None:
        self.codec = codec if codec is not None else Codec(dbc)
        bus, self.clock, opened = bus_on_clock(bus, interface, channel, clock)
        self.virtual = self.clock.virtual
        self._bus_given = None if opened else bus
        self.bus_config = (bus_config(interface, channel, **(bus_kwargs or {}))
                           if bus is None else {})
        self.bus = bus
        self._engine_timer = None
        self._counters = {name: AliveCounter() for name in (INJECTION_CMD, ENGINE_STATE,
                                                            FAULT_CONTROL)}
        device_tx = tuple(n for n in (RESULT, RESULT2, STATUS, STATUS2, STATUS3)
                          if n in self.codec.specs)
        self._checkers = {name: CounterChecker() for name in device_tx}
        spec = self.codec.spec
        # per frame ID of the device's: its name, checked decoder, counter checker, and
        # whether it is a result frame
        self._rx = {spec(n).frame_id: (n, self.codec.decoder(n), self._checkers[n],
                                       n in (RESULT, RESULT2)) for n in device_tx}
        self._cmd_id = spec(INJECTION_CMD).frame_id
        command_signals = ("Cylinder", "PulseType", "EnergizingTime", "StartDelay")
        self._pack_command = spec(INJECTION_CMD).packer(command_signals)
        self._command_signals = tuple(spec(INJECTION_CMD).signals[n] for n in command_signals)
        self._command_counter = spec(INJECTION_CMD).signals["Counter"]
        result_signals = spec(RESULT).signals
        self._cylinder_raw = result_signals["Cylinder"].raw_by_name
        self._pulse_raw = result_signals["PulseType"].raw_by_name
        self._engine_id = spec(ENGINE_STATE).frame_id
        self._pack_engine = spec(ENGINE_STATE).packer(ENGINE_STATE_SIGNALS)
        self._engine_raws: tuple[int, ...] = ()
        # (the hot paths take the condition's lock directly: two Python calls fewer)
        self._mutex = threading.RLock()
        self._lock = threading.Condition(self._mutex)
        self._send_lock = threading.Lock()
        # The commands waiting for their result, per counter (what a result echoes) in the
        # order sent: a result looks only at those with its counter.
        self._pending: dict[int, collections.deque[PendingCommand]] = \
            collections.defaultdict(collections.deque)
        self._half: dict[tuple[str, int], collections.deque] = collections.defaultdict(
            collections.deque)
        self._half_status: dict[str, Any] | None = None
        if keep_results < 1:
            raise ValueError(f"keep_results = {keep_results} is outside the allowed range >= 1")
        self.results: collections.deque[InjectionResult] = collections.deque(
            maxlen=int(keep_results))
        """The complete results received, in arrival order: the last ``keep_results``
        (default 100,000; about 1.5 kB each), so a long run does not grow without bound."""
        self.results_received = 0
        """How many complete results came in all."""
        self.unmatched: list[InjectionResult] = []
        """Results that no sent command was waiting for."""
        self.statuses: list[DeviceStatusReport] = []
        """Every status pair received (the last 1000)."""
        self.e2e_errors: list[str] = []
        """Problems found in the device's frames (bad CRC, counter jumps, bad values)."""
        self.rx_errors: list[str] = []
        """Failures of the receiver thread itself (a failing ``on_frame``, a bus error): it
        goes on after each, so one bad moment does not silence every later frame."""
        self.frames_received = 0
        self._status_count = 0
        self._engine_signals: dict[str, Any] | None = None
        self._engine_thread: threading.Thread | None = None
        self._engine_stop = threading.Event()
        self._rx_thread: threading.Thread | None = None
        self._rx_stop = threading.Event()
        self.on_frame: Callable[[can.Message], None] | None = None
        """Called (on the receiver thread) with every frame received, if set."""
        self.on_frame_data: Callable[[float, int, bytes], None] | None = None
        """Called with ``(now_s, arbitration ID, data)`` of every frame received, if set
        (after ``on_frame``): the same frames without a ``can.Message``, which in virtual
        time is then not made at all (frames arrive as the bus's tuples)."""

    # ---- life cycle --------------------------------------------------------------------
    def __enter__(self) -> "EcuClient":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> "EcuClient":
        if self.bus is None:
            self.bus = open_bus(**self.bus_config)
        if self.virtual:
            self.bus.set_frame_listener(self._on_frame)
            return self
        if self._rx_thread is None:
            self._rx_thread = threading.Thread(target=self._rx_loop, name="vinjector-ecu-rx",
                                               daemon=True)
            self._rx_thread.start()
        return self

    def close(self) -> None:
        """Stop the cyclic engine state and the receiver; shut the bus down if the client
        opened it."""
        self.stop_engine_state()
        if self.virtual and self.bus is not None:
            self.bus.set_frame_listener(None)
        self._rx_stop.set()
        if self._rx_thread is not None:
            self._rx_thread.join(2.0)
            self._rx_thread = None
        if self._bus_given is None and self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    # ---- sending -----------------------------------------------------------------------
    def _send_frame(self, msg: can.Message) -> None:
        self._with_retries(self.bus.send, msg, 0.1)

    def _send_data(self, frame_id: int, data: bytes) -> None:
        """Send a classic 11-bit data frame: in virtual time straight to the receivers
        (``VirtualTimeBus.send_data``, the same frame as ``send`` would deliver, without a
        ``can.Message`` that the bus takes apart again), else as a ``can.Message``."""
        if self.virtual:
            self._with_retries(self.bus.send_data, frame_id, data)
        else:
            self._send_frame(can.Message(arbitration_id=frame_id, data=data,
                                         is_extended_id=False))

    @staticmethod
    def _with_retries(send: Callable[..., None], *args: Any) -> None:
        for attempt in range(20):
            try:
                send(*args)
                return
            except can.CanError:
                if attempt == 19:
                    raise
                time.sleep(0.001)

    def send_signals(self, message: str, signals: dict[str, Any], *, counter: int | None = None,
                     crc: int | None = None, check: bool = True,
                     advance_counter: bool | None = None) -> bytes:
        """Send ``message`` (a DBC name) with ``signals`` by name; the alive counter and CRC
        are filled in. ``counter`` forces a counter value (the client's own sequence then
        continues from it), ``crc`` a CRC byte, ``check=False`` allows out-of-range values.
        A frame sent with a forced wrong CRC does not use up a counter value unless
        ``advance_counter=True`` (the device discards such a frame, counter and all).
        Returns the data bytes."""
        alive = self._counters[message]
        with self._send_lock:
            value = alive.peek() if counter is None else counter
            data = self.codec.encode(message, signals, value, check=check, crc=crc)
            if advance_counter is None:
                advance_counter = crc is None or self.codec.crc_ok(self.codec.spec(message), data)
            if advance_counter:
                self._counters[message] = AliveCounter(value)
                self._counters[message].next()
            self._send_data(self.codec.frame_id(message), data)
        return data

    def send_engine_state(self, rail_pressure_bar: float, engine_speed_rpm: float = 800.0,
                          fuel_temperature_c: float | str | None = None,
                          supply_voltage_v: float | str | None = None, **kwargs: Any) -> bytes:
        """Send one ``ECU_EngineState``. None for fuel temperature / supply voltage sends
        NOT_AVAILABLE / DEFAULT (the injector's own values). ``kwargs`` as for
        ``send_signals``."""
        signals = self._engine_state_signals(rail_pressure_bar, engine_speed_rpm,
                                             fuel_temperature_c, supply_voltage_v)
        return self.send_signals(ENGINE_STATE, signals, **kwargs)

    @staticmethod
    def _engine_state_signals(rail, speed, fuel, volts) -> dict[str, Any]:
        return {"RailPressure": rail, "EngineSpeed": speed,
                "FuelTemperature": "NOT_AVAILABLE" if fuel is None else fuel,
                "SupplyVoltage": "DEFAULT" if volts is None else volts}

    def start_engine_state(self, rail_pressure_bar: float, engine_speed_rpm: float = 800.0,
                           fuel_temperature_c: float | str | None = None,
                           supply_voltage_v: float | str | None = None,
                           period_s: float = ENGINE_STATE_PERIOD_S) -> None:
        """Send ``ECU_EngineState`` now and then every ``period_s`` (10 ms, the DBC's cycle
        time) from a thread, until ``stop_engine_state()``; ``update_engine_state(...)``
        changes the values sent. The first frame is sent before this returns."""
        self._set_engine_signals(self._engine_state_signals(
            rail_pressure_bar, engine_speed_rpm, fuel_temperature_c, supply_voltage_v))
        self.send_signals(ENGINE_STATE, self._engine_signals)
        if self._engine_thread is not None or self._engine_timer is not None:
            return
        if self.virtual:
            self._engine_timer = self.clock.call_every(
                period_s, self._send_engine_cyclic, start_s=self.clock.now_s() + period_s)
            return
        self._engine_stop.clear()

        def loop() -> None:
            next_t = time.perf_counter() + period_s
            while not self._engine_stop.wait(max(0.0, next_t - time.perf_counter())):
                next_t += period_s
                try:
                    self._send_engine_cyclic()
                except Exception:  # noqa: BLE001 - bus closing
                    if self._engine_stop.is_set():
                        return
                    raise

        self._engine_thread = threading.Thread(target=loop, name="vinjector-ecu-engine",
                                               daemon=True)
        self._engine_thread.start()

    def update_engine_state(self, rail_pressure_bar: float | None = None,
                            engine_speed_rpm: float | None = None,
                            fuel_temperature_c: float | str | None = ...,
                            supply_voltage_v: float | str | None = ...) -> None:
        """Change what the cyclic engine state sends (and send it once now)."""
        if self._engine_signals is None:
            raise RuntimeError("start_engine_state() first")
        s = dict(self._engine_signals)
        if rail_pressure_bar is not None:
            s["RailPressure"] = rail_pressure_bar
        if engine_speed_rpm is not None:
            s["EngineSpeed"] = engine_speed_rpm
        if fuel_temperature_c is not ...:
            s["FuelTemperature"] = ("NOT_AVAILABLE" if fuel_temperature_c is None
                                    else fuel_temperature_c)
        if supply_voltage_v is not ...:
            s["SupplyVoltage"] = "DEFAULT" if supply_voltage_v is None else supply_voltage_v
        self._set_engine_signals(s)   # checked before the cyclic send uses it
        self.send_signals(ENGINE_STATE, s)

    def _set_engine_signals(self, signals: dict[str, Any]) -> None:
        """What the cyclic engine state sends: checked (``SignalError``) and turned into
        raw values once here, so each period only packs the counter and the CRC."""
        sigs = self.codec.spec(ENGINE_STATE).signals
        if signals.keys() != set(ENGINE_STATE_SIGNALS):
            self.codec.encode(ENGINE_STATE, signals, 0)     # says which signal is wrong
        raws = tuple(sigs[n].to_raw(ENGINE_STATE, signals[n], True)
                     for n in ENGINE_STATE_SIGNALS)
        self._engine_signals, self._engine_raws = signals, raws

    def _send_engine_cyclic(self) -> None:
        """One cyclic ``ECU_EngineState``: the same bytes as ``send_signals`` would send
        for ``_engine_signals`` (tested), packed from the raw values kept."""
        with self._send_lock:
            alive = self._counters[ENGINE_STATE]
            data = self._pack_engine(alive.peek(), *self._engine_raws)
            alive.next()
            self._send_data(self._engine_id, data)

    @property
    def engine_state_running(self) -> bool:
        """Whether the cyclic ``ECU_EngineState`` is being sent."""
        return self._engine_thread is not None or self._engine_timer is not None

    def next_counter(self, message: str) -> int:
        """The alive counter the next frame of ``message`` (an ECU-side message) will carry."""
        return self._counters[message].peek()

    def stop_engine_state(self) -> None:
        if self._engine_timer is not None:
            self._engine_timer.cancel()
            self._engine_timer = None
        self._engine_stop.set()
        if self._engine_thread is not None:
            self._engine_thread.join(1.0)
            self._engine_thread = None

    def send_command(self, cylinder: int, pulse_type: str | int = "MAIN",
                     energizing_time_us: float = 500, start_delay_us: float = 0, *,
                     counter: int | None = None, crc: int | None = None,
                     check: bool = True) -> PendingCommand:
        """Send one ``ECU_InjectionCmd``; returns the handle to ``await_result``.
        ``counter``/``crc``/``check`` as for ``send_signals`` (for bad-input tests)."""
        signals = {"Cylinder": cylinder, "PulseType": pulse_type,
                   "EnergizingTime": energizing_time_us, "StartDelay": start_delay_us}
        if counter is None and crc is None and check:
            return self._send_command_checked(signals, cylinder, pulse_type,
                                              energizing_time_us, start_delay_us)
        return self._send_tracked(lambda: self.send_signals(
            INJECTION_CMD, signals, counter=counter, crc=crc, check=check), signals)

    def _send_command_checked(self, signals: dict[str, Any], cylinder: Any, pulse_type: Any,
                              energizing_time_us: Any, start_delay_us: Any) -> PendingCommand:
        """``send_command``'s usual case, packed straight from the four raw values (the
        same bytes and the same refusals as ``Codec.encode``: the scenario runner's hot
        path)."""
        cyl, pulse, et, sd = self._command_signals
        raws = (cyl.to_raw(INJECTION_CMD, cylinder, True),
                pulse.to_raw(INJECTION_CMD, pulse_type, True),
                et.to_raw(INJECTION_CMD, energizing_time_us, True),
                sd.to_raw(INJECTION_CMD, start_delay_us, True))
        with self._mutex:
            with self._send_lock:
                alive = self._counters[INJECTION_CMD]
                counter = self._command_counter.to_raw(INJECTION_CMD, alive.peek(), True)
                data = self._pack_command(counter, *raws)
                alive.next()
                self._send_data(self._cmd_id, data)
            handle = PendingCommand(counter=counter, signals=signals,
                                    sent_time=self.clock.now_s(), data=data,
                                    cylinder=raws[0], pulse_type=raws[1],
                                    _event=None if self.virtual else threading.Event())
            self._pending[counter].append(handle)
        return handle

    def _send_tracked(self, send: Callable[[], bytes], signals: dict[str, Any]) -> PendingCommand:
        with self._lock:
            data = send()
            raw = self.codec.raw(INJECTION_CMD, data)
            handle = PendingCommand(counter=raw["Counter"], signals=signals,
                                    sent_time=self.clock.now_s(), data=data,
                                    cylinder=raw["Cylinder"], pulse_type=raw["PulseType"],
                                    _event=None if self.virtual else threading.Event())
            self._pending[handle.counter].append(handle)
        return handle

    def inject(self, cylinder: int, pulse_type: str | int = "MAIN",
               energizing_time_us: float = 500, start_delay_us: float = 0,
               timeout: float = 2.0) -> InjectionResult:
        """``send_command`` then ``await_result``."""
        return self.await_result(self.send_command(cylinder, pulse_type, energizing_time_us,
                                                   start_delay_us), timeout)

    def send_raw(self, arbitration_id: int, data: bytes = b"", *, is_extended_id: bool = False,
                 is_remote_frame: bool = False, is_fd: bool = False,
                 is_error_frame: bool = False, dlc: int | None = None,
                 expect_result: bool | None = None) -> PendingCommand | None:
        """Send any frame as it is (no E2E). If it goes to ``ECU_InjectionCmd``'s ID (11-bit,
        not an error frame) a handle is returned that awaits the device's answer, whose
        CmdCounter is the low nibble of byte 1 (0 if absent)."""
        msg = can.Message(arbitration_id=arbitration_id, data=bytes(data),
                          is_extended_id=is_extended_id, is_remote_frame=is_remote_frame,
                          is_fd=is_fd, is_error_frame=is_error_frame,
                          dlc=dlc if dlc is not None else len(data))
        if expect_result is None:
            expect_result = (arbitration_id == self._cmd_id and not is_extended_id
                             and not is_error_frame)
        if not expect_result:
            with self._send_lock:
                self._send_frame(msg)
            return None

        def send() -> bytes:
            with self._send_lock:
                self._send_frame(msg)
            return bytes(data) if not is_remote_frame else b""

        return self._send_tracked(send, {"raw": bytes(data).hex()})

    def send_fault(self, cylinder: int | str, fault: str | int = "NONE",
                   flow_loss_pct: float = 0.0, coil_temperature_c: float | None = None,
                   settle_s: float = 0.0) -> bytes:
        """Send ``TEST_FaultControl``: ``fault`` one of NONE, COIL_OPEN, COIL_SHORT,
        NEEDLE_STUCK_CLOSED, NEEDLE_STUCK_OPEN, NOZZLE_COKING (with ``flow_loss_pct``);
        ``coil_temperature_c`` overrides the coil temperature (None = no override);
        ``cylinder`` 1..8 or ``"ALL"``/0. The device applies it to the commands it receives
        after it (frames are handled in order, so no wait is needed on one bus)."""
        data = self.send_signals(FAULT_CONTROL, {
            "Cylinder": cylinder, "FaultType": fault, "FlowLoss": flow_loss_pct,
            "CoilTemperature": "NO_OVERRIDE" if coil_temperature_c is None
            else coil_temperature_c})
        if settle_s:
            self.clock.sleep(settle_s)
        return data

    def clear_faults(self) -> bytes:
        return self.send_fault("ALL", "NONE")

    # ---- receiving ---------------------------------------------------------------------
    def await_result(self, handle: PendingCommand | int, timeout: float = 2.0) -> InjectionResult:
        """The result for ``handle`` (from ``send_command``/``send_raw``), or for the oldest
        waiting command with this counter if an int is given. Raises ``TimeoutError``."""
        if isinstance(handle, int):
            with self._lock:
                matches = list(self._pending.get(handle, ()))
                done = [r for r in self.unmatched if r.cmd_counter == handle]
                if not matches and done:
                    self.unmatched.remove(done[0])
                    return done[0]
            if not matches:
                raise ValueError(f"no command with counter {handle} is waiting")
            handle = matches[0]
        if self.virtual:
            arrived = self.clock.wait_for(lambda: handle.result is not None, timeout)
        else:
            arrived = handle.event.wait(timeout)
        if not arrived:
            with self._lock:
                waiting = self._pending.get(handle.counter)
                if waiting is not None and handle in waiting:
                    waiting.remove(handle)
            raise TimeoutError(f"no VINJ_InjectionResult for ECU_InjectionCmd counter "
                               f"{handle.counter} ({handle.signals}) within {timeout:g} s")
        return handle.result

    def await_status(self, timeout: float = 1.0,
                     predicate: Callable[[DeviceStatusReport], bool] | None = None
                     ) -> DeviceStatusReport:
        """The next status pair received after this call (matching ``predicate`` if given).
        Raises ``TimeoutError``."""
        clock = self.clock
        deadline = clock.now_s() + timeout
        with self._lock:
            seen = self._status_count
            while True:
                new = self._status_count - seen
                for report in (self.statuses[-new:] if new else []):
                    if predicate is None or predicate(report):
                        return report
                seen = self._status_count
                left = deadline - clock.now_s()
                if left <= 0:
                    raise TimeoutError(f"no matching VINJ_Status within {timeout:g} s ("
                                       + self._status_history(clock.now_s()) + ")")
                if self.virtual:
                    clock.wait_for(lambda: self._status_count != seen, left)
                else:
                    self._lock.wait(left)

    def _status_history(self, now: float) -> str:
        """What a status timeout says: how many pairs came, the last one's age and counters,
        and the receiver's own failures (caller holds ``_lock``)."""
        if not self.statuses:
            text = f"no status pair received at all; {self.frames_received} frames received"
        else:
            last = self.statuses[-1]
            text = (f"{self._status_count} status pairs received, the last "
                    f"{now - last.received_time:.3f} s ago with ShotsSimulated = "
                    f"{last.shots_simulated}")
        if self._rx_thread is not None and not self._rx_thread.is_alive():
            text += "; the receiver thread has ended"
        if self.rx_errors:
            text += f"; {len(self.rx_errors)} receive errors, the last: {self.rx_errors[-1]}"
        return text

    @property
    def latest_status(self) -> DeviceStatusReport | None:
        return self.statuses[-1] if self.statuses else None

    def wait_for(self, predicate: Callable[[], bool], timeout: float = 2.0) -> bool:
        """Wait until ``predicate()`` (checked whenever a frame arrives) is true."""
        if self.virtual:
            return self.clock.wait_for(predicate, timeout)
        deadline = time.perf_counter() + timeout
        with self._lock:
            while not predicate():
                left = deadline - time.perf_counter()
                if left <= 0:
                    return False
                self._lock.wait(min(left, 0.05))
        return True

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` pass on the client's clock (in virtual time: simulated, with
        everything due in them happening; ``time.sleep`` would not advance it)."""
        self.clock.sleep(seconds)

    def _rx_loop(self) -> None:
        while not self._rx_stop.is_set():
            try:
                msg = self.bus.recv(timeout=0.05)
            except Exception as exc:  # noqa: BLE001 - bus shut down, or a bad moment
                if self._rx_stop.is_set():
                    return
                self._rx_failed(f"bus.recv: {type(exc).__name__}: {exc}")
                time.sleep(0.01)
                continue
            if msg is not None:
                try:
                    self._on_frame(frame_of(msg))
                except Exception as exc:  # noqa: BLE001 - the frames after it still count
                    log.exception("ECU receiver: handling %s failed", msg)
                    self._rx_failed(f"{msg}: {type(exc).__name__}: {exc}")

    def _rx_failed(self, text: str) -> None:
        with self._lock:
            self.rx_errors.append(text)
            del self.rx_errors[:-100]

    def _on_frame(self, frame: tuple) -> None:
        """One frame received, as a ``vinjector.bus`` frame tuple ``(id, data, flags,
        timestamp, message or None)``: on the receiver thread, or as a virtual-time event
        (where the message is made only for ``on_frame``)."""
        now = self.clock.now_s()
        frame_id, data, flags = frame[0], frame[1], frame[2]
        if self.on_frame is not None:
            msg = frame[4]
            self.on_frame(msg if msg is not None else message_of(frame, self.bus.channel))
        if self.on_frame_data is not None:
            self.on_frame_data(now, frame_id, data)
        rx = self._rx.get(frame_id)
        if rx is None or flags & _NOT_THE_DEVICES:
            return          # our own frames echoed (udp_multicast) and others
        name, decode, checker, is_result = rx
        self.frames_received += 1
        try:
            values = decode(data)
        except WireError as exc:
            with self._lock:
                self.e2e_errors.append(str(exc))
            return
        if checker.check(values["Counter"]) is _BAD_COUNTER:
            with self._lock:
                self.e2e_errors.append(f"{name}.Counter = {values['Counter']} after "
                                       f"{checker.last}")
        with self._mutex:
            if is_result:
                self._on_result_part(name, values, now)
            else:
                self._on_status_part(name, values, now)
            if not self.virtual:        # in virtual time nobody waits on another thread
                self._lock.notify_all()

    def _on_result_part(self, name: str, values: dict[str, Any], now: float) -> None:
        other = RESULT2 if name == RESULT else RESULT
        key = values["CmdCounter"]
        waiting = self._half[(other, key)]
        if not waiting:
            self._half[(name, key)].append(values)
            return
        first = waiting.popleft()
        merged = {**first, **values} if name == RESULT2 else {**values, **first}
        del merged["CRC"], merged["Counter"]         # (every decoded frame has both)
        value = merged["Status"]
        status = _STATUS_OF.get(value)
        if status is None:           # (not a Status: raises as Status itself does)
            status = Status[value] if isinstance(value, str) else Status(value)
        hd = merged["HydraulicDelay"]
        duration = merged["InjectionDuration"]
        result = InjectionResult(
            cylinder=merged["Cylinder"], pulse_type=merged["PulseType"], cmd_counter=key,
            status=status,
            quantity_mg=float(merged["Quantity"]),
            hydraulic_delay_us=None if isinstance(hd, str) else hd,
            injection_duration_us=None if isinstance(duration, str) else duration,
            signals=merged, received_time=now)
        self.results.append(result)
        self.results_received += 1
        cyl_raw = self._cylinder_raw.get(result.cylinder, result.cylinder)
        pulse_raw = self._pulse_raw.get(result.pulse_type, result.pulse_type)
        # The oldest command with the same echo (counter, cylinder, pulse type); failing
        # that, the oldest with the same counter.
        waiting = self._pending[key]
        same_counter = None
        for handle in waiting:
            if handle.cylinder == cyl_raw and handle.pulse_type == pulse_raw:
                break
            if same_counter is None:
                same_counter = handle
        else:
            handle = same_counter
        if handle is None:
            self.unmatched.append(result)
            return
        waiting.remove(handle)
        result.latency_s = now - handle.sent_time
        handle._complete(result)

    def _on_status_part(self, name: str, values: dict[str, Any], now: float) -> None:
        if name == STATUS3:
            # sent right after VINJ_Status2: completes the report that one made
            if self.statuses:
                self.statuses[-1].signals.update(
                    {k: v for k, v in values.items() if k not in ("CRC", "Counter")})
            return
        if name == STATUS:
            self._half_status = values
            return
        if self._half_status is None:
            return
        merged = {**self._half_status, **values}
        self._half_status = None
        for k in ("CRC", "Counter"):
            merged.pop(k, None)
        self.statuses.append(DeviceStatusReport(signals=merged, received_time=now))
        self._status_count += 1
        if len(self.statuses) > 1000:
            del self.statuses[:-1000]
