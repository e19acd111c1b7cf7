"""Read a scenario file into typed steps, reporting every mistake with its line and a hint.

A file is read with ``tomllib`` (data only: nothing in it is executed) and then checked
completely: unknown keys and step kinds, wrong types, values without units, unknown message
and signal names (against the DBC), unknown choice names, values outside the DBC's range.
``load_scenario`` raises ``ScenarioError`` listing every mistake; nothing is sent then.
"""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path
from typing import Any, Callable

from vinjector.errors import UsageError
from vinjector.scenario import dbc as names
from vinjector.scenario.model import (
    CountFramesStep,
    Defaults,
    DeviceSpec,
    EngineCycleStep,
    EngineStateStep,
    Expectation,
    ExpectMessageStep,
    FaultStep,
    InjectStep,
    Matcher,
    Pulse,
    RawStep,
    Ref,
    ReplyExpect,
    Scenario,
    StreamStep,
    SweepStep,
    WaitStep,
)
from vinjector.tomlcheck import LineMap, Mistake, nesting_depth
from vinjector.tomlcheck import suggest as _suggest
from vinjector.units import NUMBER, parse_duration_s, parse_pressure_pa

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

# Limits on what a file may ask for (docs/scenarios.md, "Limits"): generous for real tests,
# refused with a mistake that names the limit rather than a run that never ends or a check
# that eats the machine's memory.
MAX_FILE_BYTES = 1_000_000        # the shipped scenarios are 1-5 kB
MAX_NESTING = 16                  # arrays and tables inside each other
MAX_DURATION_S = 24 * 3600.0      # the least time the whole file takes (waits, cycles, ...)
MAX_COMMANDS = 100_000_000        # commands the whole file sends (a 24 h soak at 1,000/s)
MAX_REPEAT = 10_000               # an inject step keeps every reply (a stream does not)
MAX_SWEEP_VALUES = 10_000
MAX_DEADLINE_S = 3600.0           # how long one reply is waited for
MAX_WINDOW_S = 600.0              # count_frames `during`, expect_message `within`
CYCLE_RANGE_S = (1e-3, 10.0)      # an engine_state step's `cycle`

STEP_KINDS = (
    "engine_state",
    "inject",
    "engine_cycle",
    "sweep",
    "wait",
    "fault",
    "raw",
    "stream",
    "expect_message",
    "count_frames",
)
TRENDS = ("increasing", "decreasing", "non-decreasing", "non-increasing")
_COMMON_STEP_KEYS = ("kind", "label", "only_on", "clock")
_REPLY_KEYS = ("deadline", "reply")


class ScenarioError(UsageError):
    """A scenario file has mistakes; ``mistakes`` lists each with its line."""

    def __init__(self, mistakes: list[Mistake]):
        self.mistakes = mistakes
        super().__init__("\n".join(str(m) for m in mistakes))


class _Skip(Exception):
    """Raised inside a step once a mistake makes the rest of it meaningless."""


def _seconds(s: float) -> str:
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


