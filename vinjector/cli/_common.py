"""Small helpers shared by the subcommands: tables for people, JSON for machines."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any, Iterable, Sequence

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


def params_from_args(args):
    return load_params(getattr(args, "params", None), getattr(args, "injector", None))
