"""``vinjector scenario run|check FILE...``: scripted ECU scenarios (see docs/scenarios.md)."""

from __future__ import annotations

import sys

from vinjector.clock import CLOCKS
from vinjector.errors import UsageError


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        "scenario",
        help="run or check scripted ECU scenarios (TOML files)",
        description="Play the ECU's part of scenario files on the bus and check what the "
        "device answers; or check the files without running them.",
    )
    sub = parser.add_subparsers(dest="scenario_command", metavar="ACTION")
    sub.required = True

    run_p = sub.add_parser("run", help="run scenarios; exit 0 only when every expectation holds",
                         description="Run scenario files in order. Exit status 0 when every "
                         "expectation of every file holds, 1 when one fails, 2 when a file "
                         "has mistakes (nothing is sent then).")
    run_p.add_argument("files", nargs="+", metavar="FILE", help="scenario TOML files")
    run_p.add_argument("--interface", default=None,
                     help="python-can interface (default: in-process devices get a private "
                     "virtual bus; external ones python-can's configuration)")
    run_p.add_argument("--channel", default=None, help="python-can channel, e.g. vcan0")
    run_p.add_argument("--dbc", default=None, help="DBC file (default: the packaged one)")
    run_p.add_argument("--clock", choices=CLOCKS, default=None,
                     help="virtual: simulated time, the same run on any machine at any load "
                     "(the default for in-process devices; a file's [device] clock "
                     "otherwise); wall: the host's clock (the only one for external "
                     "devices and real buses)")
    run_p.add_argument("--junit", default=None, metavar="REPORT.xml",
                     help="write a JUnit XML report (one testcase per expectation)")
    run_p.add_argument("--log", default=None, metavar="RUN.mcap",
                     help="record the run to an MCAP file (one file per scenario: "
                     "RUN-<name>.mcap when several are run)")
    run_p.add_argument("--progress", dest="progress", action="store_true", default=None,
                     help="show the progress bar even when stderr is not a terminal")
    run_p.add_argument("--no-progress", dest="progress", action="store_false",
                     help="no progress bar")
    run_p.add_argument("--failures-only", action="store_true",
                     help="list only failed expectations in the tables")
    run_p.set_defaults(scenario_func=run_cmd)

    check = sub.add_parser("check", help="check scenario files without running them",
                           description="Report every mistake with its line and a hint; "
                           "exit 0 when all files are fine, 1 otherwise.")
    check.add_argument("files", nargs="+", metavar="FILE")
    check.add_argument("--dbc", default=None, help="DBC file (default: the packaged one)")
    check.set_defaults(scenario_func=check_cmd)
    parser.set_defaults(func=run)


def run(args) -> int:
    return args.scenario_func(args)


def check_cmd(args) -> int:
    from vinjector.scenario import check_file, load_database

    db = load_database(args.dbc)
    bad = 0
    for path in args.files:
        mistakes = check_file(path, db=db)
        if mistakes:
            bad += 1
            for m in mistakes:
                print(m)
        else:
            print(f"{path}: ok")
    if bad:
        sys.stdout.flush()
        print(f"{bad} of {len(args.files)} files have mistakes", file=sys.stderr)
    return 1 if bad else 0


def _log_path(base: str, name: str, many: bool) -> str:
    if not many:
        return base
    stem = base[:-5] if base.endswith(".mcap") else base
    return f"{stem}-{name}.mcap"


def run_cmd(args) -> int:
    from vinjector.scenario import (
        ScenarioError,
        format_table,
        load_database,
        load_scenario,
        run_scenario,
        write_junit,
    )

    if args.interface is not None:
        import can

        if args.interface not in can.interfaces.VALID_INTERFACES:
            raise UsageError(f"--interface {args.interface!r} is not a python-can interface "
                             f"(one of: {', '.join(sorted(can.interfaces.VALID_INTERFACES))})")
    db = load_database(args.dbc)
    # Every file is checked before anything is sent.
    scenarios = []
    failed_check = False
    for path in args.files:
        try:
            scenarios.append(load_scenario(path, db=db))
        except ScenarioError as exc:
            failed_check = True
            for m in exc.mistakes:
                print(m, file=sys.stderr)
    from vinjector.scenario.runner import scenario_clock

    for scenario in scenarios:
        try:
            scenario_clock(scenario, args.clock, args.interface)
        except ValueError as exc:
            failed_check = True
            print(f"{scenario.path or scenario.name}: {exc}", file=sys.stderr)
    if failed_check:
        print("scenario files have mistakes; nothing was run", file=sys.stderr)
        return 2
    reports = []
    log_failed = False
    for scenario in scenarios:
        recorder = None
        if args.log:
            from vinjector.log import McapRecorder

            # (shot_memo = 0: every shot integrated, every trace re-run)
            memo = scenario.device.shot_memo
            recorder = McapRecorder(_log_path(args.log, scenario.name, len(scenarios) > 1),
                                    **({} if memo is None else {"trace_memo": memo}))
        try:
            report = run_scenario(scenario, db=db, interface=args.interface,
                                  channel=args.channel, recorder=recorder, clock=args.clock,
                                  progress=(sys.stderr.isatty() if args.progress is None
                                            else args.progress))
        finally:
            if recorder is not None and recorder.close():
                print(recorder.failures.line(), file=sys.stderr)
                log_failed = True
        reports.append(report)
        print(format_table(report, only_failures=args.failures_only))
        print()
        sys.stdout.flush()
    if args.junit:
        write_junit(reports, args.junit)
    passed = sum(r.passed for r in reports)
    print(f"{passed}/{len(reports)} scenarios passed")
    return 0 if passed == len(reports) and not log_failed else 1
