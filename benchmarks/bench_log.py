"""MCAP logging cost: hot-path enqueue time, write throughput, file size per shot.

    .venv/bin/python benchmarks/bench_log.py [--seconds 10] [--rate 1000] [--writer process]
    .venv/bin/python benchmarks/bench_log.py --device      # also: the device with --log

Part 1 feeds a ``McapRecorder`` what the device reports per command at ``--rate`` commands/s
(rx frame, command, shot with its full 10 us trace, result, two tx frames; plus engine-state
frames at 100 Hz and status at 10 Hz), using real ``simulate_shot`` results computed
beforehand so that only the log is measured. It prints the cost of each recorder call on the
caller's thread, how long close() took to drain, drops, file size per shot, and then the
writer's peak throughput (everything enqueued at once).

Part 2 (``--device``) runs the device on the virtual bus in immediate mode with an
``McapRecorder`` and an ECU sending ``--rate`` commands/s, and prints the command-to-result
latency (device clock: p50/p99/max), lost commands and what reached the file.

Every recorder here has ``trace_memo=0``: the pool of shots repeats, and the trace stage's
memo would answer the repeats without re-running them; this benchmark measures the re-run.

Targets (issue 4): with full traces logged, p99 <= 1 ms at 1,000 commands/s, nothing lost,
nothing missing from the file.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import can
import numpy as np


def _pool(n: int = 64):
    from vinjector import simulate_shot

    rng = np.random.default_rng(1)
    pool = []
    for _ in range(n):
        et = float(rng.uniform(200e-6, 1500e-6))
        p = float(rng.uniform(300e5, 1800e5))
        pool.append(simulate_shot(et, p, sample_interval_s=10e-6))
    return pool


def _without_traces(pool):
    """The same shots as the device computes them when the writer recomputes traces."""
    from vinjector import simulate_shot

    return [simulate_shot(params=None, **dict(r.inputs, sample_interval_s=None)) for r in pool]


def _children_cpu_s() -> float:
    """CPU seconds of the child processes that have ended (the writer, and through it its
    trace stage)."""
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _pct(a) -> str:
    a = np.asarray(a) * 1e6
    return f"p50 {np.percentile(a, 50):7.1f}  p99 {np.percentile(a, 99):7.1f}  max {a.max():8.1f} us"


def bench_recorder(seconds: float, rate: float, writer: str, directory: str) -> None:
    from vinjector.log.mcap_recorder import McapRecorder
    from vinjector.log.reader import LogFile

    pool = _pool()
    samples = np.mean([len(r.trace) for r in pool])
    path = os.path.join(directory, "bench.mcap")
    rx = can.Message(arbitration_id=0x100, data=bytes(8), timestamp=time.time())
    tx = can.Message(arbitration_id=0x180, data=bytes(8), timestamp=time.time())
    es = can.Message(arbitration_id=0x110, data=bytes(8), timestamp=time.time())
    cmd = {"cylinder": 1, "pulse_type": "MAIN", "energizing_time_us": 800, "status": "ACCEPTED", "reason": ""}
    res = {"cylinder": 1, "status": "OK", "quantity_mg": 12.34, "latency_us": 250.0}
    costs = {"frame": [], "command": [], "shot": [], "result": [], "status": []}
    pc = time.perf_counter

    from vinjector import default_parameters

    rec = McapRecorder(path, writer=writer, trace_memo=0)
    for inj in range(1, 5):  # as the device does: the file is verifiable (replay --verify)
        rec.metadata(f"injector.{inj}.parameters",
                     {k: repr(v) for k, v in default_parameters().to_dict().items()})
    n = int(seconds * rate)
    period = 1.0 / rate
    start = pc()
    next_es = next_status = start
    for i in range(n):
        due = start + i * period
        while pc() < due:
            time.sleep(max(0.0, due - pc() - 0.0002))
        now = pc()
        if now >= next_es:
            rec.frame("rx", es)
            next_es += 0.01
        if now >= next_status:
            t = pc(); rec.status({"DeviceState": "RUNNING", "ShotsSimulated": i}); costs["status"].append(pc() - t)
            next_status += 0.1
        inj = 1 + i % 4
        t = pc(); rec.frame("rx", rx); costs["frame"].append(pc() - t)
        t = pc(); rec.command(dict(cmd, cylinder=inj)); costs["command"].append(pc() - t)
        t = pc(); rec.shot(inj, time.time_ns(), pool[i % len(pool)]); costs["shot"].append(pc() - t)
        t = pc(); rec.result(dict(res, cylinder=inj)); costs["result"].append(pc() - t)
        t = pc(); rec.frame("tx", tx); costs["frame"].append(pc() - t)
        rec.frame("tx", tx)
    fed = pc() - start
    depth = rec.stats()["queue_depth"]
    t = pc()
    rec.close()
    drain = pc() - t
    st = rec.stats()
    size = os.path.getsize(path)
    shots_in_file = sum(c for topic, c in LogFile(path).topics().items() if topic.endswith("/shot"))
    print(f"== recorder ({writer} writer): {n} commands at {rate:.0f}/s for {fed:.1f} s, "
          f"traces of {samples:.0f} samples x 8 signals")
    for kind, c in costs.items():
        if c:
            print(f"  {kind:8s} call on caller's thread: {_pct(c)}")
    print(f"  queue depth at end {depth}, max {st['max_queue_depth']} (bound {st['queue_size']}); "
          f"close() drained in {drain:.2f} s")
    print(f"  dropped: {st['dropped_total']}   shots in file: {shots_in_file} / {n}")
    print(f"  file {size / 1e6:.1f} MB = {size / n / 1e3:.2f} kB per shot "
          f"({size / fed / 1e6:.2f} MB/s at this rate)")

    bench_peak(writer, directory, int(min(n, 5000)), pool)


def bench_peak(writer: str, directory: str, m: int = 5000, pool=None) -> None:
    """Peak throughput: enqueue everything at once, time until the file is closed; and
    the writer's CPU per command (process writer)."""
    from vinjector import default_parameters
    from vinjector.log.mcap_recorder import McapRecorder
    from vinjector.log.reader import LogFile

    pool = pool or _pool()
    pc = time.perf_counter
    rx = can.Message(arbitration_id=0x100, data=bytes(8), timestamp=time.time())
    tx = can.Message(arbitration_id=0x180, data=bytes(8), timestamp=time.time())
    cmd = {"cylinder": 1, "pulse_type": "MAIN", "energizing_time_us": 800, "status": "ACCEPTED", "reason": ""}
    res = {"cylinder": 1, "status": "OK", "quantity_mg": 12.34, "latency_us": 250.0}
    bare = _without_traces(pool)
    for label, shots in (("traces handed in", pool), ("traces recomputed by the writer", bare)):
        path2 = os.path.join(directory, "peak.mcap")
        if writer == "process":
            # the writer's (and its trace stage's) start-up and shut-down, to take off
            cpu0 = _children_cpu_s()
            rec = McapRecorder(path2, writer=writer, trace_memo=0)
            for inj in range(1, 5):
                rec.injector_parameters(inj, default_parameters())
            rec.shot(1, time.time_ns(), shots[0])
            rec.close()
            fixed = _children_cpu_s() - cpu0
        cpu0 = _children_cpu_s()
        rec = McapRecorder(path2, writer=writer, trace_memo=0)
        for inj in range(1, 5):
            rec.injector_parameters(inj, default_parameters())
        t = pc()
        for i in range(m):
            inj = 1 + i % 4
            rec.frame("rx", rx)
            rec.command(dict(cmd, cylinder=inj))
            rec.shot(inj, time.time_ns(), shots[i % len(shots)])
            rec.result(dict(res, cylinder=inj))
            rec.frame("tx", tx)
            rec.frame("tx", tx)
        rec.close()
        elapsed = pc() - t
        size2 = os.path.getsize(path2)
        traces = sum(c for topic, c in LogFile(path2).topics().items() if topic.endswith("/trace"))
        print(f"  peak write throughput, {label}: {m / elapsed:.0f} commands/s "
              f"({m * 6 / elapsed:.0f} items/s, {size2 / elapsed / 1e6:.1f} MB/s to disk; "
              f"{traces}/{m} traces in the file)")
        if writer == "process":
            per = (_children_cpu_s() - cpu0 - fixed) / m
            split = rec.stats().get("cpu_s")
            how = ""
            if split:
                how = (f" (writer process {(split['writer']) / m * 1e6:.0f} us, trace stage "
                       f"{split['trace_stage'] / m * 1e6:.0f} us, start-up included)")
            print(f"    writer CPU per command: {per * 1e6:.0f} us{how}")


