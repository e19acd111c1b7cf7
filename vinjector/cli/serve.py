"""``vinjector serve``: run the virtual injector device on a CAN bus.

Defaults follow python-can's configuration (``can.rc``, ``CAN_INTERFACE``, ``CAN_CHANNEL``,
``CAN_CONFIG``, ``~/.canrc``); with nothing configured the device runs on the in-process
``virtual`` bus. ``--demo`` starts the device together with a built-in ECU on a private
virtual bus, runs a short engine sequence, prints the results and exits.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
import time
from typing import Any

from vinjector.cli._common import SIMULATION_CHOICES, TIMING_CHOICES
from vinjector.clock import CLOCKS
from vinjector.errors import UsageError
from vinjector.units import parse_duration_s, parse_fraction

log = logging.getLogger("vinjector.serve")


def _bus_option(text: str) -> tuple[str, Any]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"bus option {text!r} is not KEY=VALUE (e.g. port=43113)")
    import can

    return key.strip(), can.util.cast_from_string(value.strip())


def _trace_interval(text: str) -> float:
    if str(text).strip() in ("0", "off", "none"):
        return 0.0
    return parse_duration_s(text)


def _shot_memo(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 100_000:
        raise argparse.ArgumentTypeError(f"--shot-memo {text!r}: expected a whole number of "
                                         "shots 0..100000 (0 = keep none)")
    return value


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "serve", help="run the virtual injector on a CAN bus",
        description="Run the virtual injector device on a CAN bus: decode ECU_InjectionCmd, "
                    "simulate each shot, answer with VINJ_InjectionResult. Stops cleanly on "
                    "SIGINT/SIGTERM. Try `vinjector serve --demo` first.")
    p.add_argument("--interface", default=None,
                   help="python-can interface (virtual, socketcan, udp_multicast, ...); "
                        "default: python-can's configuration, else virtual")
    p.add_argument("--channel", default=None, help="channel, e.g. vcan0 (default: configured)")
    p.add_argument("--bus-option", action="append", type=_bus_option, default=[],
                   metavar="KEY=VALUE",
                   help="extra python-can bus argument, repeatable (e.g. port=43113, fd=True)")
    p.add_argument("--dbc", default=None, help="DBC file (default: the packaged vinjector.dbc)")
    p.add_argument("--injectors", type=int, default=4, help="number of cylinders 1..8 (default 4)")
    # As every command with --params, but the device's default preset, not the physics'.
    p.add_argument("--injector", metavar="NAME",
                   help="injector preset of every cylinder (vinjector injectors lists them; "
                        "default: passenger-car, the pulses ECUs send)")
    p.add_argument("--params", metavar="FILE.toml",
                   help="parameter TOML over the preset (default: the preset as it is)")
    p.add_argument("--tolerance", type=parse_fraction, default=0.0,
                   help="seeded scatter of the manufacturing parameters per injector, e.g. 2%%")
    p.add_argument("--seed", type=int, default=0, help="seed of the tolerance scatter (default 0)")
    p.add_argument("--timing", choices=TIMING_CHOICES, default="realtime", metavar="TIMING",
                   help="realtime: answer when the simulated injection has ended (default); "
                        "immediate: as soon as computed")
    p.add_argument("--queue-limit", type=int, default=128,
                   help="commands waiting for simulation before OVERLOAD (default 128)")
    # 50 ms, not the Device's 100 ms: at 5,000 commands/s from another process
    # (bench_device.py --mode udp --rate 5000) a queued command's wait is most of the worst
    # answer: 110 ms with 100 ms, 77-101 ms (89 beyond the freezes) with 50 ms, within
    # issue 14's 100 ms beyond the machine's freezes, and fewer OVERLOAD answers.
    p.add_argument("--queue-wait", type=parse_duration_s, default=0.05, metavar="DURATION",
                   help="longest a command may wait for its simulation before it is answered "
                        "OVERLOAD (default 50ms)")
    p.add_argument("--exclusive", action="store_true",
                   help="exit with status 2 when another device answers on the bus (frames "
                        "on this device's own result or status IDs that it did not send); "
                        "without it the device warns and serves on")
    p.add_argument("--workers", type=int, default=1,
                   help="simulation workers, cylinders shared among them (default 1: the "
                        "receiving thread simulates; more: a thread each)")
    p.add_argument("--no-overlap", dest="overlap", action="store_false",
                   help="with one worker: the receiving thread simulates every command "
                        "itself (default: it hands queued commands to the worker thread, so "
                        "receiving and simulating overlap on two cores)")
    p.add_argument("--simulation", choices=SIMULATION_CHOICES, default="thread",
                   metavar="WHERE",
                   help="thread: compute shots in the device's threads (default); process: in "
                        "child processes (no GIL contention, several cores; slower start)")
    p.add_argument("--shot-memo", type=_shot_memo, default=None, metavar="N",
                   help="shots from rest each injector keeps, to answer a repeated pulse "
                        "without integrating it again, bit for bit the same (default: the "
                        "device's, 128; 0 = none)")
    p.add_argument("--log", default=None, metavar="RUN.mcap", help="record the run to MCAP")
    p.add_argument("--trace-interval", type=_trace_interval, default=None, metavar="DURATION",
                   help="sample interval of the shot traces in the log (default 10us with "
                        "--log; 0 = no traces)")
    p.add_argument("--duration", type=parse_duration_s, default=None,
                   help="stop after this long (e.g. 30s; default: until SIGINT/SIGTERM)")
    p.add_argument("--demo", action="store_true",
                   help="run a built-in ECU against the device on a private virtual bus, "
                        "print the results and exit")
    p.add_argument("--json", action="store_true", help="with --demo: print JSON, not a table")
    p.add_argument("--clock", choices=CLOCKS, default=None,
                   help="with --demo: virtual (default: simulated time, the same answers on "
                        "every run, faster than real time) or wall; a device serving a bus "
                        "runs on the wall clock")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    p.set_defaults(func=run)


def _make_recorder(args):
    if not args.log:
        from vinjector.log.recorder import Recorder

        return Recorder()
    try:
        from vinjector.log.mcap_recorder import McapRecorder
    except ImportError as exc:
        raise UsageError(f"--log {args.log}: MCAP logging is not available ({exc})") from None
    memo = {} if args.shot_memo is None else {"trace_memo": args.shot_memo}
    return McapRecorder(args.log, trace_interval_s=_trace_interval_s(args) or None, **memo)


def _trace_interval_s(args) -> float:
    trace = args.trace_interval
    if trace is None:
        trace = 10e-6 if args.log else 0.0
    return trace


def _device_kwargs(args, recorder) -> dict[str, Any]:
    # With --log the recorder has the interval and recomputes the traces in its writer
    # process; the device then simulates without them.
    trace = None if args.log else _trace_interval_s(args)
    return dict(dbc=args.dbc, injectors=args.injectors, injector=args.injector,
                params=args.params,
                tolerance=args.tolerance, seed=args.seed, timing=args.timing,
                recorder=recorder, trace_interval_s=trace or None,
                queue_limit=args.queue_limit, queue_wait_s=args.queue_wait,
                workers=args.workers, overlap=args.overlap,
                simulation=args.simulation,
                freeze_gc=True,      # our own process: no full-collection stalls later
                **({} if args.shot_memo is None else {"shot_memo": args.shot_memo}))


def run(args) -> int:
    logging.basicConfig(level=logging.WARNING - 10 * min(args.verbose, 2),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.json and not args.demo:
        raise UsageError("--json goes with --demo")
    if args.clock == "virtual" and not args.demo:
        raise UsageError("--clock virtual goes with --demo: a device serving a bus for other "
                         "processes runs on the wall clock (virtual time needs every party "
                         "in this process)")
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration {args.duration:g} s: expected a duration > 0 (e.g. 30s; "
                         "without --duration the device serves until SIGINT/SIGTERM)")
    from vinjector.device.injectors import base_parameters

    base_parameters(args.params, args.injector)   # a bad name or file: exit 2 before any log
    if args.demo:
        return _run_demo(args)
    _check_bus_config(args)
    from vinjector.device import Device

    recorder = _make_recorder(args)
    stop = threading.Event()
    received: list[int] = []

    def on_signal(signum, frame) -> None:
        received.append(signum)
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        device = Device(interface=args.interface, channel=args.channel,
                        bus_kwargs=dict(args.bus_option), **_device_kwargs(args, recorder))
        _start(device)
        print(f"vinjector serve: {device.describe()}; stop with Ctrl-C", file=sys.stderr,
              flush=True)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        second = False
        while not stop.is_set():
            if args.exclusive and device.second_device.is_set():
                second = True
                break
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                break
            stop.wait(0.05 if left is None else min(0.05, left))
        device.stop()
        st = device.stats()
        why = ("signal " + str(received[0]) if received
               else "another device on the bus, --exclusive" if second else "done")
        print(f"vinjector serve: stopped ({why}); {st.commands_received} commands, "
              f"{st.shots_simulated} shots ({st.shots_from_memo} from the memo), "
              f"{st.commands_rejected} rejected, "
              f"{st.overruns} overload, {st.frames_ignored} frames ignored, worst latency "
              f"{st.worst_latency_s * 1e3:.2f} ms; {device.describe_losses()}",
              file=sys.stderr, flush=True)
        if second:
            print("vinjector serve: error: another device answers on this bus (frames on "
                  "this device's own result or status IDs that it did not send); exit 2 "
                  "(--exclusive)", file=sys.stderr, flush=True)
            return 2
    finally:
        failures = recorder.close()   # a log that lost records says so (and exits 1)
        for s, handler in previous.items():
            signal.signal(s, handler)
    if failures:
        print(failures.line(), file=sys.stderr, flush=True)
        return 1
    return 0


def _check_bus_config(args) -> None:
    """python-can's own checks of the bus configuration (a port out of range, ...) as one
    error that names the interface and channel."""
    from vinjector.bus import bus_config

    try:
        bus_config(args.interface, args.channel, **dict(args.bus_option))
    except ValueError as exc:
        if str(exc).startswith("CAN interface "):   # an unknown interface: names them all
            raise
        name = lambda v: "(python-can's configuration)" if v is None else repr(v)  # noqa: E731
        raise UsageError(f"cannot open CAN interface {name(args.interface)} channel "
                         f"{name(args.channel)}: {exc}") from None


class _NeverOpened(logging.Filter):
    """python-can's bus whose constructor failed still warns, when it is collected, that it
    "was not properly shut down": it never opened, and the error says why."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "not properly shut down" not in record.getMessage()