class _Parser:
    def __init__(self, text: str, source: str, db, base_dir: Path | None):
        self.source = source
        self.db = db
        self.base_dir = base_dir
        self.mistakes: list[Mistake] = []
        self.text = text
        self.lines = LineMap("")  # filled once tomllib has accepted the text
        self.doc: dict = {}
        self.ref_labels: dict[str, int] = {}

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
                raise _Skip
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
                raise _Skip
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
                raise _Skip
            return default
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, str):
            self.mistake(path + (key,), f"{key!r} must be a duration with a unit, got "
                         f"{_type_name(value)} {value!r}",
                         f'write it with a unit, e.g. `{key} = "{value}ms"`')
            if required:
                raise _Skip
            return default
        try:
            seconds = parse_duration_s(value)
        except ValueError as exc:
            self.mistake(path + (key,), f"{key!r}: {exc}", 'e.g. "10ms", "500us", "2s"')
            if required:
                raise _Skip from None
            return default
        if seconds < 0:
            self.mistake(path + (key,), f"{key!r} is negative", "durations are >= 0")
            raise _Skip
        if seconds > maximum:
            self.mistake(path + (key,), f"{key} = {value!r} is longer than {limit} allowed, "
                         f"{_seconds(maximum)}", "see Limits in docs/scenarios.md")
            raise _Skip
        return seconds

    # -- DBC signals -----------------------------------------------------------------

    def message(self, name: str, path):
        try:
            return self.db.get_message_by_name(name)
        except KeyError:
            self.mistake(path, f"unknown message {name!r} (not in the DBC)",
                         _suggest(name, [m.name for m in self.db.messages]))
            raise _Skip from None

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
                except _Skip:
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

    # -- the document ----------------------------------------------------------------

    def parse(self) -> Scenario | None:
        if len(self.text) > MAX_FILE_BYTES:
            self.mistakes.append(Mistake(self.source, None, f"the file has {len(self.text)} "
                                         f"characters, more than the {MAX_FILE_BYTES} allowed",
                                         "see Limits in docs/scenarios.md"))
            return None
        try:
            self.doc = tomllib.loads(self.text)
        except RecursionError:  # tomllib recurses once per level of nesting
            self.mistakes.append(Mistake(self.source, None, "arrays or tables nested deeper "
                                         f"than the {MAX_NESTING} levels allowed", ""))
            return None
        except tomllib.TOMLDecodeError as exc:
            match = re.search(r"line (\d+)", str(exc))
            self.mistakes.append(Mistake(self.source, int(match.group(1)) if match else None,
                                         f"not valid TOML: {exc}",
                                         "check quotes, brackets and `key = value` syntax; an inline table "
                                         "`{ ... }` must stay on one line"))
            return None
        if nesting_depth(self.doc, MAX_NESTING) > MAX_NESTING:
            self.mistakes.append(Mistake(self.source, None, "arrays or tables nested deeper "
                                         f"than the {MAX_NESTING} levels allowed", ""))
            return None
        self.lines = LineMap(self.text)
        doc = self.doc
        self.check_keys(doc, (), ("scenario", "device", "defaults", "steps"), "the file")
        head = doc.get("scenario", {})
        name = Path(self.source).stem
        description = ""
        if not isinstance(head, dict):
            self.mistake(("scenario",), "`scenario` must be a table", "`[scenario]`")
            head = {}
        self.check_keys(head, ("scenario",), ("name", "description"), "[scenario]")
        try:
            name = self.get(head, ("scenario",), "name", str, name)
        except _Skip:
            pass
        try:
            description = self.get(head, ("scenario",), "description", str, "")
        except _Skip:
            pass
        device = self.device(doc.get("device", {}))
        defaults = self.defaults(doc.get("defaults", {}))
        self.defaults_ = defaults
        self.device_ = device
        steps_raw = doc.get("steps")
        steps = []
        if steps_raw is None:
            self.mistake((), "no steps", "add `[[steps]]` tables")
        elif not isinstance(steps_raw, list):
            self.mistake(("steps",), "`steps` must be an array of tables", "write `[[steps]]`")
        else:
            for i, raw in enumerate(steps_raw):
                step = self.step(i, raw)
                if step is not None:
                    steps.append(step)
        scenario = Scenario(name, description, Path(self.source), device, defaults, steps)
        if not self.mistakes:
            self.check_totals(scenario)
        return scenario

    def check_totals(self, scenario: Scenario) -> None:
        """The whole file within ``MAX_COMMANDS`` and ``MAX_DURATION_S``: each step could be
        fine alone (a million cycles at 800 rpm) and the file still never end."""
        commands = scenario.planned_commands()
        if commands > MAX_COMMANDS:
            worst = max(scenario.steps, key=lambda st: scenario_step_commands(st))
            self.mistake(("steps", worst.index), f"the file sends {commands:.3g} commands "
                         f"(step {worst.index + 1} {worst.kind}: "
                         f"{scenario_step_commands(worst):.3g}), more than the {MAX_COMMANDS} "
                         "allowed", "see Limits in docs/scenarios.md")
        least = [(least_duration_s(st, scenario), st) for st in scenario.steps]
        total = sum(d for d, _ in least)
        if not total <= MAX_DURATION_S:
            d, worst = max(least, key=lambda x: x[0])
            self.mistake(("steps", worst.index), f"the file takes at least {total:.3g} s "
                         f"(step {worst.index + 1} {worst.kind}: {d:.3g} s), longer than the "
                         f"{_seconds(MAX_DURATION_S)} allowed", "see Limits in docs/scenarios.md")

    def device(self, table) -> DeviceSpec:
        path = ("device",)
        spec = DeviceSpec()
        if not isinstance(table, dict):
            self.mistake(path, "`device` must be a table", "`[device]`")
            return spec
        self.check_keys(table, path, ("mode", "injectors", "injector", "timing", "params",
                                      "tolerance", "seed", "clock", "service_time"),
                        "[device]")
        try:
            spec.mode = self.get(table, path, "mode", str, "in-process")
            if spec.mode not in ("in-process", "external"):
                self.mistake(path + ("mode",), f"unknown device mode {spec.mode!r}",
                             _suggest(spec.mode, ["in-process", "external"]))
        except _Skip:
            pass
        try:
            spec.injectors = self.get(table, path, "injectors", int, 4)
            if not 1 <= spec.injectors <= 8:
                self.mistake(path + ("injectors",), f"injectors = {spec.injectors}", "1 to 8")
        except _Skip:
            pass
        try:
            spec.timing = self.get(table, path, "timing", str, None)
            if spec.timing is not None and spec.timing not in ("immediate", "realtime"):
                self.mistake(path + ("timing",), f"unknown timing {spec.timing!r}",
                             _suggest(spec.timing, ["immediate", "realtime"]))
        except _Skip:
            pass
        try:
            spec.injector = self.get(table, path, "injector", str, None)
            if spec.injector is not None:
                from vinjector.physics.presets import preset_names

                names = preset_names()
                if spec.injector not in names:
                    self.mistake(path + ("injector",),
                                 f"unknown injector preset {spec.injector!r}; the presets are: "
                                 f"{', '.join(names)}", _suggest(spec.injector, names))
                    spec.injector = None
        except _Skip:
            pass
        try:
            params = self.get(table, path, "params", str, None)
            if params is not None:
                p = Path(params)
                if not p.is_absolute() and self.base_dir is not None:
                    p = self.base_dir / p
                if not p.is_file():
                    self.mistake(path + ("params",), f"parameter file {params!r} not found",
                                 "a path relative to the scenario file")
                else:
                    self.check_params(p, path + ("params",), spec.injector)
                spec.params = p
        except _Skip:
            pass
        try:
            tol = self.get(table, path, "tolerance", (str, float), None)
            if tol is not None:
                spec.tolerance = self._fraction(tol, path + ("tolerance",))
                if spec.tolerance is not None and not 0 <= spec.tolerance <= 0.2:
                    self.mistake(path + ("tolerance",), f"tolerance = {tol!r} is outside "
                                 "0 to 20 %", 'e.g. `tolerance = "2%"`')
        except _Skip:
            pass
        try:
            spec.seed = self.get(table, path, "seed", int, None)
            if spec.seed is not None and spec.seed < 0:
                self.mistake(path + ("seed",), f"seed = {spec.seed} is negative", "a seed is >= 0")
        except _Skip:
            pass
        try:
            spec.clock = self.get(table, path, "clock", str, None)
            if spec.clock is not None and spec.clock not in ("virtual", "wall"):
                self.mistake(path + ("clock",), f"unknown clock {spec.clock!r}",
                             _suggest(spec.clock, ["virtual", "wall"]))
                spec.clock = None
            elif spec.clock == "virtual" and spec.mode == "external":
                self.mistake(path + ("clock",), "clock = \"virtual\" needs an in-process "
                             "device; an external device runs on the wall clock",
                             "remove it, or use mode = \"in-process\"")
                spec.clock = None
        except _Skip:
            pass
        try:
            spec.service_time_s = self.duration(table, path, "service_time", None,
                                                maximum=1.0, limit="the longest service time")
        except _Skip:
            pass
        if spec.mode == "external":
            for key in ("injectors", "injector", "timing", "params", "tolerance", "seed",
                        "service_time"):
                if key in table:
                    self.mistake(path + (key,), f"`{key}` has no effect on an external device",
                                 "remove it, or use mode = \"in-process\"")
        return spec

    def check_params(self, p: Path, path, injector: str | None = None) -> None:
        """Load the parameter file as the device will (over ``injector``), so that ``check``
        finds what ``run`` would stop at."""
        from vinjector.device.injectors import base_parameters

        try:
            base_parameters(p, injector)
        except (ValueError, OSError) as exc:
            self.mistake(path, f"parameter file: {' '.join(str(exc).split())}",
                         "a parameter TOML, see docs/parameters.md")

    def defaults(self, table) -> Defaults:
        path = ("defaults",)
        out = Defaults()
        if not isinstance(table, dict):
            self.mistake(path, "`defaults` must be a table", "`[defaults]`")
            return out
        self.check_keys(table, path, ("deadline", "settle"), "[defaults]")
        try:
            out.deadline_s = self.duration(table, path, "deadline", out.deadline_s,
                                           maximum=MAX_DEADLINE_S, limit="the longest deadline")
        except _Skip:
            pass
        try:
            out.settle_s = self.duration(table, path, "settle", out.settle_s)
        except _Skip:
            pass
        return out

    def step(self, i: int, raw):
        path = ("steps", i)
        if not isinstance(raw, dict):
            self.mistake(path, "a step must be a table", "write `[[steps]]`")
            return None
        if "kind" not in raw:
            self.mistake(path, "step without `kind`", "expected one of: " + ", ".join(STEP_KINDS))
            return None
        kind = raw["kind"]
        if not isinstance(kind, str) or kind not in STEP_KINDS:
            self.mistake(path + ("kind",), f"unknown step kind {kind!r}", _suggest(kind, STEP_KINDS))
            return None
        label = raw.get("label", "")
        if not isinstance(label, str):
            self.mistake(path + ("label",), "`label` must be a string", '`label = "4 ms"`')
            label = ""
        line = self.line(path)
        before = len(self.mistakes)
        only_on = self.only_on(raw, path)
        try:
            step = getattr(self, "step_" + kind)(i, line, label or kind, raw, path)
        except _Skip:
            step = None
        if step is not None and only_on:
            step.only_on = only_on
        only_clock = raw.get("clock")
        if only_clock is not None and only_clock not in ("virtual", "wall"):
            self.mistake(path + ("clock",), f"unknown clock {only_clock!r} (the step runs "
                         "only on this clock)", _suggest(str(only_clock), ["virtual", "wall"])
                         or '`clock = "virtual"`')
        elif step is not None and only_clock is not None:
            step.only_clock = only_clock
        # Later steps may refer to this one's single reply by its label.
        if label and (kind == "raw" or (kind == "inject" and raw.get("repeat", 1) == 1)):
            if label in self.ref_labels:
                self.mistake(path + ("label",), f"label {label!r} is used twice",
                             "references need unique labels")
            self.ref_labels[label] = i
        return step if len(self.mistakes) == before else None

    def only_on(self, raw: dict, path) -> tuple[str, ...]:
        """``only_on = "virtual"`` or a list: python-can interface names the step runs on
        (elsewhere it is reported as skipped)."""
        if "only_on" not in raw:
            return ()
        value = raw["only_on"]
        names = [value] if isinstance(value, str) else value
        if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
            self.mistake(path + ("only_on",), "`only_on` must be an interface name or a list "
                         "of them", '`only_on = ["virtual", "udp_multicast"]`')
            return ()
        import can

        known = sorted(can.interfaces.VALID_INTERFACES)
        for name in names:
            if name not in known:
                self.mistake(path + ("only_on",), f"unknown python-can interface {name!r}",
                             _suggest(name, known) or "e.g. virtual, socketcan, udp_multicast")
        return tuple(names)

    # -- one method per kind ---------------------------------------------------------

    def step_engine_state(self, i, line, label, raw, path):
        own = _COMMON_STEP_KEYS + ("cycle", "cyclic", "settle")
        msg = self.message(names.ENGINE_STATE, path)
        sigs = self.signals(raw, path, msg, own)
        step = EngineStateStep(i, line, label, signals=sigs,
                               settle_s=self.defaults_.settle_s)
        step.cycle_s = self.duration(raw, path, "cycle", None, maximum=CYCLE_RANGE_S[1],
                                     limit="the longest cycle")
        if step.cycle_s is not None and step.cycle_s < CYCLE_RANGE_S[0]:
            self.mistake(path + ("cycle",), f"cycle = {raw['cycle']!r} is shorter than the "
                         f"shortest cycle allowed, {_seconds(CYCLE_RANGE_S[0])}",
                         "the DBC's cycle is 10 ms")
        step.cyclic = self.get(raw, path, "cyclic", bool, True)
        step.settle_s = self.duration(raw, path, "settle", step.settle_s)
        return step

    def step_inject(self, i, line, label, raw, path):
        own = _COMMON_STEP_KEYS + ("expect", "repeat", "interval")
        msg = self.message(names.COMMAND, path)
        sigs = self.signals(raw, path, msg, own)
        step = InjectStep(i, line, label, signals=sigs)
        step.repeat = self.get(raw, path, "repeat", int, 1)
        if step.repeat < 1:
            self.mistake(path + ("repeat",), "repeat must be >= 1", "")
        elif step.repeat > MAX_REPEAT:
            self.mistake(path + ("repeat",), f"repeat = {step.repeat} is more than the "
                         f"{MAX_REPEAT} allowed (an inject step keeps every reply)",
                         "use a `stream` step for long runs")
        step.interval_s = self.duration(raw, path, "interval", 0.0)
        step.expect = self.reply_expect(raw.get("expect", {}), path + ("expect",))
        return step

    def step_engine_cycle(self, i, line, label, raw, path):
        own = _COMMON_STEP_KEYS + ("firing_order", "speed", "cycles", "start_delay",
                                   "pattern", "expect", "set_engine_speed")
        self.check_keys(raw, path, own, "an engine_cycle step")
        msg = self.message(names.COMMAND, path)
        step = EngineCycleStep(i, line, label)
        order = self.get(raw, path, "firing_order", list, required=True)
        if not order or not all(isinstance(c, int) and not isinstance(c, bool) for c in order):
            self.mistake(path + ("firing_order",), "firing_order must be a non-empty array of "
                         "cylinder numbers", "`firing_order = [1, 3, 4, 2]`")
        elif len(set(order)) != len(order):
            self.mistake(path + ("firing_order",), "a cylinder appears twice in firing_order", "")
        else:
            cyl = {s.name: s for s in msg.signals}.get("Cylinder")
            for k, c in enumerate(order):
                if cyl is not None:
                    self.signal_value(cyl, c, path + ("firing_order", k))
            step.firing_order = list(order)
        speed = self.get(raw, path, "speed", (float, str), required=True)
        if isinstance(speed, str):
            m = re.match(r"^\s*(\d+(?:\.\d*)?)\s*rpm\s*$", speed, re.I)
            if not m:
                self.mistake(path + ("speed",), f"speed {speed!r} is not in rpm",
                             '`speed = 800` or `speed = "800rpm"`')
                raise _Skip
            speed = float(m.group(1))
        if not (math.isfinite(speed) and speed > 0):
            self.mistake(path + ("speed",), f"speed = {speed!r} must be a number > 0 rpm", "")
            raise _Skip
        speed_sig = {s.name: s for s in self.message(names.ENGINE_STATE, path).signals
                     }.get("EngineSpeed")
        if speed_sig is not None and speed_sig.maximum is not None and speed > speed_sig.maximum:
            self.mistake(path + ("speed",), f"speed = {speed:g} rpm is above the DBC's "
                         f"EngineSpeed range [{speed_sig.minimum:g}, {speed_sig.maximum:g}]", "")
            raise _Skip
        step.speed_rpm = float(speed)
        step.cycles = self.get(raw, path, "cycles", int, required=True)
        if step.cycles < 1:
            self.mistake(path + ("cycles",), "cycles must be >= 1", "")
        step.start_delay_us = (self.duration(raw, path, "start_delay", 0.0) or 0.0) / 1e-6
        step.set_engine_speed = self.get(raw, path, "set_engine_speed", bool, True)
        pattern = self.get(raw, path, "pattern", list, required=True)
        if not pattern:
            self.mistake(path + ("pattern",), "empty pattern",
                         '`pattern = [{ PulseType = "MAIN", EnergizingTime = "800us" }]`')
        for k, p in enumerate(pattern):
            pp = path + ("pattern", k)
            if not isinstance(p, dict):
                self.mistake(pp, "a pulse must be an inline table",
                             '`{ PulseType = "MAIN", EnergizingTime = "800us", dwell = "1ms" }`')
                continue
            try:
                sigs = self.signals(p, pp, msg, ("dwell", "expect"),
                                    required=("PulseType", "EnergizingTime"))
                if "Cylinder" in sigs:
                    self.mistake(pp + ("Cylinder",), "a pulse takes its cylinder from the "
                                 "firing order", "remove `Cylinder`")
                dwell = self.duration(p, pp, "dwell", 0.0) / 1e-6
                exp = self.reply_expect(p["expect"], pp + ("expect",)) if "expect" in p else None
                step.pattern.append(Pulse(sigs, dwell, exp))
            except _Skip:
                continue
        step.expect = self.reply_expect(raw.get("expect", {}), path + ("expect",))
        if step.speed_rpm and step.firing_order and step.pattern:
            # A firing's pulses must fit its share of the cycle.
            slot_us = 120.0 / step.speed_rpm / len(step.firing_order) * 1e6
            span = step.start_delay_us
            for p in step.pattern:
                span += p.dwell_us + p.signals.get("EnergizingTime", 0.0)
            if span > slot_us:
                self.mistake(path + ("pattern",), f"the pattern lasts {span:.0f} us but each "
                             f"firing has only {slot_us:.0f} us at {step.speed_rpm:g} rpm",
                             "shorten pulses/dwell or lower the speed")
        delay_sig = {s.name: s for s in msg.signals}.get("StartDelay")
        if step.pattern and delay_sig is not None and delay_sig.maximum is not None:
            # Each pulse goes out at the firing with its start as StartDelay (as the runner
            # sends it): the last one must still be within the signal's range.
            start = step.start_delay_us
            for p in step.pattern:
                start += p.dwell_us
                if start > delay_sig.maximum:
                    self.mistake(path + ("pattern",), f"a pulse starts {start:.0f} us after "
                                 f"its firing, beyond StartDelay's maximum "
                                 f"{delay_sig.maximum:g} us", "shorten dwell or start_delay")
                    break
                start += p.signals.get("EnergizingTime", 0.0)
        return step

    def step_sweep(self, i, line, label, raw, path):
        own = _COMMON_STEP_KEYS + ("signal", "values", "range", "command", "expect", "trend",
                                   "settle")
        self.check_keys(raw, path, own, "a sweep step")
        state = self.message(names.ENGINE_STATE, path)
        cmd = self.message(names.COMMAND, path)
        step = SweepStep(i, line, label, settle_s=self.defaults_.settle_s)
        signal = self.get(raw, path, "signal", str, required=True)
        state_sigs = {s.name: s for s in state.signals if s.name not in names.E2E_SIGNALS}
        cmd_sigs = {s.name: s for s in cmd.signals if s.name not in names.E2E_SIGNALS}
        if signal in cmd_sigs:
            step.message, sig = names.COMMAND, cmd_sigs[signal]
        elif signal in state_sigs:
            step.message, sig = names.ENGINE_STATE, state_sigs[signal]
        else:
            self.mistake(path + ("signal",), f"cannot sweep {signal!r}: not a signal of "
                         f"{names.ENGINE_STATE} or {names.COMMAND}",
                         _suggest(signal, list(cmd_sigs) + list(state_sigs)))
            raise _Skip
        step.signal = signal
        if ("values" in raw) == ("range" in raw):
            self.mistake(path, "a sweep needs exactly one of `values` and `range`",
                         '`values = ["300bar", "500bar"]` or `range = { from = 300, to = 1500, '
                         'step = 200 }`')
            raise _Skip
        if "values" in raw:
            vals = self.get(raw, path, "values", list)
            if len(vals) > MAX_SWEEP_VALUES:
                self.mistake(path + ("values",), f"{len(vals)} values; at most "
                             f"{MAX_SWEEP_VALUES} are allowed", "")
                raise _Skip
            for k, v in enumerate(vals):
                x = self.signal_value(sig, v, path + ("values", k))
                if x is not None:
                    step.values.append(x)
            if not vals:
                self.mistake(path + ("values",), "no values", "")
        else:
            rng = self.get(raw, path, "range", dict)
            rp = path + ("range",)
            self.check_keys(rng, rp, ("from", "to", "step"), "a sweep range")
            if not {"from", "to", "step"} <= set(rng):
                self.mistake(rp, "range needs `from`, `to` and `step`",
                             "`range = { from = 300, to = 1500, step = 200 }`")
                raise _Skip
            lo = self.signal_value(sig, rng["from"], rp + ("from",))
            hi = self.signal_value(sig, rng["to"], rp + ("to",))
            st = self.signal_value(sig, rng["step"], rp + ("step",), check_range=False)
            if None in (lo, hi, st):
                raise _Skip
            if st <= 0 or hi < lo:
                self.mistake(rp, "range needs step > 0 and to >= from", "")
                raise _Skip
            spans = (hi - lo) / st
            if not spans < MAX_SWEEP_VALUES:
                self.mistake(rp, f"range has {spans + 1:.3g} points",
                             f"at most {MAX_SWEEP_VALUES}")
                raise _Skip
            n = int(math.floor(spans + 1e-9)) + 1
            step.values = [lo + k * st for k in range(n)]
        command = self.get(raw, path, "command", dict, {})
        cp = path + ("command",)
        step.command = self.signals(command, cp, cmd, ())
        if signal in step.command:
            self.mistake(cp + (signal,), f"{signal} is the swept signal", "remove it here")
        if step.message == names.COMMAND or True:
            for need in ("Cylinder", "PulseType", "EnergizingTime"):
                if need not in command and need != signal and need in cmd_sigs:
                    self.mistake(cp, f"the sweep's command lacks {need}",
                                 f"add {need} to `command`")
        step.expect = self.reply_expect(raw.get("expect", {}), path + ("expect",))
        trend = self.get(raw, path, "trend", dict, {})
        rsigs = names.result_signals(self.db)
        for key, direction in trend.items():
            tp = path + ("trend", key)
            if key not in rsigs:
                self.mistake(tp, f"unknown result signal {key!r}", _suggest(key, rsigs))
            elif direction not in TRENDS:
                self.mistake(tp, f"unknown trend {direction!r}", _suggest(direction, TRENDS))
            else:
                step.trend[key] = direction
                step.trend_lines[key] = self.line(tp)
        step.settle_s = self.duration(raw, path, "settle", step.settle_s)
        return step

    def step_wait(self, i, line, label, raw, path):
        self.check_keys(raw, path, _COMMON_STEP_KEYS + ("duration",), "a wait step")
        return WaitStep(i, line, label, duration_s=self.duration(raw, path, "duration",
                                                                  required=True))

    def step_fault(self, i, line, label, raw, path):
        msg = self.message(names.FAULT, path)
        sigs = self.signals(raw, path, msg, _COMMON_STEP_KEYS + ("settle",))
        step = FaultStep(i, line, label, signals=sigs, settle_s=self.defaults_.settle_s)
        step.settle_s = self.duration(raw, path, "settle", step.settle_s)
        return step

    def step_raw(self, i, line, label, raw, path):
        own = _COMMON_STEP_KEYS + ("message", "id", "data", "crc", "counter", "dlc", "extended",
                                   "remote", "fd", "error_frame", "expect")
        step = RawStep(i, line, label)
        if "message" in raw:
            name = self.get(raw, path, "message", str)
            msg = self.message(name, path + ("message",))
            step.message = name
            step.signals = self.signals(raw, path, msg, own, check_range=False)
            for key in ("id", "data"):
                if key in raw:
                    self.mistake(path + (key,), f"`{key}` with `message`",
                                 "give either `message` (+ signals) or `id` + `data`")
        else:
            self.check_keys(raw, path, own, "a raw step without `message`")
            step.frame_id = self.get(raw, path, "id", int, required=True)
            data = self.get(raw, path, "data", str, "")
            try:
                step.data = bytes.fromhex(data.replace(":", " "))
            except ValueError:
                self.mistake(path + ("data",), f"data {data!r} is not hex bytes",
                             '`data = "01 02 0a ff"`')
            for key in ("crc", "counter"):
                if key in raw:
                    self.mistake(path + (key,), f"`{key}` needs `message`",
                                 "the counter and CRC are those of a DBC message")
        crc = self.get(raw, path, "crc", (str, int), "good")
        if isinstance(crc, str) and crc not in ("good", "bad"):
            self.mistake(path + ("crc",), f"unknown crc {crc!r}", 'expected "good", "bad" or a '
                         "byte value")
        elif isinstance(crc, int) and not 0 <= crc <= 255:
            self.mistake(path + ("crc",), f"crc = {crc} is not a byte", "0 to 255")
        step.crc = crc
        counter = self.get(raw, path, "counter", (str, int), "next")
        if isinstance(counter, str) and counter not in ("next", "repeat", "jump"):
            self.mistake(path + ("counter",), f"unknown counter {counter!r}",
                         _suggest(counter, ["next", "repeat", "jump"]) + " (or an integer)")
        elif isinstance(counter, int) and not 0 <= counter <= 15:
            self.mistake(path + ("counter",), f"counter = {counter} does not fit the 4-bit "
                         "alive counter", "0 to 15 (15 is never valid)")
        step.counter = counter
        dlc = self.get(raw, path, "dlc", int, None)
        if dlc is not None and not 0 <= dlc <= 64:
            self.mistake(path + ("dlc",), f"dlc {dlc} out of 0..64", "")
        step.dlc = dlc
        for key in ("extended", "remote", "fd", "error_frame"):
            setattr(step, key, self.get(raw, path, key, bool, False))
        if step.frame_id is not None:
            top = 0x1FFFFFFF if step.extended else 0x7FF
            if not 0 <= step.frame_id <= top:
                self.mistake(path + ("id",), f"id {step.frame_id} is not a CAN ID of "
                             f"{29 if step.extended else 11} bits (0 to {top:#x})",
                             "`extended = true` for 29-bit IDs")
        if step.data is not None and len(step.data) > (64 if step.fd else 8):
            self.mistake(path + ("data",), f"{len(step.data)} data bytes do not fit a "
                         f"{'CAN FD' if step.fd else 'classic CAN'} frame",
                         "at most 8 bytes (64 with `fd = true`)")
        is_cmd = step.message == names.COMMAND or (
            step.frame_id is not None and step.frame_id == self._cmd_id())
        step.expect = self.reply_expect(raw.get("expect", {}), path + ("expect",))
        if "expect" not in raw or "reply" not in raw.get("expect", {}):
            # By default a frame sent as a command is answered; anything else is not.
            step.expect.reply = bool(is_cmd) and not (step.remote or step.error_frame)
        if not step.expect.reply and step.expect.expectations:
            self.mistake(path + ("expect",), "expectations on a reply to a frame that gets "
                         "none", "set `reply = true` in `expect` if a result should come")
        return step

    def _cmd_id(self):
        try:
            return self.db.get_message_by_name(names.COMMAND).frame_id
        except KeyError:
            return None

    def step_stream(self, i, line, label, raw, path):
        own = _COMMON_STEP_KEYS + ("rate", "duration", "count", "cylinders", "expect")
        msg = self.message(names.COMMAND, path)
        step = StreamStep(i, line, label)
        step.signals = self.signals(raw, path, msg, own)
        if "Cylinder" in step.signals:
            self.mistake(path + ("Cylinder",), "a stream takes cylinders from `cylinders`",
                         "`cylinders = [1, 2, 3, 4]`")
        step.rate_hz = float(self.get(raw, path, "rate", float, required=True))
        if not 0 < step.rate_hz <= 20000:
            self.mistake(path + ("rate",), f"rate {step.rate_hz:g} commands/s", "0 < rate <= 20000")
            raise _Skip
        if ("count" in raw) == ("duration" in raw):
            self.mistake(path, "a stream needs exactly one of `count` and `duration`",
                         '`duration = "60s"` or `count = 1000`')
            raise _Skip
        if "count" in raw:
            step.count = self.get(raw, path, "count", int, required=True)
        else:
            step.count = int(round(self.duration(raw, path, "duration", required=True)
                                   * step.rate_hz))
        if step.count < 1:
            self.mistake(path, "the stream sends no command", "")
        elif step.count > MAX_COMMANDS:
            self.mistake(path + ("count" if "count" in raw else "duration",),
                         f"the stream sends {step.count} commands, more than the "
                         f"{MAX_COMMANDS} a file may send", "see Limits in docs/scenarios.md")
        cyl = self.get(raw, path, "cylinders", list, [1])
        csig = {s.name: s for s in msg.signals}.get("Cylinder")
        for k, c in enumerate(cyl):
            if csig is not None:
                self.signal_value(csig, c, path + ("cylinders", k))
        if not cyl:
            self.mistake(path + ("cylinders",), "no cylinders", "`cylinders = [1, 2, 3, 4]`")
        step.cylinders = [int(c) for c in cyl if isinstance(c, int)]
        step.expect = self.reply_expect(raw.get("expect", {}), path + ("expect",))
        return step

    def step_expect_message(self, i, line, label, raw, path):
        self.check_keys(raw, path, _COMMON_STEP_KEYS + ("message", "within", "expect"),
                        "an expect_message step")
        name = self.get(raw, path, "message", str, required=True)
        msg = self.message(name, path + ("message",))
        step = ExpectMessageStep(i, line, label, message=name)
        step.within_s = self.duration(raw, path, "within", 1.0, maximum=MAX_WINDOW_S,
                                      limit="the longest window")
        step.expectations = self.message_expectations(msg, raw.get("expect", {}),
                                                      path + ("expect",))
        return step

    def step_count_frames(self, i, line, label, raw, path):
        self.check_keys(raw, path, _COMMON_STEP_KEYS + ("message", "id", "during", "count"),
                        "a count_frames step")
        step = CountFramesStep(i, line, label)
        if ("message" in raw) == ("id" in raw):
            self.mistake(path, "count_frames needs exactly one of `message` and `id`",
                         '`message = "VINJ_Status"`')
            raise _Skip
        if "message" in raw:
            step.message = self.get(raw, path, "message", str)
            step.frame_id = self.message(step.message, path + ("message",)).frame_id
        else:
            step.frame_id = self.get(raw, path, "id", int, required=True)
            if not 0 <= step.frame_id <= 0x1FFFFFFF:
                self.mistake(path + ("id",), f"id {step.frame_id} is not a CAN ID",
                             "0 to 0x1fffffff")
        step.during_s = self.duration(raw, path, "during", required=True,
                                      maximum=MAX_WINDOW_S, limit="the longest window")
        spec = self.get(raw, path, "count", (int, dict), required=True)

        class _Count:  # a unitless integer "signal" for the matcher parser
            name, unit, choices, minimum, maximum = "count", "", None, None, None

        m = self.matcher(_Count, spec, path + ("count",))
        if m is None:
            raise _Skip
        step.count = m
        return step


