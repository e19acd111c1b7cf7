"""The virtual injector device on a CAN bus.

``Device`` listens for the ECU's frames (``ECU_EngineState``, ``ECU_InjectionCmd``,
``TEST_FaultControl``), simulates every accepted command with one ``vinjector.Injector``
per cylinder, answers every command exactly once with ``VINJ_InjectionResult`` +
``VINJ_InjectionResult2`` (OK or the reason), and sends ``VINJ_Status`` + ``VINJ_Status2``
(+ ``VINJ_Status3``) every 100 ms. See ``docs/device.md`` and the DBC's comments for the
contract.

This module is the ``Device`` class: its threads, queues, locks and lifecycle, and the
wiring between the device's rules, which are plain units tested frame by frame without
threads or a bus: ``admission`` (accept or reject a command), ``inputs`` (the engine state
and fault control frames), ``own_ids`` (its echo, a second device), ``answers`` (the result
and status frames' bytes and records), ``service`` (calls scheduled on the clock, virtual
time's modelled server) and ``simulation`` (the injectors).

Threads: a receiver, a simulation worker per ``workers`` and a timer (the cyclic status,
and in ``realtime`` timing the results at their due time).

The receiver reads the bus in batches (``bus.FrameIO``: udp_multicast and socketcan
straight from the socket, no ``can.Message`` per frame), checks and decodes each frame
without building dicts (``MessageSpec.checked_unpacker``; a frame that fails a check goes
through ``Codec.decode`` for its reason), answers rejections at once (OVERLOAD, too, when
the queue is full: a cheap answer, so a flood is shed as fast as it arrives) and queues
accepted commands. It never reads more than ``RX_BATCH`` frames before it looks at the
queue again, so a flood cannot keep a queued command waiting.

With one in-process worker (the default) the receiver also simulates a queued command
itself when the worker is idle and nothing else is waiting: no hand-off between threads per
command at ordinary rates (two Python threads handing work to each other cost a wake-up and
the GIL's trip across CPUs each time). When commands queue up, or the frames it just read
brought OVERLOAD answers (it is shedding load: its reading bounds a refusal's delay, and a
shot would leave the socket unread that long), it wakes the worker, which simulates while
the receiver goes on reading: the solver's integration runs without the GIL (numba
``nogil``), so receiving and simulating use both cores (``stats().shots_by_receiver``
counts the shots the receiver ran itself). One lock per worker
makes "take the oldest queued command and simulate it" one step, whichever thread does it,
so each injector's pulses keep their order.

Queues are bounded in length and in time: a command that finds ``queue_limit`` commands
waiting, or ``max_in_flight`` results pending, is answered OVERLOAD at once; one that has
waited ``queue_wait_s`` since its reception when its turn comes is answered OVERLOAD
instead of being simulated.
"""

from __future__ import annotations

import collections
import gc
import itertools
import logging
import os
import sys
import threading
import time
from typing import Any

import can

from vinjector.bus import (
    ERROR,
    EXTENDED,
    FrameIO,
    bus_config,
    message_of,
    open_bus,
    supports_kernel_filters,
)
from vinjector.clock import WallScheduler
from vinjector.device.admission import (CommandAdmission, ReceiverLag, ReceptionTimes,
                                        queue_problem)
from vinjector.device.answers import DeviceStats, ResultFrames, status_record, status_signals
from vinjector.device.injectors import (
    fault_is_reported,
    injector_name,
    injector_origins,
    injector_parameters,
)
from vinjector.device.inputs import EngineState, EngineStateReader, FaultControlReader
from vinjector.device.own_ids import EchoWindow, SecondDeviceWatch
from vinjector.device.recorder import Recorder, SafeRecorder
from vinjector.device.records import CommandRecord, parameters_metadata
from vinjector.device.service import SERVICE_TIME_S, PendingCalls, VirtualService
from vinjector.device.simulation import (BACKENDS, SHOT_MEMO_SIZE, check_shot_memo,
                                         full_result, make_backends)
from vinjector.virtual_bus import bus_on_clock
from vinjector.wire import (
    DEVICE_TX_MESSAGES,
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
    DeviceState,
    FaultType,
    Status,
)

log = logging.getLogger("vinjector.device")
# The statuses of every command's answer, read per command (an enum member read from its
# class costs a metaclass lookup, ~10x a global's).
_OK, _INJECTOR_FAULT, _OVERLOAD = Status.OK, Status.INJECTOR_FAULT, Status.OVERLOAD
_STATUS_NAMES = {status: status.name for status in Status}

TIMINGS = ("realtime", "immediate")
STATUS_PERIOD_S = 0.100
SEND_RETRIES = 20
REST_AFTER_S = 0.5
# Frames the receiver reads before it looks at its queue again.
RX_BATCH = 64
# Receive errors and losses are logged at most this often (with the count since).
REPORT_EVERY_S = 1.0


class _Job:
    """An accepted command waiting for its simulation (one object, no dict)."""

    __slots__ = ("seq", "cylinder", "pulse_raw", "counter", "energizing_time_s",
                 "start_delay_s", "rx_time_s", "engine", "fault", "record")

    def __init__(self, seq: int, cylinder: int, pulse_raw: int, counter: int,
                 energizing_time_s: float, start_delay_s: float, rx_time_s: float,
                 engine: EngineState, fault: Any, record: CommandRecord | None) -> None:
        self.seq = seq
        self.cylinder = cylinder
        self.pulse_raw = pulse_raw
        self.counter = counter
        self.energizing_time_s = energizing_time_s
        self.start_delay_s = start_delay_s
        self.rx_time_s = rx_time_s
        self.engine = engine
        self.fault = fault
        self.record = record

    @property
    def start_time_s(self) -> float:
        return self.rx_time_s + self.start_delay_s

    def __repr__(self) -> str:
        return (f"command cylinder {self.cylinder} pulse {self.pulse_raw} counter "
                f"{self.counter} energizing {self.energizing_time_s * 1e6:g} us")


