"""Encode and decode vinjector's CAN messages: E2E filled in and checked, ranges checked.

cantools decodes values outside a signal's ``[min|max]`` silently and knows nothing of the
E2E rule, so this layer adds both on top of it. Every error names the message, the signal,
the value and what is allowed, and carries the ``Status`` a device answers with.

Decoded values are physical (``raw * factor + offset``; ints where factor and offset are
whole numbers); a raw value with a name in the DBC's choice list decodes to that name
(``"MAIN"``, ``"NOT_AVAILABLE"``). ``encode`` takes the same form back.
"""

from __future__ import annotations

import enum
import functools
import math
import os
from dataclasses import dataclass, field
from importlib import resources
from typing import Any, Mapping, NamedTuple

import cantools

from vinjector.wire import e2e

INJECTION_CMD = "ECU_InjectionCmd"
ENGINE_STATE = "ECU_EngineState"
RESULT = "VINJ_InjectionResult"
RESULT2 = "VINJ_InjectionResult2"
STATUS = "VINJ_Status"
STATUS2 = "VINJ_Status2"
STATUS3 = "VINJ_Status3"
FAULT_CONTROL = "TEST_FaultControl"

DEVICE_RX_MESSAGES = (INJECTION_CMD, ENGINE_STATE, FAULT_CONTROL)
DEVICE_TX_MESSAGES = (RESULT, RESULT2, STATUS, STATUS2, STATUS3)
MESSAGE_NAMES = DEVICE_RX_MESSAGES + DEVICE_TX_MESSAGES
# Messages a user's --dbc may leave out (added after the first contract): the device then
# does not send them.
OPTIONAL_MESSAGES = (STATUS3,)

# The signals each message must have (the public contract; a user's --dbc may move them).
REQUIRED_SIGNALS: dict[str, tuple[str, ...]] = {
    INJECTION_CMD: ("Cylinder", "PulseType", "EnergizingTime", "StartDelay"),
    ENGINE_STATE: ("RailPressure", "EngineSpeed", "FuelTemperature", "SupplyVoltage"),
    RESULT: ("Cylinder", "PulseType", "CmdCounter", "Status", "Quantity", "HydraulicDelay"),
    RESULT2: ("Cylinder", "PulseType", "CmdCounter", "Status", "InjectionDuration"),
    STATUS: ("DeviceState", "ShotsSimulated", "CommandsRejected"),
    STATUS2: ("TimingMode", "Overruns", "WorstLatency", "FramesIgnored"),
    STATUS3: ("FramesLost", "RxErrors", "ForeignFrames"),
    FAULT_CONTROL: ("Cylinder", "FaultType", "FlowLoss", "CoilTemperature"),
}
E2E_SIGNALS = ("CRC", "Counter")


class Status(enum.IntEnum):
    """``VINJ_InjectionResult.Status``: the answer to one ``ECU_InjectionCmd``."""

    OK = 0
    OUT_OF_RANGE = 1
    BAD_CRC = 2
    BAD_COUNTER = 3
    NO_RAIL_PRESSURE = 4
    OVERLOAD = 5
    INJECTOR_FAULT = 6
    BAD_LENGTH = 7
    UNKNOWN_VALUE = 8
    BAD_FRAME = 9


class PulseType(enum.IntEnum):
    PILOT2 = 0
    PILOT1 = 1
    MAIN = 2
    POST1 = 3
    POST2 = 4


class FaultType(enum.IntEnum):
    NONE = 0
    COIL_OPEN = 1
    COIL_SHORT = 2
    NEEDLE_STUCK_CLOSED = 3
    NEEDLE_STUCK_OPEN = 4
    NOZZLE_COKING = 5


class DeviceState(enum.IntEnum):
    STARTING = 0
    NO_ENGINE_STATE = 1
    READY = 2
    STOPPING = 3
    SECOND_DEVICE = 4


class TimingMode(enum.IntEnum):
    REALTIME = 0
    IMMEDIATE = 1


class WireError(ValueError):
    """A frame or value that breaks the wire contract; ``status`` is the device's answer."""

    def __init__(self, status: Status, text: str) -> None:
        super().__init__(text)
        self.status = Status(status)


