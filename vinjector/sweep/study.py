"""A study: which injector, which operating points, what scatters and how, how many, which seed.

A study file is TOML (data only: nothing in it runs), checked completely before any work
starts, every mistake with its line, as scenario files are (``vinjector.tomlcheck``). The
format is in docs/sweep.md; in short::

    [study]
    name = "fleet-scatter"
    injector = "paper"              # a preset (vinjector injectors), or ...
    params = "my.toml"              # ... a parameter file (over the preset), or both
    method = "monte-carlo"          # or "sobol"
    injectors = 1000                # sobol: the base sample N (a power of 2)
    seed = 1

    [operating_points]
    energizing_time = "0.2ms:2ms:0.1ms"       # or: [[operating_points.pattern]]
    rail_pressure = ["400bar", "800bar"]

    [scatter]
    nozzle_hole_diameter_m = { distribution = "normal", sigma = "1%", truncate = 3 }
    armature_spring_preload_n = { distribution = "uniform", within = 1.0 }   # absolute, N

Each distribution has a bounded support (uniform: nominal +- within; normal: truncated at
+- ``truncate`` sigmas, default 3) that must lie inside the parameter's allowed range, so no
injector of the study can leave it.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import ndtr, ndtri

from vinjector.errors import UsageError
from vinjector.tomlcheck import LineMap, Mistake, nesting_depth
from vinjector.tomlcheck import suggest as _suggest

MAX_FILE_BYTES = 1_000_000        # as a scenario file; the shipped studies are 1-2 kB
MAX_NESTING = 16                  # arrays and tables inside each other

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

METHODS = ("monte-carlo", "sobol")
DISTRIBUTIONS = ("normal", "uniform")
DEFAULT_TRUNCATE_SIGMA = 3.0
MAX_SHOTS = 10**9
# At most this many scattered parameters get every corner of their joint support checked
# against the parameter set's own consistency rules (2^12 validations, a fraction of a second).
MAX_CORNER_CHECK = 12

_STUDY_KEYS = ("name", "description", "injector", "params", "method", "injectors", "seed")
_OP_KEYS = ("energizing_time", "rail_pressure", "pattern")
_PATTERN_KEYS = ("name", "pulses")
_PULSE_KEYS = ("label", "energizing_time", "dwell")
_SCATTER_KEYS = ("distribution", "sigma", "within", "truncate")


class StudyError(UsageError):
    """A study file has mistakes; ``mistakes`` lists each with its line."""

    def __init__(self, mistakes: list[Mistake]):
        self.mistakes = mistakes
        super().__init__("\n".join(str(m) for m in mistakes))


@dataclass(frozen=True)
class Scatter:
    """How one parameter scatters over the fleet (absolute SI values)."""

    name: str
    distribution: str          # "normal" | "uniform"
    nominal: float             # the base parameter set's value
    width: float               # normal: sigma; uniform: half width
    truncate_sigma: float      # normal: support is nominal +- truncate_sigma * sigma
    relative: float | None     # the width as a fraction of nominal, when written so

    @property
    def low(self) -> float:
        return self.nominal - self.half_support

    @property
    def high(self) -> float:
        return self.nominal + self.half_support

    @property
    def half_support(self) -> float:
        if self.distribution == "uniform":
            return self.width
        return self.width * self.truncate_sigma

    def values(self, u: np.ndarray) -> np.ndarray:
        """The parameter values at unit-interval points ``u`` (the inverse of the
        distribution's CDF): one mapping for Monte Carlo draws and Sobol samples alike."""
        u = np.asarray(u, dtype=float)
        if self.distribution == "uniform":
            return self.low + (self.high - self.low) * u
        k = self.truncate_sigma
        lo, hi = ndtr(-k), ndtr(k)
        z = ndtri(lo + (hi - lo) * u)
        return self.nominal + self.width * np.clip(z, -k, k)

    def describe(self) -> str:
        width = f"{self.relative * 100:g} %" if self.relative is not None else f"{self.width:g}"
        if self.distribution == "uniform":
            return f"uniform +-{width}"
        return f"normal sigma {width}, truncated at +-{self.truncate_sigma:g} sigma"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Pulse:
    label: str
    energizing_time_s: float
    dwell_s: float = 0.0       # gap from the previous pulse's end of energizing


@dataclass(frozen=True)
class Program:
    """What the ECU fires at one operating point: one pulse, or a pattern of pulses."""

    name: str
    pulses: tuple[Pulse, ...]

    @property
    def energizing_time_s(self) -> float:
        """The single pulse's energizing time (grid studies), or the pattern's total."""
        return sum(p.energizing_time_s for p in self.pulses)


@dataclass(frozen=True)
class Study:
    name: str
    description: str
    method: str
    injectors: int                      # Monte Carlo: injectors; Sobol: base sample N
    seed: int
    injector: str                       # the preset the parameters start from
    params_path: str | None
    base: Any                           # InjectorParameters
    scatter: tuple[Scatter, ...]
    rails_pa: tuple[float, ...]
    programs: tuple[Program, ...]
    kind: str                           # "grid" (energizing times) | "patterns"
    source: str = "<study>"

    @property
    def parameter_sets(self) -> int:
        """Parameter sets simulated: the injectors, or the Saltelli sample's rows."""
        if self.method == "sobol":
            return self.injectors * (len(self.scatter) + 2)
        return self.injectors

    @property
    def operating_points(self) -> int:
        return len(self.rails_pa) * len(self.programs)

    @property
    def shots(self) -> int:
        pulses = sum(len(p.pulses) for p in self.programs)
        return self.parameter_sets * len(self.rails_pa) * pulses

    def with_injectors(self, count: int) -> "Study":
        check_count(count, "--injectors", self.method)
        return dataclasses.replace(self, injectors=int(count))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description (written beside the results)."""
        return {
            "name": self.name, "description": self.description, "method": self.method,
            "injectors": self.injectors, "seed": self.seed, "injector": self.injector,
            "params": self.params_path, "kind": self.kind,
            "rail_pressure_pa": list(self.rails_pa),
            "programs": [{"name": p.name, "pulses": [dataclasses.asdict(x) for x in p.pulses]}
                         for p in self.programs],
            "scatter": [s.to_dict() for s in self.scatter],
            "base_parameters": self.base.to_dict(),
            "parameter_sets": self.parameter_sets, "shots": self.shots,
        }


def check_count(count: Any, what: str, method: str) -> None:
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise UsageError(f"{what} {count!r} is not a positive whole number of injectors")
    if method == "sobol" and count & (count - 1):
        raise UsageError(f"{what} {count} is not a power of 2 (Sobol sampling needs the "
                         f"base sample N = 2^k, e.g. {1 << max(0, int(count).bit_length() - 1)})")


def make_study(*, injector: str = "paper", params=None, scatter=(), energizing_time_s=(),
               rail_pressure_pa=(), patterns=None, injectors: int = 100, seed: int = 0,
               method: str = "monte-carlo", name: str = "study",
               description: str = "") -> Study:
    """A study from Python values (the notebook door; files go through ``load_study``).

    ``scatter``: ``{name: {"distribution": "normal", "sigma": "1%"}, ...}`` as in the file;
    ``patterns``: ``[{"name": ..., "pulses": [{"label", "energizing_time", "dwell"}]}]``
    with durations as strings with units or floats in seconds."""
    import tomli_w

    def dur(v):
        return v if isinstance(v, str) else f"{float(v) * 1e6!r}us"

    doc: dict[str, Any] = {"study": {"name": name, "description": description,
                                     "injector": injector, "method": method,
                                     "injectors": injectors, "seed": seed}}
    if params is not None:
        doc["study"]["params"] = str(params)
    ops: dict[str, Any] = {"rail_pressure": [v if isinstance(v, str) else f"{float(v)!r}Pa"
                                             for v in np.atleast_1d(rail_pressure_pa)]}
    if patterns is not None:
        ops["pattern"] = [{"name": p["name"], "pulses": [
            {k: (dur(v) if k != "label" else v) for k, v in pulse.items()}
            for pulse in p["pulses"]]} for p in patterns]
    else:
        ops["energizing_time"] = [dur(v) for v in np.atleast_1d(energizing_time_s)]
    doc["operating_points"] = ops
    if scatter:
        doc["scatter"] = {k: dict(v) for k, v in dict(scatter).items()}
    return parse_study_text(tomli_w.dumps(doc), source=f"<study {name}>")


# -- parsing -------------------------------------------------------------------------------


class _Skip(Exception):
    """A mistake makes the rest of a table meaningless."""


class _Parser:
    def __init__(self, text: str, source: str, base_dir: Path | None):
        self.text, self.source, self.base_dir = text, source, base_dir
        self.mistakes: list[Mistake] = []
        self.lines = LineMap("")

    def mistake(self, path, message: str, hint: str = "") -> None:
        self.mistakes.append(Mistake(self.source, self.lines.line_of(tuple(path)), message,
                                     hint))

    def keys(self, table: dict, path, allowed, what: str) -> None:
        for key in table:
            if key not in allowed:
                self.mistake(path + (key,), f"unknown key {key!r} in {what}",
                             _suggest(key, allowed))

    def table(self, doc: dict, key: str, required: bool) -> dict:
        value = doc.get(key, {})
        if not isinstance(value, dict):
            self.mistake((key,), f"{key} = {value!r} is not a table", f"write [{key}]")
            return {}
        if required and key not in doc:
            self.mistake((), f"no [{key}] table", "see docs/sweep.md for the format")
        return value

    def typed(self, table, path, key, types, default=None, required=False, what=""):
        if key not in table:
            if required:
                self.mistake(path, f"{what or key} is missing", f"add `{key} = ...`")
            return default
        value = table[key]
        if isinstance(value, bool) and bool not in (types if isinstance(types, tuple)
                                                    else (types,)):
            value = object()     # a boolean is not a number here
        if not isinstance(value, types):
            self.mistake(path + (key,), f"{key} = {table[key]!r} is not "
                         f"{_kind(types)}")
            return default
        return value

    def durations(self, value, path, what: str, allow_range: bool) -> list[float]:
        from vinjector.units import parse_duration_s, parse_range

        items = value if isinstance(value, list) else [value]
        out = []
        for k, item in enumerate(items):
            p = path + (k,) if isinstance(value, list) else path
            if not isinstance(item, str):
                self.mistake(p, f"{what} {item!r} has no unit", 'write e.g. "1ms" or "500us"')
                continue
            try:
                if allow_range:
                    out.extend(float(v) for v in parse_range(item, parse_duration_s))
                else:
                    out.append(parse_duration_s(item))
            except ValueError as exc:
                self.mistake(p, f"{what}: {exc}")
        return out

    def pressures(self, value, path) -> list[float]:
        from vinjector.physics.shot import RAIL_PRESSURE_RANGE_PA
        from vinjector.units import parse_pressure_pa, parse_range

        items = value if isinstance(value, list) else [value]
        out = []
        for k, item in enumerate(items):
            p = path + (k,) if isinstance(value, list) else path
            if not isinstance(item, str):
                self.mistake(p, f"rail pressure {item!r} has no unit", 'write e.g. "800bar"')
                continue
            try:
                values = [float(v) for v in parse_range(item, parse_pressure_pa)]
            except ValueError as exc:
                self.mistake(p, f"rail pressure: {exc}")
                continue
            low, high = RAIL_PRESSURE_RANGE_PA
            bad = [v for v in values if not low <= v <= high]
            if bad:
                self.mistake(p, f"rail pressure {bad[0] / 1e5:g} bar is outside the model's "
                             f"range {low / 1e5:g}..{high / 1e5:g} bar")
                continue
            out.extend(values)
        return out

    # -- the tables ---------------------------------------------------------------------

    def parse(self) -> Study | None:
        if len(self.text) > MAX_FILE_BYTES:
            self.mistakes.append(Mistake(self.source, None, f"the file has {len(self.text)} "
                                         f"characters, more than the {MAX_FILE_BYTES} allowed"))
            return None
        try:
            doc = tomllib.loads(self.text)
            too_deep = nesting_depth(doc, MAX_NESTING) > MAX_NESTING
        except RecursionError:  # tomllib recurses once per level of nesting
            too_deep = True
        except tomllib.TOMLDecodeError as exc:
            line = getattr(exc, "lineno", None)
            if line is None:
                import re

                m = re.search(r"line (\d+)", str(exc))
                line = int(m.group(1)) if m else None
            self.mistakes.append(Mistake(self.source, line, f"not valid TOML: {exc}"))
            return None
        if too_deep:
            self.mistakes.append(Mistake(self.source, None, f"arrays and tables nest deeper "
                                         f"than the {MAX_NESTING} levels allowed"))
            return None
        self.lines = LineMap(self.text)
        self.keys(doc, (), ("study", "operating_points", "scatter"), "a study file")
        study = self.table(doc, "study", required=True)
        self.keys(study, ("study",), _STUDY_KEYS, "[study]")
        name = self.typed(study, ("study",), "name", str, default=Path(self.source).stem)
        description = self.typed(study, ("study",), "description", str, default="")
        method = self.typed(study, ("study",), "method", str, default="monte-carlo")
        if method not in METHODS:
            self.mistake(("study", "method"), f"method {method!r} is not known",
                         _suggest(method, METHODS))
            method = "monte-carlo"
        injectors = self.typed(study, ("study",), "injectors", int, required=True,
                               what="the number of injectors (injectors = N)")
        if injectors is not None:
            try:
                check_count(injectors, "injectors =", method)
            except UsageError as exc:
                self.mistake(("study", "injectors"), str(exc))
        seed = self.typed(study, ("study",), "seed", int, required=True,
                          what="the seed (seed = N)")
        if seed is not None and seed < 0:
            self.mistake(("study", "seed"), f"seed = {seed} is negative",
                         "a seed is a whole number >= 0")
        base, preset_name, params_path = self.injector(study)
        rails, programs, kind = self.operating_points(self.table(doc, "operating_points",
                                                                 required=True))
        scatter = self.scatter(self.table(doc, "scatter", required=False), base, method)
        if self.mistakes:
            return None
        return Study(name=name, description=description, method=method,
                     injectors=injectors, seed=seed, injector=preset_name,
                     params_path=params_path, base=base, scatter=scatter,
                     rails_pa=tuple(rails), programs=tuple(programs), kind=kind,
                     source=self.source)

    def injector(self, study: dict):
        from vinjector.physics import InjectorParameters

        preset_name = self.typed(study, ("study",), "injector", str, default="paper")
        params_path = self.typed(study, ("study",), "params", str)
        try:
            base = InjectorParameters.preset(preset_name)
        except ValueError as exc:
            self.mistake(("study", "injector"), str(exc))
            return None, preset_name, params_path
        if params_path is not None:
            path = Path(params_path)
            if not path.is_absolute() and self.base_dir is not None:
                path = self.base_dir / path
            try:
                base = InjectorParameters.from_toml(path, base=base)
            except (OSError, ValueError) as exc:
                self.mistake(("study", "params"), f"params: {exc}")
                return None, preset_name, params_path
            params_path = str(path)
        return base, preset_name, params_path

    def operating_points(self, ops: dict):
        path = ("operating_points",)
        self.keys(ops, path, _OP_KEYS, "[operating_points]")
        rails = []
        if "rail_pressure" not in ops:
            self.mistake(path, "rail_pressure is missing", 'add rail_pressure = ["800bar"]')
        else:
            rails = self.pressures(ops["rail_pressure"], path + ("rail_pressure",))
            if len(set(rails)) != len(rails):
                self.mistake(path + ("rail_pressure",), "a rail pressure is given twice")
            if ops["rail_pressure"] == []:
                self.mistake(path + ("rail_pressure",), "rail_pressure is empty",
                             'rail_pressure = ["800bar"]')
        if ("energizing_time" in ops) == ("pattern" in ops):
            self.mistake(path, "give exactly one of energizing_time and [[...pattern]]",
                         'energizing_time = "0.2ms:2ms:0.1ms" for a grid')
            return rails, [], "grid"
        if "energizing_time" in ops:
            ets = self.durations(ops["energizing_time"], path + ("energizing_time",),
                                 "energizing time", allow_range=True)
            self.energizing_range(ets, path + ("energizing_time",))
            if len(set(ets)) != len(ets):
                self.mistake(path + ("energizing_time",), "an energizing time is given twice")
            if ops["energizing_time"] == []:
                self.mistake(path + ("energizing_time",), "energizing_time is empty",
                             'energizing_time = "0.2ms:2ms:0.1ms"')
            return rails, [Program(f"{et * 1e6:g}us", (Pulse("main", et),)) for et in ets], \
                "grid"
        patterns = ops["pattern"]
        if not isinstance(patterns, list) or not patterns or \
                not all(isinstance(p, dict) for p in patterns):
            self.mistake(path + ("pattern",), "pattern must be an array of tables",
                         "write [[operating_points.pattern]]")
            return rails, [], "patterns"
        programs, names = [], set()
        for i, pat in enumerate(patterns):
            p = path + ("pattern", i)
            self.keys(pat, p, _PATTERN_KEYS, "a pattern")
            name = self.typed(pat, p, "name", str, required=True, what="the pattern's name")
            if name in names:
                self.mistake(p + ("name",), f"pattern name {name!r} is used twice")
            names.add(name)
            pulses = self.typed(pat, p, "pulses", list, required=True,
                                what="the pattern's pulses")
            if not pulses:
                if pulses is not None:
                    self.mistake(p + ("pulses",), "a pattern needs at least one pulse")
                continue
            out, labels = [], set()
            for k, pulse in enumerate(pulses):
                q = p + ("pulses", k)
                if not isinstance(pulse, dict):
                    self.mistake(q, f"pulse {pulse!r} is not a table",
                                 '{ label = "main", energizing_time = "1ms", dwell = "1ms" }')
                    continue
                self.keys(pulse, q, _PULSE_KEYS, "a pulse")
                label = self.typed(pulse, q, "label", str, default=f"pulse{k + 1}")
                if label in labels:
                    self.mistake(q + ("label",), f"pulse label {label!r} is used twice in "
                                 "the pattern")
                labels.add(label)
                if not label.isidentifier():
                    self.mistake(q + ("label",), f"pulse label {label!r} is not a plain name "
                                 "(letters, digits, _)")
                et = self.durations(pulse.get("energizing_time"), q + ("energizing_time",),
                                    "energizing time", allow_range=False) \
                    if "energizing_time" in pulse else []
                if "energizing_time" not in pulse:
                    self.mistake(q, "energizing_time is missing", 'energizing_time = "1ms"')
                self.energizing_range(et, q + ("energizing_time",))
                dwell = [0.0]
                if "dwell" in pulse:
                    dwell = self.durations(pulse["dwell"], q + ("dwell",), "dwell",
                                           allow_range=False)
                    if k == 0:
                        self.mistake(q + ("dwell",), "the first pulse has no dwell (it is "
                                     "the gap after the previous pulse's energizing)")
                    if dwell and dwell[0] < 0:
                        self.mistake(q + ("dwell",), "dwell is negative")
                if et and dwell:
                    out.append(Pulse(label, et[0], dwell[0]))
            programs.append(Program(name, tuple(out)))
        return rails, programs, "patterns"

    def energizing_range(self, values, path) -> None:
        from vinjector.physics.shot import ENERGIZING_TIME_RANGE_S

        low, high = ENERGIZING_TIME_RANGE_S
        for v in values:
            if not low <= v <= high:
                self.mistake(path, f"energizing time {v * 1e6:g} us is outside the model's "
                             f"range {low * 1e3:g}..{high * 1e3:g} ms")
                return

    def scatter(self, table: dict, base, method: str) -> tuple[Scatter, ...]:
        from vinjector.device import SCATTER_PARAMETERS
        from vinjector.physics.parameters import parameter_info
        from vinjector.units import parse_fraction

        info = parameter_info()
        out = []
        for name, spec in table.items():
            path = ("scatter", name)
            if name not in info:
                close = _suggest(name, info)
                self.mistake(path, f"unknown parameter {name!r}",
                             close or "the production tolerances are usually on: "
                             + ", ".join(SCATTER_PARAMETERS))
                continue
            if not isinstance(spec, dict):
                self.mistake(path, f"{name} = {spec!r} is not a table",
                             '{ distribution = "normal", sigma = "1%" }')
                continue
            self.keys(spec, path, _SCATTER_KEYS, f"the scatter of {name}")
            dist = self.typed(spec, path, "distribution", str, required=True,
                              what=f"the distribution of {name}")
            if dist is None:
                continue
            if dist not in DISTRIBUTIONS:
                self.mistake(path + ("distribution",), f"distribution {dist!r} is not known",
                             _suggest(dist, DISTRIBUTIONS))
                continue
            width_key = "sigma" if dist == "normal" else "within"
            other = "within" if dist == "normal" else "sigma"
            if other in spec:
                self.mistake(path + (other,), f"{other} does not apply to a {dist} "
                             f"distribution", f"use {width_key}")
            if width_key not in spec:
                if other in spec:
                    continue
                self.mistake(path, f"{width_key} is missing for the {dist} scatter of {name}",
                             f'{width_key} = "1%" (relative) or a number in the '
                             "parameter's unit (absolute)")
                continue
            nominal = None if base is None else float(getattr(base, name))
            raw = spec[width_key]
            relative = None
            if isinstance(raw, str):
                try:
                    relative = parse_fraction(raw)
                except ValueError as exc:
                    self.mistake(path + (width_key,), str(exc))
                    continue
                if not raw.strip().endswith("%"):
                    self.mistake(path + (width_key,), f"{width_key} = {raw!r}: a relative "
                                 "width is written with %", 'e.g. "1%"; a number without '
                                 "quotes is absolute, in the parameter's unit")
                    continue
                width = None if nominal is None else abs(nominal) * relative
            elif isinstance(raw, (int, float)) and not isinstance(raw, bool):
                width = float(raw)
            else:
                self.mistake(path + (width_key,), f"{width_key} = {raw!r} is not a number or "
                             "a percentage")
                continue
            if not (width is None or (math.isfinite(width) and width > 0)):
                self.mistake(path + (width_key,), f"{width_key} = {raw!r} must be greater "
                             "than zero")
                continue
            truncate = DEFAULT_TRUNCATE_SIGMA
            if "truncate" in spec:
                if dist != "normal":
                    self.mistake(path + ("truncate",), "truncate applies to a normal "
                                 "distribution only (a uniform one is bounded)")
                t = self.typed(spec, path, "truncate", (int, float))
                if t is not None and not (0 < t <= 8):
                    self.mistake(path + ("truncate",), f"truncate = {t!r} sigmas is outside "
                                 "0 < truncate <= 8")
                elif t is not None:
                    truncate = float(t)
            if nominal is None:
                continue
            s = Scatter(name, dist, nominal, width, truncate, relative)
            low, high = info[name]["range"]
            if s.low < low or s.high > high:
                self.mistake(path, f"the {s.describe()} scatter of {name} spans "
                             f"{s.low:g}..{s.high:g}, leaving the parameter's range "
                             f"[{low:g}, {high:g}]", "narrow it" + (
                                 " or truncate it at fewer sigmas" if dist == "normal" else ""))
                continue
            out.append(s)
        if method == "sobol" and not out and not self.mistakes:
            self.mistake(("study", "method"), "a Sobol study needs at least one scattered "
                         "parameter", "add a [scatter] table")
        if out and base is not None and not self.mistakes:
            self.corners(out, base)
        return tuple(out)

    def corners(self, scatter: list[Scatter], base) -> None:
        """Each value is in range; also check that the extremes together keep the set
        consistent (e.g. needle seat smaller than needle guide)."""
        for corner in itertools.islice(itertools.product((0, 1), repeat=len(scatter)),
                                       1 << min(len(scatter), MAX_CORNER_CHECK)):
            changes = {s.name: (s.low, s.high)[c] for s, c in zip(scatter, corner)}
            try:
                base.replace(**changes).validate()
            except ValueError as exc:
                first = next(iter(changes))
                self.mistake(("scatter", first), f"the scatter leaves the parameter set's "
                             f"rules at one of its extremes: {exc}", "narrow the scatter")
                return


def _kind(types) -> str:
    types = types if isinstance(types, tuple) else (types,)
    names = {str: "a string", int: "a whole number", float: "a number", list: "an array",
             dict: "a table"}
    return " or ".join(names.get(t, t.__name__) for t in types)


def parse_study_text(text: str, source: str = "<study>", base_dir: Path | None = None
                     ) -> Study:
    parser = _Parser(text, source, base_dir)
    study = parser.parse()
    if parser.mistakes:
        parser.mistakes.sort(key=lambda m: m.line or 0)
        raise StudyError(parser.mistakes)
    return study


def check_study_text(text: str, source: str = "<study>", base_dir: Path | None = None
                     ) -> list[Mistake]:
    """Every mistake of a study text (empty: it may be run)."""
    try:
        parse_study_text(text, source, base_dir)
    except StudyError as exc:
        return exc.mistakes
    return []


def load_study(path) -> Study:
    """The study at ``path``; raises ``StudyError`` (a ``ValueError``) listing every mistake."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise StudyError([Mistake(str(path), None, f"the file has {size} bytes, more "
                                      f"than the {MAX_FILE_BYTES} allowed")])
        with path.open(encoding="utf-8") as fh:
            text = fh.read(MAX_FILE_BYTES + 1)   # it may have grown since
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyError([Mistake(str(path), None, f"cannot read: {exc}")]) from None
    return parse_study_text(text, str(path), path.parent)


