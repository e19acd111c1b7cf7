"""``vinjector report``: statistics of a log, and a self-contained HTML page with plots.

    vinjector report run.mcap
    vinjector report run.mcap --html report.html
"""

from __future__ import annotations

import argparse
import os


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "report",
        help="review a log: shots, quantities, rejections, latency; --html writes plots",
        description="Print per-injector shot counts and quantity statistics, rejected "
        "commands by reason and command-to-result latency percentiles of a vinjector MCAP "
        "log; --html also writes a self-contained page with trace overlays, quantity over "
        "time and a latency histogram. Works on logs cut short by a crash.",
    )
    p.add_argument("file", help="a vinjector .mcap log")
    p.add_argument("--html", metavar="FILE.html", help="write the HTML report here")
    p.add_argument("--json", action="store_true", help="print the statistics as JSON")
    p.add_argument("--validate", action="store_true",
                   help="also check the file with the mcap library (CRCs, summary, every message "
                   "indexed and valid against its schema); exit status 1 if it fails")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar (default: when stderr is a terminal and the file is large)")
    p.set_defaults(func=run)


def damage_note(path) -> str | None:
    """Where a log without its summary stops being readable, and why (None: it does not)."""
    from vinjector.log.reader import LogFile

    return LogFile(path).damage


def run(args) -> int:
    import json

    from vinjector.log.progress import byte_progress
    from vinjector.log.report import analyse, format_html, format_text

    with byte_progress(os.path.getsize(args.file), "report", args.progress) as progress:
        rep = analyse(args.file, progress=progress)
    damage = None if rep.complete else damage_note(args.file)
    if args.json:
        print(json.dumps(dict(rep.to_dict(), damage=damage), indent=2, allow_nan=False,
                         default=str))
    else:
        print(format_text(rep))
        if damage:
            print(f"note: {damage}")
    if args.html:
        page = format_html(rep)
        with open(args.html, "w", encoding="utf-8") as f:
            f.write(page)
        if not args.json:
            print(f"wrote {args.html} ({len(page) / 1e3:.0f} kB)")
    if args.validate:
        from vinjector.log.validate import check_file

        check = check_file(args.file)
        print(check.describe())
        return 0 if check.ok else 1
    return 0
