"""Engineering units at the edges: parse ``5ms``, ``5000us``, ``500bar``, ``50MPa``.

Everything returned is SI (seconds, pascals, fractions). A bare number is refused: a
command-line value without its unit is the classic source of a factor-1000 error.
"""

from __future__ import annotations

import math
import re

import numpy as np

from vinjector.errors import UsageError

DURATION_UNITS_S = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "ns": 1e-9}
PRESSURE_UNITS_PA = {"pa": 1.0, "kpa": 1e3, "mpa": 1e6, "gpa": 1e9, "bar": 1e5, "mbar": 1e2}

# One way only to split the digits (``\d+(?:\.\d*)?``, not ``\d+\.?\d*``): the regex
# then runs in linear time on hostile input (the ambiguous form took 11 s on 16,000 digits).
NUMBER = r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"
_NUMBER_UNIT = re.compile(r"^\s*(" + NUMBER + r")\s*([a-zA-Zµ%]*)\s*$")

#: A number with its unit is never longer than this (``-1.2345678901234567e-300 ms`` is 27).
MAX_TEXT_LENGTH = 64


#: Magnitudes beyond any value vinjector takes (zero is allowed): a value outside is a typo
#: or an attack (``1e-300s`` as a sample interval), refused here for every command at once.
DURATION_MAGNITUDE_S = (1e-12, 1e9)      # 1 ps to 30 years
PRESSURE_MAGNITUDE_PA = (1e-3, 1e12)     # 0.01 mbar to 10 million bar


def _parse(text: str, units: dict[str, float], kind: str,
           magnitude: tuple[float, float] | None = None) -> float:
    allowed = ", ".join(units)
    text = str(text)
    if len(text) > MAX_TEXT_LENGTH:
        raise UsageError(f"{kind} {text[:20]!r}... is {len(text)} characters long; a number "
                         f"with a unit has at most {MAX_TEXT_LENGTH}")
    match = _NUMBER_UNIT.match(text)
    if not match:
        raise UsageError(f"{kind} {text!r} is not a number with a unit (one of: {allowed})")
    number, unit = match.groups()
    scale = units.get(unit) if unit in units else units.get(unit.lower())
    if not unit:
        raise UsageError(f"{kind} {text!r} has no unit; expected one of: {allowed}")
    if scale is None:
        raise UsageError(f"{kind} {text!r} has unknown unit {unit!r}; expected one of: {allowed}")
    value = float(number) * scale
    if not math.isfinite(value):
        raise UsageError(f"{kind} {text!r} is not finite")
    if magnitude is not None and value != 0 and not magnitude[0] <= abs(value) <= magnitude[1]:
        si = "s" if units is DURATION_UNITS_S else "Pa"
        raise UsageError(f"{kind} {text!r} is beyond any {kind} vinjector takes (magnitude "
                         f"{magnitude[0]:g} to {magnitude[1]:g} {si}, or 0)")
    return value


def parse_duration_s(text: str) -> float:
    """``"5ms"`` -> 0.005."""
    return _parse(text, DURATION_UNITS_S, "duration", DURATION_MAGNITUDE_S)


def parse_pressure_pa(text: str) -> float:
    """``"500bar"`` -> 5e7."""
    return _parse(text, PRESSURE_UNITS_PA, "pressure", PRESSURE_MAGNITUDE_PA)


def parse_fraction(text: str) -> float:
    """``"2%"`` -> 0.02; a bare number is taken as a fraction."""
    text = str(text).strip()
    if len(text) > MAX_TEXT_LENGTH:
        raise UsageError(f"fraction {text[:20]!r}... is too long ({len(text)} characters)")
    try:
        value = float(text[:-1]) / 100.0 if text.endswith("%") else float(text)
    except ValueError:
        raise UsageError(f"fraction {text!r} is not a number or a percentage like '2%'") from None
    if not math.isfinite(value):
        raise UsageError(f"fraction {text!r} is not finite")
    return value


MAX_RANGE_POINTS = 100_000


def parse_range(text: str, parse) -> np.ndarray:
    """``"0.2ms:10ms:0.2ms"`` -> array of values from start to stop inclusive.

    A single value (no colon) gives a one-element array; a comma-separated list is taken
    as it is.
    """
    text = str(text)
    if "," in text:
        parts = text.split(",")
        if len(parts) > MAX_RANGE_POINTS:
            raise UsageError(f"a list of {len(parts)} values; at most {MAX_RANGE_POINTS} "
                             "are allowed")
        return np.array([parse(part) for part in parts])
    parts = text.split(":")
    if len(parts) == 1:
        return np.array([parse(parts[0])])
    if len(parts) != 3:
        raise UsageError(f"range {text!r} is not START:STOP:STEP (e.g. 0.2ms:10ms:0.2ms)")
    start, stop, step = (parse(p) for p in parts)
    if step <= 0 or stop < start:
        raise UsageError(f"range {text!r} needs STEP > 0 and STOP >= START")
    spans = (stop - start) / step  # a float: may be huge, or inf
    if not spans < MAX_RANGE_POINTS:
        raise UsageError(f"range {text!r} has {spans + 1:.3g} points; at most "
                         f"{MAX_RANGE_POINTS} are allowed")
    count = math.floor(spans + 1e-9) + 1
    return start + step * np.arange(count)