def _start(device) -> None:
    """``device.start()``; a bus that will not open is one ``UsageError`` naming the
    interface, the channel and python-can's reason (for a configuration it refuses,
    python-can raises its CanError, OSError, ValueError, TypeError or struct.error)."""
    import gc
    import struct

    import can

    bus_log, quiet = logging.getLogger("can.bus"), _NeverOpened()
    bus_log.addFilter(quiet)
    try:
        try:
            device.start()
            return
        except (can.CanError, OSError, ValueError, TypeError, struct.error) as exc:
            if device.bus is not None:      # the bus opened: something else failed
                raise
            reason = " ".join(str(exc).split()) or type(exc).__name__
        if not reason.startswith("cannot open CAN interface"):
            cfg = device.bus_config
            reason = (f"cannot open CAN interface {cfg.get('interface')!r} channel "
                      f"{cfg.get('channel')!r}: {reason}")
        gc.collect()                        # the half-made bus goes now, quietly
    finally:
        bus_log.removeFilter(quiet)
    raise UsageError(reason)


def _run_demo(args) -> int:
    from vinjector.testing.demo import format_table, run_demo

    recorder = _make_recorder(args)
    try:
        report = run_demo(recorder=recorder, clock=args.clock or "virtual",
                          **{k: v for k, v in _device_kwargs(args, recorder).items()
                             if k != "recorder"})
    finally:
        failures = recorder.close()
    if failures:
        print(failures.line(), file=sys.stderr, flush=True)
        return 1
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(format_table(report))
    return 0 if report["ok"] else 1