class FrameError(WireError):
    """The frame as a whole is wrong: its length, its kind (remote, FD) or its CRC."""


class SignalError(WireError):
    """One signal's value is outside its range or not in its choice list."""

    def __init__(self, status: Status, message: str, signal: str, value: Any, allowed: str) -> None:
        self.message_name = message
        self.signal = signal
        self.value = value
        self.allowed = allowed
        verb = "is not one of the allowed" if status == Status.UNKNOWN_VALUE else "is outside the allowed"
        super().__init__(status, f"{message}.{signal} = {value} {verb} {allowed}")


def _crc_ok(spec: "MessageSpec", data: bytes) -> bool:
    return e2e.e2e_crc(spec.frame_id, data, spec.crc_index) == data[spec.crc_index]


def _raw_ok(sig: "SignalSpec", raw: int) -> bool:
    if sig.enumerated:
        return raw in sig.choices
    return sig.raw_min <= raw <= sig.raw_max or raw in sig.choices


def default_dbc_path() -> str:
    """The path of the packaged wire contract, ``vinjector.dbc``."""
    return str(resources.files("vinjector.wire").joinpath("vinjector.dbc"))


@functools.lru_cache(maxsize=8)
def _load_cached(path: str, mtime_ns: int) -> cantools.database.can.Database:
    db = cantools.database.load_file(path, database_format="dbc", strict=True)
    _DBC_PATHS[id(db)] = (db, path)
    return db


# The file each database came from (kept with the database, so an id is never reused).
_DBC_PATHS: dict[int, tuple[cantools.database.can.Database, str]] = {}


def dbc_path_of(db: cantools.database.can.Database | None) -> str | None:
    """The file ``load_database`` read ``db`` from (None: not read by it, or no ``db``):
    so that a device started for a database checks frames against the same file."""
    entry = _DBC_PATHS.get(id(db)) if db is not None else None
    return entry[1] if entry is not None and entry[0] is db else None


def load_database(path: str | os.PathLike | None = None) -> cantools.database.can.Database:
    """The cantools database of the wire contract: the packaged ``vinjector.dbc`` when
    ``path`` is None, else the DBC file at ``path``. Treat the result as read-only (it is
    cached per file)."""
    path = os.fspath(path) if path is not None else default_dbc_path()
    try:
        mtime = os.stat(path).st_mtime_ns
    except FileNotFoundError:
        raise FileNotFoundError(f"DBC file {path!r} does not exist") from None
    try:
        return _load_cached(path, mtime)
    except (cantools.database.errors.Error, UnicodeDecodeError) as exc:
        # Not a DBC: one line naming the file (cantools quotes the offending text).
        detail = " ".join(str(exc).split())
        raise ValueError(f"{path} is not a readable DBC file: "
                         f"{detail[:120]}{'...' if len(detail) > 120 else ''}") from None


def _is_whole(x: float) -> bool:
    return float(x).is_integer()


def _fmt(value: float, unit: str) -> str:
    text = f"{value:g}" if isinstance(value, float) else str(value)
    return f"{text} {unit}" if unit else text


class RawScale(NamedTuple):
    """A signal's raw integer for a physical value given in another unit (the device's
    result values, seconds in, microseconds on the wire): ``per`` raw steps per unit of the
    value, values clamped to ``low..top``, None sent as ``missing`` (``SignalSpec.raw_scale``
    builds one from the DBC)."""

    per: float
    top: int
    missing: int
    low: int = 0
    offset_raw: float = 0.0

    def raw(self, value: float | None) -> int:
        """The clamped raw integer of ``value`` (None: ``missing``)."""
        if value is None:
            return self.missing
        per, top, _missing, low, offset_raw = self
        return max(low, min(top, int(round(value * per - offset_raw))))


