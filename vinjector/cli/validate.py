"""``vinjector validate``: the model beside the paper's Table 1 and figures."""

from __future__ import annotations

from vinjector.cli._common import add_params_argument, params_from_args, print_json, table


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        "validate", help="compare with the paper's Table 1 and Figs. 3-8",
        description="Table 1 (measured, the paper's model, ours, error), the 5 ms figure "
        "values beside ours, and a leave-one-out check of the calibration. Exits 1 when a row "
        "misses its tolerance.")
    parser.add_argument("--solver", choices=("fast", "reference"), default="fast")
    parser.add_argument("--no-loo", action="store_true", help="skip the leave-one-out check")
    add_params_argument(parser)
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.set_defaults(func=run)


def _rows(checks, with_paper=False):
    for c in checks:
        row = [c.name, c.target]
        if with_paper:
            row.append(c.paper_model)
            row.append(100.0 * (c.paper_model / c.target - 1.0))
        row += [c.ours, c.error_pct, f"+-{c.tolerance_pct:g}", "ok" if c.ok else "FAIL"]
        yield row


def run(args) -> int:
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