def bench_process_cost(writer: str, directory: str, n: int = 2000, rounds: int = 3) -> None:
    """CPU time per command of a device-like loop (simulate_shot with a 10 us trace, plus the
    recorder calls of one command), without and with a recorder: the log's cost in the
    device's own process, which wall-clock latencies on a busy machine hide."""
    from vinjector import simulate_shot
    from vinjector.log.mcap_recorder import McapRecorder
    from vinjector.log.recorder import Recorder

    simulate_shot(1e-3, 8e7, sample_interval_s=1e-5)
    msg = can.Message(arbitration_id=0x100, data=bytes(8), timestamp=time.time())

    def loop(rec) -> float:
        c = time.process_time()
        for i in range(n):
            rec.frame("rx", msg)
            rec.command({"cylinder": 1, "status": "ACCEPTED"})
            r = simulate_shot(3e-4 + (i % 50) * 2e-5, 8e7, sample_interval_s=1e-5)
            rec.shot(1, time.time_ns(), r)
            rec.result({"cylinder": 1, "status": "OK"})
            rec.frame("tx", msg)
            rec.frame("tx", msg)
        return (time.process_time() - c) / n

    base, logged = [], []
    for _ in range(rounds):
        base.append(loop(Recorder()))
        rec = McapRecorder(os.path.join(directory, "cost.mcap"), writer=writer,
                           trace_memo=0)
        logged.append(loop(rec))
        rec.close()
    b, m = min(base), min(logged)
    print(f"== cost in the device process ({writer} writer), CPU time per command incl. "
          f"simulate_shot with trace (best of {rounds})")
    print(f"  no log {b * 1e6:7.0f} us   with McapRecorder {m * 1e6:7.0f} us   "
          f"log cost {(m - b) * 1e6:+6.0f} us/command ({(m - b) / b * 100:+.0f} %)")


