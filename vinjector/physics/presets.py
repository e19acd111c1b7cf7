"""Named injector presets: complete parameter sets as data, each value with its source.

A preset is a TOML file in ``vinjector/data/presets/``: an ``[injector]`` table that says
what the injector is (name, description, the rail-pressure and energizing-time range it is
used in, its drive, how it is validated), and a complete ``[parameters]`` table with a
``[sources]`` entry for every value. Adding a preset is adding a file.

A user's parameter file may start from a preset: ``preset = "passenger-car"`` at the top,
then ``[parameters]`` with only the values that differ.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from importlib import resources
from typing import TYPE_CHECKING, Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

if TYPE_CHECKING:  # pragma: no cover
    from vinjector.physics.parameters import InjectorParameters

PAPER = "paper"
INFO_KEYS = ("name", "description", "rail_pressure_range_bar", "energizing_time_range_us",
             "drive", "validation")


@dataclass(frozen=True)
class PresetInfo:
    """What a preset is; the ranges say where ECUs use it (the map's default grid)."""

    name: str
    description: str
    rail_pressure_range_bar: tuple[float, float]
    energizing_time_range_us: tuple[float, float]
    drive: str
    validation: str

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "description": self.description,
                "rail_pressure_range_bar": list(self.rail_pressure_range_bar),
                "energizing_time_range_us": list(self.energizing_time_range_us),
                "drive": self.drive, "validation": self.validation}


def _preset_dir():
    return resources.files("vinjector") / "data" / "presets"


def preset_names() -> list[str]:
    """The shipped presets, ``paper`` first, then alphabetically."""
    names = sorted(p.name[:-5] for p in _preset_dir().iterdir() if p.name.endswith(".toml"))
    return sorted(names, key=lambda n: (n != PAPER, n))


def _document(name: str) -> dict[str, Any]:
    names = preset_names()
    if name not in names:
        raise ValueError(f"unknown injector preset {name!r}; the presets are: "
                         f"{', '.join(names)} (vinjector injectors lists them)")
    with resources.as_file(_preset_dir() / f"{name}.toml") as path, open(path, "rb") as fh:
        return tomllib.load(fh)


def preset_info(name: str) -> PresetInfo:
    info = _document(name)["injector"]
    return PresetInfo(
        name=str(info["name"]), description=str(info["description"]),
        rail_pressure_range_bar=tuple(float(v) for v in info["rail_pressure_range_bar"]),
        energizing_time_range_us=tuple(float(v) for v in info["energizing_time_range_us"]),
        drive=str(info["drive"]), validation=str(info["validation"]))


def preset_sources(name: str) -> dict[str, str]:
    """Where each of the preset's values comes from."""
    from vinjector.physics.parameters import parameter_sources

    sources = parameter_sources()
    sources.update(_document(name).get("sources", {}))
    return sources


_CACHE: dict[str, "InjectorParameters"] = {}


def preset(name: str) -> "InjectorParameters":
    """The named preset's parameter set (cached: parameter sets are immutable)."""
    if name not in _CACHE:
        from vinjector.physics.parameters import InjectorParameters

        with resources.as_file(_preset_dir() / f"{name}.toml") as path:
            if name not in preset_names():
                _document(name)           # raises the error naming the presets
            _CACHE[name] = InjectorParameters.from_toml(path, base=InjectorParameters())
    return _CACHE[name]