def scenario_step_commands(step) -> int:
    """Commands ``step`` sends (as ``Scenario.planned_commands`` counts them)."""
    return Scenario("", "", None, None, None, [step]).planned_commands()


def least_duration_s(step, scenario: Scenario) -> float:
    """The least time ``step`` takes to run, in s, from its waits, rates and cycles alone
    (answers take longer); what ``MAX_DURATION_S`` limits."""
    settle = getattr(step, "settle_s", 0.0) or 0.0
    if isinstance(step, WaitStep):
        return step.duration_s
    if isinstance(step, InjectStep):
        return step.interval_s * (step.repeat - 1)
    if isinstance(step, EngineCycleStep):
        firings = step.cycles * len(step.firing_order)
        return 120.0 / step.speed_rpm / max(1, len(step.firing_order)) * firings + (
            scenario.defaults.settle_s if step.set_engine_speed else 0.0)
    if isinstance(step, SweepStep):
        # a settle before each engine-state point; between command points (each from rest)
        return settle * (len(step.values) if step.message == names.ENGINE_STATE
                         else max(0, len(step.values) - 1))
    if isinstance(step, StreamStep):
        return step.count / step.rate_hz
    if isinstance(step, ExpectMessageStep):
        return step.within_s
    if isinstance(step, CountFramesStep):
        return step.during_s
    if isinstance(step, RawStep):
        return step.expect.deadline_s if step.expect.deadline_s is not None else 0.1
    return settle  # engine_state, fault


