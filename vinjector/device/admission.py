"""The rules that accept or reject a frame: plain functions of the frame and the device's
state, no threads, no bus, no clock.

``CommandAdmission.admit`` takes one ``ECU_InjectionCmd`` frame (the bus layer's tuple
``(arbitration_id, data, flags, timestamp, message)``) and the last valid engine state, and
returns an ``Admission``: the rejection (status and reason, in the contract's order of
checks) or the decoded command, with the raw fields to echo in the answer either way.
``check_frame`` is the same contract for the frames that are not answered
(``ECU_EngineState``, ``TEST_FaultControl``), ``queue_problem`` the OVERLOAD rule of the
device's bounded queue, and ``ReceptionTimes`` when a frame was received (the start of the
wait that rule bounds). The device (``device.py``) keeps only the threads, the queue and the
clock around them; ``tests/device/test_admission.py`` walks every row of the answers table
frame by frame.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from vinjector.bus import FD, REMOTE
from vinjector.wire import (
    INJECTION_CMD,
    Codec,
    CounterChecker,
    CounterStatus,
    Status,
    WireError,
    next_counter,
)

Problem = tuple[Status, str]
# (read per command: an enum member read from its class costs a metaclass lookup)
_BAD_COUNTER = CounterStatus.BAD_COUNTER

#: A frame timestamp further than this from the wall clock is taken as being on another time
#: base (hardware clocks, replays): the time the device read the frame is used instead.
TIMESTAMP_TRUST_S = 1.0


class ReceptionTimes:
    """The reception time, on the device's clock, of each frame read in order: the frame's
    own timestamp (the kernel's, on socketcan and udp_multicast) where it is on the wall
    clock's time base and at most ``trust_s`` old, else the moment it was read; never
    earlier than ``not_before_s`` (the device's start) nor than the frame before it, since
    frames are handled in order."""

    def __init__(self, trust_s: float = TIMESTAMP_TRUST_S, not_before_s: float = 0.0) -> None:
        self.trust_s = float(trust_s)
        self._last_s = float(not_before_s)

    def of(self, timestamp: float | None, read_s: float, wall_s: float | None) -> float:
        """The reception time of a frame read at ``read_s`` (device clock) whose timestamp is
        ``timestamp`` (epoch seconds; None or 0: none), with the wall clock at ``wall_s``
        (None: a clock without wall time, virtual time, where frames carry none)."""
        rx = read_s
        if timestamp and wall_s is not None:
            age = wall_s - timestamp
            if -0.001 <= age <= self.trust_s:
                rx = read_s - max(0.0, age)
        if rx < self._last_s:
            rx = self._last_s
        self._last_s = rx
        return rx


class Admission(NamedTuple):
    """``problem``: None (accepted) or ``(status, reason)``; ``values``: the decoded
    ``(cylinder, pulse_raw, energizing_time_us, start_delay_us)`` when the frame decoded;
    ``echo``: the raw ``(cylinder, pulse_type, counter, energizing_time, start_delay)``
    fields to answer with."""

    problem: Problem | None
    values: tuple[int, int, float, float] | None
    echo: tuple[int, int, int, int, int]


def check_counter(checker: CounterChecker, name: str, counter: int) -> Problem | None:
    """The alive counter against the receiver's state (``checker`` moves on)."""
    previous = checker.last
    if checker.check(counter) is _BAD_COUNTER:
        allowed = "0..14" if previous is None else str(next_counter(previous))
        return Status.BAD_COUNTER, (f"{name}.Counter = {counter} after {previous}; "
                                    f"the allowed value is {allowed}")
    return None


def check_frame(codec: Codec, checker: CounterChecker, frame: tuple,
                name: str) -> Problem | None:
    """Frame kind, length, CRC and counter of a ``name`` frame: None if fine, else
    ``(status, reason)``."""
    spec = codec.spec(name)
    _fid, data, flags, _ts, _msg = frame
    if flags & REMOTE:
        return Status.BAD_FRAME, f"{name} received as a remote frame"
    if flags & FD:
        return Status.BAD_FRAME, f"{name} received as a CAN FD frame (classic CAN only)"
    try:
        codec.check_length(spec, data)    # the contract's own words
        codec.check_crc(spec, data)
    except WireError as exc:
        return exc.status, str(exc)
    return check_counter(checker, name, data[1] & 0x0F)


#: Share of the allowed wait beyond which the receiver counts as lagging (``ReceiverLag``).
BEHIND_SHARE = 0.25


class ReceiverLag:
    """Whether the receiver is persistently behind the bus: every command it read for the
    last ``hold_s`` came more than ``limit_s`` after its reception. That is a standing
    backlog (an overload), not a burst or a host freeze, which the receiver works off
    within a few reads (the test CoDel makes of a queue)."""

    def __init__(self, limit_s: float, hold_s: float) -> None:
        self.limit_s = float(limit_s)
        self.hold_s = float(hold_s)
        self._since_s: float | None = None

    @classmethod
    def for_wait(cls, queue_wait_s: float) -> "ReceiverLag":
        """The device's: lagging beyond ``BEHIND_SHARE`` of the allowed wait, for as long
        as the allowed wait itself."""
        return cls(BEHIND_SHARE * queue_wait_s, queue_wait_s)

    def behind(self, lag_s: float, now_s: float) -> bool:
        """One command read ``lag_s`` after its reception, at ``now_s``: is the receiver
        persistently behind?"""
        if lag_s <= self.limit_s:
            self._since_s = None
            return False
        if self._since_s is None:
            self._since_s = now_s
        return now_s - self._since_s >= self.hold_s


def queue_problem(*, accepting: bool, waiting: int, queue_limit: int, wait_s: float,
                  queue_wait_s: float, in_flight: int, max_in_flight: int,
                  behind_s: float | None = None, explain: bool = True) -> Problem | None:
    """OVERLOAD, or None: the device is stopping, ``queue_limit`` commands wait, the
    receiver is persistently behind (``behind_s``: how late this command was read, given
    when ``ReceiverLag`` says so, else None) while commands wait, the queue ahead would take
    longer than ``queue_wait_s`` (``wait_s``, counted from the command's reception), or
    ``max_in_flight`` results are pending. ``explain=False``: the reason is left empty (a
    device that neither logs nor records it saves formatting one per refused command).

    The receiver rule is load shedding: simulating takes the CPU the receiver needs, so
    while it cannot keep up, refusing new work lets it catch up and answer every refusal in
    time. With nothing queued there is nothing to shed, and the command is taken."""
    if not accepting:
        return Status.OVERLOAD, "device stopping"
    if waiting >= queue_limit:
        return Status.OVERLOAD, (f"{waiting} commands waiting for simulation; the allowed "
                                 f"queue is {queue_limit}" if explain else "")
    if behind_s is not None and waiting:
        return Status.OVERLOAD, (f"read {behind_s * 1e3:.0f} ms after its reception with "
                                 f"{waiting} commands waiting for simulation: the receiver "
                                 f"has been behind the bus for "
                                 f"{queue_wait_s * 1e3:g} ms or more" if explain else "")
    if wait_s > queue_wait_s:
        return Status.OVERLOAD, (f"{waiting} commands waiting for simulation would take "
                                 f"{wait_s * 1e3:.0f} ms; the allowed wait is "
                                 f"{queue_wait_s * 1e3:g} ms" if explain else "")
    if in_flight >= max_in_flight:
        return Status.OVERLOAD, (f"{in_flight} results pending; the allowed number is "
                                 f"{max_in_flight}" if explain else "")
    return None


class CommandAdmission:
    """The checks of ``ECU_InjectionCmd`` for a device with ``injector_count`` injectors
    and a model valid over ``rail_pressure_range_pa``; holds the command's counter state."""

    def __init__(self, codec: Codec, injector_count: int,
                 rail_pressure_range_pa: tuple[float, float],
                 checker: CounterChecker | None = None) -> None:
        self.codec = codec
        self.injector_count = int(injector_count)
        self.rail_pressure_range_pa = rail_pressure_range_pa
        self.checker = checker if checker is not None else CounterChecker()
        spec = codec.spec(INJECTION_CMD)
        self._spec = spec
        # The hot path: checked and decoded without a dict.
        self._unpack = spec.checked_unpacker(
            ("Cylinder", "PulseType", "EnergizingTime", "StartDelay"))
        sigs = spec.signals
        self._physical = tuple(None if sigs[n].identity else sigs[n].to_physical
                               for n in ("EnergizingTime", "StartDelay"))

    def admit(self, frame: tuple, engine: Any) -> Admission:
        """The checks in the contract's order: frame kind, length, CRC, counter, values,
        cylinder, engine state, rail pressure. ``engine``: the last valid engine state
        (with ``rail_pressure_pa``) or None."""
        _fid, data, flags, _ts, _msg = frame
        fast = None if flags & (REMOTE | FD) else self._unpack(data)
        if fast is not None:
            # Length, CRC and every value fine: only the counter is left to check.
            cyl, pulse, et_raw, sd_raw, counter = fast
            echo = fast[:2] + (counter, et_raw, sd_raw)
            problem = check_counter(self.checker, INJECTION_CMD, counter)
            if problem is not None:
                return Admission(problem, None, echo)
            to_et, to_sd = self._physical
            values = (cyl, pulse, et_raw if to_et is None else to_et(et_raw),
                      sd_raw if to_sd is None else to_sd(sd_raw))
        else:
            # Something is wrong: the codec's checks say what, in their words.
            raw = self.codec.raw(INJECTION_CMD, data if not flags & REMOTE else b"")
            echo = (raw["Cylinder"], raw["PulseType"], raw["Counter"], raw["EnergizingTime"],
                    raw["StartDelay"])
            problem = check_frame(self.codec, self.checker, frame, INJECTION_CMD)
            if problem is not None:
                return Admission(problem, None, echo)
            try:
                d = self.codec.decode(INJECTION_CMD, data, check_crc=False)
            except WireError as exc:
                return Admission((exc.status, str(exc)), None, echo)
            values = (d["Cylinder"], echo[1], d["EnergizingTime"], d["StartDelay"])
        cylinder = values[0]
        count = self.injector_count
        if cylinder > count:
            return Admission((Status.OUT_OF_RANGE,
                              f"ECU_InjectionCmd.Cylinder = {cylinder} is outside the allowed "
                              f"range 1..{count} (the device has {count} injectors)"),
                             values, echo)
        if engine is None:
            return Admission((Status.NO_RAIL_PRESSURE, "no valid ECU_EngineState received yet"),
                             values, echo)
        low, high = self.rail_pressure_range_pa
        rail = engine.rail_pressure_pa
        if rail < low:
            return Admission((Status.NO_RAIL_PRESSURE,
                              f"ECU_EngineState.RailPressure = {rail / 1e5:g} bar is below the "
                              f"model's allowed range {low / 1e5:g}..{high / 1e5:g} bar"),
                             values, echo)
        if rail > high:
            return Admission((Status.OUT_OF_RANGE,
                              f"ECU_EngineState.RailPressure = {rail / 1e5:g} bar is above the "
                              f"model's allowed range {low / 1e5:g}..{high / 1e5:g} bar"),
                             values, echo)
        return Admission(None, values, echo)
