"""``vinjector sweep``: a fleet study (scatter, Monte Carlo or Sobol) on a Dask cluster."""

from __future__ import annotations

from pathlib import Path

from vinjector.cli._common import print_json, table


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        "sweep", help="fleet study: injector scatter, Monte Carlo or Sobol, on Dask",
        description="Run a study file (docs/sweep.md): every injector of a scattered fleet at "
        "every operating point, on a local Dask cluster (default: all cores) or an existing "
        "one; rows to partitioned Parquet, a summary per operating point, a fan chart, "
        "Sobol indices.")
    parser.add_argument("study", metavar="STUDY.toml")
    parser.add_argument("--out", required=True, metavar="RESULTS.parquet",
                        help="result directory (partitioned Parquet; a previous result there "
                        "is replaced)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N",
                       help="worker processes of the local cluster (default: all cores)")
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                       help="run on an existing cluster (dask scheduler / dask worker)")
    parser.add_argument("--injectors", type=int, metavar="N",
                        help="override the study's number of injectors (Sobol: base sample)")
    parser.add_argument("--plot", metavar="FAN.png", help="fan chart of quantity")
    parser.add_argument("--json", action="store_true", help="summary (and indices) as JSON")
    parser.set_defaults(func=run)


def run(args) -> int:
    from vinjector.errors import UsageError
    from vinjector.sweep import load_study
    from vinjector.sweep import run as run_study

    study = load_study(args.study)
    if args.injectors is not None:
        study = study.with_injectors(args.injectors)
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers {args.workers} must be at least 1")
    if args.plot and not Path(args.plot).resolve().parent.is_dir():
        raise UsageError(f"--plot {args.plot}: directory {Path(args.plot).parent} does not "
                         "exist")
    result = run_study(study, args.out, workers=args.workers, scheduler=args.scheduler,
                       progress=True)
    if args.plot:
        from vinjector.sweep.plots import save_fan_chart

        save_fan_chart(result.summary, args.plot, kind=study.kind,
                       title=f"{study.name}: {study.parameter_sets} injectors, "
                       f"{study.injector}")
    if args.json:
        print_json(result.to_dict())
        return 0
    print(render(result))
    return 0


def _op_columns(study, row) -> list:
    if study.kind == "grid":
        return [f"{row['rail_pressure_bar']:g}", f"{row['energizing_time_us']:g}"]
    return [f"{row['rail_pressure_bar']:g}", row["program"]]


def render(result) -> str:
    study = result.study
    op_headers = ["bar", "ET us" if study.kind == "grid" else "pattern"]
    out = [f"{study.name}: {study.method}, {study.parameter_sets} parameter sets x "
           f"{study.operating_points} operating points = {result.shots} shots on "
           f"{result.workers} worker{'s' if result.workers != 1 else ''} in {result.wall_s:.1f} s; rows in {result.path}"]
    stats = ["mean", "std", "p1", "p5", "p50", "p95", "p99"]
    for name, label in (("quantity_mg", "quantity (mg)"),
                        ("hydraulic_delay_us", "hydraulic delay (us)"),
                        ("injection_duration_us", "injection duration (us)")):
        digits = 3 if name == "quantity_mg" else 1
        rows = []
        for row in result.summary:
            extra = [f"{row['injected_share'] * 100:.0f}"] if name == "quantity_mg" else []
            rows.append(_op_columns(study, row) + extra + [row[name][s] for s in stats])
        headers = op_headers + (["inj %"] if name == "quantity_mg" else []) + [
            s.upper() if s.startswith("p") else s for s in stats]
        out += ["", label, table(headers, rows, digits)]
    if result.sobol:
        names = [s.name for s in study.scatter]
        headers = op_headers + [f"S1 {short(n)}" for n in names] + \
            [f"ST {short(n)}" for n in names]
        rows = [_op_columns(study, e) + [e["indices"][n]["S1"] for n in names]
                + [e["indices"][n]["ST"] for n in names] for e in result.sobol]
        out += ["", "Sobol indices of quantity (first order S1, total ST)",
                table(headers, rows, 2)]
        out.append("  " + "; ".join(f"{short(n)} = {n}" for n in names))
    return "\n".join(out)


def short(name: str) -> str:
    """A column title for a parameter: its words' initials before the unit."""
    words = name.split("_")
    units = {"m", "n", "ohm", "a", "kg", "s", "pa", "v", "c"}
    body = [w for w in words if w not in units and not w.startswith("per")
            and not any(ch.isdigit() for ch in w)]
    return "".join(w[0] for w in body) if len(body) > 1 else body[0]
