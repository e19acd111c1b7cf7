"""Fit a 16 x 20 map (16 rail pressures x 20 energizing times) on 2 cores.

    .venv/bin/python benchmarks/bench_map_fit.py [--injector passenger-car] [--workers 2]
                                                 [--peak-and-hold] [--free NAME,...]

The map is generated from the preset (default passenger-car) with the first four of its
default free parameters moved by 12-15 %, then fitted back from the unmoved preset with all
its default free parameters (``vinjector.physics.map_fit.fit_map``), the report included.
Target (issue 10): under 3 minutes on 2 cores; recovery within 1 % RMS in quantity and 2 %
per parameter. Prints wall time, CPU time (this process and the workers), evaluations,
shots, RMS and parameter errors.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time

import numpy as np

MOVES = (1.15, 0.85, 1.12, 0.88)


def cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main() -> int:
    from vinjector import InjectorParameters
    from vinjector.physics.map_fit import (check_free_parameters, default_free_parameters,
                                           fit_map, model_ecu_table, model_map)
    from vinjector.physics.presets import preset_info

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--injector", default="passenger-car")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--peak-and-hold", action="store_true",
                        help="the preset with drive_peak_current_a = 19 A")
    parser.add_argument("--free", help="fit these (default: the default free parameters)")
    args = parser.parse_args()

    start = InjectorParameters.preset(args.injector)
    if args.peak_and_hold:
        start = start.replace(drive_peak_current_a=19.0)
    default_free = default_free_parameters(start)
    truth = start.replace(**{n: getattr(start, n) * f for n, f in zip(default_free, MOVES)})
    free = check_free_parameters(args.free.split(",")) if args.free else default_free

    info = preset_info(args.injector)
    low, high = info.rail_pressure_range_bar
    rails = np.linspace(max(low, 300.0), min(high, 1800.0), 16)
    # Energizing times from just before the truth's first 0.1 mg at the highest pressure
    # to 3 ms, spaced geometrically so the onset region has its share of the rows.
    first_us = min(r.energizing_time_us for r in model_ecu_table(truth, [rails[-1]], [0.1]))
    top_us = min(3000.0, info.energizing_time_range_us[1])
    ets = np.geomspace(0.95 * first_us, top_us, 20)
    rows = model_map(truth, rails, ets, workers=args.workers)

    fit_map(rows[:8], start, free[:1], workers=args.workers, report=False)  # warm workers
    wall0, cpu0 = time.perf_counter(), cpu_s()
    fit = fit_map(rows, start, free, workers=args.workers)
    wall, cpu = time.perf_counter() - wall0, cpu_s() - cpu0
    s = fit.report.summary()

    print(f"{args.injector}{' + peak-and-hold' if args.peak_and_hold else ''}: "
          f"{len(rails)} rail pressures ({rails[0]:g}-{rails[-1]:g} bar) x {len(ets)} "
          f"energizing times ({ets[0]:.0f}-{ets[-1]:.0f} us) = {len(rows)} rows, "
          f"{sum(r.quantity_mg >= 0.1 for r in rows)} with fuel; {args.workers} workers")
    print(f"fit + report   {wall:7.1f} s wall   {cpu:7.1f} s CPU (all processes)   "
          f"target < 180 s wall on 2 cores")
    print(f"evaluations    {fit.evaluations} residuals, {fit.jacobians} Jacobians, "
          f"{fit.shots} shots ({1e3 * cpu / fit.shots:.3f} ms CPU per shot); {fit.status}")
    print(f"quantity       RMS {s['rms_quantity_error_pct']:.4f} %   worst "
          f"{s['worst_quantity_error_pct']:+.4f} %   target RMS <= 1 %")
    if s["rows_with_energizing_time"]:
        print(f"energizing time RMS {s['rms_energizing_time_error_pct']:.4f} %   worst "
              f"{s['worst_energizing_time_error_pct']:+.4f} %")
    print("parameter errors (fitted vs the moved truth; target each within 2 %):")
    worst = 0.0
    for name in free:
        err = 100.0 * (fit.values[name] / getattr(truth, name) - 1.0)
        worst = max(worst, abs(err))
        print(f"  {name:28s} start {getattr(start, name):.6g}  truth "
              f"{getattr(truth, name):.6g}  fitted {fit.values[name]:.6g}  {err:+.3f} %")
    ok = wall < 180.0 and s["rms_quantity_error_pct"] <= 1.0 and worst <= 2.0
    print("all targets met" if ok else "SOME TARGET MISSED")
    return 0


if __name__ == "__main__":
    sys.exit(main())
