"""The injector's parameter set: data with a unit in every name and a source for every value.

The seed paper (Shamdani et al. 2006) prints its equations but no numbers, so each default
carries where it came from:

- ``paper``: read from the paper's text or figures;
- ``source``: a public source (named in the text);
- ``literature``: a typical value for Bosch-type solenoid injectors;
- ``calibrated``: fitted to the paper's Table 1 (measured column) by ``vinjector calibrate``.

The dataclass defaults are the uncalibrated starting set; ``default_parameters()`` returns
the calibrated ``paper`` preset shipped in ``vinjector/data/presets/paper.toml``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from vinjector.physics.presets import check_preset_name, preset_file, preset_info, preset_names
from vinjector.tomlcheck import LineMap


def _p(value: float, source: str, description: str, low: float, high: float) -> Any:
    return field(
        default=value,
        metadata={"source": source, "description": description, "range": (low, high)},
    )


@dataclass(frozen=True)
class InjectorParameters:
    """Every number the model uses, in SI units (the unit is in the name).

    Instances are immutable; use ``replace(name=value)`` for a modified copy.
    """

    # --- electrical drive and solenoid circuit (paper eqs. 2-5) ---
    supply_voltage_v: float = _p(
        15.0, "paper: 15 V DC control pulses", "drive voltage during energizing", 0.0, 400.0)
    coil_resistance_20c_ohm: float = _p(
        0.37, "source: typical Bosch CRI coil resistance at 20 C",
        "coil resistance at 20 C (follows coil temperature)", 1e-3, 100.0)
    series_resistance_ohm: float = _p(
        0.83, "prototype: with the coil, the 1.2 ohm circuit total of parameters.md",
        "driver and harness resistance in series with the coil (temperature independent)",
        0.0, 100.0)
    coil_temperature_coefficient_per_k: float = _p(
        0.00393, "source: copper, R(T) = R20 (1 + 0.00393 (T - 20 C))",
        "temperature coefficient of the coil resistance", 0.0, 0.01)
    coil_temperature_c: float = _p(
        20.0, "literature: bench test at room temperature",
        "coil temperature (the paper's Ts)", -40.0, 200.0)
    coil_inductance_h: float = _p(
        0.30e-3, "literature: 0.2-0.4 mH", "coil inductance (constant, as the paper assumes)",
        1e-6, 0.1)
    force_constant_n_per_a: float = _p(
        3.3, "prototype: reproduced Table 1 in a throw-away RK4 prototype (parameters.md)",
        "solenoid force constant Kf at the closed (seated) armature position", 0.0, 100.0)
    force_map_c1: float = _p(
        0.25, "literature: force rises as the air gap closes",
        "force map F(x, i) = Kf i (1 + c1 s + c2 s^2 + c3 s^3 + c4 s^4), s = x / stroke", -5, 5)
    force_map_c2: float = _p(0.15, "literature", "force map coefficient c2", -5.0, 5.0)
    force_map_c3: float = _p(0.05, "literature", "force map coefficient c3", -5.0, 5.0)
    force_map_c4: float = _p(0.05, "literature", "force map coefficient c4", -5.0, 5.0)

    # --- peak-and-hold drive (off by default: the paper drives a plain voltage pulse) ---
    drive_peak_current_a: float = _p(
        0.0, "paper: none (its pulse is a plain 15 V square); 18-20 A in real engines "
        "(parameters.md)", "peak-and-hold drive: the boost runs until this current and the "
        "driver holds it until drive_peak_time_s; 0 = the paper's square voltage pulse",
        0.0, 100.0)
    drive_boost_voltage_v: float = _p(
        65.0, "source: parameters.md, Bosch boosters 50-100 V",
        "peak-and-hold: voltage of the boost that pulls the current in", 0.0, 400.0)
    drive_peak_time_s: float = _p(
        0.4e-3, "source: parameters.md, the peak lasts roughly 0.3-0.5 ms",
        "peak-and-hold: from the start of energizing until the drive falls to the hold "
        "current", 0.0, 20e-3)
    drive_hold_current_a: float = _p(
        12.5, "source: parameters.md, 12-13 A held by chopping",
        "peak-and-hold: current held from drive_peak_time_s to the end of energizing (the "
        "supply voltage raises it, the clamp lowers it)", 0.0, 100.0)
    drive_clamp_voltage_v: float = _p(
        65.0, "literature: fast discharge into the boost capacitor (the boost voltage)",
        "peak-and-hold: reverse voltage that brings the current down to the hold level and to "
        "zero at the end of energizing", 0.0, 400.0)
    drive_drop_clamp_fraction: float = _p(
        1.0, "literature: drivers fall from peak to hold by fast decay (1) or by "
        "freewheeling (near 0)",
        "peak-and-hold: fraction of the clamp voltage across the coil while its current falls "
        "from the peak to the hold level (the end of energizing always clamps fully)",
        0.0, 1.0)

    # --- armature / solenoid plunger (paper eq. 6) ---
    armature_mass_kg: float = _p(4e-3, "literature: 2-5 g", "armature mass m1", 1e-5, 1.0)
    armature_stroke_m: float = _p(
        0.5e-3, "paper: Fig. 4 (real Bosch strokes are 0.03-0.06 mm)",
        "maximum armature lift xmax", 1e-6, 5e-3)
    armature_spring_rate_n_per_m: float = _p(
        20e3, "prototype: reproduced Table 1 in a throw-away RK4 prototype (parameters.md)", "armature spring rate k1", 0.0, 1e7)
    armature_spring_preload_n: float = _p(
        20.0, "prototype: reproduced Table 1 in a throw-away RK4 prototype (parameters.md)",
        "armature spring force with the armature seated (k1 x0)", 0.0, 1e3)
    armature_damping_n_s_per_m: float = _p(
        0.16, "paper: friction coefficient 0.16, read as viscous N s/m",
        "armature viscous friction f1", 0.0, 1e3)

    # --- impacts on seats and stops (docs/model.md, "Impacts") ---
    armature_seat_restitution_coefficient: float = _p(
        0.0, "paper: inelastic stops (0); steel on steel through a fuel film 0.1-0.5 "
        "(literature)", "armature rebound speed / impact speed on its seat (the control "
        "valve closing); 0 = the body stays where it lands", 0.0, 0.95)
    armature_stop_restitution_coefficient: float = _p(
        0.0, "paper: inelastic stops (0)", "armature rebound speed / impact speed on its "
        "lift stop", 0.0, 0.95)
    needle_seat_restitution_coefficient: float = _p(
        0.0, "paper: inelastic stops (0)", "needle rebound speed / impact speed on the "
        "nozzle seat", 0.0, 0.95)
    needle_stop_restitution_coefficient: float = _p(
        0.0, "paper: inelastic stops (0)", "needle rebound speed / impact speed on its lift "
        "stop", 0.0, 0.95)
    impact_rest_velocity_m_per_s: float = _p(
        0.02, "numerics: below this impact speed a rebound is shorter than the integrator "
        "resolves (0.02 m/s at 0.5 g and 20 N: 1 nm, 1 us); such a body sticks",
        "impact speed below which a body stays on its stop instead of rebounding (bounds "
        "the number of bounces)", 1e-4, 10.0)

    # --- working chamber and its orifices (paper eq. 7) ---
    inlet_orifice_diameter_m: float = _p(
        0.22e-3, "prototype: parameters.md starting set (real 'Z' orifice 0.20-0.25 mm)",
        "inlet orifice S0 (rail to working chamber)", 1e-5, 2e-3)
    inlet_flow_coefficient: float = _p(0.6, "paper: 0.6 for all flows", "K0", 0.01, 1.0)
    outlet_orifice_diameter_m: float = _p(
        0.40e-3, "prototype: parameters.md starting set (real 'A' orifice 0.25-0.30 mm)",
        "outlet orifice S1 (working chamber to return), opened by the armature", 1e-5, 2e-3)
    outlet_flow_coefficient: float = _p(0.6, "paper: 0.6 for all flows", "K1", 0.01, 1.0)
    valve_seat_diameter_m: float = _p(
        0.30e-3, "literature: ball-valve seat of Bosch CRI control valves, 0.25-0.35 mm",
        "seat the working-chamber pressure pushes the armature's valve ball off "
        "(hydraulic force area)", 1e-5, 2e-3)
    valve_curtain_flow_coefficient: float = _p(
        0.0, "paper: 0, the outlet opens in proportion to x / x_max (its assumption)",
        "ball-seat control valve: flow coefficient of the seat curtain pi d_seat x, the "
        "outlet's flow area until it exceeds the outlet orifice's (then the orifice limits); "
        "0 = the paper's law K1 S1 x / x_max", 0.0, 1.0)
    chamber_dead_volume_m3: float = _p(
        20e-9, "literature: 10-30 mm^3", "working-chamber volume with the needle seated",
        1e-10, 1e-5)
    return_pressure_pa: float = _p(
        1e5, "literature: return line at about atmospheric", "return pressure PR", 0.0, 1e7)

    # --- needle and control piston (paper eq. 8) ---
    needle_mass_kg: float = _p(
        4e-3, "literature: 4-7 g", "needle plus control piston mass m2", 1e-5, 1.0)
    control_piston_diameter_m: float = _p(
        4.3e-3, "literature", "control piston diameter dp (its area S2 faces the working chamber)",
        1e-4, 2e-2)
    needle_guide_diameter_m: float = _p(
        4.0e-3, "literature", "needle guide diameter (rail pressure acts on this area)",
        1e-4, 2e-2)
    needle_seat_diameter_m: float = _p(
        2.0e-3, "literature", "needle seat diameter (sac pressure acts on this area)",
        1e-4, 2e-2)
    needle_seat_half_angle_deg: float = _p(
        30.0, "literature: 60 degree seat cone", "half angle of the needle seat cone",
        1.0, 89.0)
    needle_spring_rate_n_per_m: float = _p(
        40e3, "literature", "needle spring rate k2", 0.0, 1e7)
    needle_spring_preload_n: float = _p(
        30.0, "literature", "needle spring force with the needle seated (k2 y0)", 0.0, 1e3)
    needle_stroke_m: float = _p(
        0.22e-3, "paper: Fig. 6", "maximum needle lift Ymax", 1e-6, 2e-3)
    needle_damping_n_s_per_m: float = _p(
        0.16, "paper: friction coefficient 0.16, read as viscous N s/m",
        "needle viscous friction f2", 0.0, 1e4)

    # --- nozzle (paper eqs. 9-10) ---
    nozzle_flow_coefficient: float = _p(0.6, "paper: 0.6 for all flows", "KI", 0.01, 1.0)
    nozzle_hole_count: float = _p(6.0, "prototype: parameters.md starting set", "number of spray holes",
                                  1.0, 20.0)
    nozzle_hole_diameter_m: float = _p(
        0.185e-3, "prototype: parameters.md starting set", "spray hole diameter", 1e-5, 1e-3)
    nozzle_back_pressure_pa: float = _p(
        1e5, "literature: bench injection into a vessel at atmospheric pressure",
        "pressure the nozzle sprays into", 0.0, 2e7)

    # --- fuel (diesel) ---
    bulk_modulus_c0_pa: float = _p(
        1572e6, "source: diesel table, CUMCM 2019 problem A",
        "beta(P) = c0 + c1 P + c2 P^2", 1e8, 1e10)
    bulk_modulus_c1: float = _p(3.077, "source: CUMCM 2019 problem A",
                                "bulk modulus pressure coefficient (Pa/Pa)", 0.0, 50.0)
    bulk_modulus_c2_per_pa: float = _p(0.02893e-6, "source: CUMCM 2019 problem A",
                                       "bulk modulus quadratic coefficient (1/Pa)", 0.0, 1e-6)
    density_c0_kg_per_m3: float = _p(
        804.05, "source: 2nd-order fit of the CUMCM 2019 table (paper asks for 2nd order)",
        "rho(P) = c0 + c1 P + c2 P^2 at the reference temperature", 500.0, 1200.0)
    density_c1_kg_per_m3_pa: float = _p(0.5260e-6, "source: fit of CUMCM 2019 table",
                                        "density pressure coefficient", 0.0, 1e-5)
    density_c2_kg_per_m3_pa2: float = _p(-6.71e-4 * 1e-12, "source: fit of CUMCM 2019 table",
                                         "density quadratic coefficient", -1e-15, 1e-15)
    fuel_reference_temperature_c: float = _p(
        40.0, "literature: ISO 4113 test oil is conditioned to 40 C on injector benches",
        "temperature at which the density polynomial holds", -40.0, 150.0)
    fuel_thermal_expansion_per_k: float = _p(
        8.0e-4, "literature: diesel 7-9e-4 1/K",
        "relative density change per kelvin away from the reference temperature", 0.0, 3e-3)

    # --- numerics of the model (not physical properties) ---
    fast_solver_relative_tolerance_fraction: float = _p(
        1e-5, "numerics: the fast solver's relative error per step; 1e-5 holds it within "
        "0.1 % of the reference solver on the paper's injector",
        "relative tolerance of the fast solver (a steep ballistic region needs a tighter one)",
        1e-9, 1e-3)
    orifice_transition_pressure_pa: float = _p(
        1e5, "numerics: regularises the orifice law's infinite slope at zero pressure drop "
        "(parameters.md pitfall 1)", "pressure drop below which orifice flow turns linear",
        1.0, 1e7)

    # ------------------------------------------------------------------------------
    def replace(self, **changes: float) -> "InjectorParameters":
        unknown = set(changes) - set(parameter_names())
        if unknown:
            raise ValueError(_unknown_message(sorted(unknown)))
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, values: dict[str, Any], base: "InjectorParameters | None" = None
                  ) -> "InjectorParameters":
        """A parameter set from ``name -> value``; names not given keep ``base``'s value."""
        base = base if base is not None else cls()
        unknown = sorted(set(values) - set(parameter_names()))
        if unknown:
            raise ValueError(_unknown_message(unknown))
        converted = {}
        for name, value in values.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"parameter {name} = {value!r} is not a number")
            converted[name] = float(value)
        params = dataclasses.replace(base, **converted)
        params.validate()
        return params

    def validate(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            low, high = f.metadata["range"]
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ValueError(f"parameter {f.name} = {value!r} is not a finite number")
            if not low <= value <= high:
                raise ValueError(
                    f"parameter {f.name} = {value:g} is outside the allowed range "
                    f"[{low:g}, {high:g}]")
        if self.needle_seat_diameter_m >= self.needle_guide_diameter_m:
            raise ValueError(
                f"needle_seat_diameter_m = {self.needle_seat_diameter_m:g} must be smaller "
                f"than needle_guide_diameter_m = {self.needle_guide_diameter_m:g}")

    # --- TOML ---------------------------------------------------------------------
    @classmethod
    def from_toml(cls, path: str | Path, base: "InjectorParameters | None" = None
                  ) -> "InjectorParameters":
        """Read ``[parameters]`` (``name = value``) over ``base``; ``[sources]`` is read and
        checked too (``name = "where the value comes from"``). A top-level
        ``preset = "NAME"`` starts from that preset instead of ``base``; ``[injector]`` (a
        preset's description) and ``[meta]`` are free text. A mistake is refused with the
        file's name and the line of the key."""
        return read_parameter_file(path).parameters(base if base is not None else cls())

    @classmethod
    def preset(cls, name: str) -> "InjectorParameters":
        """A named injector preset (``vinjector injectors`` lists them)."""
        return preset_parameters(name)

    def to_toml(self, path: str | Path, sources: dict[str, str] | None = None,
                meta: dict[str, str] | None = None,
                injector: dict[str, Any] | None = None) -> None:
        import tomli_w

        doc: dict[str, Any] = {}
        if injector:
            doc["injector"] = dict(injector)
        if meta:
            doc["meta"] = dict(meta)
        doc["parameters"] = self.to_dict()
        all_sources = parameter_sources()
        all_sources.update(sources or {})
        doc["sources"] = all_sources
        Path(path).write_text(tomli_w.dumps(doc))


def parameter_names() -> list[str]:
    return [f.name for f in dataclasses.fields(InjectorParameters)]


def parameter_sources() -> dict[str, str]:
    return {f.name: f.metadata["source"] for f in dataclasses.fields(InjectorParameters)}


def parameter_info() -> dict[str, dict[str, Any]]:
    """name -> {default, source, description, range} for documentation and tests."""
    return {
        f.name: {
            "default": f.default,
            "source": f.metadata["source"],
            "description": f.metadata["description"],
            "range": f.metadata["range"],
        }
        for f in dataclasses.fields(InjectorParameters)
    }


def _unknown_message(names: list[str]) -> str:
    import difflib

    parts = []
    for name in names:
        close = difflib.get_close_matches(name, parameter_names(), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        parts.append(f"{name!r}{hint}")
    return f"unknown parameter name {', '.join(parts)}; see docs/parameters.md for the names"


def _value_problem(name: str, value: Any) -> str | None:
    """What is wrong with ``value`` for parameter ``name`` on its own (None: nothing)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"parameter {name} = {value!r} is not a number"
    if not math.isfinite(value):
        return f"parameter {name} = {value!r} is not a finite number"
    low, high = _RANGES[name]
    if not low <= value <= high:
        return f"parameter {name} = {value:g} is outside the allowed range [{low:g}, {high:g}]"
    return None


TOML_TABLES = ("meta", "injector", "parameters", "sources")
MAX_TOML_BYTES = 1_000_000  # of a parameter file
DEFAULT_PRESET = "paper"
_RANGES = {f.name: f.metadata["range"] for f in dataclasses.fields(InjectorParameters)}


# --- parameter files: the one reader ----------------------------------------------------


@dataclass(frozen=True)
class ParameterFile:
    """A parameter file read and checked: ``where`` names it in messages (its path, or the
    preset it is), ``doc`` is its TOML document, ``text`` the text (for line numbers)."""

    where: str
    doc: dict[str, Any]
    text: str

    @property
    def preset(self) -> str | None:
        """The preset the file starts from (its ``preset = "NAME"``), or None."""
        return self.doc.get("preset")

    def parameters(self, base: InjectorParameters) -> InjectorParameters:
        """Its ``[parameters]`` over its own preset, or over ``base`` if it names none."""
        if self.preset is not None:
            base = preset_parameters(self.preset)
        values = self.doc.get("parameters", {})
        try:
            return InjectorParameters.from_dict(values, base=base)
        except ValueError as exc:   # a rule between parameters (each value is checked)
            raise ValueError(f"{self.where}: {exc}") from None

    def _error(self, key_path: tuple, message: str) -> ValueError:
        line = LineMap(self.text).line_of(key_path)
        return ValueError(f"{self.where}:{line}: {message}" if line
                          else f"{self.where}: {message}")

    def _check(self, may_name_preset: bool = True) -> "ParameterFile":
        doc = self.doc
        unknown_keys = sorted(set(doc) - set(TOML_TABLES) - {"preset"})
        if unknown_keys:
            raise self._error(
                (unknown_keys[0],),
                f"unknown table(s) {', '.join(unknown_keys)}; expected preset = \"NAME\", "
                "[meta], [injector], [parameters], [sources]")
        for table in TOML_TABLES:
            if not isinstance(doc.get(table, {}), dict):
                raise self._error((table,), f"{table} = {doc[table]!r} is not a table; "
                                  f"expected [{table}] with name = value lines")
        if "preset" in doc:
            if not may_name_preset:
                raise self._error(("preset",), "a preset does not start from another preset")
            if not isinstance(doc["preset"], str):
                raise self._error(("preset",),
                                  f"preset = {doc['preset']!r} is not a preset name")
            try:
                check_preset_name(doc["preset"])
            except ValueError as exc:
                raise self._error(("preset",), str(exc)) from None
        for table in ("parameters", "sources"):
            unknown = sorted(set(doc.get(table, {})) - set(parameter_names()))
            if unknown:
                raise self._error((table, unknown[0]),
                                  f"[{table}] {_unknown_message(unknown)}")
        for name, value in doc.get("parameters", {}).items():
            problem = _value_problem(name, value)
            if problem:
                raise self._error(("parameters", name), problem)
        for name, value in doc.get("sources", {}).items():
            if not isinstance(value, str):
                raise self._error(("sources", name), f"[sources] {name} = {value!r} is not "
                                  "a string; a source says where the value comes from, e.g. "
                                  "\"literature: 0.2-0.4 mH\"")
        return self


def read_parameter_file(path: str | os.PathLike) -> ParameterFile:
    """Read and check the parameter file ``path``: at most ``MAX_TOML_BYTES``, UTF-8 TOML,
    only the known tables, known names, numbers within their ranges, sources as strings, a
    ``preset`` that exists. Each mistake is a ``ValueError`` naming the file and its line."""
    path = Path(path)
    with path.open("rb") as fh:
        # A parameter file is a few kB; a huge one is a mistake (and slow to parse).
        # Read no more than that: /dev/zero has size 0 and no end.
        data = fh.read(MAX_TOML_BYTES + 1)
        if len(data) > MAX_TOML_BYTES:
            size = max(len(data), os.fstat(fh.fileno()).st_size)
            raise ValueError(f"{path}: {size} bytes or more, more than the "
                             f"{MAX_TOML_BYTES} a parameter file may have")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not valid TOML: not UTF-8 text") from None
    return _parse(str(path), text)._check()


def _parse(where: str, text: str) -> ParameterFile:
    try:
        doc = tomllib.loads(text)
    except RecursionError:  # tomllib recurses once per level of nesting
        raise ValueError(f"{where}: not valid TOML: nested too deeply") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{where}: not valid TOML: {exc}") from None
    return ParameterFile(where, doc, text)


def load_parameters(path: str | os.PathLike | None = None, injector: str | None = None,
                    *, default: str = DEFAULT_PRESET) -> InjectorParameters:
    """The parameter set a run uses: the preset ``injector`` (None: the preset ``default``)
    with the parameter file ``path`` read over it (over its own ``preset = "NAME"`` if it
    names one; an ``injector`` naming another preset than the file's is a ``ValueError``).
    What the CLI's ``--injector``/``--params`` and the device's ``injector``/``params``
    mean; the one place that reads them."""
    base = preset_parameters(default if injector is None else injector)
    if path is None:
        return base
    file = read_parameter_file(path)
    if injector is not None and file.preset is not None and file.preset != injector:
        # Either would be a guess: the file's values were written over its own preset.
        raise file._error(("preset",), (
            f"the file starts from preset = {file.preset!r}, but the injector asked for is "
            f"{injector!r}; name one of them, or the same preset in both"))
    return file.parameters(base)


_PRESETS: dict[str, InjectorParameters] = {}


def preset_parameters(name: str) -> InjectorParameters:
    """The named preset's parameter set (cached: parameter sets are immutable); an unknown
    name is a ``ValueError`` naming the presets."""
    if name not in _PRESETS:
        where, text = preset_file(name)
        _PRESETS[name] = _parse(where, text)._check(may_name_preset=False).parameters(
            InjectorParameters())
    return _PRESETS[name]


def preset_sources(name: str) -> dict[str, str]:
    """Where each of the preset's values comes from (its ``[sources]`` over the defaults')."""
    sources = parameter_sources()
    where, text = preset_file(name)
    sources.update(_parse(where, text).doc.get("sources", {}))
    return sources


def default_parameters() -> InjectorParameters:
    """The physics' default set: the ``paper`` preset, calibrated to the paper's Table 1
    (``vinjector/data/presets/paper.toml``)."""
    return preset_parameters(DEFAULT_PRESET)


def default_sources() -> dict[str, str]:
    """Sources of the default set, calibrated entries included."""
    return preset_sources(DEFAULT_PRESET)

PARAMETERS_DOC_HEADER = """# Parameters

Every number the model uses, SI units, the unit in the name. *default* is the shipped
calibrated set (the `paper` preset, `vinjector/data/presets/paper.toml`); *source* says where the value
comes from: `paper` (Shamdani et al. 2006, read from its text or figures), `source` (a public
source, named), `literature` (a typical value for Bosch-type solenoid injectors), `prototype`
(the starting set of `shared/reference/parameters.md`, which reproduced Table 1 in a throw-away
prototype), `calibrated` (fitted by `vinjector calibrate` to Table 1's measured column),
`numerics` (a property of the model's numerics, not of the injector); the modern presets
(below) add `typical` (the typical range of the injector class) and `fitted` (chosen within
such a range to give the characteristic the shape of a real one).

A parameter file is TOML with a `[parameters]` table of `name = value` (any subset; the rest
keep the default) and optionally `[sources]` and `[meta]`; unknown names are refused with the
closest known name. `vinjector calibrate --out my.toml` writes a complete one.

This page is generated: `python -c "from vinjector.physics.parameters import
parameters_markdown; print(parameters_markdown(), end='')" > docs/parameters.md`.

| name | default | allowed range | source | meaning |
|---|---|---|---|---|
"""


PRESETS_DOC_HEADER = """
## The modern presets

`passenger-car` and `heavy-duty` are plausible, not validated: no measured quantity map of
these injector classes is public, so their values come from public data sheets and the
literature (`source`, `literature`), from the typical range of the class (`typical`), or were
chosen within such a range so that the characteristic has the shape of a real one
(`fitted`: docs/model.md, "What is validated"). Each table lists the values that differ from the
`paper` preset or have a source of their own; every other value (the fuel) is the paper's.
Load one with `--injector NAME`, `InjectorParameters.preset(NAME)` or `preset = "NAME"` at
the top of a parameter file.
"""


def _preset_table(name: str) -> str:
    info = preset_info(name)
    params, sources = preset_parameters(name), preset_sources(name)
    paper, paper_sources = preset_parameters("paper"), preset_sources("paper")
    low, high = info.rail_pressure_range_bar
    lines = [f"### `{name}`", "",
             f"{info.description}. Drive: {info.drive}. Used at {low:g}-{high:g} bar, "
             f"{info.energizing_time_range_us[0]:g}-{info.energizing_time_range_us[1]:g} us. "
             f"{info.validation[:1].upper()}{info.validation[1:]}.", "",
             "| name | value | paper's | source |", "|---|---|---|---|"]
    for field_name in parameter_names():
        value, base = getattr(params, field_name), getattr(paper, field_name)
        if value == base and sources[field_name] == paper_sources[field_name]:
            continue
        lines.append(f"| `{field_name}` | {value:.6g} | {base:.6g} | {sources[field_name]} |")
    return "\n".join(lines) + "\n"


def parameters_markdown() -> str:
    """docs/parameters.md (a test keeps the file equal to this)."""
    params = default_parameters()
    sources = default_sources()
    rows = []
    for name, info in parameter_info().items():
        low, high = info["range"]
        rows.append(f"| `{name}` | {getattr(params, name):.6g} | {low:g} .. {high:g} | "
                    f"{sources[name]} | {info['description']} |")
    tables = [_preset_table(name) for name in preset_names() if name != DEFAULT_PRESET]
    return (PARAMETERS_DOC_HEADER + "\n".join(rows) + "\n" + PRESETS_DOC_HEADER + "\n"
            + "\n".join(tables))

# Index of each parameter in the array handed to the compiled model.
P = {name: index for index, name in enumerate(parameter_names())}
