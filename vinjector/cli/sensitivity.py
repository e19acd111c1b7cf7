"""``vinjector sensitivity``: the paper's Table 2 recomputed beside the paper's values."""

from __future__ import annotations

from vinjector.cli._common import (add_params_argument, duration_arg, params_from_args,
                                   pressure_arg, print_json, table)


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        "sensitivity", help="the paper's Table 2, recomputed",
        description="Normalised sensitivities (dY/Y)/(dX/X) of injection delay, duration and "
        "quantity to k1, k2, piston diameter and coil temperature (kelvin basis), by central "
        "differences, beside the paper's Table 2.")
    parser.add_argument("--et", type=duration_arg, default=5e-3, metavar="TIME",
                        help="pulse (default 5ms, the pulse of the paper's figures)")
    parser.add_argument("--rail", type=pressure_arg, default=500e5, metavar="PRESSURE",
                        help="rail pressure (default 500bar)")
    parser.add_argument("--step", type=float, default=0.01,
                        help="relative perturbation each side (default 0.01)")
    add_params_argument(parser)
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.set_defaults(func=run)


def run(args) -> int:
    from vinjector.physics.calibration import validation_data
    from vinjector.physics.sensitivity import INPUTS, sensitivity_table

    if not 0 < args.step < 0.5:
        raise ValueError(f"--step {args.step} is outside (0, 0.5)")
    params = params_from_args(args)
    ours = sensitivity_table(params, args.et, args.rail, args.step)
    paper = validation_data()["table2"]
    if args.json:
        print_json({"pulse_s": ours.pulse_s, "rail_pressure_pa": ours.rail_pressure_pa,
                    "step": ours.step, "ours": ours.values, "paper": paper})
        return 0
    print(f"pulse {ours.pulse_s * 1e3:g} ms at {ours.rail_pressure_pa / 1e5:g} bar, central "
          f"differences of +-{ours.step * 100:g} % (Ts on the kelvin scale)\n")
    rows = []
    for out, values in ours.values.items():
        for name in INPUTS:
            p = paper[out][name]
            mark = "" if (p > 0) == (values[name] > 0) else "sign differs"
            rows.append((out.replace("injection_", ""), name, p, values[name], mark))
    print(table(["output", "input", "paper", "ours", ""], rows, digits=4))
    print("\nWhy signs differ: docs/model.md, 'Table 2'.")
    return 0
