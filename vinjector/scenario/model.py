"""The typed form of a scenario file: the device it talks to, its steps, its expectations.

Values are in the DBC's engineering units (bar, rpm, us, mg) once parsed; durations of the
scenario itself (waits, deadlines, dwell) are in seconds. Choice signals hold their integer
value; ``choices`` maps it back to the name for display.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


def _fmt(value: Any, choices: dict | None = None) -> str:
    if isinstance(value, Ref):
        return str(value)
    if choices and isinstance(value, (int, float)):
        for k, name in choices.items():
            if abs(k - value) < 1e-6:
                return str(name)
    if isinstance(value, float):
        if value == int(value) and abs(value) < 1e15:
            return str(int(value))
        return f"{value:.6g}"
    return str(value)


@dataclass(frozen=True)
class Ref:
    """``"@label*factor"``: the same signal in the reply to the earlier step ``label``."""

    label: str
    factor: float = 1.0

    def __str__(self) -> str:
        return f"@{self.label}" + (f"×{self.factor:g}" if self.factor != 1.0 else "")


@dataclass
class Matcher:
    """What a received value must be: ``exact``, ``one_of``, ``range`` or ``approx``."""

    kind: str
    value: float | None = None
    values: tuple = ()
    minimum: float | None = None
    maximum: float | None = None
    rel: float | None = None
    abs: float | None = None
    unit: str = ""
    choices: dict | None = None
    at_least: float | None = None  # share of the replies that must match (None: all)

    @property
    def has_refs(self) -> bool:
        return any(isinstance(v, Ref) for v in (self.value, self.minimum, self.maximum))

    def resolve(self, lookup) -> "Matcher":
        """A copy with every ``Ref`` replaced by ``lookup(label) * factor``; ``lookup``
        raises ``KeyError`` when the referenced step has no value."""
        import dataclasses

        def r(v):
            return lookup(v.label) * v.factor if isinstance(v, Ref) else v

        return dataclasses.replace(self, value=r(self.value), minimum=r(self.minimum),
                                   maximum=r(self.maximum))

    def check(self, got: Any) -> bool:
        if got is None:
            return False
        if isinstance(got, float) and math.isnan(got):
            return False
        if self.kind == "exact":
            return _close(got, self.value)
        if self.kind == "one_of":
            return any(_close(got, v) for v in self.values)
        if self.kind == "range":
            return (self.minimum is None or got >= self.minimum - 1e-9) and (
                self.maximum is None or got <= self.maximum + 1e-9
            )
        if self.kind == "approx":
            return abs(got - self.value) <= self.tolerance() + 1e-9
        raise AssertionError(self.kind)  # pragma: no cover

    def tolerance(self) -> float:
        tol = 0.0
        if self.rel is not None:
            tol = max(tol, self.rel * abs(self.value))
        if self.abs is not None:
            tol = max(tol, self.abs)
        return tol

    def describe(self) -> str:
        text = self._describe()
        if self.at_least is not None:
            text += f" for ≥ {self.at_least * 100:g} %"
        return text

    def _describe(self) -> str:
        u = f" {self.unit}" if self.unit else ""
        if self.kind == "exact":
            if self.choices and any(abs(k - self.value) < 1e-6 for k in self.choices
                                    if isinstance(self.value, (int, float))):
                return _fmt(self.value, self.choices)  # a choice name has no unit
            return f"{_fmt(self.value, self.choices)}{u}"
        if self.kind == "one_of":
            return "one of " + ", ".join(_fmt(v, self.choices) for v in self.values)
        if self.kind == "range":
            lo = "-inf" if self.minimum is None else _fmt(self.minimum)
            hi = "inf" if self.maximum is None else _fmt(self.maximum)
            return f"[{lo}, {hi}]{u}"
        parts = []
        if self.rel is not None:
            parts.append(f"{self.rel * 100:g} %")
        if self.abs is not None:
            parts.append(f"{_fmt(self.abs)}{u}")
        vu = "" if isinstance(self.value, Ref) else u
        return f"{_fmt(self.value)}{vu} ± {' or '.join(parts)}"

    def format(self, got: Any) -> str:
        return _fmt(got, self.choices)


def _close(a: Any, b: Any) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return abs(a - b) <= 1e-9 * max(1.0, abs(b))
    return a == b


@dataclass
class Expectation:
    """One signal of a reply checked against a matcher."""

    signal: str
    matcher: Matcher
    line: int | None = None

    def describe(self) -> str:
        return f"{self.signal}"


@dataclass
class ReplyExpect:
    """What must come back for each command of a step."""

    expectations: list[Expectation] = field(default_factory=list)
    deadline_s: float | None = None  # the reply within this long of sending (checked)
    reply: bool = True  # False: no reply may come (e.g. a frame with an unknown ID)
    line: int | None = None

    def merged(self, other: "ReplyExpect | None") -> "ReplyExpect":
        if other is None:
            return self
        names = {e.signal for e in other.expectations}
        return ReplyExpect(
            expectations=[e for e in self.expectations if e.signal not in names]
            + other.expectations,
            deadline_s=other.deadline_s if other.deadline_s is not None else self.deadline_s,
            reply=other.reply and self.reply,
            line=other.line or self.line,
        )


@dataclass
class Step:
    index: int  # 0-based position in the file
    line: int | None
    label: str

    kind = "step"
    only_on = ()  # interface names the step runs on (set by the parser); () = all
    only_clock = None  # "virtual"/"wall": the clock the step runs on (`clock = ...`); None = both

    @property
    def title(self) -> str:
        return f"{self.index + 1} {self.label}"


@dataclass
class EngineStateStep(Step):
    signals: dict[str, float] = field(default_factory=dict)
    cycle_s: float | None = None  # None: the DBC's GenMsgCycleTime
    cyclic: bool = True
    settle_s: float = 0.05
    kind = "engine_state"


@dataclass
class InjectStep(Step):
    signals: dict[str, float] = field(default_factory=dict)
    expect: ReplyExpect = field(default_factory=ReplyExpect)
    repeat: int = 1
    interval_s: float = 0.0
    kind = "inject"


@dataclass
class Pulse:
    signals: dict[str, float]
    dwell_us: float  # gap from the previous pulse's end of energizing
    expect: ReplyExpect | None = None


@dataclass
class EngineCycleStep(Step):
    firing_order: list[int] = field(default_factory=list)
    speed_rpm: float = 0.0
    cycles: int = 1
    start_delay_us: float = 0.0
    pattern: list[Pulse] = field(default_factory=list)
    expect: ReplyExpect = field(default_factory=ReplyExpect)
    set_engine_speed: bool = True
    kind = "engine_cycle"


@dataclass
class SweepStep(Step):
    signal: str = ""
    message: str = ""  # ECU_EngineState or ECU_InjectionCmd
    values: list[float] = field(default_factory=list)
    command: dict[str, float] = field(default_factory=dict)
    expect: ReplyExpect = field(default_factory=ReplyExpect)
    trend: dict[str, str] = field(default_factory=dict)  # signal -> increasing|decreasing|...
    trend_lines: dict[str, int | None] = field(default_factory=dict)
    settle_s: float = 0.05
    kind = "sweep"


@dataclass
class WaitStep(Step):
    duration_s: float = 0.0
    kind = "wait"


@dataclass
class FaultStep(Step):
    signals: dict[str, float] = field(default_factory=dict)
    settle_s: float = 0.05
    kind = "fault"


@dataclass
class RawStep(Step):
    message: str | None = None  # encode this message's signals, then spoil it
    signals: dict[str, float] = field(default_factory=dict)
    frame_id: int | None = None
    data: bytes | None = None
    crc: str | int = "good"  # good | bad | int
    counter: str | int = "next"  # next | repeat | jump | int
    dlc: int | None = None
    extended: bool = False
    remote: bool = False
    fd: bool = False
    error_frame: bool = False
    expect: ReplyExpect = field(default_factory=ReplyExpect)
    kind = "raw"


@dataclass
class StreamStep(Step):
    rate_hz: float = 1000.0
    count: int = 0
    cylinders: list[int] = field(default_factory=list)
    signals: dict[str, float] = field(default_factory=dict)
    expect: ReplyExpect = field(default_factory=ReplyExpect)
    kind = "stream"


@dataclass
class ExpectMessageStep(Step):
    message: str = ""
    within_s: float = 1.0
    expectations: list[Expectation] = field(default_factory=list)
    kind = "expect_message"


@dataclass
class CountFramesStep(Step):
    message: str | None = None
    frame_id: int | None = None
    during_s: float = 1.0
    count: Matcher | None = None
    kind = "count_frames"


@dataclass
class DeviceSpec:
    mode: str = "in-process"  # or "external"
    injectors: int = 4
    injector: str | None = None  # a preset name; None: the device's default (passenger-car)
    timing: str | None = None  # None: the device's default (realtime)
    params: Path | None = None
    tolerance: float | None = None
    seed: int | None = None
    clock: str | None = None  # "virtual"/"wall"; None: the runner's default (virtual in-process)
    service_time_s: float | None = None  # virtual time: None is the device's default


@dataclass
class Defaults:
    deadline_s: float = 1.0  # a reply later than this is lost
    settle_s: float = 0.05


@dataclass
class Scenario:
    name: str
    description: str
    path: Path | None
    device: DeviceSpec
    defaults: Defaults
    steps: list[Step]

    def planned_commands(self) -> int:
        """How many frames that each expect a reply the scenario will send (progress)."""
        total = 0
        for s in self.steps:
            if isinstance(s, InjectStep):
                total += s.repeat
            elif isinstance(s, EngineCycleStep):
                total += s.cycles * len(s.firing_order) * len(s.pattern)
            elif isinstance(s, SweepStep):
                total += len(s.values)
            elif isinstance(s, StreamStep):
                total += s.count
            elif isinstance(s, RawStep):
                total += 1
        return total
