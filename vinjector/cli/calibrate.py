"""``vinjector calibrate``: fit the free parameters to the paper's Table 1 (measured), or
to a user's map (``--map MAP.csv``)."""

from __future__ import annotations

import datetime
from pathlib import Path

from vinjector.cli._common import (add_params_argument, injector_of, params_from_args,
                                   print_json, table)


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        "calibrate", help="fit the free parameters to Table 1 or to a map (least squares)",
        description="Fits " "the free parameters to the paper's Table 1 measured quantities "
        "with scipy.optimize.least_squares, writes a parameter TOML and prints the residuals. "
        "With --map: fits them to a map of rail_pressure_bar, energizing_time_us, "
        "quantity_mg rows (docs/calibration.md) on all cores, and prints the map report.")
    parser.add_argument("--out", default="calibrated.toml", metavar="FILE.toml",
                        help="where to write the parameter set (default: calibrated.toml)")
    parser.add_argument("--map", metavar="MAP.csv",
                        help="fit to this map instead of the paper's Table 1")
    parser.add_argument("--free", metavar="NAME,NAME...",
                        help="with --map: the parameters to fit (default: the few that set a "
                        "characteristic, see docs/calibration.md)")
    parser.add_argument("--plot", metavar="FILE.png",
                        help="with --map: the map's points against the fitted curves")
    parser.add_argument("--workers", type=int, help="with --map: processes (default: all "
                        "cores)")
    add_params_argument(parser)
    parser.add_argument("--from-defaults", action="store_true",
                        help="start from the uncalibrated starting set rather than --params "
                        "or the shipped calibrated set")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.set_defaults(func=run)


def run(args) -> int:
    if args.map:
        return run_map(args)
    for option in ("free", "plot", "workers"):
        if getattr(args, option) is not None:
            raise ValueError(f"--{option} goes with --map MAP.csv (without --map, calibrate "
                             "fits the paper's Table 1)")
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


# --- to a map --------------------------------------------------------------------------

def _start_name(args) -> str:
    name = injector_of(args)
    return f"{name} + {args.params}" if args.params else name


def run_map(args) -> int:
    from tqdm import tqdm

    from vinjector.cli.validate import check_workers, report_text
    from vinjector.physics.map_fit import check_free_parameters, fit_map, read_map_csv

    if args.from_defaults:
        raise ValueError("--from-defaults goes with the Table 1 calibration; with --map, "
                         "start from --injector NAME or --params FILE")
    check_workers(args.workers)
    free = None
    if args.free is not None:
        free = check_free_parameters([n.strip() for n in args.free.split(",") if n.strip()])
    rows = read_map_csv(args.map)          # refused here, before anything is simulated
    start = params_from_args(args)
    with tqdm(unit="shot", desc="fit", disable=None, leave=False) as bar:
        fit = fit_map(rows, start, free, workers=args.workers, progress=bar.update)
    write_fitted_toml(args.out, fit, args.map, _start_name(args))
    if args.plot:
        save_fit_plot(fit.report, args.plot, title=f"{Path(args.map).name}: map and fitted "
                      f"model (from {_start_name(args)})")
    if args.json:
        print_json({"out": args.out, "map": args.map, "start": _start_name(args),
                    **fit.to_dict()})
        return 0
    print(f"{args.map}: {len(rows)} rows, fitted from {_start_name(args)}\n")
    print(table(["parameter", "start", "fitted", "change %", "bounds", ""],
                [(n, f"{getattr(fit.start, n):.6g}", f"{fit.values[n]:.6g}",
                  100.0 * (fit.values[n] / getattr(fit.start, n) - 1.0)
                  if getattr(fit.start, n) else None,
                  "%.3g..%.3g" % fit.bounds[n], "at bound" if n in fit.at_bound else "")
                 for n in fit.free], digits=2))
    print(f"\n{fit.evaluations} evaluations, {fit.jacobians} Jacobians, {fit.shots} shots; "
          f"{fit.status}\n")
    print(report_text(fit.report))
    print(f"\nwritten to {args.out}" + (f", plot {args.plot}" if args.plot else ""))
    return 0


