"""``vinjector validate``: the model beside the paper's Table 1 and figures, or beside a
user's map (``--map MAP.csv``)."""

from __future__ import annotations

from vinjector.cli._common import (SOLVER_CHOICES, add_params_argument, params_from_args,
                                   print_json, table)

DEFAULT_TOLERANCE_PCT = 5.0


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        "validate", help="compare with the paper's Table 1 and Figs. 3-8, or with a map",
        description="Table 1 (measured, the paper's model, ours, error), the 5 ms figure "
        "values beside ours, and a leave-one-out check of the calibration. With --map: the "
        "model against a map of rail_pressure_bar, energizing_time_us, quantity_mg rows "
        "(docs/calibration.md). Exits 1 when a row misses its tolerance.")
    parser.add_argument("--map", metavar="MAP.csv",
                        help="report the model against this map instead of the paper")
    parser.add_argument("--tolerance", type=percent_arg, default=None,
                        metavar="PCT", help="with --map: largest energizing-time error in "
                        f"percent a row may have (default {DEFAULT_TOLERANCE_PCT:g})")
    parser.add_argument("--workers", type=int, help="with --map: processes (default: all "
                        "cores)")
    parser.add_argument("--solver", choices=SOLVER_CHOICES, default="fast",
                        metavar="NAME", help="%(choices)s (default %(default)s)")
    parser.add_argument("--no-loo", action="store_true", help="skip the leave-one-out check")
    add_params_argument(parser)
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.set_defaults(func=run)