@dataclass
class SignalSpec:
    name: str
    bits: int
    factor: float
    offset: float
    raw_min: int
    raw_max: int
    minimum: float
    maximum: float
    unit: str
    choices: dict[int, str]          # raw -> name
    raw_by_name: dict[str, int]
    enumerated: bool                 # every valid value is a named choice
    integer: bool
    identity: bool = False           # factor 1, offset 0

    def __post_init__(self) -> None:
        self.identity = self.factor == 1.0 and self.offset == 0.0

    def to_physical(self, raw: int) -> Any:
        if self.choices:
            name = self.choices.get(raw)
            if name is not None:
                return name
        if self.identity:
            return raw
        if self.integer:
            return int(raw * self.factor + self.offset)
        return round(raw * self.factor + self.offset, 10)

    def raw_scale(self, per_unit: float = 1.0, missing: str | None = None) -> RawScale:
        """How a value in a unit ``per_unit`` times the DBC's (1e6 for seconds on a signal
        in us) becomes this signal's raw integer: rounded, clamped to the signal's range and,
        when the choice ``missing`` exists (``"NOT_INJECTED"``), kept below it, with None
        sent as that choice (without it, None is the top of the range)."""
        if not math.isfinite(per_unit) or per_unit <= 0:
            raise ValueError(f"per_unit = {per_unit!r} for signal {self.name} is not a "
                             "positive finite number")
        special = self.raw_by_name.get(missing) if missing is not None else None
        if special is None:
            top = none_raw = self.raw_max
        else:
            top = self.raw_max if special > self.raw_max else special - 1
            none_raw = special
        return RawScale(per_unit / self.factor, top, none_raw, self.raw_min,
                        self.offset / self.factor)

    def allowed_text(self) -> str:
        if self.enumerated:
            names = ", ".join(f"{n} ({r})" for r, n in self.choices.items())
            return f"values: {names}"
        text = f"range {self.minimum:g}..{_fmt(self.maximum, self.unit)}"
        if self.choices:
            text += " or " + ", ".join(self.choices.values())
        return text

    def check_raw(self, message: str, raw: int) -> None:
        if self.raw_min <= raw <= self.raw_max and not self.enumerated:
            return
        if raw in self.choices:
            return
        value = raw * self.factor + self.offset
        if self.integer:
            value = int(value)
        if self.enumerated:
            raise SignalError(Status.UNKNOWN_VALUE, message, self.name, value, self.allowed_text())
        if not self.raw_min <= raw <= self.raw_max:
            raise SignalError(Status.OUT_OF_RANGE, message, self.name,
                              _fmt(value, self.unit), self.allowed_text())

    def to_raw(self, message: str, value: Any, check: bool) -> int:
        if type(value) is int and self.identity:         # the common case, fast
            if self.raw_min <= value <= self.raw_max or value in self.choices:
                return value
        elif type(value) is float and self.identity and check and math.isfinite(value):
            # a number in a scenario (500.0 us), fast: the raw value the path below
            # computes, when check_raw would let it through
            raw = int(round(value))
            if self.raw_min <= raw <= self.raw_max and not self.enumerated \
                    or raw in self.choices:
                return raw
        if isinstance(value, enum.Enum):
            value = value.name
        if isinstance(value, str):
            raw = self.raw_by_name.get(value)
            if raw is None:
                names = ", ".join(self.raw_by_name) or "none"
                raise SignalError(Status.UNKNOWN_VALUE, message, self.name, repr(value),
                                  f"names: {names}")
            return raw
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise SignalError(Status.OUT_OF_RANGE, message, self.name, repr(value),
                              self.allowed_text()) from None
        if not math.isfinite(number):
            raise SignalError(Status.OUT_OF_RANGE, message, self.name, value, self.allowed_text())
        raw = int(round((number - self.offset) / self.factor))
        if check:
            self.check_raw(message, raw)
        elif not 0 <= raw < (1 << self.bits):
            raise SignalError(Status.OUT_OF_RANGE, message, self.name, _fmt(number, self.unit),
                              f"raw range 0..{(1 << self.bits) - 1} of its {self.bits} bits")
        return raw


