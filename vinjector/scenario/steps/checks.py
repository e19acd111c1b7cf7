"""What every step kind's parsing shares: a ``Checker`` that records mistakes with their
line and hint, typed getters (durations with units), DBC messages and signal values, and
the expectations on replies and messages (matchers, references to earlier replies).

A kind's ``parse`` gets the document's ``Checker`` (``vinjector.scenario.parse._Parser``)
and reads its step through it, so that every kind words its mistakes the same way.
"""

from __future__ import annotations

import math
import re
from typing import Any, Callable

from vinjector.scenario import dbc as names
from vinjector.scenario.steps.base import Expectation, Matcher, Ref, ReplyExpect
from vinjector.tomlcheck import LineMap, Mistake
from vinjector.tomlcheck import suggest as _suggest
from vinjector.units import NUMBER, parse_duration_s, parse_pressure_pa

# Limits shared by the kinds (docs/scenarios.md, "Limits"); a kind's own limits are in its
# module, the file's in vinjector.scenario.parse.
MAX_DURATION_S = 24 * 3600.0      # the least time the whole file takes (waits, cycles, ...)
MAX_COMMANDS = 100_000_000        # commands the whole file sends (a 24 h soak at 1,000/s)
MAX_DEADLINE_S = 3600.0           # how long one reply is waited for
MAX_WINDOW_S = 600.0              # count_frames `during`, expect_message `within`

COMMON_STEP_KEYS = ("kind", "label", "only_on", "clock")
_REPLY_KEYS = ("deadline", "reply")


class Skip(Exception):
    """Raised inside a step once a mistake makes the rest of it meaningless."""


def seconds_text(s: float) -> str:
    """A limit in a mistake: ``"24 h"``, ``"10 s"``, ``"1 ms"``."""
    if s >= 3600:
        return f"{s / 3600:g} h"
    if s >= 1:
        return f"{s:g} s"
    return f"{s * 1e3:g} ms"


def _is_integer_signal(sig) -> bool:
    """A signal whose physical values are whole numbers (integer scale and offset)."""
    scale, offset = getattr(sig, "scale", None), getattr(sig, "offset", None)
    return (not getattr(sig, "is_float", False) and isinstance(scale, (int, float))
            and isinstance(offset, (int, float)) and scale > 0
            and float(scale).is_integer() and float(offset).is_integer())


def _fits_raw_bits(sig, value: float) -> bool:
    """Whether ``value`` encodes into ``sig``'s bits (a `raw` step may leave the DBC range,
    not the frame)."""
    length, scale = getattr(sig, "length", None), getattr(sig, "scale", None)
    if not isinstance(length, int) or not scale or getattr(sig, "is_float", False):
        return True
    raw = round((value - sig.offset) / scale)
    if getattr(sig, "is_signed", False):
        return -(1 << (length - 1)) <= raw < (1 << (length - 1))
    return 0 <= raw < (1 << length)


def _type_name(value: Any) -> str:
    return {
        bool: "a boolean",
        int: "an integer",
        float: "a number",
        str: "a string",
        list: "an array",
        dict: "a table",
    }.get(type(value), type(value).__name__)


def physical_choices(sig) -> dict[float, str]:
    """A signal's choices as ``physical value -> name`` (the DBC keys them by raw value)."""
    out = {}
    for raw, name in (getattr(sig, "choices", None) or {}).items():
        out[round(float(raw) * sig.scale + sig.offset, 6)] = str(name)
    return out


