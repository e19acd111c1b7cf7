"""Device benchmark: command-to-result latency on the virtual bus in immediate timing.

    .venv/bin/python benchmarks/bench_device.py                 # 1000 cmd/s for 10 s + ceiling
    .venv/bin/python benchmarks/bench_device.py --rate 2000 --duration 5 --no-ceiling
    .venv/bin/python benchmarks/bench_device.py --log /tmp/bench.mcap   # with the MCAP log

Targets (issue 3): p99 <= 1 ms at 1,000 commands/s with nothing lost; ceiling (highest rate
with p99 < 5 ms and nothing lost) >= 2,000 commands/s. Latency is measured on the ECU side
(from just after ``bus.send`` of the command to the reception of the second result frame),
device and ECU in one process as a user's test would have them. The figures are printed,
never asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import uuid

import numpy as np

from vinjector.device import Device
from vinjector.testing import EcuClient
from vinjector.wire import Status


def run_rate(rate: float, duration: float, injectors: int = 4, energizing_time_us: int = 800,
             rail_bar: float = 800.0, recorder=None, grace_s: float = 2.0,
             trace_interval_s: float | None = None, workers: int = 1,
             simulation: str = "thread") -> dict:
    """Send ``rate`` commands/s for ``duration`` s (cylinders round robin); return figures."""
    channel = f"bench-{uuid.uuid4().hex[:8]}"
    with Device(interface="virtual", channel=channel, timing="immediate", injectors=injectors,
                recorder=recorder, trace_interval_s=trace_interval_s,
                workers=workers, simulation=simulation) as dev, \
            EcuClient(interface="virtual", channel=channel) as ecu:
        ecu.start_engine_state(rail_bar)
        time.sleep(0.05)
        handles = []
        n = int(round(rate * duration))
        t0 = time.perf_counter()
        behind_max = 0.0
        for i in range(n):
            target = t0 + i / rate
            now = time.perf_counter()
            if target > now:
                time.sleep(target - now)
            else:
                behind_max = max(behind_max, now - target)
            handles.append(ecu.send_command(1 + i % injectors, "MAIN", energizing_time_us))
        send_span = time.perf_counter() - t0
        deadline = time.perf_counter() + grace_s
        for h in handles:
            h.event.wait(max(0.0, deadline - time.perf_counter()))
        ecu.stop_engine_state()
        stats = dev.stats()
    results = [h.result for h in handles]
    lost = sum(r is None for r in results)
    answered = [r for r in results if r is not None]
    overload = sum(r.status == Status.OVERLOAD for r in answered)
    other = sum(r.status not in (Status.OK, Status.OVERLOAD) for r in answered)
    lat = np.array([r.latency_s for r in answered if r.status == Status.OK]) * 1e3
    pct = (lambda q: float(np.percentile(lat, q))) if len(lat) else (lambda q: float("nan"))
    return {
        "rate_cmd_per_s": rate, "duration_s": duration, "commands": n,
        "achieved_rate_cmd_per_s": n / send_span if send_span > 0 else float("nan"),
        "sender_behind_max_ms": behind_max * 1e3,
        "p50_ms": pct(50), "p99_ms": pct(99), "max_ms": float(lat.max()) if len(lat) else float("nan"),
        "lost": lost, "overload": overload, "other_status": other,
        "device_worst_latency_ms": stats.worst_latency_s * 1e3,
        "shots_simulated": stats.shots_simulated,
    }


def stall_probe(seconds: float = 2.0) -> dict:
    """How late ``time.sleep(1 ms)`` wakes up on this machine right now (no device running):
    the floor under any latency figure below (a loaded or shared machine stalls the process
    for tens of ms now and then)."""
    late = []
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        t = time.perf_counter()
        time.sleep(0.001)
        late.append(time.perf_counter() - t - 0.001)
    a = np.array(late) * 1e3
    return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()), "over_10ms": int((a > 10).sum())}


def fmt(r: dict) -> str:
    return (f"{r['rate_cmd_per_s']:7.0f} cmd/s x {r['duration_s']:g} s: p50 {r['p50_ms']:.3f} ms, "
            f"p99 {r['p99_ms']:.3f} ms, max {r['max_ms']:.3f} ms, lost {r['lost']}, "
            f"overload {r['overload']}, other {r['other_status']} "
            f"(sent at {r['achieved_rate_cmd_per_s']:.0f} cmd/s; device worst "
            f"{r['device_worst_latency_ms']:.3f} ms)")


def passes(r: dict, p99_limit_ms: float) -> bool:
    return r["lost"] == 0 and r["overload"] == 0 and r["p99_ms"] < p99_limit_ms


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--injectors", type=int, default=4)
    ap.add_argument("--energizing-time-us", type=int, default=800)
    ap.add_argument("--workers", type=int, default=1, help="device simulation workers")
    ap.add_argument("--simulation", choices=("thread", "process"), default="thread",
                    help="where the device computes shots (default thread)")
    ap.add_argument("--no-ceiling", action="store_true", help="skip the ceiling search")
    ap.add_argument("--ceiling-duration", type=float, default=3.0,
                    help="seconds per rate in the ceiling search (default 3)")
    ap.add_argument("--ceiling-p99-ms", type=float, default=5.0)
    ap.add_argument("--log", default=None, help="also record to this MCAP file")
    ap.add_argument("--trace-interval-us", type=float, default=10.0,
                    help="trace sample interval with --log (default 10 us; 0 = none)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    recorder = None
    trace = None
    if args.log:
        from vinjector.log.mcap_recorder import McapRecorder

        recorder = McapRecorder(args.log)
        trace = args.trace_interval_us * 1e-6 or None
    print(f"vinjector device benchmark: virtual bus, immediate timing, {args.injectors} "
          f"injectors, simulation {args.simulation} x {args.workers}, MAIN {args.energizing_time_us} us at 800 bar, cylinders round robin"
          + (f", MCAP log {args.log}" if args.log else ""), flush=True)
    probe = stall_probe()
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; "
          f"sleep(1 ms) wakes late by p50 {probe['p50_ms']:.3f} ms, p99 {probe['p99_ms']:.3f} "
          f"ms, max {probe['max_ms']:.1f} ms ({probe['over_10ms']} stalls > 10 ms in 2 s)",
          flush=True)
    main_run = run_rate(args.rate, args.duration, args.injectors, args.energizing_time_us,
                        recorder=recorder, trace_interval_s=trace, workers=args.workers,
                        simulation=args.simulation)
    print(fmt(main_run), flush=True)
    target_ok = main_run["p99_ms"] <= 1.0 and main_run["lost"] == 0
    print(f"target p99 <= 1 ms, nothing lost at {args.rate:.0f} cmd/s: "
          f"{'met' if target_ok else 'NOT met'}", flush=True)
    report = {"machine": probe, "main": main_run, "ceiling": None, "steps": []}
    if not args.no_ceiling:
        best = None
        rate, low, high = max(args.rate, 500.0), None, None
        for _ in range(8):
            r = run_rate(rate, args.ceiling_duration, args.injectors, args.energizing_time_us,
                         recorder=recorder, trace_interval_s=trace, workers=args.workers,
                        simulation=args.simulation)
            report["steps"].append(r)
            ok = passes(r, args.ceiling_p99_ms)
            print(("  pass " if ok else "  fail ") + fmt(r), flush=True)
            if ok:
                best, low = rate, rate
                rate = rate * 2 if high is None else (rate + high) / 2
            else:
                high = rate
                rate = (low + rate) / 2 if low is not None else rate / 2
            if low is not None and high is not None and high - low <= max(100.0, 0.1 * low):
                break
            if rate < 250:
                break
        report["ceiling"] = best
        print(f"ceiling (p99 < {args.ceiling_p99_ms:g} ms, nothing lost or overloaded): "
              f"{best if best is None else round(best)} cmd/s (target >= 2000)", flush=True)
    if recorder is not None:
        recorder.close()
        size = os.path.getsize(args.log)
        shots = main_run["shots_simulated"] + sum(s["shots_simulated"] for s in report["steps"])
        print(f"log: {size / 1e6:.1f} MB, {size / max(shots, 1) / 1e3:.1f} kB per shot",
              flush=True)
        stats = getattr(recorder, "stats", None)
        if callable(stats):
            print(f"log stats: {stats()}", flush=True)
    if args.json:
        print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
