"""``vinjector map``: the injector characteristic, quantity against energizing time."""

from __future__ import annotations

import csv
import sys

from vinjector.cli._common import add_params_argument, params_from_args, print_json
from vinjector.units import parse_duration_s, parse_pressure_pa, parse_range


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        "map", help="quantity against energizing time, one curve per rail pressure",
        description="Compute the injector characteristic over a grid of energizing times and "
        "rail pressures (all cores), write it as CSV and optionally plot it.")
    parser.add_argument("--et", default="0.2ms:10ms:0.2ms", metavar="START:STOP:STEP",
                        help="energizing times (default 0.2ms:10ms:0.2ms)")
    parser.add_argument("--rail", default="250bar:2000bar:250bar", metavar="START:STOP:STEP",
                        help="rail pressures (default 250bar:2000bar:250bar)")
    parser.add_argument("--out", default="map.csv", metavar="FILE.csv")
    parser.add_argument("--plot", metavar="FILE.png")
    parser.add_argument("--workers", type=int, help="processes (default: all cores)")
    parser.add_argument("--log", metavar="RUN.mcap",
                        help="record every shot of the map (results, parameters) to MCAP")
    add_params_argument(parser)
    parser.add_argument("--json", action="store_true", help="print the map as JSON too")
    parser.set_defaults(func=run)


def run(args) -> int:
    from tqdm import tqdm

    from vinjector.physics.characteristic import characteristic_map

    ets = parse_range(args.et, parse_duration_s)
    rails = parse_range(args.rail, parse_pressure_pa)
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers {args.workers} must be at least 1")
    params = params_from_args(args)
    log_failed = False
    with tqdm(total=len(ets) * len(rails), unit="shot", desc="map",
              disable=None) as bar:
        cmap = characteristic_map(params, ets, rails, workers=args.workers,
                                  progress=bar.update, keep_results=bool(args.log))
    if args.log:
        import time

        from vinjector.log.mcap_recorder import McapRecorder

        with McapRecorder(args.log, writer="thread") as rec:
            rec.injector_parameters(1, params)
            start_ns = time.time_ns()
            # One shot per millisecond of log time, in map order (rail, then energizing time).
            for k, result in enumerate(cmap.results):
                rec.shot(1, start_ns + k * 1_000_000, result)
        if rec.failures:
            print(rec.failures.line(), file=sys.stderr)
            log_failed = True
    with open(args.out, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["rail_pressure_bar", "energizing_time_us", "quantity_mg",
                         "hydraulic_delay_us", "injection_duration_us"])
        for k, rail in enumerate(cmap.rail_pressure_pa):
            for j, et in enumerate(cmap.energizing_time_s):
                writer.writerow([f"{rail / 1e5:g}", f"{et * 1e6:g}",
                                 f"{cmap.quantity_mg[k, j]:.4f}",
                                 f"{cmap.hydraulic_delay_s[k, j] * 1e6:.2f}",
                                 f"{cmap.injection_duration_s[k, j] * 1e6:.2f}"])
    if args.plot:
        from vinjector.plots import save_map_plot

        save_map_plot(cmap, args.plot)
    if args.json:
        print_json({"energizing_time_s": cmap.energizing_time_s,
                    "rail_pressure_pa": cmap.rail_pressure_pa,
                    "quantity_mg": cmap.quantity_mg})
    else:
        print(f"{len(rails)} rail pressures x {len(ets)} energizing times written to {args.out}"
              + (f", plot {args.plot}" if args.plot else ""))
    return 1 if log_failed else 0