def grid_study(params, energizing_time_s, rail_pressure_pa, name: str = "map",
               injector: str = "paper") -> Study:
    """One injector (``params``, nothing scattered) over a grid: ``vinjector map``'s study.
    The values are taken as they are (exact floats), checked against the model's range."""
    from vinjector.physics.shot import ENERGIZING_TIME_RANGE_S, RAIL_PRESSURE_RANGE_PA

    ets = [float(v) for v in np.atleast_1d(energizing_time_s)]
    rails = [float(v) for v in np.atleast_1d(rail_pressure_pa)]
    for values, (low, high), what, scale, unit in (
            (ets, ENERGIZING_TIME_RANGE_S, "energizing time", 1e3, "ms"),
            (rails, RAIL_PRESSURE_RANGE_PA, "rail pressure", 1e-5, "bar")):
        for v in values:
            if not low <= v <= high:
                raise UsageError(f"{what} {v * scale:g} {unit} is outside the model's range "
                                 f"{low * scale:g}..{high * scale:g} {unit}")
    return Study(name=name, description="", method="monte-carlo", injectors=1, seed=0,
                 injector=injector, params_path=None, base=params, scatter=(),
                 rails_pa=tuple(rails),
                 programs=tuple(Program(f"{et * 1e6:g}us", (Pulse("main", et),))
                                for et in ets), kind="grid")
