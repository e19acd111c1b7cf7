"""``vinjector map``: the injector characteristic, quantity against energizing time.

It runs on the sweep's engine (a Dask ``LocalCluster`` on all cores, or ``--scheduler``):
a map is a study of one injector over a grid.
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

from vinjector.cli._common import add_params_argument, injector_of, params_from_args, print_json
from vinjector.units import parse_duration_s, parse_pressure_pa, parse_range

DEFAULT_ET = "0.2ms:10ms:0.2ms"
DEFAULT_RAIL = "250bar:2000bar:250bar"
# Steps a preset's default grid picks from: about 50 energizing times, 6-9 rail pressures.
ET_STEPS_US = (10, 20, 25, 50, 100, 200, 250, 500, 1000)
RAIL_STEPS_BAR = (25, 50, 100, 200, 250, 500)


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        "map", help="quantity against energizing time, one curve per rail pressure",
        description="Compute the injector characteristic over a grid of energizing times and "
        "rail pressures (on a local Dask cluster of all cores, or --scheduler), write it as "
        "CSV and optionally plot it. With --injector the default grid is the preset's range.")
    parser.add_argument("--et", metavar="START:STOP:STEP",
                        help=f"energizing times (default {DEFAULT_ET}, or the preset's range "
                        "with --injector)")
    parser.add_argument("--rail", metavar="START:STOP:STEP",
                        help=f"rail pressures (default {DEFAULT_RAIL}, or the preset's range "
                        "with --injector)")
    parser.add_argument("--out", default="map.csv", metavar="FILE.csv")
    parser.add_argument("--plot", metavar="FILE.png",
                        help="the map, beside it on a log quantity axis (small quantities)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, help="processes (default: all cores)")
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                       help="run on an existing Dask cluster")
    parser.add_argument("--log", metavar="RUN.mcap",
                        help="record every shot of the map (results, parameters) to MCAP")
    add_params_argument(parser)
    parser.add_argument("--json", action="store_true", help="print the map as JSON too")
    parser.set_defaults(func=run)


def _nice_step(low: float, high: float, steps, most: int) -> float:
    """The finest step giving at most ``most`` intervals, one that ends on ``high`` if any."""
    fitting = [s for s in steps if (high - low) / s <= most] or [steps[-1]]
    exact = [s for s in fitting if abs((high - low) / s - round((high - low) / s)) < 1e-9]
    return (exact or fitting)[0]


def preset_grid(name: str) -> tuple[str, str]:
    """The ``--et`` and ``--rail`` ranges covering the preset's range of use."""
    from vinjector.physics.presets import preset_info

    info = preset_info(name)
    return range_grid(info.energizing_time_range_us, info.rail_pressure_range_bar)


def file_ranges(file) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """The range of use a parameter file's (a ``ParameterFile``) ``[injector]`` table gives
    (``calibrate --map`` writes the fitted map's), as ``(energizing_time_range_us,
    rail_pressure_range_bar)``; None if it gives none. A range that is there but not
    ``[low, high]`` is a mistake."""
    table = file.doc.get("injector", {})
    keys = ("energizing_time_range_us", "rail_pressure_range_bar")
    if not any(k in table for k in keys):
        return None
    ranges = []
    for key in keys:
        value = table.get(key)
        ok = (isinstance(value, list) and len(value) == 2
              and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                      and math.isfinite(v) and v > 0 for v in value)
              and value[0] < value[1])
        if not ok:
            raise file._error(("injector", key), (
                f"[injector] {key} = {value!r}; expected [low, high], two positive numbers, "
                "low < high (the map's default grid is taken from it)"))
        ranges.append((float(value[0]), float(value[1])))
    return ranges[0], ranges[1]


def range_grid(et_range_us, rail_range_bar, *, measured: bool = False) -> tuple[str, str]:
    """The ``--et`` and ``--rail`` ranges covering a range of use. A preset's range starts
    where the injector still works (10 bar is not a curve): its lowest curve is on the
    first step above. A ``measured`` range (a fitted map's) has both ends on the grid."""
    et_lo, et_hi = et_range_us
    step = _grid_step(et_lo, et_hi, ET_STEPS_US, 60, measured)
    rail_lo, rail_hi = rail_range_bar
    rstep = _grid_step(rail_lo, rail_hi, RAIL_STEPS_BAR, 8, measured)
    if not measured:
        rail_lo = max(rstep, math.ceil(rail_lo / rstep) * rstep)
    return (f"{et_lo:g}us:{et_hi:g}us:{step:.12g}us",
            f"{rail_lo:g}bar:{rail_hi:g}bar:{rstep:.12g}bar")


