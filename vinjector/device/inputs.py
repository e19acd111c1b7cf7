"""The ECU's frames that set the device's state instead of asking for an answer
(``ECU_EngineState``, ``TEST_FaultControl``): plain classes of the frame and the receiver's
state, no threads, no bus, no clock.

``EngineStateReader.read`` checks one ``ECU_EngineState`` frame (the bus layer's tuple
``(arbitration_id, data, flags, timestamp, message)``) in the contract's order (frame kind,
length, CRC, counter, values) and, when it is good, makes it the last valid
``EngineState``; ``FaultControlReader.read`` checks one ``TEST_FaultControl`` frame and
gives the ``FaultChange`` it asks for. Neither frame is answered: a bad one is counted as
ignored with its status (``"ECU_EngineState BAD_CRC"``). The device (``device.py``) applies
what they return under its locks; ``tests/device/test_device_inputs.py`` walks them frame by frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

from vinjector.bus import FD, REMOTE
from vinjector.device.admission import Problem, check_counter, check_frame
from vinjector.device.injectors import injector_fault
from vinjector.wire import (
    ENGINE_STATE,
    FAULT_CONTROL,
    REQUIRED_SIGNALS,
    Codec,
    CounterChecker,
    FaultType,
    Status,
    WireError,
)


@dataclass
class EngineState:
    rail_pressure_pa: float
    engine_speed_rpm: float
    fuel_temperature_c: float | None
    supply_voltage_v: float | None
    time_s: float


class EngineStateReader:
    """The checks and the decoding of ``ECU_EngineState`` for the contract in ``codec``;
    holds the message's counter state and ``state``, the last valid ``EngineState`` (None
    until one came)."""

    def __init__(self, codec: Codec, checker: CounterChecker | None = None) -> None:
        self.codec = codec
        self.checker = checker if checker is not None else CounterChecker()
        self.state: EngineState | None = None
        spec = codec.spec(ENGINE_STATE)
        self._signals = spec.signals
        # Every 10 ms, mostly the same values: the raw values read without a dict, the
        # physical values worked out anew only when they change.
        self._names = REQUIRED_SIGNALS[ENGINE_STATE]
        self._unpack = spec.checked_unpacker(self._names)
        self._raws: tuple[int, ...] | None = None
        self._physical: tuple[float, float, float | None, float | None] = (
            0.0, 0.0, None, None)

    def read(self, frame: tuple, now_s: float) -> Problem | None:
        """None: the frame was good and ``state`` is its engine state, received at
        ``now_s``; else ``(status, reason)`` and ``state`` is unchanged."""
        raws = None if frame[2] & (REMOTE | FD) else self._unpack(frame[1])
        if raws is not None:        # length, CRC and values fine: the counter is left
            problem = check_counter(self.checker, ENGINE_STATE, raws[-1])
        else:                       # something is wrong: the codec's checks say what
            problem = check_frame(self.codec, self.checker, frame, ENGINE_STATE)
            if problem is None:
                try:
                    self.codec.decode(ENGINE_STATE, frame[1], check_crc=False)
                    problem = (Status.OUT_OF_RANGE, "ECU_EngineState: a value out of range")
                except WireError as exc:
                    problem = (exc.status, str(exc))
        if problem is not None:
            return problem
        raws = raws[:-1]            # the counter last
        if raws != self._raws:
            sigs = self._signals
            rail, speed, fuel, volts = (sigs[n].to_physical(v)
                                        for n, v in zip(self._names, raws))
            self._physical = (
                float(rail) * 1e5, float(speed),
                None if isinstance(fuel, str) else float(fuel),
                None if isinstance(volts, str) else float(volts))
            self._raws = raws
        rail_pa, speed_rpm, fuel_c, volts_v = self._physical
        self.state = EngineState(rail_pressure_pa=rail_pa, engine_speed_rpm=speed_rpm,
                                 fuel_temperature_c=fuel_c, supply_voltage_v=volts_v,
                                 time_s=now_s)
        return None


class FaultChange(NamedTuple):
    """What a good ``TEST_FaultControl`` asks for: ``fault`` (an ``InjectorFault``, or None
    for none) of kind ``kind`` on the injectors at the 0-based ``targets``; ``cylinder``
    as sent (1..N, or ``"ALL"``)."""

    targets: range | list[int]
    fault: Any
    kind: FaultType
    cylinder: int | str


class FaultControlReader:
    """The checks and the decoding of ``TEST_FaultControl`` for a device with
    ``injector_count`` injectors; holds the message's counter state."""

    def __init__(self, codec: Codec, injector_count: int,
                 checker: CounterChecker | None = None) -> None:
        self.codec = codec
        self.injector_count = int(injector_count)
        self.checker = checker if checker is not None else CounterChecker()

    def read(self, frame: tuple) -> tuple[Problem | None, FaultChange | None]:
        """``(None, change)`` for a good frame, else ``((status, reason), None)``."""
        problem = check_frame(self.codec, self.checker, frame, FAULT_CONTROL)
        if problem is not None:
            return problem, None
        try:
            values = self.codec.decode(FAULT_CONTROL, frame[1], check_crc=False)
            cylinder = values["Cylinder"]
            if cylinder != "ALL" and cylinder > self.injector_count:
                raise WireError(Status.OUT_OF_RANGE,
                                f"TEST_FaultControl.Cylinder = {cylinder} is outside the "
                                f"allowed range 0..{self.injector_count} (0 = ALL)")
            coil = values["CoilTemperature"]
            kind = FaultType[values["FaultType"]]
            fault = injector_fault(kind, float(values["FlowLoss"]),
                                   None if isinstance(coil, str) else float(coil))
        except (WireError, ValueError) as exc:
            return (getattr(exc, "status", Status.OUT_OF_RANGE), str(exc)), None
        targets = range(self.injector_count) if cylinder == "ALL" else [cylinder - 1]
        return None, FaultChange(targets, fault, kind, cylinder)