def percent_arg(text: str) -> float:
    import argparse
    import math

    try:
        value = float(text.strip().removesuffix("%"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--tolerance {text!r} is not a percentage; expected e.g. 5 or 5%") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(
            f"--tolerance {text!r} must be a percentage above 0, e.g. 5 or 5%")
    return value


def _rows(checks, with_paper=False):
    for c in checks:
        row = [c.name, c.target]
        if with_paper:
            row.append(c.paper_model)
            row.append(100.0 * (c.paper_model / c.target - 1.0))
        row += [c.ours, c.error_pct, f"+-{c.tolerance_pct:g}", "ok" if c.ok else "FAIL"]
        yield row


def run(args) -> int:
    if args.map:
        return run_map(args)
    for option in ("tolerance", "workers"):
        if getattr(args, option) is not None:
            raise ValueError(f"--{option} goes with --map MAP.csv (the paper's validation "
                             "has its own tolerances)")
    from vinjector.physics.validation import (figure_checks, leave_one_out_checks,
                                              table1_checks)

    params = params_from_args(args)
    t1 = table1_checks(params, args.solver)
    figs = figure_checks(params, args.solver)
    loo = [] if args.no_loo else leave_one_out_checks(params)
    ok = all(c.ok for c in t1 + figs + loo)
    if args.json:
        print_json({"ok": ok, "table1": [c.to_dict() for c in t1],
                    "figures_5ms": [c.to_dict() for c in figs],
                    "leave_one_out": [c.to_dict() for c in loo]})
        return 0 if ok else 1
    print("Table 1: quantity per injection at 500 bar, 15 V\n")
    print(table(["pulse", "measured mg", "paper mg", "paper err %", "ours mg", "ours err %",
                 "tol %", ""], _rows(t1, with_paper=True), digits=2))
    print("\nFigures 3-8: the 5 ms shot (values read off the paper's plots)\n")
    print(table(["value", "paper", "ours", "err %", "tol %", ""], _rows(figs), digits=2))
    if loo:
        print("\nLeave one out: calibrate on three pulses, predict the fourth\n")
        print(table(["pulse", "measured mg", "predicted mg", "err %", "tol %", ""],
                    _rows(loo), digits=2))
    print("\nall within tolerance" if ok else "\nSOME ROWS MISS THEIR TOLERANCE")
    return 0 if ok else 1


# --- against a map ---------------------------------------------------------------------

def check_workers(workers: int | None) -> None:
    if workers is not None and workers < 1:
        raise ValueError(f"--workers {workers} must be at least 1")


def run_map(args) -> int:
    from tqdm import tqdm

    from vinjector.physics.map_fit import map_report, read_map_csv

    check_workers(args.workers)
    if args.solver != "fast" or args.no_loo:
        # A map report simulates hundreds of shots per rail pressure (the inverted
        # characteristic); the reference solver (4 shots/s) would take hours, and it
        # agrees with the fast one within 0.1 % (tests/physics/test_solvers.py).
        option = "--no-loo" if args.no_loo else f"--solver {args.solver}"
        raise ValueError(f"{option} goes with the paper's validation, not with --map")
    if args.tolerance is None:
        args.tolerance = DEFAULT_TOLERANCE_PCT
    rows = read_map_csv(args.map)
    params = params_from_args(args)
    with tqdm(unit="shot", desc="validate", disable=None, leave=False) as bar:
        report = map_report(rows, params, workers=args.workers, progress=bar.update)
    ok = report.within(args.tolerance)
    if args.json:
        print_json({"ok": ok, "map": args.map, "tolerance_pct": args.tolerance,
                    **report.to_dict(args.tolerance)})
        return 0 if ok else 1
    print(f"{args.map}: the model against {len(rows)} map rows\n")
    print(report_text(report, args.tolerance))
    print(f"\nall rows within {args.tolerance:g} % in energizing time" if ok else
          f"\nSOME ROWS MISS {args.tolerance:g} % IN ENERGIZING TIME")
    return 0 if ok else 1


def report_text(report, tolerance_pct: float | None = None) -> str:
    """The map report for people: one line per row, the summary, the minimum energizing
    time per rail pressure (``vinjector calibrate --map`` prints the same)."""
    headers = ["line", "rail bar", "et us", "map mg", "model mg", "q err %", "model et us",
               "et err us", "et err %"]
    if tolerance_pct is not None:
        headers.append("")
    lines = []
    for r in report.rows:
        cells = [r.row.line or "-", f"{r.row.rail_pressure_bar:g}",
                 f"{r.row.energizing_time_us:.1f}",
                 r.row.quantity_mg, r.model_quantity_mg, r.quantity_error_pct,
                 r.model_energizing_time_us, r.energizing_time_error_us,
                 r.energizing_time_error_pct]
        if tolerance_pct is not None:
            cells.append("ok" if report.row_ok(r, tolerance_pct) else "FAIL")
        lines.append(cells)
    out = [table(headers, lines, digits=2)]
    s = report.summary()
    out.append("")
    out.append(f"quantity: RMS {s['rms_quantity_error_pct']:.2f} %, worst "
               f"{s['worst_quantity_error_pct']:+.2f} % (line {s['worst_quantity_line']})")
    if s["rows_with_energizing_time"]:
        out.append(f"energizing time: RMS {s['rms_energizing_time_error_pct']:.2f} %, worst "
                   f"{s['worst_energizing_time_error_pct']:+.2f} % (line "
                   f"{s['worst_energizing_time_line']}), median "
                   f"{s['median_abs_energizing_time_error_pct']:.2f} %, 90th percentile "
                   f"{s['p90_abs_energizing_time_error_pct']:.2f} % (of "
                   f"{s['rows_with_energizing_time']} rows with fuel)")
    if s["unreached_rows"]:
        out.append(f"{s['unreached_rows']} rows ask for more than the model delivers at 20 ms")
    out.append("\nminimum energizing time (first 0.1 mg)\n")
    out.append(table(
        ["rail bar", "map us", "", "model us", "model - map us"],
        [(f"{p.rail_pressure_bar:g}", p.map_min_energizing_time_us,
          "" if p.map_min_method == "interpolated" else p.map_min_method,
          p.model_min_energizing_time_us,
          None if p.map_min_energizing_time_us is None or p.model_min_energizing_time_us
          is None else p.model_min_energizing_time_us - p.map_min_energizing_time_us)
         for p in report.pressures], digits=1))
    return "\n".join(out)