def _grid_step(low: float, high: float, steps, most: int, measured: bool) -> float:
    step = _nice_step(low, high, steps, most)
    intervals = (high - low) / step
    if measured and abs(intervals - round(intervals)) > 1e-9:
        step = (high - low) / math.ceil(intervals)   # even steps from end to end
    return step


def map_grid_source(args) -> tuple[str | None, tuple | None]:
    """What the map's default grid follows: ``(preset, ranges)``. ``--injector``; else the
    parameter file's ``[injector]`` range of use (``file_ranges``) and its own ``preset =
    "NAME"``; ``(None, None)`` for neither (the paper's default grid)."""
    if args.injector is not None or not args.params:
        return args.injector, None
    from vinjector.physics.parameters import read_parameter_file

    file = read_parameter_file(args.params)
    return file.preset, file_ranges(file)


def run(args) -> int:
    import numpy as np
    from tqdm import tqdm

    from vinjector.sweep.engine import dask_client, execute
    from vinjector.sweep.results import MemorySink
    from vinjector.sweep.study import grid_study

    et_text, rail_text = args.et, args.rail
    # The default grid: the range of use --injector names, else the one the parameter file
    # gives (a fitted file: its map's), else that of the file's own preset.
    preset, ranges = map_grid_source(args)
    if (ranges or preset is not None) and (et_text is None or rail_text is None):
        et_default, rail_default = (range_grid(*ranges, measured=True) if ranges
                                    else preset_grid(preset))
        et_text = et_text or et_default
        rail_text = rail_text or rail_default
    ets = parse_range(et_text or DEFAULT_ET, parse_duration_s)
    rails = parse_range(rail_text or DEFAULT_RAIL, parse_pressure_pa)
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers {args.workers} must be at least 1")
    params = params_from_args(args)
    log_failed = False
    study = grid_study(params, ets, rails, injector=preset or injector_of(args))
    sink = MemorySink()
    with dask_client(None, args.workers, args.scheduler) as client, \
            tqdm(total=study.shots, unit="shot", desc="map", disable=None) as bar:
        execute(study, client, sink, progress=bar.update, keep_results=bool(args.log))
    # Rows arrive in the order batches finished; the map is in (rail, energizing time) order.
    order = np.argsort(sink.column("op"), kind="stable")
    shape = (len(rails), len(ets))
    q = sink.column("quantity_mg")[order].reshape(shape)
    d = sink.column("hydraulic_delay_us")[order].reshape(shape)
    dur = sink.column("injection_duration_us")[order].reshape(shape)
    if args.log:
        import time

        from vinjector.log.mcap_recorder import McapRecorder

        results = sink.results()
        with McapRecorder(args.log, writer="thread") as rec:
            rec.injector_parameters(1, params)
            start_ns = time.time_ns()
            # One shot per millisecond of log time, in map order (rail, then energizing time).
            for k, index in enumerate(order):
                rec.shot(1, start_ns + k * 1_000_000, results[index])
        if rec.failures:
            print(rec.failures.line(), file=sys.stderr)
            log_failed = True
    with open(args.out, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["rail_pressure_bar", "energizing_time_us", "quantity_mg",
                         "hydraulic_delay_us", "injection_duration_us"])
        for k, rail in enumerate(rails):
            for j, et in enumerate(ets):
                writer.writerow([f"{rail / 1e5:g}", f"{et * 1e6:g}", f"{q[k, j]:.4f}",
                                 f"{d[k, j]:.2f}", f"{dur[k, j]:.2f}"])
    if args.plot:
        from vinjector.sweep.plots import save_map_plot

        label = preset or injector_of(args)
        if args.params:
            label = (f"{label} + {Path(args.params).name}" if preset
                     else Path(args.params).name)
        save_map_plot(ets, rails, q, args.plot, title=f"Injector characteristic ({label})")
    if args.json:
        print_json({"energizing_time_s": ets, "rail_pressure_pa": rails, "quantity_mg": q})
    else:
        print(f"{len(rails)} rail pressures x {len(ets)} energizing times written to {args.out}"
              + (f", plot {args.plot}" if args.plot else ""))
    return 1 if log_failed else 0