def parse_text(text: str, source: str = "<scenario>", db=None,
               base_dir: Path | None = None) -> tuple[Scenario | None, list[Mistake]]:
    """Parse and check scenario text; returns the scenario (None if unreadable) and the
    list of mistakes (empty when it may be run)."""
    if db is None:
        db = names.load_database()
    parser = _Parser(text, source, db, base_dir)
    scenario = parser.parse()
    parser.mistakes.sort(key=lambda m: (m.line or 0))
    return scenario, parser.mistakes


def _read(path: Path) -> str:
    """The text of a scenario file; ``ScenarioError`` when it cannot be read or is larger
    than ``MAX_FILE_BYTES`` (checked before reading it)."""
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ScenarioError([Mistake(str(path), None, f"the file has {size} bytes, more "
                                         f"than the {MAX_FILE_BYTES} allowed",
                                         "see Limits in docs/scenarios.md")])
        with path.open(encoding="utf-8") as fh:
            return fh.read(MAX_FILE_BYTES + 1)  # it may have grown since
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError([Mistake(str(path), None, f"cannot read: {exc}", "")]) from None


def check_file(path, db=None) -> list[Mistake]:
    """Every mistake of the scenario file at ``path`` (empty list: it may be run)."""
    path = Path(path)
    try:
        text = _read(path)
    except ScenarioError as exc:
        return exc.mistakes
    return parse_text(text, str(path), db, path.parent)[1]


def load_scenario(path, db=None) -> Scenario:
    """The scenario at ``path``; raises ``ScenarioError`` listing every mistake."""
    path = Path(path)
    text = _read(path)
    scenario, mistakes = parse_text(text, str(path), db, path.parent)
    if mistakes:
        raise ScenarioError(mistakes)
    return scenario
