"""Device benchmark: command-to-result latency on the virtual bus in immediate timing.

    .venv/bin/python benchmarks/bench_device.py                 # 1000 cmd/s for 10 s + ceiling
    .venv/bin/python benchmarks/bench_device.py --rate 2000 --duration 5 --no-ceiling
    .venv/bin/python benchmarks/bench_device.py --log /tmp/bench.mcap   # with the MCAP log
    .venv/bin/python benchmarks/bench_device.py --cpus 0        # the process on CPU 0 only

Targets (issue 3): p99 <= 1 ms at 1,000 commands/s with nothing lost; ceiling (highest rate
with p99 < 5 ms and nothing lost) >= 2,000 commands/s. Latency is measured on the ECU side
(from just after ``bus.send`` of the command to the reception of the second result frame),
device and ECU in one process as a user's test would have them. The figures are printed,
never asserted.

Two things about the machine are measured beside the device, because they bound what any
device can show on it:

* Freezes. A probe process (real-time priority where allowed, so nothing in this machine
  delays it) sleeps 1 ms at a time and records every wake-up more than 1 ms late: those
  are stretches in which the virtual machine did not run (shorter ones go unseen and count
  against the device). A timer wake-up costs about 40 us of CPU on this VM, so the probe
  wakes no more often than the ECU sends. Each command's latency is printed
  twice: over all commands (the target's figure), and over the commands whose send-to-result
  window overlaps no freeze (what the device itself costs).
* Pacing. The ECU sends on a fixed schedule. When the sender is found more than 2 ms behind
  it (the machine froze the ECU too) it moves the schedule on (``--pacing steady``, the
  default: an ECU never sends a burst of stored-up commands) instead of sending every missed
  command at once (``--pacing catch-up``). The number of moves is printed.

CPU time per command (process, device threads, ECU threads) is printed from the kernel's
per-thread accounting. The device runs as ``vinjector serve`` runs it (``freeze_gc=True``:
the loaded libraries out of Python's cyclic collector); with ``--log`` as ``serve --log``
does (the writer process at idle priority recomputes the traces), and the file is read back
and counted at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import threading
import time
import uuid

import numpy as np

from vinjector.device import Device
from vinjector.testing import EcuClient
from vinjector.wire import Status

FREEZE_THRESHOLD_S = 0.001
PACING_MAX_LAG_S = 0.002

_PROBE = r"""
import os, sys, time
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    rt = 1
except (AttributeError, PermissionError, OSError):
    rt = 0
print(rt, flush=True)
threshold = float(sys.argv[1])
gaps = []
import select
while not select.select([sys.stdin], [], [], 0)[0]:
    a = time.perf_counter()
    time.sleep(0.001)
    b = time.perf_counter()
    if b - a > 0.001 + threshold:
        gaps.append((a, b))
for a, b in gaps:
    print(f"{a!r} {b!r}")