def bench_device(seconds: float, rate: float, writer: str | None, directory: str) -> None:
    """``writer=None``: the baseline, no log (the no-op Recorder) but traces still computed."""
    import uuid

    from vinjector.device import Device
    from vinjector.log.mcap_recorder import McapRecorder
    from vinjector.log.reader import LogFile
    from vinjector.testing.ecu import EcuClient

    from vinjector.log.recorder import Recorder

    path = os.path.join(directory, "device.mcap")
    channel = f"bench-log-{uuid.uuid4().hex[:6]}"
    rec = McapRecorder(path, writer=writer, trace_memo=0) if writer else Recorder()
    n = int(seconds * rate)
    with Device(interface="virtual", channel=channel, timing="immediate", recorder=rec,
                trace_interval_s=10e-6, shot_memo=0) as device, \
            EcuClient(interface="virtual", channel=channel) as ecu:
        ecu.start_engine_state(800.0, 2000.0)
        time.sleep(0.05)
        start = time.perf_counter()
        for i in range(n):
            due = start + i / rate
            while time.perf_counter() < due:
                time.sleep(max(0.0, due - time.perf_counter() - 0.0002))
            ecu.send_command(1 + i % 4, "MAIN", 300 + (i % 50) * 10, 0)
        ecu.wait_for(lambda: ecu.results_received >= n, timeout=10.0)
        stats = device.stats()
        received = ecu.results_received
        ecu_lat = [r.latency_s for r in ecu.results if r.latency_s is not None]
    if writer is None:
        print(f"== device, no log (traces at 10 us still computed), immediate timing, "
              f"{rate:.0f} commands/s for {seconds:.0f} s")
        if ecu_lat:
            print(f"  latency (ECU round trip) {_pct(ecu_lat)}")
        print(f"  commands {n}, results received {received}, lost {n - received}; "
              f"device shots {stats.shots_simulated}, overruns {stats.overruns}")
        return
    t = time.perf_counter()
    rec.close()
    drain = time.perf_counter() - t
    log = LogFile(path)
    lat = [m.data["latency_us"] * 1e-6 for m in log.messages(topic_filter=lambda tp: tp.endswith("/result"))]
    shots = sum(c for topic, c in log.topics().items() if topic.endswith("/shot"))
    traces = sum(c for topic, c in log.topics().items() if topic.endswith("/trace"))
    size = os.path.getsize(path)
    print(f"== device + McapRecorder ({writer} writer), immediate timing, {rate:.0f} commands/s for {seconds:.0f} s")
    print(f"  latency (device clock)   {_pct(lat)}")
    if ecu_lat:
        print(f"  latency (ECU round trip) {_pct(ecu_lat)}")
    print(f"  commands {n}, results received {received}, lost {n - received}; "
          f"device shots {stats.shots_simulated}, overruns {stats.overruns}")
    print(f"  in file: {shots} shots, {traces} traces, {len(lat)} results; recorder dropped "
          f"{rec.stats()['dropped_total']}; close() drained in {drain:.2f} s")
    print(f"  file {size / 1e6:.1f} MB = {size / max(1, shots) / 1e3:.2f} kB per shot")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--rate", type=float, default=1000.0, help="commands per second")
    parser.add_argument("--writer", choices=["process", "thread"], default="process")
    parser.add_argument("--device", action="store_true",
                        help="also run the device: without a log (baseline), then with one")
    parser.add_argument("--device-only", action="store_true", help="skip the recorder part")
    parser.add_argument("--peak-only", action="store_true",
                        help="only the writer's peak throughput and CPU per command")
    parser.add_argument("--keep", metavar="DIR", help="write the files here and keep them")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        directory = args.keep or tmp
        os.makedirs(directory, exist_ok=True)
        if args.peak_only:
            print(f"== writer peak ({args.writer} writer)")
            bench_peak(args.writer, directory)
            return 0
        if not args.device_only:
            bench_recorder(args.seconds, args.rate, args.writer, directory)
            bench_process_cost(args.writer, directory)
        args.device = args.device or args.device_only
        if args.device:
            bench_device(args.seconds, args.rate, None, directory)
            bench_device(args.seconds, args.rate, args.writer, directory)
    return 0


if __name__ == "__main__":
    sys.exit(main())
