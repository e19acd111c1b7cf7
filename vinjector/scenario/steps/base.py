"""What every step kind is built from: the ``Step`` base, the ``StepKind`` record that
registers a kind, and the expectation types (``Matcher``, ``Expectation``, ``ReplyExpect``).

Values are in the DBC's engineering units (bar, rpm, us, mg) once parsed; durations of the
scenario itself (waits, deadlines, dwell) are in seconds. Choice signals hold their integer
value; ``choices`` maps it back to the name for display.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

from vinjector.scenario import dbc as names


def fmt_value(value: Any, choices: dict | None = None) -> str:
    """A value for the report: a choice by its name, a whole float without ``.0``."""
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
            for v in self.values:           # (a loop, not any(): per reply)
                if _close(got, v):
                    return True
            return False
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
                return fmt_value(self.value, self.choices)  # a choice name has no unit
            return f"{fmt_value(self.value, self.choices)}{u}"
        if self.kind == "one_of":
            return "one of " + ", ".join(fmt_value(v, self.choices) for v in self.values)
        if self.kind == "range":
            lo = "-inf" if self.minimum is None else fmt_value(self.minimum)
            hi = "inf" if self.maximum is None else fmt_value(self.maximum)
            return f"[{lo}, {hi}]{u}"
        parts = []
        if self.rel is not None:
            parts.append(f"{self.rel * 100:g} %")
        if self.abs is not None:
            parts.append(f"{fmt_value(self.abs)}{u}")
        vu = "" if isinstance(self.value, Ref) else u
        return f"{fmt_value(self.value)}{vu} ± {' or '.join(parts)}"

    def format(self, got: Any) -> str:
        return fmt_value(got, self.choices)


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
    """What every step has; a kind's dataclass adds its own fields and sets ``kind``."""

    index: int  # 0-based position in the file
    line: int | None
    label: str

    kind = "step"
    only_on = ()  # interface names the step runs on (set by the parser); () = all
    only_clock = None  # "virtual"/"wall": the clock the step runs on (`clock = ...`); None = both

    @property
    def title(self) -> str:
        return f"{self.index + 1} {self.label}"


def _settle_s(step: Step, scenario) -> float:
    return getattr(step, "settle_s", 0.0) or 0.0


def _no_commands(step: Step) -> int:
    return 0


def _no_window(step: Step) -> float:
    return 0.0


def _no_single_reply(raw: dict) -> bool:
    return False


@dataclass(frozen=True)
class StepKind:
    """One kind of step, as the parser, the runner and the limits see it. Each module of
    ``vinjector.scenario.steps`` defines one as ``KIND``; ``steps.register`` adds it to the
    table the parser and the runner dispatch through.

    ``parse(p, index, line, label, raw, path)`` reads the step's table ``raw`` into a
    ``step`` with ``p`` (a ``steps.checks.Checker``: its mistakes, typed getters, signals and
    expectations); raising ``checks.Skip`` drops the rest of the step once a mistake is
    reported. ``run(runner, step)`` plays it on the bus and adds its outcomes to the
    report (``runner`` is a ``vinjector.scenario.runner.Runner``). The rest feed the limits
    and the runner's bookkeeping.
    """

    step: type  # the kind's dataclass, a ``Step`` whose class attribute ``kind`` is its name
    parse: Callable[..., Step]
    run: Callable[[Any, Step], None]
    # Commands sent that each expect a reply (progress, MAX_COMMANDS).
    commands: Callable[[Step], int] = _no_commands
    # The least time the step takes from its waits, rates and cycles alone, in s
    # (MAX_DURATION_S); called with the step and the whole scenario (for its [defaults]).
    least_duration_s: Callable[[Step, Any], float] = _settle_s
    # How far back in the frame log the step looks, in s (the runner keeps that much).
    window_s: Callable[[Step], float] = _no_window
    # From the step's raw table: does it get exactly one reply, so that a later step may
    # refer to it by its label (``"@label"``)?
    single_reply: Callable[[dict], bool] = _no_single_reply

    @property
    def name(self) -> str:
        return self.step.kind


def fmt_ms(seconds: float) -> str:
    """A duration for the report: ``"50 ms"``, ``"2 s"``."""
    if seconds >= 1:
        return f"{seconds:g} s"
    return f"{seconds * 1e3:g} ms"


def signals_text(sigs: dict) -> str:
    """A frame's signals for the report, without the E2E counter and CRC."""
    return ", ".join(f"{k}={v if isinstance(v, str) else fmt_value(v)}" for k, v in sigs.items()
                     if k not in names.E2E_SIGNALS)