def write_fitted_toml(path: str, fit, map_path: str, start_name: str) -> None:
    """A complete parameter set (``--params`` and ``from_toml`` load it as it is), saying in
    ``[injector]`` and ``[meta]`` what it was fitted to."""
    stamp = datetime.date.today().isoformat()
    map_name = Path(map_path).name
    sources = {n: f"fitted: vinjector calibrate --map {map_name} {stamp}" for n in fit.free}
    rows = [r.row for r in fit.report.rows]
    s = fit.report.summary()
    drive = ("peak-and-hold %g A / %g A" % (fit.params.drive_peak_current_a,
                                            fit.params.drive_hold_current_a)
             if fit.params.drive_peak_current_a > 0 else
             "square %g V" % fit.params.supply_voltage_v)
    validation = (f"fitted to {map_name} ({len(rows)} rows): quantity RMS "
                  f"{s['rms_quantity_error_pct']:.2f} %, worst "
                  f"{s['worst_quantity_error_pct']:+.2f} %")
    if s["rows_with_energizing_time"]:
        validation += (f"; energizing time median {s['median_abs_energizing_time_error_pct']:.2f}"
                       f" %, worst {s['worst_energizing_time_error_pct']:+.2f} %")
    injector = {
        "name": f"fitted-{Path(map_path).stem}",
        "description": f"{start_name} fitted to the map {map_name} "
                       f"({', '.join(fit.free)} free)",
        "rail_pressure_range_bar": [min(r.rail_pressure_bar for r in rows),
                                    max(r.rail_pressure_bar for r in rows)],
        "energizing_time_range_us": [min(r.energizing_time_us for r in rows),
                                     max(r.energizing_time_us for r in rows)],
        "drive": drive,
        "validation": validation,
    }
    meta = {"description": f"vinjector parameter set fitted to {map_name}",
            "written_by": "vinjector calibrate --map", "map": str(map_path),
            "start": start_name, "date": stamp, "free": ", ".join(fit.free)}
    fit.params.to_toml(path, sources=sources, meta=meta, injector=injector)


def save_fit_plot(report, path: str, title: str = "") -> None:
    """Map points against the model's curves, one colour per rail pressure; the right panel
    is the small-quantity region (pilots)."""
    import numpy as np

    from vinjector.plots import plt

    fig, (full, small) = plt.subplots(1, 2, figsize=(13, 5.5))
    rows = [r.row for r in report.rows]
    et_max = max(r.energizing_time_us for r in rows) * 1.05
    firsts = [p.model_min_energizing_time_us for p in report.pressures
              if p.model_min_energizing_time_us is not None]
    small_lo = 0.8 * min(firsts) if firsts else 0.0
    for k, p in enumerate(report.pressures):
        color = plt.cm.viridis(k / max(1, len(report.pressures) - 1))
        keep = p.curve_energizing_time_us <= et_max
        mine = [r for r in rows if r.rail_pressure_bar == p.rail_pressure_bar]
        for ax in (full, small):
            ax.plot(p.curve_energizing_time_us[keep], p.curve_quantity_mg[keep], color=color,
                    lw=1.1, label=f"{p.rail_pressure_bar:g} bar")
            ax.plot([r.energizing_time_us for r in mine], [r.quantity_mg for r in mine],
                    "o", color=color, ms=3.5, mfc="none")
    small_q = [r.quantity_mg for r in rows if r.quantity_mg <= 10.0]
    small.set_ylim(0.0, 10.0 if not small_q else max(3.0, 1.2 * max(small_q)))
    in_small = [r.energizing_time_us for r in rows if r.quantity_mg <= 10.0]
    small.set_xlim(small_lo, max(in_small) * 1.2 if in_small else np.percentile(
        [r.energizing_time_us for r in rows], 30))
    full.set_xlim(0.0, et_max)
    for ax, name in ((full, "map (circles) and model (lines)"),
                     (small, "small quantities")):
        ax.set_xlabel("Energizing time (us)")
        ax.set_ylabel("Injected quantity (mg)")
        ax.set_title(name, fontsize=10)
        ax.grid(True, alpha=0.3)
    full.legend(fontsize=7, ncol=2)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