def _name_os_thread(name: str) -> None:
    """Give the calling thread ``name`` in the OS too (Linux: ``top -H``, ``ps -L``,
    /proc/PID/task/TID/comm show it; benchmarks account CPU per thread by it)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None)
        libc.prctl(15, name.encode()[:15], 0, 0, 0)      # PR_SET_NAME
    except (OSError, AttributeError):
        pass


class Device:
    """The virtual injector on a CAN bus.

    Parameters (all keyword):

    - ``bus``: an open python-can bus to use (not shut down by the device); otherwise one is
      opened from ``interface``/``channel``/``bus_kwargs`` with python-can's configuration
      as defaults (nothing configured: the in-process ``virtual`` bus, channel
      ``"vinjector"``).
    - ``dbc``: path of the DBC (default: the packaged ``vinjector.dbc``).
    - ``injectors``: number of cylinders 1..8 (default 4).
    - ``injector``: the injector preset (``vinjector injectors`` lists them; default None =
      ``injectors.DEVICE_DEFAULT_INJECTOR``, ``"passenger-car"``: the device answers the
      pulses ECUs send; ``simulate_shot`` keeps the validated ``"paper"``).
    - ``params``: None (the preset as it is), a TOML path (read over the preset, or over
      its own ``preset = "NAME"``), an ``InjectorParameters`` (used as it is), or a list
      with one of these per injector.
    - ``tolerance``: fraction (0.02 = 2 %) for a seeded scatter of the manufacturing
      parameters (``injectors.SCATTER_PARAMETERS``); ``seed`` makes it reproducible.
    - ``timing``: ``"realtime"`` sends a result at reception + StartDelay + end of injection;
      ``"immediate"`` as soon as it is computed.
    - ``recorder``: a ``vinjector.log.Recorder`` (default: the no-op base); the device calls
      ``frame`` for every frame received and sent, ``command`` for every command frame,
      ``result`` for every result pair sent, ``shot`` for every simulation, ``status`` for
      every status pair, and at start ``metadata("vinjector.device", ...)``,
      ``metadata("injector.N.preset", ...)`` (the preset and parameter file the set comes
      from) and ``metadata("injector.N.parameters", ...)`` per injector and ``attachment`` of the
      DBC. The device does not close it.
    - ``trace_interval_s``: sample interval of the shot traces handed to
      ``recorder.shot`` (None: ``recorder.trace_interval_s`` if it has one, else no trace;
      and none if ``recorder.computes_traces``: the recorder recomputes each trace from the
      shot's exact inputs, off the device's process, as ``McapRecorder`` does).
    - ``workers``: simulation workers (default 1: the receiving thread simulates itself
      while nothing queues up, the worker thread takes over when commands wait, see the
      module doc); with more, each is a thread of its own and cylinder ``c`` goes to
      worker ``(c - 1) % workers``, so each injector's pulses stay in order.
      ``overlap`` (default True): with one in-process worker, hand queued commands to the
      worker thread so that receiving and simulating overlap on two cores; False: the
      receiver simulates every command itself (one core, no hand-off ever).
    - ``simulation``: ``"thread"`` (default: the injectors live in this process) or
      ``"process"`` (each worker's injectors live in a child process: the model then holds
      no GIL the receiver needs, and workers use several cores; about a second more
      start-up per worker). Results are identical.
    - ``queue_limit``: commands waiting for simulation (per worker) before OVERLOAD
      (default 128); ``queue_wait_s``: longest a command may wait from its reception to
      the start of its simulation (default 0.1 s), counted from its reception by the
      interface: a command that would wait longer (the time it already spent in the
      interface's queue plus the queue ahead at the recent time per shot) is answered
      OVERLOAD at once, one that did wait longer when its turn comes is answered OVERLOAD
      instead of being simulated;
      ``max_in_flight``: results waiting for their due time before OVERLOAD (default 4096).
    - ``solver``: ``"fast"`` (default) or ``"reference"``.
    - ``shot_memo``: how many shots from rest each injector keeps (default
      ``simulation.SHOT_MEMO_SIZE``, 128; 0 = none): a pulse that starts with its injector
      at rest and unpowered, with an energizing time and engine state it was fired at
      before, is answered with the kept shot, which is bit for bit the integration's (the
      shot is a function of those inputs alone) at the cost of a look-up. Only fast-solver
      shots without a fault or trace are kept; ``stats().shots_from_memo`` counts the hits.
    - ``kernel_filters``: receive only the device's IDs where the interface filters in the
      kernel (socketcan); other interfaces see all frames and count unknown ones.
    - ``status_period_s``: period of ``VINJ_Status`` (default 0.1 s, the DBC's cycle time).
    - ``clock``: ``"wall"`` (default: the host's clock, threads, the only choice on a real
      bus), ``"virtual"`` (simulated time on the in-process bus: no threads, every frame,
      result and status an event of one ``vinjector.clock.VirtualClock``, shared with an
      ``EcuClient`` on the same channel; see docs/virtual-time.md) or a ``VirtualClock``.
      A ``VirtualTimeBus`` given as ``bus`` brings its clock. Virtual time on any other
      interface is a ValueError.
    - ``service_time_s``: in virtual time, the simulated time each command occupies the
      device (default ``SERVICE_TIME_S``, 400 us); it feeds the same queue bounds and
      OVERLOAD answers as the wall clock's measured time per shot. Ignored on the wall
      clock.
    - ``freeze_gc``: at start, collect garbage once and ``gc.freeze()`` what is alive, so
      Python's full collections (15-70 ms with the model's libraries loaded, measured) do
      not stall the device later; process-wide, so off by default for in-process use and
      on in ``vinjector serve``.

    Use as a context manager, or ``start()`` / ``stop()``. ``stats()`` returns the counters;
    ``parameters`` the per-injector ``InjectorParameters``, ``injector`` the preset name,
    ``parameter_origins`` per injector ``{"preset", "params_file"}``; ``second_device`` is a
    ``threading.Event`` set when a frame on one of the device's own IDs came in that it
    did not send (another device answers on this bus: a warning is logged, DeviceState is
    SECOND_DEVICE for ``own_ids.SECOND_DEVICE_HOLD_S`` after the last such frame, a status
    pair and ``recorder.event`` record it).

    Record formats handed to the recorder (JSON-able dicts declared in
    ``vinjector.device.records``; ``time_ns`` is wall-clock ns):

    - ``command``: ``time_ns, frame_id, data (hex), cylinder, pulse_type, counter,
      energizing_time_us, start_delay_us, rail_pressure_bar, fuel_temperature_c,
      supply_voltage_v, fault, status ("ACCEPTED" or the rejection status), reason``;
    - ``result``: ``time_ns, cylinder, pulse_type, cmd_counter, status, quantity_mg,
      hydraulic_delay_us, injection_duration_us`` (as sent, None = NOT_INJECTED),
      ``latency_us, reason, rx_time_ns`` and the exact ``shot`` summary (None when no shot);
    - ``status``: ``time_ns`` and every signal of VINJ_Status, VINJ_Status2 and
      VINJ_Status3 by name;
    - ``event``: ``time_ns, kind`` (``"second_device"``, ``"rx_errors"``,
      ``"frames_lost"``), ``text`` and the counts.
    """

    def __init__(self, *, bus: can.BusABC | None = None, interface: str | None = None,
                 channel: Any = None, bus_kwargs: dict[str, Any] | None = None,
                 dbc: str | os.PathLike | None = None, injectors: int = 4,
                 injector: str | None = None, params: Any = None,
                 tolerance: float = 0.0, seed: int = 0, timing: str = "realtime",
                 recorder: Recorder | None = None, trace_interval_s: float | None = None,
                 queue_limit: int = 128, max_in_flight: int = 4096, solver: str = "fast",
                 queue_wait_s: float = 0.1, overlap: bool = True,
                 kernel_filters: bool = True, status_period_s: float = STATUS_PERIOD_S,
                 drain_timeout_s: float = 2.0, workers: int = 1,
                 simulation: str = "thread", freeze_gc: bool = False,
                 clock: Any = None, service_time_s: float = SERVICE_TIME_S,
                 shot_memo: int = SHOT_MEMO_SIZE) -> None:
        if timing not in TIMINGS:
            raise ValueError(f"timing = {timing!r} is not one of: {', '.join(TIMINGS)}")
        if simulation not in BACKENDS:
            raise ValueError(f"simulation = {simulation!r} is not one of: {', '.join(BACKENDS)}")
        self.simulation = simulation
        self.freeze_gc = bool(freeze_gc)
        if not 1 <= workers <= 8:
            raise ValueError(f"workers = {workers} is outside the allowed range 1..8")
        self.shot_memo = check_shot_memo(shot_memo)
        if queue_limit < 1:
            raise ValueError(f"queue_limit = {queue_limit} is outside the allowed range >= 1")
        if not 0.001 <= queue_wait_s <= 60.0:
            raise ValueError(f"queue_wait_s = {queue_wait_s} is outside 0.001..60 s")
        if not 0.001 <= status_period_s <= 10.0:
            raise ValueError(f"status_period_s = {status_period_s} is outside 0.001..10 s")
        # Virtual time: when each worker's (modelled) server is free.
        self._service = VirtualService(workers, service_time_s)
        self.service_time_s = self._service.service_time_s
        bus, clock, opened = bus_on_clock(bus, interface, channel, clock)
        self.clock = clock
        self.virtual = clock.virtual
        self.codec = Codec(dbc)
        self.dbc_path = os.fspath(dbc) if dbc is not None else None
        self.timing = timing
        self.injector_count = int(injectors)
        self.injector = injector_name(injector)
        # the name as given: a parameter file's own preset = "NAME" is for no name given
        self.parameters = injector_parameters(self.injector_count, params, tolerance, seed,
                                              injector)
        self.parameter_origins = injector_origins(self.injector_count, params, injector)
        self.tolerance = float(tolerance)
        self.seed = int(seed)
        self.solver = solver
        self.recorder = recorder if recorder is not None else Recorder()
        self._rec = SafeRecorder(self.recorder)
        self._recording = type(self.recorder) is not Recorder   # the base records nothing
        if trace_interval_s is None and not getattr(self.recorder, "computes_traces", False):
            # (a recorder that computes traces itself, from each shot's exact inputs, gets
            # the shots without: McapRecorder does so in its writer process)
            trace_interval_s = getattr(self.recorder, "trace_interval_s", None)
        self.trace_interval_s = trace_interval_s
        self.queue_limit = int(queue_limit)
        self.queue_wait_s = float(queue_wait_s)
        # Recent wall time per command taken from the queue (shot and answer), per worker:
        # how long the queue ahead of a new command will take.
        self._shot_wall_s = [0.0] * int(workers)
        self.max_in_flight = int(max_in_flight)
        self.status_period_s = float(status_period_s)
        self.drain_timeout_s = float(drain_timeout_s)
        self.kernel_filters = kernel_filters
        self._bus_given = None if opened else bus
        self._bus_args = (interface, channel, dict(bus_kwargs or {}))
        self.bus: can.BusABC | None = bus
        self.bus_config: dict[str, Any] = (
            {"interface": getattr(bus, "__class__", type(bus)).__name__,
             "channel": getattr(bus, "channel_info", None)} if bus is not None
            else bus_config(interface, channel, **(bus_kwargs or {})))
        if opened:
            self.bus_config = {"interface": "virtual", "channel": bus.channel,
                               "clock": "virtual"}

        from vinjector.physics import RAIL_PRESSURE_RANGE_PA

        self.rail_pressure_range_pa = RAIL_PRESSURE_RANGE_PA
        self._backends = None
        self._faults: list[Any] = [None] * self.injector_count
        self._fault_types: list[FaultType] = [FaultType.NONE] * self.injector_count

        spec = self.codec.spec
        self._id_cmd = spec(INJECTION_CMD).frame_id
        self._id_engine = spec(ENGINE_STATE).frame_id
        self._id_fault = spec(FAULT_CONTROL).frame_id
        self._rx_channel: Any = None
        self._status3 = STATUS3 in self.codec.specs
        self._tx_ids = frozenset(self.codec.specs[n].frame_id for n in DEVICE_TX_MESSAGES
                                 if n in self.codec.specs)
        # The hot path: commands checked and decoded without a dict (admission.py),
        # results packed straight into bytes (answers.py).
        self._pulse_names = dict(spec(INJECTION_CMD).signals["PulseType"].choices)
        self._results = ResultFrames(self.codec)
        self._io: FrameIO | None = None
        self._echoes = False
        self._echo = EchoWindow()
        self.second_device = threading.Event()
        self._second = SecondDeviceWatch(self.codec)
        self._unprocessed = 0
        self._error_frames = 0
        self._reported = {"rx_errors": 0, "frames_lost": 0}
        self._reported_at = {"rx_errors": -REPORT_EVERY_S, "frames_lost": -REPORT_EVERY_S}
        self._checkers = {self._id_cmd: CounterChecker(), self._id_engine: CounterChecker(),
                          self._id_fault: CounterChecker()}
        self._admission = CommandAdmission(self.codec, self.injector_count,
                                           self.rail_pressure_range_pa,
                                           self._checkers[self._id_cmd])
        self._engine_reader = EngineStateReader(self.codec, self._checkers[self._id_engine])
        self._fault_reader = FaultControlReader(self.codec, self.injector_count,
                                                self._checkers[self._id_fault])
        self._tx_counters = {n: AliveCounter() for n in DEVICE_TX_MESSAGES}
        self._send_lock = threading.Lock()
        self._stats_lock = threading.Lock()
        self._stats = DeviceStats()
        self._engine: EngineState | None = None
        self._state = DeviceState.STARTING
        self._seq = itertools.count()

        self.workers = int(workers)
        self._queue_lock = threading.Lock()
        self._queues: list[collections.deque[_Job]] = [collections.deque()
                                                       for _ in range(self.workers)]
        self._queue_cvs = [threading.Condition(self._queue_lock) for _ in range(self.workers)]
        # "Take the oldest queued command and simulate it" is one step under this lock,
        # whichever thread (receiver or worker) takes it: each injector's order is kept.
        self._sim_locks = [threading.Lock() for _ in range(self.workers)]
        self._worker_busy = [False] * self.workers
        self._rx_thread: threading.Thread | None = None     # (none in virtual time)
        self._rx_stop = threading.Event()
        self._worker_stop = False
        self._accepting = True
        self._threads: list[threading.Thread] = []
        # The receiver may simulate itself unless there are several workers or child
        # processes (then it only hands over).
        self._inline = self.workers == 1 and simulation == "thread"
        self._overlap = bool(overlap)
        self._started = False
        self._stopped = False
        self._t0_perf = 0.0
        self._t0_wall_ns = 0
        self._drain_deadline = 0.0
        self._reset_pending: set[int] = set()
        self._rx_times = ReceptionTimes()
        self._rx_lag = ReceiverLag.for_wait(self.queue_wait_s)
        self._last_start: list[float | None] = [None] * self.injector_count
        # The scheduled answers and virtual-time completions (run at once when stopping; made
        # at start, on the scheduler and the time base started then), results in flight.
        self._pending: PendingCalls | None = None
        self._in_flight = 0
        self._status_timer = None
        self._scheduler: Any = None        # the virtual clock, or a WallScheduler
        self._clock_now = time.perf_counter if not self.virtual else clock.now_s

    # ---- life cycle --------------------------------------------------------------------
    def __enter__(self) -> "Device":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def state(self) -> DeviceState:
        """The DeviceState as VINJ_Status sends it (SECOND_DEVICE while another device
        was heard within ``own_ids.SECOND_DEVICE_HOLD_S``, unless stopping)."""
        state = self._state
        second = self._second
        if (second.last_s is not None and state != DeviceState.STOPPING
                and second.active(self.now_s())):
            return DeviceState.SECOND_DEVICE
        return state

    @property
    def running(self) -> bool:
        return self._started and not self._stopped

    def now_s(self) -> float:
        """Device time in seconds since start (the time base of the injectors)."""
        return self._clock_now() - self._t0_perf

    def wall_ns(self, device_time_s: float) -> int:
        return self._t0_wall_ns + int(round(device_time_s * 1e9))

    def start(self) -> "Device":
        """Open the bus, compile the physics (first use), start the threads. The bus
        first: one that will not open is said at once, not after the first compilation
        (10-25 s on a fresh machine)."""
        if self._started:
            raise RuntimeError("device already started")
        opened = False
        if self.bus is None:
            interface, channel, kwargs = self._bus_args
            self.bus = open_bus(interface, channel, **kwargs)
            opened = True
        try:
            if self.simulation == "thread":
                self._warm_up()
            self._backends = make_backends(self.simulation, self.parameters, self.solver,
                                           self.workers, self.trace_interval_s,
                                           self.shot_memo)
        except BaseException:
            if opened:
                self.bus.shutdown()
                self.bus = None
            raise
        if self.kernel_filters and supports_kernel_filters(self.bus):
            # Our own IDs too: another device's frames there are how we notice it.
            self.bus.set_filters([{"can_id": i, "can_mask": 0x7FF, "extended": False}
                                  for i in (self._id_cmd, self._id_engine, self._id_fault,
                                            *sorted(self._tx_ids))])
        self._io = FrameIO.open(self.bus)
        self._echoes = self._io.echoes
        if self.freeze_gc:
            # A full cyclic collection walks every object in the process (numba, scipy and
            # cantools make hundreds of thousands): measured 15-70 ms, a stall in which no
            # command is answered. Collect now, then leave what exists out of later sweeps.
            gc.collect()
            gc.freeze()
        self._t0_perf = self._clock_now()
        self._t0_wall_ns = self.clock.time_ns()
        self._state = DeviceState.NO_ENGINE_STATE
        self._started = True
        use_clock = getattr(self.recorder, "use_clock", None)
        if use_clock is not None:
            use_clock(self.clock)
        self._record_metadata()
        if self.virtual:
            self._start_virtual()
            return self
        self._rx_thread = threading.Thread(target=self._rx_loop, name="vinjector-rx",
                                           daemon=True)
        self._worker_threads = [
            threading.Thread(target=self._worker_loop, args=(w,), name=f"vinjector-sim{w}",
                             daemon=True) for w in range(self.workers)]
        self._scheduler = WallScheduler("vinjector-timer",
                                        on_start=lambda: _name_os_thread("vinjector-timer"))
        self._pending = PendingCalls(self._scheduler, self._t0_perf)
        self._threads = [self._rx_thread, *self._worker_threads, self._scheduler._thread]
        self._status_timer = self._scheduler.call_every(
            self.status_period_s, self._status_cycle, start_s=self._clock_now())
        self._scheduler.start()
        for thread in self._threads[:-1]:
            thread.start()
        log.info("device started: %s", self.describe())
        return self

    def describe(self) -> str:
        cfg = self.bus_config
        return (f"{self.injector_count} injectors on {cfg.get('interface')} "
                f"channel {cfg.get('channel')!r}, timing {self.timing}, injector "
                f"{self.describe_injectors()}")

    def describe_injectors(self) -> str:
        """The preset (and parameter file) the injectors' sets come from, e.g.
        ``passenger-car`` or ``paper + my.toml``."""
        names = []
        for origin in self.parameter_origins:
            text = origin["preset"] or "custom parameters"
            if origin["params_file"]:
                text += f" + {origin['params_file']}"
            if text not in names:
                names.append(text)
        if self.tolerance:
            names[-1] += f" ({self.tolerance * 100:g} % scatter)"
        return ", ".join(names)

    def describe_losses(self) -> str:
        """One line of what the device knows it lost or could not read (for the stop
        line)."""
        st = self.stats()
        text = (f"{st.frames_lost} frames lost ({st.frames_dropped} dropped by the interface, "
                f"{st.frames_unprocessed} not processed), {st.rx_errors} receive errors")
        if st.rx_errors_by_kind:
            text += " (" + ", ".join(f"{n} {k}" for k, n in
                                     sorted(st.rx_errors_by_kind.items())) + ")"
        text += f", {st.foreign_frames} frames of another device"
        return text

    def stop(self, timeout: float | None = None) -> None:
        """Stop: frames still in the bus's receive buffer are answered (commands with
        OVERLOAD), queued commands are simulated within ``drain_timeout_s`` (the rest are
        answered OVERLOAD), pending realtime results are sent at once, a last status is
        sent, then the threads end (and the bus is shut down if the device opened it).
        In virtual time: frames sent up to now are received, queued commands simulated,
        pending results sent, a last status sent, all at the clock's present time."""
        if not self._started or self._stopped:
            return
        if self.virtual:
            self._stop_virtual()
            return
        self._stopped = True
        self._state = DeviceState.STOPPING
        self._rx_stop.set()
        self._rx_thread.join(timeout)
        self._accepting = False
        self._drain_bus()
        with self._queue_lock:
            self._worker_stop = True
            self._drain_deadline = time.perf_counter() + self.drain_timeout_s
            for cv in self._queue_cvs:
                cv.notify_all()
        self._run_queued_until_empty()
        for thread in self._worker_threads:
            thread.join(timeout)
        self._backends.close()
        # The timer thread ends; the results still pending go out at once, in their order,
        # then a last status.
        self._scheduler.stop(timeout)
        self._pending.flush()
        self._status_cycle()
        if self._io is not None:
            self._io.close()
        if self._bus_given is None and self.bus is not None:
            self.bus.shutdown()
        log.info("device stopped: %s", self.stats())

    def _warm_up(self) -> None:
        """Run one shot per injector so numba compiles before the first command."""
        from vinjector.physics import simulate_shot

        simulate_shot(1e-3, 500e5, self.parameters[0], solver=self.solver)
        if self.trace_interval_s:
            simulate_shot(1e-3, 500e5, self.parameters[0], solver=self.solver,
                          sample_interval_s=self.trace_interval_s)

    def _record_metadata(self) -> None:
        from vinjector import __version__

        rec = self._rec
        cfg = {k: str(v) for k, v in self.bus_config.items() if v is not None}
        rec.metadata("vinjector.device", {
            "version": __version__,
            "command_line": " ".join(sys.argv),
            "interface": str(self.bus_config.get("interface")),
            "channel": str(self.bus_config.get("channel")),
            "bus_config": repr(cfg),
            "timing": self.timing,
            "injectors": str(self.injector_count),
            "injector": self.describe_injectors(),
            "tolerance": repr(self.tolerance),
            "seed": str(self.seed),
            "solver": self.solver,
            "queue_limit": str(self.queue_limit),
            "dbc": self.dbc_path or "vinjector.dbc (packaged)",
            "clock": self.clock.name,
            **({"service_time_s": repr(self.service_time_s),
                "wall_clock_start_ns": str(self.clock.wall_start_ns)} if self.virtual else {}),
        })
        for number, params in enumerate(self.parameters, start=1):
            # Beside the full set (what replay --verify re-runs): the preset it starts from.
            origin = self.parameter_origins[number - 1]
            rec.metadata(f"injector.{number}.preset", {
                "preset": origin["preset"], "params_file": origin["params_file"],
                "tolerance": repr(self.tolerance), "seed": str(self.seed)})
            rec.metadata(f"injector.{number}.parameters", parameters_metadata(params.to_dict()))
        path = self.dbc_path
        if path is None:
            from vinjector.wire import default_dbc_path

            path = default_dbc_path()
        try:
            with open(path, "rb") as fh:
                rec.attachment(os.path.basename(path), fh.read(), "text/x-dbc")
        except OSError as exc:  # pragma: no cover
            log.warning("cannot attach DBC %s: %s", path, exc)

    # ---- statistics --------------------------------------------------------------------
    def stats(self) -> DeviceStats:
        """A copy of the counters."""
        io = self._io
        with self._stats_lock:
            s = self._stats
            st = DeviceStats(**{**s.__dict__,
                                "rejected_by_status": dict(s.rejected_by_status),
                                "ignored_by_reason": dict(s.ignored_by_reason)})
        kinds = dict(io.rx_error_kinds) if io is not None else {}
        if self._error_frames:
            kinds["error frame"] = self._error_frames
        st.rx_errors_by_kind = kinds
        st.rx_errors = sum(kinds.values())
        st.frames_dropped = io.dropped if io is not None else 0
        st.frames_unprocessed = self._unprocessed
        st.frames_lost = st.frames_dropped + st.frames_unprocessed
        st.foreign_frames = self._second.count
        st.second_device = self.second_device.is_set()
        return st

    def _ignore(self, reason: str) -> None:
        with self._stats_lock:
            self._stats.frames_ignored += 1
            d = self._stats.ignored_by_reason
            d[reason] = d.get(reason, 0) + 1
        log.debug("frame ignored: %s", reason)

    @property
    def engine_state(self) -> EngineState | None:
        return self._engine

    def faults(self) -> list[Any]:
        """The ``InjectorFault`` (or None) of each cylinder."""
        return list(self._faults)

    # ---- sending -----------------------------------------------------------------------
    def _send_frame(self, name: str, data: bytes) -> None:
        """Send one frame (caller holds ``_send_lock``); retried briefly, a frame that does
        not go out is counted in ``send_errors``."""
        frame_id = self.codec.specs[name].frame_id
        if self._echoes:
            # udp_multicast hands us our own datagrams back: remember what we sent, so an
            # echo is told from a second device's frame.
            self._echo.sent(frame_id, data)
        io = self._io
        msg = None
        sent = False
        for attempt in range(SEND_RETRIES):
            try:
                msg = io.send(frame_id, data, 0.05)
                sent = True
                break
            except can.CanError as exc:
                if attempt == SEND_RETRIES - 1:
                    with self._stats_lock:
                        self._stats.send_errors += 1
                    log.error("cannot send %s: %s", name, exc)
                    break
                time.sleep(0.001)
        if sent and self._recording:
            # /can/tx is what reached the bus; a frame that did not is counted in
            # send_errors (and its result or status is still logged as decided).
            if msg is None:
                msg = message_of((frame_id, data, 0, self.clock.time_s(), None))
            else:
                msg.timestamp = self.clock.time_s()
            self._rec.frame("tx", msg)

    def _send(self, name: str, signals: dict[str, Any]) -> None:
        """Encode (with every check) and send one frame (caller holds ``_send_lock``)."""
        self._send_frame(name, self.codec.encode(name, signals,
                                                 self._tx_counters[name].next()))

    def _answer(self, cylinder: int, pulse_raw: int, cmd_counter: int, status: Status,
                rx_time_s: float, intended_wait_s: float = 0.0, shot: Any = None,
                reason: str = "") -> None:
        """Send the result pair for one command (exactly once per command)."""
        counters = self._tx_counters
        with self._send_lock:
            result, result2 = self._results.pack(
                counters[RESULT].next(), counters[RESULT2].next(), cylinder, pulse_raw,
                cmd_counter, status, shot)
            self._send_frame(RESULT, result)
            self._send_frame(RESULT2, result2)
            sent = self.now_s()
        latency = sent - rx_time_s - intended_wait_s
        with self._stats_lock:
            st = self._stats
            st.results_sent += 1
            if latency > st.worst_latency_s:
                st.worst_latency_s = latency
            if status != _OK and status != _INJECTOR_FAULT:
                st.commands_rejected += 1
                name = _STATUS_NAMES[status]
                st.rejected_by_status[name] = st.rejected_by_status.get(name, 0) + 1
                if status == _OVERLOAD:
                    st.overruns += 1
        if not self._recording:
            return
        self._rec.result(self._results.record(
            cylinder, pulse_raw, cmd_counter, status, shot, reason, self.wall_ns(sent),
            self.wall_ns(rx_time_s), latency))

    def _send_status(self) -> None:
        st = self.stats()
        state = self.state
        signals = status_signals(st, state, self.timing)
        s1, s2, s3 = signals
        with self._send_lock:
            self._send(STATUS, s1)
            self._send(STATUS2, s2)
            if self._status3:
                self._send(STATUS3, s3)
            sent = self.now_s()
        self._rec.status(status_record(self.wall_ns(sent), signals, state, self.timing))

    def _report_health(self) -> None:
        """Log receive errors and losses (at most once per ``REPORT_EVERY_S``, with the
        count since the last report) on stderr and as a recorder event."""
        io = self._io
        if io is None:
            return
        io.poll_drops()
        now = self.now_s()
        st = None
        for kind in ("rx_errors", "frames_lost"):
            if now - self._reported_at[kind] < REPORT_EVERY_S:
                continue
            if st is None:
                st = self.stats()
            total = getattr(st, kind)
            new = total - self._reported[kind]
            if new <= 0:
                continue
            self._reported[kind] = total
            self._reported_at[kind] = now
            if kind == "rx_errors":
                text = (f"{new} receive errors in the last {REPORT_EVERY_S:g} s or more "
                        f"({total} since start"
                        + (f"; last: {io.last_rx_error}" if io.last_rx_error else "") + ")")
            else:
                text = (f"{new} frames lost ({total} since start: {st.frames_dropped} dropped "
                        f"by the interface because the receive queue was full, "
                        f"{st.frames_unprocessed} not processed)")
            log.warning("%s", text)
            self._rec.event({"time_ns": self.wall_ns(now), "kind": kind, "text": text,
                             "count": new, "total": total})

    # ---- receiving ---------------------------------------------------------------------
    def _rx_loop(self) -> None:
        _name_os_thread("vinjector-rx")
        io = self._io
        handle = self._handle
        batch: list[tuple] = []
        queue = self._queues[0]
        inline = self._inline
        busy = self._worker_busy
        stop = self._rx_stop
        stats = self._stats
        handed = False          # the queue is the worker's until it has emptied it
        while not stop.is_set():
            # Inline: with a command queued and the worker idle, only take what is already
            # waiting, then simulate.
            wait = 0.0 if inline and queue and not busy[0] and not handed else 0.05
            overruns = stats.overruns
            io.recv_batch(wait, RX_BATCH, batch)
            if not queue:
                handed = False
            if batch:
                for frame in batch:
                    handle(frame)
                batch.clear()
            if inline and queue and not busy[0]:
                if (handed or len(queue) > 1 or stats.overruns != overruns) and self._overlap:
                    # Commands queue up, or this thread is shedding load (it answered
                    # OVERLOAD just now): the worker simulates, this thread reads on. Its
                    # reading is what bounds a refusal's delay; a shot here (~1 ms on a
                    # slow machine) is that long with the socket unread.
                    handed = True
                    with self._queue_lock:
                        self._queue_cvs[0].notify()
                else:
                    self._simulate_next(0, block=False)

    def _drain_bus(self) -> None:
        """Answer what is still in the receive buffer (called while stopping)."""
        batch: list[tuple] = []
        for _ in range(100_000 // RX_BATCH):
            self._io.recv_batch(0.0, RX_BATCH, batch)
            if not batch:
                break
            for frame in batch:
                self._handle(frame)
            batch.clear()

    def _handle(self, frame: tuple) -> None:
        fid, data, flags, ts, _msg = frame
        now = self.now_s()
        try:
            if self._recording:
                self._rec.frame("rx", message_of(frame, self._rx_channel))
            if flags & (ERROR | EXTENDED):
                if flags & ERROR:
                    self._error_frames += 1
                    self._ignore("error frame")
                else:
                    self._ignore("unknown ID")
                return
            if fid == self._id_cmd:
                rx_time = self._rx_times.of(ts, now, None if self.virtual else time.time())
                try:
                    self._on_command(frame, rx_time)
                except Exception as exc:  # noqa: BLE001 - still answer the command
                    log.exception("error handling command %s", frame[:3])
                    raw = self.codec.raw(INJECTION_CMD, data)
                    self._answer(raw["Cylinder"], raw["PulseType"], raw["Counter"],
                                 Status.OVERLOAD, rx_time, reason=f"internal error: {exc}")
            elif fid in self._tx_ids:
                self._on_own_id(fid, data, now)
            elif fid == self._id_engine:
                self._on_engine_state(frame, now)
            elif fid == self._id_fault:
                self._on_fault_control(frame)
            else:
                self._ignore("unknown ID")
        except Exception:  # noqa: BLE001 - the device keeps serving
            self._unprocessed += 1
            log.exception("error handling frame %s", frame[:3])

    def _on_own_id(self, fid: int, data: bytes, now: float) -> None:
        """A frame on one of our own IDs: our echo (udp_multicast), or a second device."""
        if self._echoes:
            with self._send_lock:
                if self._echo.take(fid, data):
                    return
        second = self._second
        text = second.heard(fid, data, now)
        if text is None:
            return
        log.warning("%s", text)
        self.second_device.set()
        self._rec.event({"time_ns": self.wall_ns(now), "kind": "second_device", "text": text,
                         "frame_id": fid, "data": data.hex(), "count": second.count})
        try:
            self._send_status()      # DeviceState SECOND_DEVICE on the bus and in the log now
        except Exception:  # noqa: BLE001
            log.exception("cannot send status")

    def _on_engine_state(self, frame: tuple, now: float) -> None:
        reader = self._engine_reader
        problem = reader.read(frame, now)
        if problem is not None:
            self._ignore(f"ECU_EngineState {problem[0].name}")
            log.debug("ECU_EngineState discarded: %s", problem[1])
            return
        self._engine = reader.state
        if self._state == DeviceState.NO_ENGINE_STATE:
            self._state = DeviceState.READY

    def _on_fault_control(self, frame: tuple) -> None:
        problem, change = self._fault_reader.read(frame)
        if problem is not None:
            self._ignore(f"TEST_FaultControl {problem[0].name}")
            log.debug("TEST_FaultControl discarded: %s", problem[1])
            return
        fault, kind = change.fault, change.kind
        with self._queue_lock:
            for index in change.targets:
                if self._faults[index] != fault:
                    # A changed fault is a bench intervention: the injector starts from rest
                    # (a needle that was stuck open does not keep flowing once cleared).
                    self._reset_pending.add(index)
                self._faults[index] = fault
                self._fault_types[index] = kind
        log.info("fault on cylinder %s: %s", change.cylinder, fault)

    def _on_command(self, frame: tuple, rx_time: float) -> None:
        with self._stats_lock:
            self._stats.commands_received += 1
        engine = self._engine
        problem, values, echo = self._admission.admit(frame, engine)
        cyl_raw, pulse_raw, counter = echo[0], echo[1], echo[2]
        record: CommandRecord | None = None
        if self._recording:
            fid, data = frame[0], frame[1]
            record = {
                "time_ns": self.wall_ns(rx_time), "frame_id": fid,
                "data": data.hex(), "cylinder": cyl_raw,
                "pulse_type": (pulse_raw if values is None
                               else self._pulse_names.get(pulse_raw, pulse_raw)),
                "counter": counter, "energizing_time_us": echo[3],
                "start_delay_us": echo[4],
            }
            if engine is not None:
                record.update(rail_pressure_bar=engine.rail_pressure_pa / 1e5,
                              fuel_temperature_c=engine.fuel_temperature_c,
                              supply_voltage_v=engine.supply_voltage_v)
        if problem is None:
            cylinder, _pulse, et_us, sd_us = values
            fault = self._faults[cylinder - 1]
            if record is not None:
                record["fault"] = fault.to_dict() if fault is not None else None
            w = (cylinder - 1) % self.workers
            queue = self._queues[w]
            virtual = self.virtual
            with self._queue_lock:
                if virtual:
                    # The modelled server: the command in service is the queue's head, the
                    # rest wait; each takes service_time_s.
                    waiting = max(0, len(queue) - 1)
                    now_ns = self.clock.now_ns()
                    wait_s = self._service.wait_s(w, now_ns)
                    behind_s = None         # the modelled server reads every frame on time
                    in_flight = self._in_flight
                else:
                    # Its wait began at its reception: time spent in the interface's queue
                    # (a receiver behind a flood) counts towards the allowed wait.
                    waiting = len(queue)
                    now = self.now_s()
                    lag_s = max(0.0, now - rx_time)
                    wait_s = lag_s + waiting * self._shot_wall_s[w]
                    behind_s = lag_s if self._rx_lag.behind(lag_s, now) else None
                    in_flight = self._in_flight
                problem = queue_problem(
                    accepting=self._accepting and not self._worker_stop, waiting=waiting,
                    queue_limit=self.queue_limit, wait_s=wait_s,
                    queue_wait_s=self.queue_wait_s, in_flight=in_flight,
                    max_in_flight=self.max_in_flight, behind_s=behind_s,
                    explain=record is not None or log.isEnabledFor(logging.DEBUG))
                if problem is None:
                    # (made only for a command taken: a flood is mostly refused)
                    queue.append(_Job(next(self._seq), cylinder, pulse_raw, counter,
                                      et_us * 1e-6, sd_us * 1e-6, rx_time, engine, fault,
                                      record))
                    if virtual:
                        done_ns = self._service.book(w, now_ns)
                        self._pending.schedule(done_ns / 1e9 - self._t0_perf,
                                               self._complete_virtual, w)
                    elif not self._inline:
                        self._queue_cvs[w].notify()
                    if record is not None:
                        record.update(status="ACCEPTED", reason="")
                        self._rec.command(record)
                    return
        status, reason = problem
        if record is not None:
            record.update(status=status.name, reason=reason)
            self._rec.command(record)
        log.debug("command rejected: %s", reason)
        self._answer(cyl_raw, pulse_raw, counter, status, rx_time, reason=reason)

    # ---- simulation --------------------------------------------------------------------
    def _worker_loop(self, w: int = 0) -> None:
        _name_os_thread(f"vinjector-sim{w}")
        queue, cv, busy = self._queues[w], self._queue_cvs[w], self._worker_busy
        while True:
            with cv:
                while not queue and not self._worker_stop:
                    busy[w] = False
                    cv.wait()
                busy[w] = True
                if not queue:
                    busy[w] = False
                    return
            self._simulate_next(w, block=True)

    def _run_queued_until_empty(self) -> None:
        """Stopping: simulate what is queued until the drain deadline, answer the rest
        OVERLOAD (alongside the workers)."""
        for w, queue in enumerate(self._queues):
            while queue:
                self._simulate_next(w, block=True)

    def _simulate_next(self, w: int, block: bool) -> bool:
        """Take the oldest command of worker ``w``'s queue and simulate it (or answer it
        OVERLOAD if it waited too long); False if there was none or, without ``block``,
        another thread is simulating for this worker."""
        lock = self._sim_locks[w]
        if not lock.acquire(block):
            return False
        try:
            with self._queue_lock:
                queue = self._queues[w]
                if not queue:
                    return False
                job = queue.popleft()
                late = self._worker_stop and time.perf_counter() > self._drain_deadline
            if late:
                self._answer(job.cylinder, job.pulse_raw, job.counter, Status.OVERLOAD,
                             job.rx_time_s, reason="device stopping: not simulated in time")
                return True
            waited = self.now_s() - job.rx_time_s
            if waited > self._stats.worst_queue_wait_s:
                self._stats.worst_queue_wait_s = waited
            if waited > self.queue_wait_s:
                self._answer(job.cylinder, job.pulse_raw, job.counter, Status.OVERLOAD,
                             job.rx_time_s, reason=f"waited {waited * 1e3:.1f} ms for "
                             f"simulation; the allowed wait is {self.queue_wait_s * 1e3:g} ms")
                return True
            t0 = time.perf_counter()
            self._simulate_guarded(job)
            took = time.perf_counter() - t0
            # (an exponential average over ~16 shots; a freeze weighs in and fades)
            self._shot_wall_s[w] += (took - self._shot_wall_s[w]) * 0.0625
            return True
        finally:
            lock.release()

    def _simulate_guarded(self, job: _Job) -> None:
        """``_simulate``, and should anything in it fail unexpectedly, still an answer (the
        thread that runs it is the receiver or a worker: it must not die)."""
        try:
            self._simulate(job)
        except Exception as exc:  # noqa: BLE001
            log.exception("internal error on %r", job)
            try:
                self._answer(job.cylinder, job.pulse_raw, job.counter, Status.OVERLOAD,
                             job.rx_time_s, reason=f"internal error: {exc}")
            except Exception:  # noqa: BLE001
                log.exception("cannot answer %r", job)

    def _simulate(self, job: _Job) -> None:
        index = job.cylinder - 1
        engine = job.engine
        if self._reset_pending:
            with self._queue_lock:
                reset = index in self._reset_pending and job.fault is self._faults[index]
                if reset:
                    self._reset_pending.discard(index)
        else:
            reset = False
        start_s = job.start_time_s
        last = self._last_start[index]
        if last is not None and start_s - last > REST_AFTER_S:
            # Long after its last pulse an injector is at rest (the model follows a shot
            # at most 1 s; a needle stuck open would otherwise never settle).
            reset = True
        backend = self._backends.for_worker(index % self.workers)
        try:
            if reset:
                backend.reset(index)
            shot = backend.fire(
                index, start_s, job.energizing_time_s, engine.rail_pressure_pa,
                supply_voltage_v=engine.supply_voltage_v,
                fuel_temperature_c=engine.fuel_temperature_c, fault=job.fault,
                sample_interval_s=self.trace_interval_s)
        except ValueError as exc:
            self._answer(job.cylinder, job.pulse_raw, job.counter, Status.OUT_OF_RANGE,
                         job.rx_time_s, reason=str(exc))
            return
        except Exception as exc:  # noqa: BLE001 - every command gets its answer
            log.exception("simulation failed for %r", job)
            self._answer(job.cylinder, job.pulse_raw, job.counter, Status.OVERLOAD,
                         job.rx_time_s, reason=f"simulation failed: {exc}")
            return
        self._last_start[index] = start_s
        with self._stats_lock:
            self._stats.shots_simulated += 1
            if getattr(shot, "from_memo", False):
                self._stats.shots_from_memo += 1
            if threading.current_thread() is self._rx_thread:
                self._stats.shots_by_receiver += 1
        if self._recording:
            self._rec.shot(job.cylinder, self.wall_ns(start_s), full_result(shot))
        fault = job.fault
        status = _INJECTOR_FAULT if fault is not None and fault_is_reported(fault) else _OK
        reason = self._fault_types[index].name if status == _INJECTOR_FAULT else ""
        if self.timing == "immediate":
            self._answer(job.cylinder, job.pulse_raw, job.counter, status, job.rx_time_s,
                         shot=shot, reason=reason)
            return
        if shot.end_of_injection_s is not None:
            end = shot.end_of_injection_s
        elif shot.injected:
            end = shot.end_time_s
        else:
            end = job.energizing_time_s
        wait = job.start_delay_s + end
        with self._stats_lock:
            self._in_flight += 1
        item = (job, status, shot, reason, wait)
        if self._stopped and self.virtual:
            self._answer_due(item)        # stopping in virtual time: everything now
        else:
            self._pending.schedule(job.rx_time_s + wait, self._answer_due, item)

    # ---- scheduled: realtime results, the status cycle ------------------------------------
    def _answer_due(self, item: tuple) -> None:
        with self._stats_lock:
            self._in_flight -= 1
        job, status, shot, reason, wait = item
        self._answer(job.cylinder, job.pulse_raw, job.counter, status, job.rx_time_s,
                     intended_wait_s=wait, shot=shot, reason=reason)

    def _status_cycle(self) -> None:
        try:
            self._report_health()
            self._send_status()
        except Exception:  # noqa: BLE001
            log.exception("cannot send status")

    # ---- virtual time ------------------------------------------------------------------
    def _start_virtual(self) -> None:
        """No threads: frames arrive as events of the clock, completions and answers are
        scheduled on it, and the status cycle is a periodic event from now."""
        self._rx_channel = self.bus.channel       # for the log's messages of rx frames
        self.bus.set_frame_listener(self._handle)
        self._scheduler = self.clock
        self._pending = PendingCalls(self.clock, self._t0_perf)
        self._status_timer = self.clock.call_every(self.status_period_s, self._status_cycle,
                                                   start_s=self.clock.now_s())
        log.info("device started: %s", self.describe())

    def _complete_virtual(self, w: int) -> None:
        """The modelled service of worker ``w``'s oldest command ends: simulate it (the
        physics itself takes no virtual time) and answer or schedule the answer."""
        job = self._queues[w].popleft()
        waited = self.now_s() - self.service_time_s - job.rx_time_s
        if waited > self._stats.worst_queue_wait_s:
            self._stats.worst_queue_wait_s = waited
        self._simulate_guarded(job)

    def _stop_virtual(self) -> None:
        clock = self.clock
        clock.run_due()                       # frames sent until now are received
        self._stopped = True
        self._state = DeviceState.STOPPING
        self._accepting = False
        self.bus.set_frame_listener(None)
        if self._status_timer is not None:
            self._status_timer.cancel()
        # Queued commands simulated and pending results sent now, in their order.
        self._pending.flush()
        self._backends.close()
        self._status_cycle()
        clock.run_due()                       # ...and reach the other endpoints
        if self._bus_given is None and self.bus is not None:
            self.bus.shutdown()
        log.info("device stopped: %s", self.stats())
