"""``vinjector shot``: simulate one shot; table, JSON, six-panel plot, CSV trace."""

from __future__ import annotations

import csv
import sys

from vinjector.cli._common import (SOLVER_CHOICES, add_params_argument, duration_arg,
                                   params_from_args, pressure_arg, print_json, table)


#: The longest trace drawn or written: a million samples take about 300 MB and 10 s.
MAX_TRACE_SAMPLES = 1_000_000


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        "shot", help="simulate one injection",
        description="Simulate one injection and print its result; optionally plot the six "
        "panels of the paper's Figs. 3-8 or write the trace as CSV.")
    parser.add_argument("--et", required=True, type=duration_arg, metavar="TIME",
                        help="energizing time, with unit: 5ms, 5000us")
    parser.add_argument("--rail", required=True, type=pressure_arg, metavar="PRESSURE",
                        help="rail pressure, with unit: 500bar, 50MPa")
    parser.add_argument("--solver", choices=SOLVER_CHOICES, default="fast",
                        metavar="NAME", help="%(choices)s (default %(default)s)")
    parser.add_argument("--supply", type=float, metavar="VOLTS",
                        help="drive voltage in V (default: the parameter set's, 15 V)")
    parser.add_argument("--fuel-temp", type=float, metavar="DEGC",
                        help="fuel temperature in degC (default: the density's reference)")
    parser.add_argument("--sample", type=duration_arg, default=10e-6, metavar="TIME",
                        help="trace sample interval (default 10us)")
    parser.add_argument("--duration", type=duration_arg, metavar="TIME",
                        help="simulate exactly this long (default: until at rest; plots "
                        "default to 15ms like the paper's figures)")
    parser.add_argument("--plot", metavar="FILE.png", help="write the six-panel plot")
    parser.add_argument("--csv", metavar="FILE.csv", help="write the sampled trace")
    parser.add_argument("--log", metavar="RUN.mcap",
                        help="record the shot (result, trace, parameters) to MCAP")
    add_params_argument(parser)
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.set_defaults(func=run)


def run(args) -> int:
    from vinjector.errors import UsageError
    from vinjector.physics import simulate_shot
    from vinjector.physics.shot import SAMPLE_INTERVAL_RANGE_S, SETTLE_WINDOW_S

    # Checked even when no trace is asked for: a value that would be refused with --csv
    # is not silently accepted without it.
    low, high = SAMPLE_INTERVAL_RANGE_S
    if not low <= args.sample <= high:
        raise UsageError(f"--sample {args.sample:g} s is outside the allowed range "
                         f"{low * 1e6:g} us to {high * 1e3:g} ms")
    params = params_from_args(args)
    duration = args.duration
    if duration is None and args.plot:
        duration = max(15e-3, args.et + 10e-3)
    want_trace = bool(args.plot or args.csv or args.log)
    if want_trace:
        span = duration if duration is not None else args.et + SETTLE_WINDOW_S
        if span / args.sample > MAX_TRACE_SAMPLES:
            raise UsageError(f"a trace of {span:g} s at --sample {args.sample:g} s has "
                             f"{span / args.sample:.3g} samples, more than the "
                             f"{MAX_TRACE_SAMPLES} allowed (about 300 MB); sample less often")
    rec = None
    result = simulate_shot(args.et, args.rail, params, solver=args.solver,
                           supply_voltage_v=args.supply, fuel_temperature_c=args.fuel_temp,
                           sample_interval_s=args.sample if want_trace else None,
                           duration_s=duration)
    if args.log:
        import time

        from vinjector.log.mcap_recorder import McapRecorder

        with McapRecorder(args.log, writer="thread") as rec:
            rec.injector_parameters(1, params)
            rec.shot(1, time.time_ns(), result)
        if rec.failures:
            print(rec.failures.line(), file=sys.stderr)
    if args.csv:
        columns = result.trace.columns()
        with open(args.csv, "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(columns)
            for row in zip(*columns.values()):
                writer.writerow([f"{v:.9g}" for v in row])
    if args.plot:
        from vinjector.plots import save_shot_plot

        save_shot_plot(result, args.plot,
                       f"{args.et * 1e3:g} ms pulse at {args.rail / 1e5:g} bar "
                       f"({result.quantity_mg:.1f} mg)")
    if args.json:
        print_json(result.to_dict())
        return 1 if rec is not None and rec.failures else 0
    us = lambda s: None if s is None else s * 1e6  # noqa: E731
    rows = [
        ("energizing time", args.et * 1e6, "us"),
        ("rail pressure", args.rail / 1e5, "bar"),
        ("quantity", result.quantity_mg, "mg"),
        ("hydraulic delay", us(result.hydraulic_delay_s), "us"),
        ("injection duration", us(result.injection_duration_s), "us"),
        ("end of injection", us(result.end_of_injection_s), "us"),
        ("peak rate", result.peak_rate_mg_per_ms, "mg/ms"),
        ("at rest after", us(result.end_time_s), "us"),
    ]
    print(table(["", "value", "unit"], rows, digits=2))
    if not result.injected:
        print("\nno injection: the needle did not open (energizing time below the minimum "
              "for this rail pressure)")
    for path in (args.plot, args.csv, args.log):
        if path:
            print(f"wrote {path}")
    return 1 if rec is not None and rec.failures else 0
