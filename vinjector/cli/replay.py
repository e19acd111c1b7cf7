"""``vinjector replay``: re-run a log's shots through the model, or play its frames onto a bus.

    vinjector replay run.mcap --verify
    vinjector replay run.mcap --to-bus [--interface virtual --channel vcan0] [--speed 2]
    vinjector replay candump.log --to-bus --as-fast-as-possible
"""

from __future__ import annotations

import argparse
import math
import sys

from vinjector.errors import UsageError


#: The longest recorded span played in real time (scaled by --speed): longer is a damaged
#: timestamp or a mistake (--as-fast-as-possible plays any span).
MAX_PLAY_SPAN_S = 7 * 24 * 3600.0
MAX_WAIT_S = 3600.0


def _id_list(text: str) -> list[int]:
    try:
        ids = [int(part, 0) for part in text.split(",") if part.strip()]
    except ValueError:
        raise UsageError(f"--ids {text!r}: expected comma-separated frame IDs like 0x100,0x110") from None
    for i in ids:
        if not 0 <= i <= 0x1FFFFFFF:
            raise UsageError(f"--ids: {i:#x} is not a CAN ID (0 to 0x1FFFFFFF)")
    return ids


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "replay",
        help="re-run a log's shots (--verify) or play its ECU frames onto a bus (--to-bus)",
        description="Re-run every logged shot through the model with the logged parameters "
        "and inputs and compare with the logged results (--verify; exit status 1 on any "
        "mismatch), or play the recorded ECU->device frames onto a CAN bus with their "
        "original spacing (--to-bus). --to-bus also reads python-can's log formats "
        "(.log, .asc, .blf, ...).",
    )
    p.add_argument("file", help="a vinjector .mcap log (or, with --to-bus, any python-can log)")
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--verify", action="store_true", help="re-run the shots and compare")
    mode.add_argument("--to-bus", action="store_true", help="play the ECU frames onto a bus")
    g = p.add_argument_group("--verify")
    g.add_argument("--rtol", type=float, default=0.0,
                   help="relative tolerance (default 0: results must be identical)")
    g.add_argument("--no-traces", action="store_true", help="compare shot summaries only")
    g.add_argument("--max-print", type=int, default=20, metavar="N",
                   help="print at most N mismatches (default 20)")
    b = p.add_argument_group("--to-bus")
    b.add_argument("--interface", help="python-can interface (default: python-can's config, "
                   "else virtual)")
    b.add_argument("--channel", help="channel (default: python-can's config)")
    b.add_argument("--bitrate", type=int, help="bitrate, where the interface takes one")
    b.add_argument("--speed", type=float, default=1.0, help="play N times faster (default 1)")
    b.add_argument("--as-fast-as-possible", action="store_true", help="ignore the recorded spacing")
    b.add_argument("--dbc", help="DBC naming the device's frames, which are not played "
                   "(default: the packaged vinjector.dbc)")
    b.add_argument("--all-frames", action="store_true",
                   help="play every recorded frame, not only ECU->device ones")
    b.add_argument("--ids", type=_id_list, help="play only these frame IDs (e.g. 0x100,0x110)")
    b.add_argument("--priority", action="store_true",
                   help="play under real-time scheduling (SCHED_FIFO) where permitted, for "
                   "sub-millisecond spacing on a busy machine")
    b.add_argument("--wait", type=float, default=0.0, metavar="S",
                   help="wait S seconds after opening the bus before playing")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar (default: when stderr is a terminal)")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.verify:
        return _verify(args)
    return _to_bus(args)


def _verify(args) -> int:
    import os

    from vinjector.log.progress import byte_progress
    from vinjector.log.replay import verify

    if not 0 <= args.rtol <= 1:
        raise UsageError(f"--rtol {args.rtol} must be between 0 and 1")
    with byte_progress(os.path.getsize(args.file), "verify", args.progress) as progress:
        report = verify(args.file, rtol=args.rtol, traces=not args.no_traces, progress=progress)
    from vinjector.cli.report import damage_note

    damage = damage_note(args.file)
    for note in report.notes + ([damage] if damage else []):
        print(f"note: {note}")
    for m in report.mismatches[: max(0, args.max_print)]:
        print(f"MISMATCH {m.describe()}")
    hidden = len(report.mismatches) - max(0, args.max_print)
    if hidden > 0:
        print(f"... and {hidden} more mismatches")
    per = ", ".join(f"injector {k}: {v}" for k, v in sorted(report.per_injector.items()))
    print(f"{report.shots} shots re-run ({per or 'none'}), {report.shots_with_trace} with traces; "
          f"{report.mismatching_shots} mismatching")
    if report.shots == 0:
        print("nothing to verify: the file has no shots", file=sys.stderr)
        return 1
    print("OK: every shot reproduced" if report.ok else "FAILED: results differ from the log")
    return 0 if report.ok else 1


def _to_bus(args) -> int:
    import time

    from vinjector.bus import open_bus
    from vinjector.log.replay import play, recorded_frames

    if not (0 < args.speed < math.inf):
        raise UsageError(f"--speed {args.speed} must be a number > 0")
    if not 0 <= args.wait <= MAX_WAIT_S:
        raise UsageError(f"--wait {args.wait} must be 0 to {MAX_WAIT_S:g} seconds")
    if args.bitrate is not None and not 0 < args.bitrate <= 20_000_000:
        raise UsageError(f"--bitrate {args.bitrate} is not a CAN bitrate (1 to 20000000 bit/s)")
    if args.dbc is not None:
        from vinjector.log.replay import device_sent_ids

        device_sent_ids(args.dbc)  # a --dbc that is not a DBC is refused, used or not
    frames = recorded_frames(args.file, dbc=args.dbc, all_frames=args.all_frames, ids=args.ids)
    if args.file.lower().endswith(".mcap"):
        from vinjector.cli.report import damage_note

        damage = damage_note(args.file)
        if damage:
            print(f"note: {damage}")
    if not frames:
        print(f"{args.file}: no frames to play", file=sys.stderr)
        return 1
    play_s = frames[-1].offset_s / args.speed
    if not args.as_fast_as_possible and not play_s <= MAX_PLAY_SPAN_S:
        raise UsageError(f"{args.file}: playing its {frames[-1].offset_s:g} s at speed "
                         f"{args.speed:g} would take {play_s:g} s, more than the "
                         f"{MAX_PLAY_SPAN_S:g} s allowed (a damaged timestamp?); use "
                         "--speed or --as-fast-as-possible")
    kwargs = {"bitrate": args.bitrate} if args.bitrate else {}
    bus = open_bus(args.interface, args.channel, **kwargs)
    try:
        if args.wait > 0:
            time.sleep(args.wait)
        span = frames[-1].offset_s
        print(f"playing {len(frames)} frames ({span:.3f} s recorded) on {bus.channel_info}"
              + (" as fast as possible" if args.as_fast_as_possible else f" at speed {args.speed:g}"))
        report = play(frames, bus, speed=args.speed, as_fast_as_possible=args.as_fast_as_possible,
                      priority=args.priority)
    finally:
        bus.shutdown()
    print(f"sent {report.frames} frames in {report.duration_s:.3f} s; "
          f"late by at most {report.max_late_s * 1e3:.3f} ms (mean {report.mean_late_s * 1e3:.3f} ms)")
    return 0
