"""Small helpers shared by the subcommands: tables for people, JSON for machines."""

from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
from typing import Any, Iterable, Iterator, Sequence

from vinjector.units import parse_duration_s, parse_pressure_pa


def duration_arg(text: str) -> float:
    try:
        return parse_duration_s(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def pressure_arg(text: str) -> float:
    try:
        return parse_pressure_pa(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


class OwnerChoices(Sequence[str]):
    """An option's choices, read from the module that owns them (``SOLVERS``, ``TIMINGS``,
    ...) when argparse first needs them: to check a value given, or for ``--help``. Building
    the parser then imports nothing of the physics or the device (``vinjector --help`` and
    every command's start stay quick). Give the option a ``metavar``: argparse formats the
    choices into the usage at ``add_argument`` otherwise."""

    def __init__(self, module: str, name: str) -> None:
        self.module, self.name = module, name
        self._choices: tuple[str, ...] | None = None

    @property
    def choices(self) -> tuple[str, ...]:
        if self._choices is None:
            self._choices = tuple(getattr(importlib.import_module(self.module), self.name))
        return self._choices

    def __getitem__(self, index):
        return self.choices[index]

    def __len__(self) -> int:
        return len(self.choices)

    def __iter__(self) -> Iterator[str]:
        return iter(self.choices)

    def __contains__(self, value: object) -> bool:
        return value in self.choices

    def __repr__(self) -> str:
        return f"OwnerChoices({self.module}.{self.name})"


#: The choice lists of the options, each from its owner.
SOLVER_CHOICES = OwnerChoices("vinjector.physics.solvers", "SOLVERS")
TIMING_CHOICES = OwnerChoices("vinjector.device.device", "TIMINGS")
SIMULATION_CHOICES = OwnerChoices("vinjector.device.simulation", "BACKENDS")


def fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if math.isnan(value):
            return "-"
        return f"{value:.{digits}f}"
    return str(value)


def table(headers: Sequence[str], rows: Iterable[Sequence[Any]], digits: int = 3) -> str:
    cells = [[fmt(v, digits) for v in row] for row in rows]
    widths = [max([len(h)] + [len(r[k]) for r in cells]) for k, h in enumerate(headers)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(headers, widths)),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in cells]
    return "\n".join(lines)


def print_json(data: Any) -> None:
    json.dump(data, sys.stdout, indent=2, allow_nan=False, default=_default)
    sys.stdout.write("\n")


def _default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def add_params_argument(parser) -> None:
    parser.add_argument("--injector", metavar="NAME",
                        help="injector preset to start from (vinjector injectors lists them; "
                        "default: paper)")
    parser.add_argument("--params", metavar="FILE.toml",
                        help="parameter TOML over the preset (default: the preset as it is)")


def load_params(path: str | None, injector: str | None = None):
    """The parameter set a command runs: ``--params`` over ``--injector`` (default: the
    physics' default preset, paper)."""
    from vinjector.physics.parameters import load_parameters

    return load_parameters(path, injector)


def injector_of(args) -> str:
    """The preset a command's parameter set starts from: ``--injector``, else the physics'
    default preset."""
    from vinjector.physics.parameters import DEFAULT_PRESET

    return getattr(args, "injector", None) or DEFAULT_PRESET


def params_from_args(args):
    return load_params(getattr(args, "params", None), getattr(args, "injector", None))