@dataclass
class MessageSpec:
    name: str
    frame_id: int
    length: int
    crc_index: int
    message: Any = field(repr=False)
    signals: dict[str, SignalSpec] = field(repr=False)

    value_names: frozenset = field(default=frozenset(), repr=False)
    # (name, shift, mask) per signal where every signal is a little-endian unsigned integer
    # (the packaged DBC): packed with int arithmetic, ten times faster than the generic
    # encoder on the device's hot path. None: cantools encodes and decodes this message.
    layout: tuple[tuple[str, int, int], ...] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self.value_names = frozenset(n for n in self.signals if n != "CRC")

    def pack(self, raw: Mapping[str, int]) -> bytearray:
        """The frame's bytes from raw signal values (masked to their bits)."""
        if self.layout is None:
            return bytearray(self.message.encode(dict(raw), scaling=False, strict=False))
        word = 0
        for name, shift, mask in self.layout:
            word |= (raw[name] & mask) << shift
        return bytearray(word.to_bytes(self.length, "little"))

    def unpack(self, data: bytes) -> dict[str, int]:
        """Raw signal values of ``data`` (``length`` bytes)."""
        if self.layout is None:
            return self.message.decode(data, decode_choices=False, scaling=False)
        word = int.from_bytes(data, "little")
        return {name: (word >> shift) & mask for name, shift, mask in self.layout}

    # ---- fast paths (the device's receive-to-answer path) ----------------------------
    def word_reader(self):
        """On the packaged DBC's layout (CRC in byte 0): a function ``data -> int | None``,
        the frame as one little-endian integer when it has the right length and a good
        CRC, else None. What both fast paths check first."""
        crc0 = e2e.crc_start(self.frame_id)
        table = e2e.CRC_TABLE
        length = self.length
        from_bytes = int.from_bytes

        def word_of(data: bytes):
            if len(data) != length:
                return None
            crc = crc0
            for byte in data[1:]:
                crc = table[crc ^ byte]
            if crc ^ 0xFF != data[0]:
                return None
            return from_bytes(data, "little")

        return word_of

    def checked_unpacker(self, names: tuple[str, ...]):
        """A function ``data -> tuple | None``: the raw values of signals ``names`` (and the
        Counter last) when ``data`` has the right length, a good CRC and every signal in
        range or a named choice, else None (the caller then finds out why with
        ``Codec.decode``, which gives the message). No dict, no exception on the good path."""
        if self.layout is None or self.crc_index != 0:
            def slow(data: bytes):
                if len(data) != self.length or not _crc_ok(self, data):
                    return None
                raw = self.unpack(data)
                for n, value in raw.items():
                    if n not in E2E_SIGNALS and not _raw_ok(self.signals[n], value):
                        return None
                return tuple(raw[n] for n in names) + (raw["Counter"],)
            return slow
        where = {n: (shift, mask) for n, shift, mask in self.layout}
        checks = []
        for n, shift, mask in self.layout:
            if n in E2E_SIGNALS:
                continue
            sig = self.signals[n]
            allowed = (frozenset(sig.choices) if sig.enumerated else None)
            checks.append((shift, mask, sig.raw_min, sig.raw_max, allowed,
                           frozenset(sig.choices)))
        fields = [where[n] for n in names] + [where["Counter"]]
        word_of = self.word_reader()

        def unpack(data: bytes):
            word = word_of(data)
            if word is None:
                return None
            for shift, mask, low, high, allowed, named in checks:
                v = (word >> shift) & mask
                if allowed is not None:
                    if v not in allowed:
                        return None
                elif not (low <= v <= high or v in named):
                    return None
            return tuple([(word >> shift) & mask for shift, mask in fields])

        return unpack

    def packer(self, names: tuple[str, ...]):
        """A function ``(counter, *raw values of names) -> bytes``: the frame with Counter
        and CRC filled in, values masked to their bits (the caller guarantees they fit).
        Every other signal is 0."""
        if self.layout is None or self.crc_index != 0:
            others = {n: 0 for n in self.signals if n not in names}

            def slow(counter: int, *values: int) -> bytes:
                raw = dict(others, **dict(zip(names, values)), Counter=counter, CRC=0)
                data = self.pack(raw)
                data[self.crc_index] = e2e.e2e_crc(self.frame_id, data, self.crc_index)
                return bytes(data)
            return slow
        where = {n: (shift, mask) for n, shift, mask in self.layout}
        fields = [where[n] for n in names]
        c_shift, c_mask = where["Counter"]
        crc0 = e2e.crc_start(self.frame_id)
        table = e2e.CRC_TABLE
        length = self.length

        def pack(counter: int, *values: int) -> bytes:
            word = (counter & c_mask) << c_shift
            for (shift, mask), v in zip(fields, values):
                word |= (v & mask) << shift
            body = (word >> 8).to_bytes(length - 1, "little")
            crc = crc0
            for byte in body:
                crc = table[crc ^ byte]
            return bytes((crc ^ 0xFF,)) + body

        return pack


