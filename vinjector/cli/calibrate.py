"""``vinjector calibrate``: fit the free parameters to the paper's Table 1 (measured)."""

from __future__ import annotations

import datetime

from vinjector.cli._common import add_params_argument, params_from_args, print_json, table


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        "calibrate", help="fit the free parameters to Table 1 (least squares)",
        description="Fits " "the free parameters to the paper's Table 1 measured quantities "
        "with scipy.optimize.least_squares, writes a parameter TOML and prints the residuals.")
    parser.add_argument("--out", default="calibrated.toml", metavar="FILE.toml",
                        help="where to write the parameter set (default: calibrated.toml)")
    add_params_argument(parser)
    parser.add_argument("--from-defaults", action="store_true",
                        help="start from the uncalibrated starting set rather than --params "
                        "or the shipped calibrated set")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.set_defaults(func=run)


def run(args) -> int:
    from vinjector.physics import InjectorParameters
    from vinjector.physics.calibration import calibrate

    start = InjectorParameters() if args.from_defaults else params_from_args(args)
    fit = calibrate(start=start)
    stamp = datetime.date.today().isoformat()
    sources = {name: f"calibrated: vinjector calibrate {stamp}, Table 1 measured column "
               "(least squares)" for name in fit.values}
    fit.params.to_toml(args.out, sources=sources,
                       meta={"description": "vinjector parameter set calibrated to the "
                             "paper's Table 1 (measured)", "written_by": "vinjector calibrate"})
    if args.json:
        print_json({"out": args.out, "values": fit.values, "residuals_pct": fit.residuals_pct,
                    "open_chamber_pressure_bar": fit.open_chamber_pressure_pa / 1e5,
                    "evaluations": fit.evaluations})
        return 0
    print(table(["parameter", "start", "fitted"],
                [(n, getattr(start, n), v) for n, v in fit.values.items()], digits=6))
    print()
    print(table(["pulse ms", "measured mg", "residual %"],
                [(r.pulse_s * 1e3, r.measured_mg, e) for r, e in zip(fit.rows,
                                                                     fit.residuals_pct)]))
    print(f"\nopen working-chamber pressure: {fit.open_chamber_pressure_pa / 1e5:.1f} bar "
          f"(Fig. 5: 40 bar); {fit.evaluations} evaluations; written to {args.out}")
    return 0
