"""Named injector presets: complete parameter sets as data, each value with its source.

A preset is a TOML file in ``vinjector/data/presets/``: an ``[injector]`` table that says
what the injector is (name, description, the rail-pressure and energizing-time range it is
used in, its drive, how it is validated), and a complete ``[parameters]`` table with a
``[sources]`` entry for every value. Adding a preset is adding a file.

This module is the catalogue of those files (names, descriptions, texts) and imports
nothing of the physics: ``vinjector.physics.parameters`` reads a preset's text as a
parameter file (``InjectorParameters.preset(name)``), the one way round. A user's parameter
file may start from a preset: ``preset = "passenger-car"`` at the top, then ``[parameters]``
with only the values that differ.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from importlib import resources
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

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


def check_preset_name(name: Any) -> str:
    """``name`` if it names a shipped preset, else ``ValueError`` naming the presets."""
    if not isinstance(name, str):
        raise ValueError(f"injector = {name!r} is not a preset name")
    names = preset_names()
    if name not in names:
        raise ValueError(f"unknown injector preset {name!r}; the presets are: "
                         f"{', '.join(names)} (vinjector injectors lists them)")
    return name


def preset_file(name: str) -> tuple[str, str]:
    """``(label, text)`` of the preset's TOML file: the label names it in error messages."""
    check_preset_name(name)
    text = (_preset_dir() / f"{name}.toml").read_text(encoding="utf-8")
    return f"preset {name} (vinjector/data/presets/{name}.toml)", text


def _document(name: str) -> dict[str, Any]:
    return tomllib.loads(preset_file(name)[1])


def preset_info(name: str) -> PresetInfo:
    info = _document(name)["injector"]
    return PresetInfo(
        name=str(info["name"]), description=str(info["description"]),
        rail_pressure_range_bar=tuple(float(v) for v in info["rail_pressure_range_bar"]),
        energizing_time_range_us=tuple(float(v) for v in info["energizing_time_range_us"]),
        drive=str(info["drive"]), validation=str(info["validation"]))