def _signal_spec(sig) -> SignalSpec:
    factor = float(sig.scale)
    offset = float(sig.offset)
    minimum = float(sig.minimum) if sig.minimum is not None else offset
    maximum = (float(sig.maximum) if sig.maximum is not None
               else offset + factor * ((1 << sig.length) - 1))
    raw_min = int(round((minimum - offset) / factor))
    raw_max = int(round((maximum - offset) / factor))
    choices = {int(k): str(v) for k, v in (sig.choices or {}).items()}
    enumerated = bool(choices) and all(r in choices for r in range(raw_min, raw_max + 1))
    return SignalSpec(
        name=sig.name, bits=sig.length, factor=factor, offset=offset, raw_min=raw_min,
        raw_max=raw_max, minimum=minimum, maximum=maximum, unit=sig.unit or "",
        choices=choices, raw_by_name={v: k for k, v in choices.items()}, enumerated=enumerated,
        integer=_is_whole(factor) and _is_whole(offset),
    )


# A raw value the checks refuse (in a decoder's table of a narrow signal's values).
_REFUSED = object()


def _fast_decoder(spec: MessageSpec):
    """``data -> dict | None``: ``Codec.decode``'s result for a frame that passes every
    check (same keys in the same order), None for one that does not.

    On the packaged DBC's layout (CRC in byte 0) the checks and the conversion are one pass
    over the signals: a signal of at most 8 bits is looked up in a table of its decoded
    value per raw value (``_REFUSED`` where the checks refuse it); a wider one is checked
    as ``SignalSpec.check_raw`` does and converted by ``to_physical``."""
    if spec.layout is None or spec.crc_index != 0:
        return _fast_decoder_generic(spec)
    plan = []
    for n, shift, mask in spec.layout:
        if n in E2E_SIGNALS:            # CRC and Counter: their raw value, unchecked here
            plan.append((n, shift, mask, tuple(range(mask + 1)), None))
        elif mask <= 0xFF:
            sig = spec.signals[n]
            plan.append((n, shift, mask, tuple(sig.to_physical(r) if _raw_ok(sig, r)
                                               else _REFUSED for r in range(mask + 1)), None))
        else:
            plan.append((n, shift, mask, None, spec.signals[n]))
    word_of = spec.word_reader()

    def decode(data: bytes):
        word = word_of(data)
        if word is None:
            return None
        out = {}
        for n, shift, mask, values, sig in plan:
            raw = (word >> shift) & mask
            if values is not None:
                value = values[raw]
                if value is _REFUSED:
                    return None
            elif (sig.raw_min <= raw <= sig.raw_max and not sig.enumerated
                  or raw in sig.choices):
                value = sig.to_physical(raw)
            else:
                return None
            out[n] = value
        return out

    return decode


def _fast_decoder_generic(spec: MessageSpec):
    """``_fast_decoder`` for any other layout: ``checked_unpacker``, then the conversion."""
    order = list(spec.unpack(bytes(spec.length)))
    names = tuple(n for n in order if n not in E2E_SIGNALS)
    unpack = spec.checked_unpacker(names)
    position = {n: i for i, n in enumerate(names)}
    plan = []
    for n in order:
        if n == "Counter":
            plan.append((n, len(names), None))
        elif n == "CRC":
            plan.append((n, None, None))
        elif n in E2E_SIGNALS:
            return lambda data: None          # an E2E signal this decoder does not know
        else:
            sig = spec.signals[n]
            plan.append((n, position[n], sig.to_physical))
    crc_index = spec.crc_index

    def decode(data: bytes):
        raw = unpack(data)
        if raw is None:
            return None
        out = {}
        for n, i, convert in plan:
            if i is None:
                out[n] = data[crc_index]
            elif convert is None:
                out[n] = raw[i]
            else:
                out[n] = convert(raw[i])
        return out

    return decode