"""


class FreezeProbe:
    """A child process that records when the machine did not run it (see module doc)."""

    def __init__(self, threshold_s: float = FREEZE_THRESHOLD_S) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", _PROBE, repr(threshold_s)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.realtime = self.proc.stdout.readline().strip() == "1"
        self.gaps: np.ndarray = np.zeros((0, 2))

    def stop(self) -> np.ndarray:
        out, _ = self.proc.communicate("stop\n", timeout=30)
        rows = [tuple(map(float, line.split())) for line in out.splitlines() if line.strip()]
        self.gaps = np.array(rows, dtype=float).reshape(-1, 2)
        return self.gaps


def overlaps(starts: np.ndarray, ends: np.ndarray, gaps: np.ndarray) -> np.ndarray:
    """For each window [start, end]: does any gap [a, b] overlap it?"""
    if len(gaps) == 0:
        return np.zeros(len(starts), dtype=bool)
    order = np.argsort(gaps[:, 0])
    a, b = gaps[order, 0], np.maximum.accumulate(gaps[order, 1])
    # The last gap starting before the window's end; it overlaps if it ends after the start.
    i = np.searchsorted(a, ends, side="right") - 1
    return (i >= 0) & (b[np.clip(i, 0, None)] > starts)


def thread_cpu_s() -> dict[str, float]:
    """CPU seconds (user + system) of each live thread of this process, by thread name."""
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = {}
    for t in threading.enumerate():
        try:
            with open(f"/proc/self/task/{t.native_id}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except (OSError, TypeError):
            continue
        out[t.name] = out.get(t.name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return out


def run_rate(rate: float, duration: float, injectors: int = 4, energizing_time_us: int = 800,
             rail_bar: float = 800.0, recorder=None, grace_s: float = 2.0,
             trace_interval_s: float | None = None, workers: int = 1,
             simulation: str = "thread", pacing: str = "steady") -> dict:
    """Send ``rate`` commands/s for ``duration`` s (cylinders round robin); return figures."""
    channel = f"bench-{uuid.uuid4().hex[:8]}"
    probe = FreezeProbe()
    with Device(interface="virtual", channel=channel, timing="immediate", injectors=injectors,
                recorder=recorder, trace_interval_s=trace_interval_s,
                workers=workers, simulation=simulation, freeze_gc=True) as dev, \
            EcuClient(interface="virtual", channel=channel) as ecu:
        ecu.start_engine_state(rail_bar)
        time.sleep(0.05)
        handles = []
        n = int(round(rate * duration))
        cpu0, ru0 = thread_cpu_s(), resource.getrusage(resource.RUSAGE_SELF)
        t0 = start = time.perf_counter()
        behind_max, moves, moved_s = 0.0, 0, 0.0
        for i in range(n):
            target = t0 + i / rate
            now = time.perf_counter()
            if target > now:
                time.sleep(target - now)
            else:
                lag = now - target
                behind_max = max(behind_max, lag)
                if pacing == "steady" and lag > PACING_MAX_LAG_S:
                    t0 += lag
                    moves += 1
                    moved_s += lag
            handles.append(ecu.send_command(1 + i % injectors, "MAIN", energizing_time_us))
        send_span = time.perf_counter() - start
        deadline = time.perf_counter() + grace_s
        for h in handles:
            h.event.wait(max(0.0, deadline - time.perf_counter()))
        cpu1, ru1 = thread_cpu_s(), resource.getrusage(resource.RUSAGE_SELF)
        ecu.stop_engine_state()
        stats = dev.stats()
    gaps = probe.stop()
    results = [h.result for h in handles]
    lost = sum(r is None for r in results)
    answered = [(h, r) for h, r in zip(handles, results) if r is not None]
    overload = sum(r.status == Status.OVERLOAD for _, r in answered)
    other = sum(r.status not in (Status.OK, Status.OVERLOAD) for _, r in answered)
    ok = [(h, r) for h, r in answered if r.status == Status.OK]
    lat = np.array([r.latency_s for _, r in ok]) * 1e3
    sent = np.array([h.sent_time for h, _ in ok])
    hit = overlaps(sent, sent + lat / 1e3, gaps)
    clean = lat[~hit]

    def pct(a, q):
        return float(np.percentile(a, q)) if len(a) else float("nan")

    cpu = {k: cpu1.get(k, 0.0) - cpu0.get(k, 0.0) for k in cpu1}
    device_cpu = sum(v for k, v in cpu.items() if k.startswith("vinjector-")
                     and not k.startswith("vinjector-ecu"))
    ecu_cpu = sum(v for k, v in cpu.items() if k.startswith("vinjector-ecu") or k == "MainThread")
    process_cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    in_window = gaps[(gaps[:, 1] > start) & (gaps[:, 0] < start + send_span)] if len(gaps) \
        else gaps
    return {
        "rate_cmd_per_s": rate, "duration_s": duration, "commands": n, "pacing": pacing,
        "achieved_rate_cmd_per_s": n / send_span if send_span > 0 else float("nan"),
        "sender_behind_max_ms": behind_max * 1e3, "schedule_moves": moves,
        "schedule_moved_ms": moved_s * 1e3,
        "p50_ms": pct(lat, 50), "p99_ms": pct(lat, 99),
        "max_ms": float(lat.max()) if len(lat) else float("nan"),
        "over_1ms": int((lat > 1.0).sum()),
        "lost": lost, "overload": overload, "other_status": other,
        "freezes": int(len(in_window)),
        "frozen_ms": float((in_window[:, 1] - in_window[:, 0]).sum() * 1e3) if len(in_window)
        else 0.0,
        "freeze_probe_realtime": probe.realtime,
        "commands_overlapping_freeze": int(hit.sum()),
        "freeze_free_p50_ms": pct(clean, 50), "freeze_free_p99_ms": pct(clean, 99),
        "freeze_free_max_ms": float(clean.max()) if len(clean) else float("nan"),
        "cpu_us_per_cmd": process_cpu / n * 1e6,
        "device_cpu_us_per_cmd": device_cpu / n * 1e6,
        "ecu_cpu_us_per_cmd": ecu_cpu / n * 1e6,
        "device_worst_latency_ms": stats.worst_latency_s * 1e3,
        "shots_simulated": stats.shots_simulated,
    }


def fmt(r: dict) -> str:
    return (f"{r['rate_cmd_per_s']:7.0f} cmd/s x {r['duration_s']:g} s: p50 {r['p50_ms']:.3f} ms, "
            f"p99 {r['p99_ms']:.3f} ms, max {r['max_ms']:.1f} ms, lost {r['lost']}, "
            f"overload {r['overload']}, other {r['other_status']}\n"
            f"      machine froze {r['freezes']}x for {r['frozen_ms']:.0f} ms in all; the "
            f"{r['commands']  - r['commands_overlapping_freeze'] - r['lost'] - r['overload']} "
            f"commands clear of a freeze: p50 {r['freeze_free_p50_ms']:.3f} ms, p99 "
            f"{r['freeze_free_p99_ms']:.3f} ms, max {r['freeze_free_max_ms']:.1f} ms\n"
            f"      CPU per command {r['cpu_us_per_cmd']:.0f} us (device "
            f"{r['device_cpu_us_per_cmd']:.0f}, ECU side {r['ecu_cpu_us_per_cmd']:.0f}); "
            f"sent at {r['achieved_rate_cmd_per_s']:.0f} cmd/s, schedule moved "
            f"{r['schedule_moves']}x ({r['schedule_moved_ms']:.0f} ms)")


def passes(r: dict, p99_limit_ms: float, key: str = "p99_ms") -> bool:
    return r["lost"] == 0 and r["overload"] == 0 and r[key] < p99_limit_ms


def ceiling_search(args, recorder, trace, key: str) -> tuple[float | None, list[dict]]:
    """Highest rate passing ``key`` < limit with nothing lost (bisection, 8 steps at most)."""
    best, steps = None, []
    rate, low, high = max(args.rate, 500.0), None, None
    for _ in range(8):
        r = run_rate(rate, args.ceiling_duration, args.injectors, args.energizing_time_us,
                     recorder=recorder, trace_interval_s=trace, workers=args.workers,
                     simulation=args.simulation, pacing=args.pacing)
        steps.append(r)
        ok = passes(r, args.ceiling_p99_ms, key)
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
    return best, steps


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--injectors", type=int, default=4)
    ap.add_argument("--energizing-time-us", type=int, default=800)
    ap.add_argument("--workers", type=int, default=1, help="device simulation workers")
    ap.add_argument("--simulation", choices=("thread", "process"), default="thread",
                    help="where the device computes shots (default thread)")
    ap.add_argument("--pacing", choices=("steady", "catch-up"), default="steady",
                    help="after the sender was frozen: move the schedule on (steady, default) "
                         "or send every missed command at once (catch-up)")
    ap.add_argument("--cpus", default=None,
                    help="run the process on these CPUs only, e.g. 0 or 0,1 (default: all)")
    ap.add_argument("--no-ceiling", action="store_true", help="skip the ceiling search")
    ap.add_argument("--ceiling-duration", type=float, default=3.0,
                    help="seconds per rate in the ceiling search (default 3)")
    ap.add_argument("--ceiling-p99-ms", type=float, default=5.0)
    ap.add_argument("--ceiling-by", choices=("all", "freeze-free"), default="all",
                    help="which p99 the ceiling search judges (default all commands)")
    ap.add_argument("--log", default=None, help="also record to this MCAP file")
    ap.add_argument("--trace-interval-us", type=float, default=10.0,
                    help="trace sample interval with --log (default 10 us; 0 = none)")
    ap.add_argument("--traces-in-device", action="store_true",
                    help="with --log: the device computes the traces and hands them to the "
                         "recorder (default: the log's writer process recomputes them)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    if args.cpus is not None:
        try:
            cpus = {int(c) for c in args.cpus.split(",")}
            os.sched_setaffinity(0, cpus)
        except (ValueError, OSError) as exc:
            ap.error(f"--cpus {args.cpus!r}: {exc}; expected CPU numbers such as 0 or 0,1 "
                     f"(this machine has {os.cpu_count()})")
    recorder = None
    trace = None
    if args.log:
        from vinjector.log.mcap_recorder import McapRecorder

        # The recorder recomputes each trace in its writer process (traces_in_writer);
        # --traces-in-device makes the device compute and hand them over instead.
        interval = args.trace_interval_us * 1e-6 or None
        recorder = McapRecorder(args.log, trace_interval_s=interval,
                                traces_in_writer=not args.traces_in_device)
        log_started = time.perf_counter()
        trace = interval if args.traces_in_device else None
    affinity = sorted(os.sched_getaffinity(0))
    print(f"vinjector device benchmark: virtual bus, immediate timing, {args.injectors} "
          f"injectors, simulation {args.simulation} x {args.workers}, MAIN "
          f"{args.energizing_time_us} us at 800 bar, cylinders round robin, pacing "
          f"{args.pacing}" + (f", MCAP log {args.log}" if args.log else ""), flush=True)
    print(f"machine: {os.cpu_count()} CPUs (this process on {','.join(map(str, affinity))}), "
          f"load average {os.getloadavg()[0]:.1f}", flush=True)
    run_rate(200, 0.5)        # warm: numba's cache, first bus, first threads
    main_run = run_rate(args.rate, args.duration, args.injectors, args.energizing_time_us,
                        recorder=recorder, trace_interval_s=trace, workers=args.workers,
                        simulation=args.simulation, pacing=args.pacing)
    print(fmt(main_run), flush=True)
    if not main_run["freeze_probe_realtime"]:
        print("      (freeze probe without real-time priority: it may also count its own "
              "scheduling delays)", flush=True)
    target_ok = main_run["p99_ms"] <= 1.0 and main_run["lost"] == 0
    clean_ok = main_run["freeze_free_p99_ms"] <= 1.0 and main_run["lost"] == 0
    print(f"target p99 <= 1 ms, nothing lost at {args.rate:.0f} cmd/s: "
          f"{'met' if target_ok else 'NOT met'} over all commands, "
          f"{'met' if clean_ok else 'NOT met'} over those clear of a freeze", flush=True)
    report = {"main": main_run, "ceiling": None, "steps": []}
    if not args.no_ceiling:
        key = "p99_ms" if args.ceiling_by == "all" else "freeze_free_p99_ms"
        best, report["steps"] = ceiling_search(args, recorder, trace, key)
        report["ceiling"] = best
        print(f"ceiling (p99 {'of all commands' if key == 'p99_ms' else 'clear of freezes'} "
              f"< {args.ceiling_p99_ms:g} ms, nothing lost or overloaded): "
              f"{best if best is None else round(best)} cmd/s (target >= 2000)", flush=True)
    if recorder is not None:
        recorder.close()
        log_span = time.perf_counter() - log_started
        size = os.path.getsize(args.log)
        shots = main_run["shots_simulated"] + sum(s["shots_simulated"] for s in report["steps"])
        print(f"log: {size / 1e6:.1f} MB, {size / max(shots, 1) / 1e3:.1f} kB per shot",
              flush=True)
        stats = getattr(recorder, "stats", None)
        if callable(stats):
            st = stats()
            written = sum(st["written"].values()) or sum(st["sent"].values())
            print(f"log: dropped {st['dropped_total']}, writer queue at most "
                  f"{st['max_queue_depth']} items behind; written {written} items, "
                  f"{size / 1e6:.1f} MB in {log_span:.1f} s from start to closed file "
                  f"({written / log_span:.0f} items/s, {size / log_span / 1e6:.2f} MB/s)",
                  flush=True)
        from vinjector.log.reader import LogFile

        counts: dict[str, int] = {}
        for topic, c in LogFile(args.log).topics().items():
            kind = topic.rsplit("/", 1)[-1]
            counts[kind] = counts.get(kind, 0) + c
        commands = main_run["commands"] + sum(s["commands"] for s in report["steps"])
        print(f"in the file (read back): {counts.get('command', 0)} commands, "
              f"{counts.get('result', 0)} results, {counts.get('shot', 0)} shots, "
              f"{counts.get('trace', 0)} traces, {counts.get('rx', 0)} frames received, "
              f"{counts.get('tx', 0)} sent; commands sent by the ECU {commands}, "
              f"shots simulated {shots}", flush=True)
    if args.json:
        print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
