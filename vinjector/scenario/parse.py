"""Read a scenario file into typed steps, reporting every mistake with its line and a hint.

A file is read with ``tomllib`` (data only: nothing in it is executed) and then checked
completely: unknown keys and step kinds, wrong types, values without units, unknown message
and signal names (against the DBC), unknown choice names, values outside the DBC's range.
``load_scenario`` raises ``ScenarioError`` listing every mistake; nothing is sent then.
This module reads the document ([scenario], [device], [defaults], the file's limits); each
step is read by its kind (``vinjector.scenario.steps``), through the ``Checker`` they share.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from vinjector.errors import UsageError
from vinjector.scenario import dbc as names
from vinjector.scenario.model import Defaults, DeviceSpec, Scenario
from vinjector.scenario.steps import KINDS, STEP_KINDS
from vinjector.scenario.steps.checks import (  # the limits: re-exported, docs/scenarios.md
    MAX_COMMANDS,
    MAX_DEADLINE_S,
    MAX_DURATION_S,
    MAX_WINDOW_S,
    Checker,
    Skip,
    physical_choices,
    seconds_text,
)
from vinjector.scenario.steps.engine_state import CYCLE_RANGE_S
from vinjector.scenario.steps.inject import MAX_REPEAT
from vinjector.scenario.steps.sweep import MAX_SWEEP_VALUES, TRENDS
from vinjector.tomlcheck import LineMap, Mistake, nesting_depth
from vinjector.tomlcheck import suggest as _suggest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

# Limits on what a file may ask for (docs/scenarios.md, "Limits"): generous for real tests,
# refused with a mistake that names the limit rather than a run that never ends or a check
# that eats the machine's memory. These two are the file's; the steps' are in their modules.
MAX_FILE_BYTES = 1_000_000        # the shipped scenarios are 1-5 kB
MAX_NESTING = 16                  # arrays and tables inside each other

__all__ = [
    "CYCLE_RANGE_S", "MAX_COMMANDS", "MAX_DEADLINE_S", "MAX_DURATION_S", "MAX_FILE_BYTES",
    "MAX_NESTING", "MAX_REPEAT", "MAX_SWEEP_VALUES", "MAX_WINDOW_S", "STEP_KINDS", "TRENDS",
    "Mistake", "ScenarioError", "check_file", "least_duration_s", "load_scenario",
    "parse_text", "physical_choices", "scenario_step_commands",
]


class ScenarioError(UsageError):
    """A scenario file has mistakes; ``mistakes`` lists each with its line."""

    def __init__(self, mistakes: list[Mistake]):
        self.mistakes = mistakes
        super().__init__("\n".join(str(m) for m in mistakes))


class _Parser(Checker):
    """The whole document; each step goes to its kind's ``parse`` (``steps.KINDS``)."""

    def __init__(self, text: str, source: str, db, base_dir: Path | None):
        super().__init__(source, db)
        self.base_dir = base_dir
        self.text = text
        self.doc: dict = {}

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
        except Skip:
            pass
        try:
            description = self.get(head, ("scenario",), "description", str, "")
        except Skip:
            pass
        device = self.device(doc.get("device", {}))
        defaults = self.defaults(doc.get("defaults", {}))
        self.defaults_ = defaults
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
                         f"{seconds_text(MAX_DURATION_S)} allowed",
                         "see Limits in docs/scenarios.md")

    def device(self, table) -> DeviceSpec:
        path = ("device",)
        spec = DeviceSpec()
        if not isinstance(table, dict):
            self.mistake(path, "`device` must be a table", "`[device]`")
            return spec
        self.check_keys(table, path, ("mode", "injectors", "injector", "timing", "params",
                                      "tolerance", "seed", "clock", "service_time",
                                      "shot_memo"),
                        "[device]")
        try:
            spec.mode = self.get(table, path, "mode", str, "in-process")
            if spec.mode not in ("in-process", "external"):
                self.mistake(path + ("mode",), f"unknown device mode {spec.mode!r}",
                             _suggest(spec.mode, ["in-process", "external"]))
        except Skip:
            pass
        try:
            spec.injectors = self.get(table, path, "injectors", int, 4)
            if not 1 <= spec.injectors <= 8:
                self.mistake(path + ("injectors",), f"injectors = {spec.injectors}", "1 to 8")
        except Skip:
            pass
        try:
            spec.timing = self.get(table, path, "timing", str, None)
            if spec.timing is not None and spec.timing not in ("immediate", "realtime"):
                self.mistake(path + ("timing",), f"unknown timing {spec.timing!r}",
                             _suggest(spec.timing, ["immediate", "realtime"]))
        except Skip:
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
        except Skip:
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
        except Skip:
            pass
        try:
            tol = self.get(table, path, "tolerance", (str, float), None)
            if tol is not None:
                spec.tolerance = self._fraction(tol, path + ("tolerance",))
                if spec.tolerance is not None and not 0 <= spec.tolerance <= 0.2:
                    self.mistake(path + ("tolerance",), f"tolerance = {tol!r} is outside "
                                 "0 to 20 %", 'e.g. `tolerance = "2%"`')
        except Skip:
            pass
        try:
            spec.seed = self.get(table, path, "seed", int, None)
            if spec.seed is not None and spec.seed < 0:
                self.mistake(path + ("seed",), f"seed = {spec.seed} is negative", "a seed is >= 0")
        except Skip:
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
        except Skip:
            pass
        try:
            spec.service_time_s = self.duration(table, path, "service_time", None,
                                                maximum=1.0, limit="the longest service time")
        except Skip:
            pass
        try:
            spec.shot_memo = self.get(table, path, "shot_memo", int, None)
            if spec.shot_memo is not None and not 0 <= spec.shot_memo <= 100_000:
                self.mistake(path + ("shot_memo",), f"shot_memo = {spec.shot_memo} is outside "
                             "0 to 100000 shots", "0 (keep none) to 100000; default 128")
                spec.shot_memo = None
        except Skip:
            pass
        if spec.mode == "external":
            for key in ("injectors", "injector", "timing", "params", "tolerance", "seed",
                        "service_time", "shot_memo"):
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
        except Skip:
            pass
        try:
            out.settle_s = self.duration(table, path, "settle", out.settle_s)
        except Skip:
            pass
        return out

    def step(self, i: int, raw):
        path = ("steps", i)
        if not isinstance(raw, dict):
            self.mistake(path, "a step must be a table", "write `[[steps]]`")
            return None
        if "kind" not in raw:
            self.mistake(path, "step without `kind`", "expected one of: " + ", ".join(KINDS))
            return None
        kind = raw["kind"]
        if not isinstance(kind, str) or kind not in KINDS:
            self.mistake(path + ("kind",), f"unknown step kind {kind!r}",
                         _suggest(kind, list(KINDS)))
            return None
        label = raw.get("label", "")
        if not isinstance(label, str):
            self.mistake(path + ("label",), "`label` must be a string", '`label = "4 ms"`')
            label = ""
        line = self.line(path)
        before = len(self.mistakes)
        only_on = self.only_on(raw, path)
        try:
            step = KINDS[kind].parse(self, i, line, label or kind, raw, path)
        except Skip:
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
        if label and KINDS[kind].single_reply(raw):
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


def scenario_step_commands(step) -> int:
    """Commands ``step`` sends (as ``Scenario.planned_commands`` counts them)."""
    return KINDS[step.kind].commands(step)


def least_duration_s(step, scenario: Scenario) -> float:
    """The least time ``step`` takes to run, in s, from its waits, rates and cycles alone
    (answers take longer); what ``MAX_DURATION_S`` limits."""
    return KINDS[step.kind].least_duration_s(step, scenario)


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