class Codec:
    """Encode/decode the contract's messages (thread-safe: it holds no mutable state).

    ``database`` is a cantools database, a DBC path, or None for the packaged DBC. Counter
    state lives with the callers (``e2e.AliveCounter`` for sending, ``e2e.CounterChecker``
    for receiving).
    """

    def __init__(self, database=None) -> None:
        if database is None or isinstance(database, (str, os.PathLike)):
            database = load_database(database)
        self.database = database
        self.specs: dict[str, MessageSpec] = {}
        self.by_id: dict[int, MessageSpec] = {}
        # filled on first use (idempotent: a race builds the same decoder twice)
        self._fast_decoders: dict[str, Any] = {}
        for name in MESSAGE_NAMES:
            try:
                message = database.get_message_by_name(name)
            except KeyError:
                if name in OPTIONAL_MESSAGES:
                    continue
                raise ValueError(f"DBC has no message {name!r}; the contract needs "
                                 f"{', '.join(MESSAGE_NAMES)}") from None
            spec = self._message_spec(message)
            self.specs[name] = spec
            self.by_id[spec.frame_id] = spec

    @staticmethod
    def _message_spec(message) -> MessageSpec:
        names = {s.name for s in message.signals}
        missing = [s for s in E2E_SIGNALS + REQUIRED_SIGNALS[message.name] if s not in names]
        if missing:
            raise ValueError(f"DBC message {message.name} lacks signals {', '.join(missing)}")
        if message.is_extended_frame or message.is_fd or message.length != 8:
            raise ValueError(f"DBC message {message.name} must be a classic 8-byte frame "
                             "with an 11-bit ID")
        crc = message.get_signal_by_name("CRC")
        counter = message.get_signal_by_name("Counter")
        if crc.length != 8 or crc.start % 8 or crc.byte_order != "little_endian":
            raise ValueError(f"DBC message {message.name}: CRC must be one whole byte")
        if counter.length != 4:
            raise ValueError(f"DBC message {message.name}: Counter must be 4 bits")
        signals = {s.name: _signal_spec(s) for s in message.signals}
        simple = all(s.byte_order == "little_endian" and not s.is_signed and not s.is_float
                     and not s.is_multiplexer and s.multiplexer_ids is None
                     for s in message.signals)
        layout = tuple((s.name, s.start, (1 << s.length) - 1) for s in message.signals) \
            if simple else None
        return MessageSpec(name=message.name, frame_id=message.frame_id, length=message.length,
                           crc_index=crc.start // 8, message=message, signals=signals,
                           layout=layout)

    # ---- lookup -----------------------------------------------------------------------
    def spec(self, name_or_id: str | int) -> MessageSpec:
        if isinstance(name_or_id, str):
            try:
                return self.specs[name_or_id]
            except KeyError:
                raise ValueError(f"unknown message {name_or_id!r}; known: "
                                 f"{', '.join(self.specs)}") from None
        try:
            return self.by_id[name_or_id]
        except KeyError:
            raise ValueError(f"unknown frame ID {name_or_id:#x}") from None

    def frame_id(self, name: str) -> int:
        return self.spec(name).frame_id

    # ---- encoding ---------------------------------------------------------------------
    def encode(self, name: str, signals: Mapping[str, Any], counter: int | None = None, *,
               check: bool = True, crc: int | None = None) -> bytes:
        """The 8 data bytes of message ``name``.

        ``signals`` maps every signal other than ``CRC`` and ``Counter`` to a physical value
        or a choice name. ``counter`` (or ``signals["Counter"]``) is the alive counter; the
        CRC is computed unless ``crc`` forces a value (for bad-input tests). With
        ``check=False`` values outside the signal ranges are encoded as long as they fit
        their bits (for bad-input tests). Raises ``SignalError``.
        """
        spec = self.specs.get(name) or self.spec(name)
        values = dict(signals)
        values.pop("CRC", None)
        if counter is not None:
            values["Counter"] = counter
        if values.keys() != spec.value_names:
            unknown = [k for k in values if k not in spec.signals]
            if unknown:
                raise ValueError(f"message {name} has no signal "
                                 f"{', '.join(map(repr, unknown))}; its signals: "
                                 f"{', '.join(spec.signals)}")
            missing = [k for k in spec.signals if k != "CRC" and k not in values]
            raise ValueError(f"message {name}: no value for signal(s) {', '.join(missing)}")
        sigs = spec.signals
        raw = {k: sigs[k].to_raw(name, v, check) for k, v in values.items()}
        raw["CRC"] = 0
        data = spec.pack(raw)
        data[spec.crc_index] = (e2e.e2e_crc(spec.frame_id, data, spec.crc_index)
                                if crc is None else crc & 0xFF)
        return bytes(data)

    def encode_raw(self, name: str, raw: dict[str, int], counter: int) -> bytes:
        """Like ``encode`` for raw integer values that the caller guarantees to fit (no
        checks: the device's own frames on its hot path). CRC filled in."""
        spec = self.specs[name]
        values = dict(raw, Counter=counter, CRC=0)
        data = spec.pack(values)
        data[spec.crc_index] = e2e.e2e_crc(spec.frame_id, data, spec.crc_index)
        return bytes(data)

    # ---- decoding ---------------------------------------------------------------------
    def check_length(self, spec: MessageSpec, data: bytes) -> None:
        if len(data) != spec.length:
            raise FrameError(Status.BAD_LENGTH, f"{spec.name} frame has DLC {len(data)}; "
                             f"the allowed length is {spec.length}")

    def crc_ok(self, spec: MessageSpec, data: bytes) -> bool:
        return e2e.e2e_crc(spec.frame_id, data, spec.crc_index) == data[spec.crc_index]

    def check_crc(self, spec: MessageSpec, data: bytes) -> None:
        expected = e2e.e2e_crc(spec.frame_id, data, spec.crc_index)
        if expected != data[spec.crc_index]:
            raise FrameError(Status.BAD_CRC, f"{spec.name}.CRC = {data[spec.crc_index]:#04x} "
                             f"does not match the allowed (computed) value {expected:#04x}")

    def raw(self, name_or_id: str | int, data: bytes) -> dict[str, int]:
        """Raw signal values of ``data`` with no checks (short data is zero-padded, long
        data cut): for echoing fields of a frame that failed its checks."""
        spec = self.spec(name_or_id)
        buf = bytes(data[: spec.length]).ljust(spec.length, b"\0")
        return spec.unpack(buf)

    def _fast_decoder_of(self, spec: MessageSpec):
        fast = self._fast_decoders.get(spec.name)
        if fast is None:
            fast = self._fast_decoders[spec.name] = _fast_decoder(spec)
        return fast

    def decoder(self, name: str):
        """``decode(name, data)`` as a function of ``data`` alone (the same values, the
        same ``WireError`` for a frame that fails a check), for a receiver's hot path: the
        message is looked up once, and a good frame (bytes or bytearray) is not copied."""
        fast = self._fast_decoder_of(self.spec(name))
        decode = self.decode

        def decode_checked(data: bytes) -> dict[str, Any]:
            values = fast(data)
            return values if values is not None else decode(name, data)

        return decode_checked

    def decode(self, name_or_id: str | int, data: bytes, *, check: bool = True,
               check_crc: bool = True) -> dict[str, Any]:
        """Physical values of a frame's signals (choice names as str).

        With ``check`` (default) the length, the CRC (unless ``check_crc=False``) and every
        value are checked, raising ``FrameError``/``SignalError`` with the status to answer.
        The counter is not checked here: that needs the receiver's state
        (``e2e.CounterChecker``).
        """
        spec = (self.specs.get(name_or_id) if isinstance(name_or_id, str) else None) \
            or self.spec(name_or_id)
        data = bytes(data)
        if check and check_crc:
            # A good frame is decoded without exceptions or a raw dict; a bad one falls
            # through to the checks below, which say what is wrong.
            values = self._fast_decoder_of(spec)(data)
            if values is not None:
                return values
        if check:
            self.check_length(spec, data)
            if check_crc:
                self.check_crc(spec, data)
            raw = spec.unpack(data)
            for sig_name, value in raw.items():
                if sig_name not in E2E_SIGNALS:
                    spec.signals[sig_name].check_raw(spec.name, value)
        else:
            raw = self.raw(spec.name, data)
        sigs = spec.signals
        return {k: (v if k in E2E_SIGNALS else sigs[k].to_physical(v)) for k, v in raw.items()}