class Checker:
    """One file's mistakes and the typed reading of its tables (see the module's doc)."""

    def __init__(self, source: str, db):
        self.source = source
        self.db = db
        self.mistakes: list[Mistake] = []
        self.lines = LineMap("")  # filled once tomllib has accepted the text
        self.ref_labels: dict[str, int] = {}  # labels of earlier single-reply steps
        self.defaults_ = None  # the file's [defaults] (a model.Defaults), read before its steps

    # -- reporting -------------------------------------------------------------------

    def line(self, path) -> int | None:
        return self.lines.line_of(tuple(path))

    def mistake(self, path, message: str, hint: str = "") -> None:
        self.mistakes.append(Mistake(self.source, self.line(path), message, hint))

    def where(self, path) -> str:
        out = ""
        for part in path:
            out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
        return out

    # -- typed getters ---------------------------------------------------------------

    def check_keys(self, table: dict, path, allowed, what: str, extra_ok: Callable = None):
        for key in table:
            if key in allowed or (extra_ok is not None and extra_ok(key)):
                continue
            self.mistake(path + (key,), f"unknown key {key!r} in {what}", _suggest(key, allowed))

    def get(self, table, path, key, types, default=None, required=False, what="value"):
        if key not in table:
            if required:
                self.mistake(path, f"missing {key!r} in {self.where(path) or 'file'}",
                             f"add `{key} = ...`")
                raise Skip
            return default
        value = table[key]
        types = types if isinstance(types, tuple) else (types,)
        ok = isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
        if float in types and isinstance(value, int) and not isinstance(value, bool):
            ok = True
        if not ok:
            expected = " or ".join(_type_name(t()) if t is not bool else "a boolean" for t in types)
            self.mistake(path + (key,),
                         f"{key!r} must be {expected}, got {_type_name(value)} {value!r}",
                         f"write it like `{key} = {self._example(types[0])}`")
            if required:
                raise Skip
            return default
        return value

    @staticmethod
    def _example(t) -> str:
        return {int: "4", float: "1.5", str: '"text"', bool: "true", list: "[...]",
                dict: "{ ... }"}.get(t, "...")

    def duration(self, table, path, key, default=None, required=False,
                 maximum=MAX_DURATION_S, limit="the longest duration") -> float | None:
        if key not in table:
            if required:
                self.mistake(path, f"missing {key!r}", f'add `{key} = "10ms"`')
                raise Skip
            return default
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, str):
            self.mistake(path + (key,), f"{key!r} must be a duration with a unit, got "
                         f"{_type_name(value)} {value!r}",
                         f'write it with a unit, e.g. `{key} = "{value}ms"`')
            if required:
                raise Skip
            return default
        try:
            seconds = parse_duration_s(value)
        except ValueError as exc:
            self.mistake(path + (key,), f"{key!r}: {exc}", 'e.g. "10ms", "500us", "2s"')
            if required:
                raise Skip from None
            return default
        if seconds < 0:
            self.mistake(path + (key,), f"{key!r} is negative", "durations are >= 0")
            raise Skip
        if seconds > maximum:
            self.mistake(path + (key,), f"{key} = {value!r} is longer than {limit} allowed, "
                         f"{seconds_text(maximum)}", "see Limits in docs/scenarios.md")
            raise Skip
        return seconds

    # -- DBC signals -----------------------------------------------------------------

    def message(self, name: str, path):
        try:
            return self.db.get_message_by_name(name)
        except KeyError:
            self.mistake(path, f"unknown message {name!r} (not in the DBC)",
                         _suggest(name, [m.name for m in self.db.messages]))
            raise Skip from None

    def signal_value(self, sig, value, path, check_range=True, sent=True) -> float | None:
        """A scenario value for DBC signal ``sig`` -> the physical value (DBC unit), or the
        integer of a choice. Reports a mistake and returns None when it is not one.
        ``sent``: the value goes out in a frame, so an integer signal refuses fractions
        (cantools would round them silently)."""
        unit = sig.unit or ""
        choices = {name: v for v, name in physical_choices(sig).items()}
        if isinstance(value, bool) or not isinstance(value, (int, float, str)):
            self.mistake(path, f"{sig.name} must be a number or a string, got "
                         f"{_type_name(value)} {value!r}",
                         f"a number in {unit or 'the signal unit'}" +
                         (f" or one of {', '.join(choices)}" if choices else ""))
            return None
        if isinstance(value, str):
            if value in choices:
                return choices[value]
            number = self._number_with_unit(value, unit)
            if number is None:
                if choices and not re.match(r"^\s*[-+\d.]", value):
                    self.mistake(path, f"{value!r} is not a choice of {sig.name}",
                                 _suggest(value, choices))
                else:
                    self.mistake(path, f"{value!r} is not a value for {sig.name} "
                                 f"(unit {unit or 'none'})",
                                 f"write a number in {unit or 'the signal unit'}" +
                                 (f', or e.g. "4ms" for us' if unit == "us" else ""))
                return None
            value = number
        value = round(float(value), 6)
        if not math.isfinite(value):
            self.mistake(path, f"{sig.name} value {value!r} is not finite", "")
            return None
        if sent and _is_integer_signal(sig) and (value - sig.offset) % sig.scale:
            self.mistake(path, f"{sig.name} = {value:g} is not a whole number"
                         + (f" of {sig.scale:g} {unit}".rstrip() if sig.scale != 1 else ""),
                         f"{sig.name} is an integer signal")
            return None
        if sent and not check_range and not _fits_raw_bits(sig, value):
            shown = f"{value:g} {unit}".rstrip()
            self.mistake(path, f"{sig.name} = {shown} does not fit its {sig.length} bits, "
                         "even out of range", "")
            return None
        if check_range and sig.minimum is not None and sig.maximum is not None:
            if not (sig.minimum - 1e-9 <= value <= sig.maximum + 1e-9):
                self.mistake(path, f"{sig.name} = {value:g} {unit} is outside the DBC range "
                             f"[{sig.minimum:g}, {sig.maximum:g}]",
                             "use a `raw` step to send out-of-range values on purpose")
                return None
        return value

    @staticmethod
    def _number_with_unit(text: str, unit: str) -> float | None:
        text = text.strip()
        try:
            if unit == "us":
                return parse_duration_s(text) / 1e-6
            if unit == "ms":
                return parse_duration_s(text) / 1e-3
            if unit == "s":
                return parse_duration_s(text)
            if unit == "bar":
                return parse_pressure_pa(text) / 1e5
        except ValueError:
            return None
        match = re.match(r"^(" + NUMBER + r")\s*(\S*)$", text)
        if not match:
            return None
        number, suffix = match.groups()
        if suffix and suffix.lower() != unit.lower():
            return None
        return float(number)

    def signals(self, table: dict, path, msg, own_keys, check_range=True,
                required=()) -> dict[str, float]:
        """The keys of ``table`` that are not in ``own_keys`` are ``msg``'s signals."""
        sigs = {s.name: s for s in msg.signals}
        settable = [n for n in sigs if n not in names.E2E_SIGNALS]
        out: dict[str, float] = {}
        for key, value in table.items():
            if key in own_keys:
                continue
            if key in names.E2E_SIGNALS and key in sigs:
                self.mistake(path + (key,), f"{key} is filled by the sender (E2E)",
                             "use a `raw` step with `counter = ...` / `crc = ...` to spoil it")
                continue
            if key not in sigs:
                self.mistake(path + (key,), f"unknown signal {key!r} of {msg.name}",
                             _suggest(key, list(own_keys) + settable))
                continue
            v = self.signal_value(sigs[key], value, path + (key,), check_range)
            if v is not None:
                out[key] = v
        for key in required:
            if key not in table:
                self.mistake(path, f"missing signal {key!r} of {msg.name}", f"add `{key} = ...`")
        return out

    def step_signals(self, raw: dict, path, message_name: str, own_keys=()) -> dict[str, float]:
        """The signals of ``message_name`` that a step sets: the keys of its table ``raw``
        that are neither the common step keys nor the kind's ``own_keys``."""
        msg = self.message(message_name, path)
        return self.signals(raw, path, msg, COMMON_STEP_KEYS + tuple(own_keys))

    # -- expectations ----------------------------------------------------------------

    def matcher(self, sig, spec, path) -> Matcher | None:
        unit = sig.unit or ""
        choices = physical_choices(sig) or None

        def val(v, p, refs=True):
            if isinstance(v, str) and v.startswith("@"):
                if not refs:
                    self.mistake(p, f"a reference {v!r} is not allowed here",
                                 "references work in exact values, approx, min and max")
                    return None
                return self.reference(v, p)
            return self.signal_value(sig, v, p, check_range=False, sent=False)

        if not isinstance(spec, dict):
            v = val(spec, path)
            return None if v is None else Matcher("exact", value=v, unit=unit, choices=choices)
        allowed = ("equals", "approx", "rel", "abs", "min", "max", "one_of", "at_least")
        self.check_keys(spec, path, allowed, f"the expectation on {sig.name}")
        if set(spec) - set(allowed):
            return None
        if "at_least" in spec:
            # The share of the replies that must match (default: all of them).
            share = self._fraction(spec["at_least"], path + ("at_least",))
            if share is None:
                return None
            if not 0 < share <= 1:
                self.mistake(path + ("at_least",), f"at_least = {share:g} is not in (0, 100 %]",
                             'e.g. `at_least = "99%"`')
                return None
            rest = {k: v for k, v in spec.items() if k != "at_least"}
            if not rest:
                self.mistake(path, "`at_least` alone says nothing to match",
                             '`{ equals = "OK", at_least = "99%" }`')
                return None
            m = self.matcher(sig, rest, path)
            if m is not None:
                m.at_least = share
            return m
        if "equals" in spec:
            if len(spec) != 1:
                self.mistake(path, "`equals` goes alone (with `at_least` at most)",
                             '`{ equals = "OK", at_least = "99%" }`')
                return None
            v = val(spec["equals"], path + ("equals",))
            return None if v is None else Matcher("exact", value=v, unit=unit, choices=choices)
        keys = set(spec)
        if "one_of" in spec:
            if keys != {"one_of"} or not isinstance(spec["one_of"], list) or not spec["one_of"]:
                self.mistake(path + ("one_of",), "`one_of` takes a non-empty array, alone",
                             'e.g. `{ one_of = ["OK", "OVERLOAD"] }`')
                return None
            vals = [val(v, path + ("one_of", i), False) for i, v in enumerate(spec["one_of"])]
            if None in vals:
                return None
            return Matcher("one_of", values=tuple(vals), unit=unit, choices=choices)
        if "approx" in spec:
            if keys - {"approx", "rel", "abs"} or not keys & {"rel", "abs"}:
                self.mistake(path, f"`approx` on {sig.name} needs `rel` and/or `abs` "
                             "(and no min/max)", '`{ approx = 114, rel = "2%" }`')
                return None
            v = val(spec["approx"], path + ("approx",))
            rel = abs_ = None
            if "rel" in spec:
                rel = self._fraction(spec["rel"], path + ("rel",))
            if "abs" in spec:
                abs_ = val(spec["abs"], path + ("abs",), False)
            if v is None or ("rel" in spec and rel is None) or ("abs" in spec and abs_ is None):
                return None
            return Matcher("approx", value=v, rel=rel, abs=abs_, unit=unit)
        if keys & {"rel", "abs"}:
            self.mistake(path, "`rel`/`abs` need `approx`", '`{ approx = 114, rel = "2%" }`')
            return None
        if not keys & {"min", "max"}:
            self.mistake(path, f"empty expectation on {sig.name}",
                         "give a value, `{ min = .., max = .. }`, `{ approx = .., rel = .. }` "
                         "or `{ one_of = [..] }`")
            return None
        lo = val(spec["min"], path + ("min",)) if "min" in spec else None
        hi = val(spec["max"], path + ("max",)) if "max" in spec else None
        if ("min" in spec and lo is None) or ("max" in spec and hi is None):
            return None
        if isinstance(lo, float) and isinstance(hi, float) and lo > hi:
            self.mistake(path, f"min {lo:g} > max {hi:g}", "swap them")
            return None
        return Matcher("range", minimum=lo, maximum=hi, unit=unit)

    def reference(self, text: str, path):
        """``"@label"`` or ``"@label*0.8"``: the value of the same signal in the reply to an
        earlier step with that label (one that gets exactly one reply)."""
        match = re.match(r"^@([^*]+?)(?:\s*\*\s*(" + NUMBER + r"))?$", text.strip())
        if not match:
            self.mistake(path, f"reference {text!r} is not @label or @label*factor",
                         '`max = "@baseline*0.9"`')
            return None
        label, factor = match.group(1).strip(), match.group(2)
        if label not in self.ref_labels:
            # The hint names the shipped kinds whose StepKind.single_reply says yes.
            self.mistake(path, f"reference to unknown step label {label!r}",
                         (_suggest(label, self.ref_labels) if self.ref_labels else
                          "no earlier single-command step has a label") +
                         "; a reference names an earlier `inject` (repeat = 1) or `raw` step")
            return None
        return Ref(label, float(factor) if factor else 1.0)

    def _fraction(self, value, path) -> float | None:
        if isinstance(value, str) and value.strip().endswith("%"):
            try:
                share = float(value.strip()[:-1]) / 100.0
                if math.isfinite(share):
                    return share
            except ValueError:
                pass
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            if math.isfinite(value):
                return float(value)
        self.mistake(path, f"relative tolerance {value!r} is not a fraction or a percentage",
                     'e.g. `rel = "2%"` or `rel = 0.02`')
        return None

    def reply_expect(self, table, path, what="expect") -> ReplyExpect:
        if not isinstance(table, dict):
            self.mistake(path, f"`{what}` must be a table, got {_type_name(table)}",
                         '`expect = { Status = "OK" }` or a `[steps.expect]` table')
            return ReplyExpect()
        sigs = names.result_signals(self.db)
        out = ReplyExpect(line=self.line(path))
        for key, spec in table.items():
            p = path + (key,)
            if key == "deadline":
                try:
                    out.deadline_s = self.duration(table, path, "deadline",
                                                   maximum=MAX_DEADLINE_S,
                                                   limit="the longest deadline")
                except Skip:
                    pass
            elif key == "reply":
                if not isinstance(spec, bool):
                    self.mistake(p, "`reply` must be true or false",
                                 "`reply = false` expects that no result comes back")
                else:
                    out.reply = spec
            elif key in sigs:
                # An array: each element is one expectation on the signal (all must hold).
                specs = list(enumerate(spec)) if isinstance(spec, list) else [(None, spec)]
                if not specs:
                    self.mistake(p, f"empty array of expectations on {key}",
                                 '`Status = [{ one_of = [...] }, { equals = "OK", '
                                 'at_least = "95%" }]`')
                for i, sub in specs:
                    sp = p if i is None else p + (i,)
                    m = self.matcher(sigs[key], sub, sp)
                    if m is not None:
                        out.expectations.append(Expectation(key, m, self.line(sp)))
            else:
                self.mistake(p, f"unknown result signal {key!r}",
                             _suggest(key, list(_REPLY_KEYS) + list(sigs)))
        if not out.reply and out.expectations:
            self.mistake(path, "`reply = false` with expectations on the reply",
                         "drop one of them")
        return out

    def command_id(self) -> int | None:
        """The frame ID of the command message, None when the DBC has none."""
        try:
            return self.db.get_message_by_name(names.COMMAND).frame_id
        except KeyError:
            return None

    def message_expectations(self, msg, table, path) -> list[Expectation]:
        if not isinstance(table, dict):
            self.mistake(path, "`expect` must be a table", '`expect = { DeviceState = ... }`')
            return []
        sigs = {s.name: s for s in msg.signals}
        out = []
        for key, spec in table.items():
            p = path + (key,)
            if key not in sigs:
                self.mistake(p, f"unknown signal {key!r} of {msg.name}", _suggest(key, sigs))
                continue
            m = self.matcher(sigs[key], spec, p)
            if m is not None:
                out.append(Expectation(key, m, self.line(p)))
        return out
