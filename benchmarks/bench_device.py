"""Device benchmark: command-to-result latency in immediate timing, in two modes.

    .venv/bin/python benchmarks/bench_device.py                 # in-process: 1000 cmd/s + ceiling
    .venv/bin/python benchmarks/bench_device.py --mode udp      # serve in its own process
    .venv/bin/python benchmarks/bench_device.py --mode udp --rate 5000 --no-ceiling  # overload
    .venv/bin/python benchmarks/bench_device.py --rate 2000 --duration 5 --no-ceiling
    .venv/bin/python benchmarks/bench_device.py --log /tmp/bench.mcap   # with the MCAP log
    .venv/bin/python benchmarks/bench_device.py --cpus 0        # the process on CPU 0 only

Modes:

* ``--mode virtual`` (default): device and ECU helper (``EcuClient``) in this process on
  python-can's virtual bus, as a user's test has them.
* ``--mode udp``: the device is ``vinjector serve --interface udp_multicast`` in a process
  of its own (how users run it beside their ECU code on one machine); the ECU is a lean
  load generator in this process (commands encoded before the run and sent from a socket
  whose echoes the kernel filters out; result frames only stored while the run lasts and
  paired after it), so the ECU side takes as little of the two CPUs from the device as it
  can. Both sides use hop limit 0 (``--hop-limit``): the frames stay on this host. The
  device's CPU time comes from its process's kernel accounting; its losses from its
  VINJ_Status3.

Targets: p99 <= 1 ms at 1,000 commands/s with nothing lost; ceiling (highest rate with
p99 < 5 ms, nothing lost, no OVERLOAD) >= 2,000 commands/s in-process (issue 3) and
>= 4,000 commands/s with the ECU in another process (issue 15); device CPU per command
<= 1.5 times the shot's own cost. At 5,000 commands/s (more than the device simulates on
this machine) every command answered exactly once (OK or OVERLOAD), none lost, the worst
answer <= 100 ms beyond the machine's own freezes (issue 14). Latency is measured on the
ECU side (from just after sending the command to the reception of the second result
frame). The figures are printed, never asserted.

The shot's own cost is measured in the same run, in this process, before each rate: one
``Injector.fire`` per command as the device calls it (cylinders round robin at the
commanded rate, so a pulse continues from its injector's state as in the device), CPU time
per shot. The device's CPU per command is printed beside it as a ratio, which compares
across machines and busy moments where absolute figures do not. Beside the device path
without a bus, two floors are printed: the same shots on the device's own injector
(``DeviceInjector``: same numbers, constants and buffers kept, the result built only when
asked for), and the compiled integration alone, which no Python around it can undercut.

Two things about the machine are measured beside the device, because they bound what any
device can show on it:

* Freezes. A probe process (real-time priority where allowed, so nothing in this machine
  delays it) sleeps 1 ms at a time and records every wake-up more than 1 ms late: those
  are stretches in which the virtual machine did not run (shorter ones go unseen and count
  against the device). A timer wake-up costs about 40 us of CPU on this VM, so the probe
  wakes no more often than the ECU sends. Each command's latency is printed
  twice: over all commands (the target's figure), and over the commands whose send-to-result
  window overlaps no freeze (what the device itself costs).
* The ECU's own receive delay. In udp mode each answer's latency is also taken at the ECU's
  socket: from the wall-clock moment the command was sent to the kernel's receive timestamp
  of the answer (``SO_TIMESTAMPNS``), so the time the answer waits in the socket for the
  benchmark's receive thread (which shares the 2 cores with the device, ~1.6 of them busy
  under overload) is left out. Both figures are printed; the overload target is judged on
  both.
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
import collections
import json
import math
import os
import resource
import subprocess
import sys
import threading
import time
import uuid

import numpy as np

from vinjector.device import DEVICE_DEFAULT_INJECTOR, Device
from vinjector.testing import EcuClient
from vinjector.wire import Status

GROUP = "239.74.163.2"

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


def worst_beyond_freezes(sent: np.ndarray, lat_ms: np.ndarray, gaps) -> tuple[float, float]:
    """The worst latency (ms), and the same less the freezes that overlap its own window
    (NaN for none, or when a latency is missing)."""
    if not len(lat_ms) or not np.isfinite(lat_ms).all():
        return float("nan"), float("nan")
    k = int(np.argmax(lat_ms))
    a, b = sent[k], sent[k] + lat_ms[k] / 1e3
    frozen = sum(max(0.0, min(b, g1) - max(a, g0)) for g0, g1 in gaps)
    return float(lat_ms[k]), float(lat_ms[k]) - frozen * 1e3


TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def stat_cpu_s(path: str) -> float:
    """CPU seconds (user + system) in a /proc ``stat`` file (of a process or a thread);
    OSError when it is gone."""
    with open(path) as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) * TICK_S


def thread_cpu_s() -> dict[str, float]:
    """CPU seconds (user + system) of each live thread of this process, by thread name."""
    out: dict[str, float] = {}
    for t in threading.enumerate():
        try:
            cpu = stat_cpu_s(f"/proc/self/task/{t.native_id}/stat")
        except (OSError, TypeError):
            continue
        out[t.name] = out.get(t.name, 0.0) + cpu
    return out


#: Device keywords every benchmark device gets (set from the command line in main).
# shot_memo 0: the benchmark repeats one command, which the device's memo of shots from
# rest would answer without integrating; the figures are of the path around the physics
# (``--shot-memo N`` shows the memo's effect).
DEVICE: dict = {"injector": DEVICE_DEFAULT_INJECTOR, "shot_memo": 0}


def run_rate(rate: float, duration: float, injectors: int = 4, energizing_time_us: int = 800,
             rail_bar: float = 800.0, recorder=None, grace_s: float = 2.0,
             trace_interval_s: float | None = None, workers: int = 1,
             simulation: str = "thread", pacing: str = "steady") -> dict:
    """Send ``rate`` commands/s for ``duration`` s (cylinders round robin); return figures."""
    shot_us = shot_cost_us(rate, injectors, energizing_time_us, rail_bar)
    channel = f"bench-{uuid.uuid4().hex[:8]}"
    probe = FreezeProbe()
    with Device(interface="virtual", channel=channel, timing="immediate", injectors=injectors,
                recorder=recorder, trace_interval_s=trace_interval_s, **DEVICE,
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
        "shot_cost_us": shot_us,
        "device_cpu_per_shot_cost": device_cpu / n * 1e6 / shot_us,
        "mode": "virtual",
    }


def shot_cost_us(rate: float, injectors: int = 4, energizing_time_us: int = 800,
                 rail_bar: float = 800.0, n: int = 1500, kind: str = "Injector") -> float:
    """CPU us per ``Injector.fire`` in the device's pattern (round robin at ``rate``);
    ``kind="DeviceInjector"``: per shot of the device's own injector (the same numbers,
    constants and buffers kept per injector), ``"integration"``: of the compiled
    integration alone (the fast solver's ``_integrate``, what no Python around it can
    undercut)."""
    from vinjector.physics import Injector, InjectorParameters

    params = InjectorParameters.preset(DEVICE["injector"])
    if kind == "Injector":
        fleet = [Injector(params) for _ in range(injectors)]
    else:
        from vinjector.device.simulation import DeviceInjector

        fleet = [DeviceInjector(params, shot_memo=DEVICE["shot_memo"]) for _ in range(injectors)]
    fleet[0].fire(0.0, energizing_time_us * 1e-6, rail_bar * 1e5)       # compiled, warm
    fleet[0].reset()
    if kind == "integration":
        from vinjector.physics.solvers import fast

        spent = [0.0]
        integrate = fast._integrate

        def timed(*args):
            t = time.thread_time()
            integrate(*args)
            spent[0] += time.thread_time() - t

        fast._integrate = timed
        try:
            for i in range(n):
                fleet[i % injectors].fire(i / rate, energizing_time_us * 1e-6, rail_bar * 1e5)
        finally:
            fast._integrate = integrate
        return spent[0] / n * 1e6
    t0 = time.process_time()
    for i in range(n):
        fleet[i % injectors].fire(i / rate, energizing_time_us * 1e-6, rail_bar * 1e5)
    return (time.process_time() - t0) / n * 1e6


def device_path_us(rate: float, injectors: int = 4, energizing_time_us: int = 800,
                   rail_bar: float = 800.0, n: int = 1500,
                   refused: bool = False) -> tuple[float, float | None]:
    """CPU us per command of the device's own path without any bus (frames handed to
    ``Device._handle``, the shot, the answer packed; sending is a no-op), and of the shot
    alone in the same pattern: what the device's Python costs around the physics.
    ``refused``: every command finds the queue full and is answered OVERLOAD (a flood's
    path: what the receiver pays per command before any read or send); no shot cost then."""
    from vinjector.wire import Codec

    class NullIO:
        dropped = rx_errors = 0
        rx_error_kinds: dict = {}
        last_rx_error = ""
        echoes = False

        def send(self, frame_id, data, timeout):
            return None

        def poll_drops(self):
            pass

        def close(self):
            pass

        def recv_batch(self, timeout, limit, out):
            time.sleep(timeout)

    codec = Codec()
    dev = Device(interface="virtual", channel=f"bench-pure-{uuid.uuid4().hex[:8]}",
                 timing="immediate", injectors=injectors,
                 **dict(DEVICE, **({"queue_limit": 1} if refused else {})))
    dev.start()
    try:
        dev._rx_stop.set()
        dev._rx_thread.join()
        dev._io = NullIO()
        dev._handle((0x110, codec.encode("ECU_EngineState", {
            "RailPressure": rail_bar, "EngineSpeed": 800, "FuelTemperature": "NOT_AVAILABLE",
            "SupplyVoltage": "DEFAULT"}, 0), 0, 0.0, None))
        frames = [(0x100, codec.encode("ECU_InjectionCmd", {
            "Cylinder": 1 + i % injectors, "PulseType": "MAIN",
            "EnergizingTime": energizing_time_us, "StartDelay": 0}, i % 15), 0, 0.0, None)
            for i in range(n + 1 if refused else n)]
        clock = [1.0]
        dev.now_s = lambda: clock[0]        # received at the commanded rate
        if refused:
            dev._handle(frames.pop(0))      # one queued, never simulated: the queue is full
        t0 = time.thread_time()
        for i, frame in enumerate(frames):
            clock[0] = 1.0 + i / rate
            dev._handle(frame)
            if not refused:
                dev._simulate_next(0, block=False)
        path = (time.thread_time() - t0) / n * 1e6
        stats = dev.stats()
        if (stats.overruns if refused else stats.shots_simulated) != n:
            raise RuntimeError(f"device path: {stats}")
    finally:
        dev._io = NullIO()
        dev.stop()
    if refused:
        return path, None
    return path, shot_cost_us(rate, injectors, energizing_time_us, rail_bar, n)


def proc_cpu_s(pid: int) -> float:
    return stat_cpu_s(f"/proc/{pid}/stat")


#: How long the lean ECU's receiving thread waits between reads that emptied its socket
#: (an answer's read time is up to this much after its arrival; its kernel time is not).
RX_POLL_S = 0.001


class LeanEcu:
    """The ECU side of ``--mode udp``: commands encoded before the run and sent with one
    ``sendto`` each; during the run the receiving thread only stores each result frame
    with its kernel and read times (decoding, checking and pairing them there cost more
    CPU than the device's own receiver, CPU the device under test then lacked), and
    ``collect`` pairs them afterwards by their echo (CmdCounter, Cylinder, PulseType: 4
    cylinders x 4 pulse types against 15 counter values repeat only every 240 commands, so
    pairing stays unambiguous with the queue full)."""

    PULSES = (0, 1, 2, 3)        # PILOT2, PILOT1, MAIN, POST1: echoed only, same shot

    def __init__(self, port: int, hop_limit: int = 1) -> None:
        import can

        from vinjector.bus import FrameIO
        from vinjector.wire import Codec

        self.codec = Codec()
        self.bus = can.Bus(interface="udp_multicast", channel=GROUP, port=port,
                           hop_limit=hop_limit)
        self.io = FrameIO.open(self.bus)
        spec = self.codec.spec
        self._res = spec("VINJ_InjectionResult").checked_unpacker(
            ("Cylinder", "PulseType", "CmdCounter", "Status"))
        self._res2 = spec("VINJ_InjectionResult2").checked_unpacker(
            ("Cylinder", "PulseType", "CmdCounter", "Status"))
        self._result_ids = (spec("VINJ_InjectionResult").frame_id,
                            spec("VINJ_InjectionResult2").frame_id)
        self._status_ids = {spec(n).frame_id: n for n in ("VINJ_Status", "VINJ_Status2",
                                                          "VINJ_Status3")}
        self.status: dict = {}
        self.e2e_errors = 0
        self._stop = threading.Event()
        self._engine_counter = 0
        self.frames: list = []          # (frame_id, data, kernel time, read time) of results
        self.sent_perf: list = []
        self.sent_wall_s: list = []
        self.sent = self.received = self.results = None
        self.answers = 0
        self.duplicates = 0
        self._thread = threading.Thread(target=self._rx, name="lean-ecu-rx", daemon=True)
        self._thread.start()

    def engine_state(self, rail_bar: float) -> None:
        data = self.codec.encode("ECU_EngineState", {
            "RailPressure": rail_bar, "EngineSpeed": 800, "FuelTemperature": "NOT_AVAILABLE",
            "SupplyVoltage": "DEFAULT"}, self._engine_counter)
        self._engine_counter = (self._engine_counter + 1) % 15
        self.io.send(0x110, data, 0.1)

    def prepare(self, n: int, injectors: int, energizing_time_us: int, counter0: int):
        """Datagrams of ``n`` commands (and each one's echo key)."""
        import msgpack

        template = {"timestamp": 0.0, "arbitration_id": 0x100, "is_extended_id": False,
                    "is_remote_frame": False, "is_error_frame": False, "channel": None,
                    "dlc": 8, "data": b"", "is_fd": False, "bitrate_switch": False,
                    "error_state_indicator": False}
        datagrams, keys = [], []
        for i in range(n):
            counter = (counter0 + i) % 15
            cyl = 1 + i % injectors
            pulse = self.PULSES[(i // injectors) % len(self.PULSES)]
            template["data"] = self.codec.encode("ECU_InjectionCmd", {
                "Cylinder": cyl, "PulseType": pulse, "EnergizingTime": energizing_time_us,
                "StartDelay": 0}, counter)
            datagrams.append(msgpack.packb(template, use_bin_type=True))
            keys.append((counter, cyl, pulse))
        return datagrams, keys

    def start_run(self, n: int) -> None:
        self.sent_perf = [math.nan] * n
        self.sent_wall_s = [math.nan] * n
        self.frames = []
        self.answers = 0
        self.duplicates = 0

    def sent_command(self, i: int, t: float) -> None:
        self.sent_perf[i] = t
        self.sent_wall_s[i] = time.time()

    def result_frames(self) -> int:
        return len(self.frames)

    def _rx(self) -> None:
        batch: list = []
        results, status_ids = self._result_ids, self._status_ids
        perf = time.perf_counter
        while not self._stop.is_set():
            self.io.recv_batch(0.05, 256, batch)
            now = perf()
            frames = self.frames
            for fid, data, _flags, ts, _m in batch:
                if fid in results:
                    frames.append((fid, data, ts, now))
                elif fid in status_ids:
                    try:
                        self.status.update(self.codec.decode(status_ids[fid], data))
                    except Exception:  # noqa: BLE001
                        self.e2e_errors += 1
            if len(batch) < 256:
                # (one wake-up per datagram cost the ECU more CPU than reading it: wait a
                # little so that each read takes what came meanwhile)
                time.sleep(RX_POLL_S)
            batch.clear()

    def collect(self, keys: list) -> None:
        """Pair the stored result frames with the commands of ``keys`` (in the order sent):
        a command is answered when both halves with its echo came, after it was sent.
        Sets ``sent``, ``sent_wall``, ``received`` (read time), ``received_kernel`` (the
        later half's kernel time, wall clock) and ``results`` (the status; -1: none)."""
        n = len(keys)
        self.sent = np.array(self.sent_perf, dtype=float)
        self.sent_wall = np.array(self.sent_wall_s, dtype=float)
        self.received = np.full(n, np.nan)
        self.received_kernel = np.full(n, np.nan)
        self.results = np.full(n, -1, dtype=np.int64)
        pending: dict = {}
        for i, key in enumerate(keys):
            pending.setdefault(key, collections.deque()).append(i)
        half: dict = {}
        first_id = self._result_ids[0]
        sent = self.sent
        for fid, data, ts, now in self.frames:
            values = (self._res if fid == first_id else self._res2)(data)
            if values is None:
                self.e2e_errors += 1
                continue
            cyl, pulse, echo, status, _c = values
            key = (echo, cyl, pulse)
            mine, other = (1, 2) if fid == first_id else (2, 1)
            halves = half.get((other, key))
            if not halves:
                half.setdefault((mine, key), collections.deque()).append(status)
                continue
            halves.popleft()
            waiting = pending.get(key)
            if not waiting or not sent[waiting[0]] <= now:
                self.duplicates += 1
                continue
            i = waiting.popleft()
            self.received[i] = now
            self.received_kernel[i] = ts   # the later half's arrival
            self.results[i] = status
            self.answers += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.bus.shutdown()


class ServeProcess:
    """``vinjector serve`` on udp_multicast in a process of its own."""

    def __init__(self, port: int, injectors: int, extra: list[str], hop_limit: int = 1) -> None:
        cmd = [sys.executable, "-m", "vinjector", "serve", "--interface", "udp_multicast",
               "--channel", GROUP, "--bus-option", f"port={port}",
               "--bus-option", f"hop_limit={hop_limit}", "--timing", "immediate",
               "--injectors", str(injectors), *extra]
        env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
        self.proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env=env)
        self.lines: list[str] = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            line = self.proc.stderr.readline()
            if not line:
                raise RuntimeError("serve ended while starting: " + "".join(self.lines))
            self.lines.append(line)
            if "stop with Ctrl-C" in line:
                break
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line)

    def cpu_s(self) -> float:
        return proc_cpu_s(self.proc.pid)

    def threads(self) -> list[tuple[str, str]]:
        """(name, /proc stat file) of each of serve's threads."""
        out = []
        for tid in os.listdir(f"/proc/{self.proc.pid}/task"):
            task = f"/proc/{self.proc.pid}/task/{tid}"
            try:
                with open(f"{task}/comm") as fh:
                    out.append((fh.read().strip(), f"{task}/stat"))
            except OSError:
                continue
        return out

    def thread_cpu_s(self) -> dict[str, float]:
        """CPU seconds of each of serve's threads, by name."""
        out: dict[str, float] = {}
        for name, stat in self.threads():
            try:
                cpu = stat_cpu_s(stat)
            except OSError:
                continue
            out[name] = out.get(name, 0.0) + cpu
        return out

    def stop(self) -> str:
        import signal

        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(30)
        self._reader.join(5)
        return "".join(line for line in self.lines if "stopped" in line).strip()


class ThreadSampler:
    """The CPU time of a thread of another process (its /proc stat file), sampled every
    ``every_s`` by a thread of this one: ``samples`` rows of (perf_counter time, CPU s)."""

    def __init__(self, paths: list[str], every_s: float = 0.05) -> None:
        self.paths, self.every_s = paths, every_s
        self.samples: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lean-ecu-sampler",
                                        daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            total = 0.0
            for path in self.paths:
                try:
                    total += stat_cpu_s(path)
                except OSError:
                    continue
            self.samples.append((time.perf_counter(), total))

    def stop(self) -> np.ndarray:
        self._stop.set()
        self._thread.join(2)
        return np.array(self.samples, dtype=float).reshape(-1, 2)


def receiver_before(samples: np.ndarray, answered_at: np.ndarray, t_s: float,
                    span_s: float = 0.5) -> tuple[float, float, float] | None:
    """In the ``span_s`` before ``t_s``: the device receiver's share of a CPU, the answers
    per second the ECU got, and the receiver's CPU per answer (us); None without samples.
    A receiver on the CPU that answers at half its usual rate was slowed by the machine,
    not by waiting for it."""
    if len(samples) < 2:
        return None
    i0 = int(np.searchsorted(samples[:, 0], t_s - span_s))
    i1 = int(np.searchsorted(samples[:, 0], t_s)) - 1
    if i1 <= i0:
        return None
    (a, cpu_a), (b, cpu_b) = samples[i0], samples[i1]
    answers = int(((answered_at >= a) & (answered_at < b)).sum())
    share = (cpu_b - cpu_a) / (b - a)
    return share, answers / (b - a), ((cpu_b - cpu_a) / answers * 1e6 if answers else
                                      float("nan"))


def run_rate_udp(rate: float, duration: float, ecu: "LeanEcu", serve: ServeProcess,
                 injectors: int = 4, energizing_time_us: int = 800, rail_bar: float = 800.0,
                 grace_s: float = 2.0, pacing: str = "steady",
                 full_speed: bool = False) -> dict:
    """``run_rate`` with the device in ``serve`` and the lean ECU over udp_multicast
    (``full_speed``: ``rate * duration`` commands sent as fast as this process can)."""
    shot_us = shot_cost_us(rate, injectors, energizing_time_us, rail_bar)
    n = int(round(rate * duration))
    counter0 = getattr(ecu, "_counter_next", 0)
    datagrams, keys = ecu.prepare(n, injectors, energizing_time_us, counter0)
    ecu._counter_next = (counter0 + n) % 15
    ecu.start_run(n)
    probe = FreezeProbe()
    sampler = ThreadSampler([stat for name, stat in serve.threads() if name == "vinjector-rx"])
    stop_engine = threading.Event()

    def engine() -> None:
        while not stop_engine.wait(0.010):
            ecu.engine_state(rail_bar)

    ecu.engine_state(rail_bar)
    engine_thread = threading.Thread(target=engine, name="lean-ecu-engine", daemon=True)
    engine_thread.start()
    time.sleep(0.05)
    before = dict(ecu.status)
    # From the ECU's send socket, as its engine states go: the kernel's filter keeps their
    # echoes out of its receive queue, so the ECU reads only the device's frames.
    # (the kernel counts what its filter drops among the socket's drops: each one sent is
    # counted as ``io.send`` counts it, so that the ECU's drop count stays true)
    io = ecu.io
    sock, dest = io.tx, io._dest
    dev0, ru0 = serve.cpu_s(), resource.getrusage(resource.RUSAGE_SELF)
    threads0, ecu_threads0 = serve.thread_cpu_s(), thread_cpu_s()
    t0 = start = time.perf_counter()
    behind_max, moves, moved_s = 0.0, 0, 0.0
    for i in range(n):
        target = t0 + i / rate
        now = time.perf_counter()
        if full_speed:
            pass
        elif target > now:
            time.sleep(target - now)
        else:
            lag = now - target
            behind_max = max(behind_max, lag)
            if pacing == "steady" and lag > PACING_MAX_LAG_S:
                t0 += lag
                moves += 1
                moved_s += lag
        ecu.sent_command(i, time.perf_counter())
        io._own_sent += 1
        sock.sendto(datagrams[i], dest)
    send_span = time.perf_counter() - start
    deadline = time.perf_counter() + grace_s
    while ecu.result_frames() < 2 * n and time.perf_counter() < deadline:
        time.sleep(0.01)
    dev1, ru1 = serve.cpu_s(), resource.getrusage(resource.RUSAGE_SELF)
    threads1, ecu_threads1 = serve.thread_cpu_s(), thread_cpu_s()
    time.sleep(0.25)                      # the next status pair carries the counts
    after = dict(ecu.status)
    stop_engine.set()
    engine_thread.join(2)
    gaps = probe.stop()
    rx_samples = sampler.stop()
    ecu.collect(keys)
    statuses = ecu.results.copy()
    answered = statuses >= 0
    lost = int((~answered).sum())
    lat_all = (ecu.received - ecu.sent)[answered] * 1e3
    ok = statuses == int(Status.OK)
    overload = int((statuses == int(Status.OVERLOAD)).sum())
    other = int((answered & ~ok & (statuses != int(Status.OVERLOAD))).sum())
    lat = (ecu.received - ecu.sent)[ok] * 1e3
    sent_ok = ecu.sent[ok]
    hit = overlaps(sent_ok, sent_ok + lat / 1e3, gaps)
    clean = lat[~hit]
    sent_all = ecu.sent[answered]
    hit_all = overlaps(sent_all, sent_all + lat_all / 1e3, gaps)

    def pct(a, q):
        return float(np.percentile(a, q)) if len(a) else float("nan")

    def delta(key):
        return (after.get(key, 0) or 0) - (before.get(key, 0) or 0)

    in_window = gaps[(gaps[:, 1] > start) & (gaps[:, 0] < start + send_span)] if len(gaps) \
        else gaps
    _, worst_beyond = worst_beyond_freezes(sent_all, lat_all, gaps)
    # The same at the ECU's socket (kernel receive time, wall clock): without the time the
    # answer waited for this process's receive thread.
    lat_socket = (ecu.received_kernel - ecu.sent_wall)[answered] * 1e3
    socket_worst, socket_beyond = worst_beyond_freezes(sent_all, lat_socket, gaps)
    # The receiver just before the worst answer (as read), beside its whole-run figures.
    received_all = ecu.received[answered]
    before_worst = (receiver_before(rx_samples, received_all,
                                    float(received_all[int(np.argmax(lat_all))]))
                    if len(lat_all) and np.isfinite(lat_all).all() else None)
    receive_delay = (ecu.received - ecu.sent)[answered] * 1e3 - lat_socket
    # Which answers make the tail: the simulated ones (they waited in the device's queue) or
    # the refused ones (answered as read: their time is the receiver's own backlog).
    overload_answered = statuses[answered] == int(Status.OVERLOAD)
    ok_answered = statuses[answered] == int(Status.OK)
    worst_status = (Status(int(statuses[answered][int(np.argmax(lat_socket))])).name
                    if len(lat_socket) and np.isfinite(lat_socket).all() else "-")
    device_cpu = dev1 - dev0
    return {
        "mode": "udp", "rate_cmd_per_s": rate, "duration_s": duration, "commands": n,
        "pacing": pacing,
        "achieved_rate_cmd_per_s": n / send_span if send_span > 0 else float("nan"),
        "sender_behind_max_ms": behind_max * 1e3, "schedule_moves": moves,
        "schedule_moved_ms": moved_s * 1e3,
        "p50_ms": pct(lat, 50), "p99_ms": pct(lat, 99),
        "max_ms": float(lat.max()) if len(lat) else float("nan"),
        "over_1ms": int((lat > 1.0).sum()),
        "worst_answer_ms": float(lat_all.max()) if len(lat_all) else float("nan"),
        "worst_answer_beyond_freezes_ms": worst_beyond,
        "socket_worst_answer_ms": socket_worst,
        "socket_worst_answer_beyond_freezes_ms": socket_beyond,
        "socket_worst_answer_status": worst_status,
        "socket_ok_p50_ms": pct(lat_socket[ok_answered], 50),
        "socket_ok_p99_ms": pct(lat_socket[ok_answered], 99),
        "socket_overload_p50_ms": pct(lat_socket[overload_answered], 50),
        "socket_overload_p99_ms": pct(lat_socket[overload_answered], 99),
        "ecu_receive_delay_p99_ms": pct(receive_delay[np.isfinite(receive_delay)], 99),
        "ecu_receive_delay_max_ms": float(np.nanmax(receive_delay)) if len(receive_delay)
        else float("nan"),
        "receiver_before_worst": before_worst,
        "answers_clear_of_freezes_max_ms": float(lat_all[~hit_all].max())
        if (~hit_all).any() else float("nan"),
        "lost": lost, "overload": overload, "other_status": other,
        "duplicate_answers": ecu.duplicates, "e2e_errors": ecu.e2e_errors,
        "device_frames_lost": delta("FramesLost"), "device_rx_errors": delta("RxErrors"),
        "device_overruns": delta("Overruns"),
        "freezes": int(len(in_window)),
        "frozen_ms": float((in_window[:, 1] - in_window[:, 0]).sum() * 1e3) if len(in_window)
        else 0.0,
        "freeze_probe_realtime": probe.realtime,
        "commands_overlapping_freeze": int(hit.sum()),
        "freeze_free_p50_ms": pct(clean, 50), "freeze_free_p99_ms": pct(clean, 99),
        "freeze_free_max_ms": float(clean.max()) if len(clean) else float("nan"),
        "cpu_us_per_cmd": (device_cpu + (ru1.ru_utime - ru0.ru_utime)
                           + (ru1.ru_stime - ru0.ru_stime)) / n * 1e6,
        "device_cpu_us_per_cmd": device_cpu / n * 1e6,
        "ecu_cpu_us_per_cmd": ((ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime))
        / n * 1e6,
        "shot_cost_us": shot_us,
        "device_cpu_per_shot_cost": device_cpu / n * 1e6 / shot_us,
        "shots_simulated": int(ok.sum()),
        "device_threads_us_per_cmd": {k: round((v - threads0.get(k, 0.0)) / n * 1e6, 1)
                                      for k, v in threads1.items()
                                      if v - threads0.get(k, 0.0) > 0},
        "ecu_threads_us_per_cmd": {k: round((v - ecu_threads0.get(k, 0.0)) / n * 1e6, 1)
                                   for k, v in ecu_threads1.items()
                                   if v - ecu_threads0.get(k, 0.0) > 0},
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
            f"the shot itself {r['shot_cost_us']:.0f} us: device / shot = "
            f"{r['device_cpu_per_shot_cost']:.2f} (target <= 1.5)\n"
            f"      sent at {r['achieved_rate_cmd_per_s']:.0f} cmd/s, schedule moved "
            f"{r['schedule_moves']}x ({r['schedule_moved_ms']:.0f} ms)"
            + ("" if r.get("mode") != "udp" else
               f"\n      every answer: worst {r['worst_answer_ms']:.1f} ms, "
               f"{r['worst_answer_beyond_freezes_ms']:.1f} ms beyond the freezes in its "
               f"window, worst clear of freezes {r['answers_clear_of_freezes_max_ms']:.1f} ms;"
               f" duplicates {r['duplicate_answers']}, E2E errors {r['e2e_errors']}; the "
               f"device's own count: {r['device_overruns']} OVERLOAD, "
               f"{r['device_frames_lost']} frames lost, {r['device_rx_errors']} receive "
               f"errors; device CPU by thread (us per command): "
               f"{r['device_threads_us_per_cmd']}; ECU side: "
               f"{r['ecu_threads_us_per_cmd']}\n"
               f"      at the ECU's socket (kernel receive time; the benchmark's own receive "
               f"delay, p99 {r['ecu_receive_delay_p99_ms']:.1f} ms, max "
               f"{r['ecu_receive_delay_max_ms']:.1f} ms, left out): worst "
               f"{r['socket_worst_answer_ms']:.1f} ms, "
               f"{r['socket_worst_answer_beyond_freezes_ms']:.1f} ms beyond the freezes "
               f"(an {r['socket_worst_answer_status']} answer); OK answers p50 "
               f"{r['socket_ok_p50_ms']:.1f} ms, p99 {r['socket_ok_p99_ms']:.1f} ms; OVERLOAD "
               f"answers p50 {r['socket_overload_p50_ms']:.1f} ms, p99 "
               f"{r['socket_overload_p99_ms']:.1f} ms" + receiver_margin(r)))


def receiver_margin(r: dict) -> str:
    """Under overload (most commands shed, so the receiving thread simulates little
    itself): what the receiver can read and answer per second at its CPU per command, and
    how long it then needs to work off the backlog a freeze of the device leaves, per ms of
    freeze (rate / (capacity - rate)). A late OVERLOAD answer is one that waited in the
    socket for that catch-up: "beyond the freezes" grows with this factor, which falls as
    the machine gets faster."""
    rx_us = r["device_threads_us_per_cmd"].get("vinjector-rx", 0.0)
    if r["device_overruns"] * 2 < r["commands"] or rx_us <= 0.0:
        return ""
    capacity = 1e6 / rx_us
    rate = r["achieved_rate_cmd_per_s"]
    catch_up = (f"{rate / (capacity - rate):.2f} ms per ms of freeze" if capacity > rate
                else "never (the receiver alone is slower than the bus)")
    before = r.get("receiver_before_worst")
    last = ("" if not before else
            f"; in the 0.5 s before the worst answer it was on a CPU {before[0]:.0%} of the "
            f"time and answered {before[1]:,.0f} cmd/s, {before[2]:.0f} us of CPU each")
    return (f"\n      receiver: {rx_us:.0f} us of CPU per command, so it keeps up with "
            f"{capacity:,.0f} cmd/s; at {rate:,.0f} cmd/s it catches up after a freeze in "
            f"{catch_up}{last}")


def passes(r: dict, p99_limit_ms: float, key: str = "p99_ms") -> bool:
    return r["lost"] == 0 and r["overload"] == 0 and r[key] < p99_limit_ms


def ceiling_search(args, recorder, trace, key: str, run=None) -> tuple[float | None, list[dict]]:
    """Highest rate passing ``key`` < limit with nothing lost (bisection, 8 steps at most)."""
    best, steps = None, []
    rate, low, high = max(args.rate, 500.0), None, None
    if run is None:
        def run(rate):
            return run_rate(rate, args.ceiling_duration, args.injectors,
                            args.energizing_time_us, recorder=recorder,
                            trace_interval_s=trace, workers=args.workers,
                            simulation=args.simulation, pacing=args.pacing)
    for _ in range(8):
        r = run(rate)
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


def print_device_path(args) -> None:
    path, shot = device_path_us(args.rate, args.injectors, args.energizing_time_us)
    own = shot_cost_us(args.rate, args.injectors, args.energizing_time_us,
                       kind="DeviceInjector")
    bare = shot_cost_us(args.rate, args.injectors, args.energizing_time_us,
                        kind="integration")
    print(f"device path without a bus (admission, shot, answer packed): {path:.0f} us per "
          f"command; the shot alone {shot:.0f} us: ratio {path / shot:.2f} "
          f"(the rest of a command's cost is the bus: reads, sends, wake-ups)", flush=True)
    print(f"      the shot on the device's injector (DeviceInjector) {own:.0f} us, its "
          f"compiled integration alone {bare:.0f} us: device path / integration "
          f"{path / bare:.2f}", flush=True)
    refused, _ = device_path_us(args.rate, args.injectors, args.energizing_time_us, n=5000,
                                refused=True)
    print(f"      a refused command (the queue full: answered OVERLOAD), the same path: "
          f"{refused:.1f} us", flush=True)


def main_udp(args) -> int:
    import random

    if args.log or args.workers != 1 or args.simulation != "thread":
        args.serve_option += ([f"--log={args.log}"] if args.log else []) + [
            f"--workers={args.workers}", f"--simulation={args.simulation}"]
    port = args.port or random.randrange(20000, 60000)
    affinity = sorted(os.sched_getaffinity(0))
    print(f"vinjector device benchmark: vinjector serve in its own process, the ECU in this "
          f"one, udp_multicast {GROUP} port {port} hop limit {args.hop_limit}, immediate "
          f"timing, {args.injectors} "
          f"injectors, {args.energizing_time_us} us at 800 bar, cylinders round robin, pacing "
          f"{args.pacing}" + (f", serve {' '.join(args.serve_option)}"
                               if args.serve_option else ""), flush=True)
    print(f"machine: {os.cpu_count()} CPUs (this process on {','.join(map(str, affinity))}), "
          f"load average {os.getloadavg()[0]:.1f}", flush=True)
    serve = ServeProcess(port, args.injectors, args.serve_option, args.hop_limit)
    ecu = LeanEcu(port, args.hop_limit)
    report = {"main": None, "ceiling": None, "steps": []}
    try:
        def run(rate, duration=None):
            return run_rate_udp(rate, duration or args.ceiling_duration, ecu, serve,
                                args.injectors, args.energizing_time_us, pacing=args.pacing)

        run(200, 0.5)                                  # warm: first shots, first frames
        print_device_path(args)
        if args.full_speed:
            r = run_rate_udp(args.rate, args.duration, ecu, serve, args.injectors,
                             args.energizing_time_us, grace_s=5.0, full_speed=True)
            report["main"] = r
            print(fmt(r), flush=True)
            answered = r["commands"] - r["lost"]
            ecu.io.poll_drops()
            print(f"full speed: the ECU's own socket dropped {ecu.io.dropped} datagrams "
                  "(answers among them are missing above); see the device's stop line below "
                  "for the commands it received and answered", flush=True)
            print(f"full speed: {r['commands']} commands sent at "
                  f"{r['achieved_rate_cmd_per_s']:.0f} cmd/s, {answered} answered, "
                  f"{r['duplicate_answers']} twice; the device counted "
                  f"{r['device_frames_lost']} frames lost (of every kind); every command "
                  f"the kernel delivered answered: "
                  f"{'yes' if answered + r['device_frames_lost'] >= r['commands'] else 'NO'}",
                  flush=True)
            return 0
        main_run = run(args.rate, args.duration)
        report["main"] = main_run
        print(fmt(main_run), flush=True)
        once = (main_run["lost"] == 0 and main_run["duplicate_answers"] == 0)
        print(f"every command answered exactly once (OK or OVERLOAD): "
              f"{'yes' if once else 'NO'}; p99 <= 1 ms with nothing lost: "
              f"{'met' if main_run['p99_ms'] <= 1.0 and main_run['lost'] == 0 else 'NOT met'}",
              flush=True)
        if args.mode == "udp":   # issue 14's overload target, and how busy the machine was
            beyond = main_run["worst_answer_beyond_freezes_ms"]
            socket = main_run["socket_worst_answer_beyond_freezes_ms"]
            print(f"overload target (nothing lost, worst answer <= 100 ms beyond the "
                  f"freezes): as the ECU process read it {'met' if once and beyond <= 100.0 else 'NOT met'}, "
                  f"at its socket {'met' if once and socket <= 100.0 else 'NOT met'}; load "
                  f"average now {os.getloadavg()[0]:.1f}", flush=True)
        if not args.no_ceiling:
            key = "p99_ms" if args.ceiling_by == "all" else "freeze_free_p99_ms"
            best, report["steps"] = ceiling_search(args, None, None, key, run=run)
            report["ceiling"] = best
            print(f"ceiling with the ECU in another process (p99 "
                  f"{'of all commands' if key == 'p99_ms' else 'clear of freezes'} < "
                  f"{args.ceiling_p99_ms:g} ms, nothing lost or overloaded): "
                  f"{best if best is None else round(best)} cmd/s (target >= 4000)",
                  flush=True)
    finally:
        ecu.close()
        print(serve.stop(), flush=True)
    if args.json:
        print(json.dumps(report, indent=2))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", choices=("virtual", "udp"), default="virtual",
                    help="virtual: device and ECU helper in this process (default); udp: "
                         "vinjector serve in its own process, the ECU here, over "
                         "udp_multicast")
    ap.add_argument("--port", type=int, default=None,
                    help="udp_multicast port with --mode udp (default: a random one)")
    ap.add_argument("--hop-limit", type=int, default=0, metavar="N",
                    help="--mode udp: the multicast hop limit of both sides (default 0: the "
                         "frames stay on this host, as the README's tip; python-can's "
                         "default is 1, which also sends every frame onto the LAN)")
    ap.add_argument("--serve-option", action="append", default=[],
                    help="extra argument for vinjector serve with --mode udp (repeatable, "
                         "e.g. --serve-option=--queue-limit=32)")
    ap.add_argument("--full-speed", action="store_true",
                    help="with --mode udp: send rate x duration commands as fast as possible "
                         "(a fuzz at the bus's speed) and count what was answered and lost")
    ap.add_argument("--injector", default=None,
                    help="the device's injector preset (default: the device's, passenger-car)")
    ap.add_argument("--shot-memo", type=int, default=0, metavar="N",
                    help="shots from rest the device keeps per injector (default 0 here: "
                         "every command integrated; the device's own default is 128, which "
                         "answers this benchmark's repeated command from its memo)")
    ap.add_argument("--no-overlap", action="store_true",
                    help="in-process: the receiving thread simulates every command itself")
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
    if args.injector is not None:
        DEVICE["injector"] = args.injector
    if args.no_overlap:
        DEVICE["overlap"] = False
    DEVICE["shot_memo"] = args.shot_memo
    if args.mode == "udp":
        args.serve_option += [f"--injector={DEVICE['injector']}",
                              f"--shot-memo={args.shot_memo}"] + (
            ["--no-overlap"] if args.no_overlap else [])

    if args.cpus is not None:
        try:
            cpus = {int(c) for c in args.cpus.split(",")}
            os.sched_setaffinity(0, cpus)
        except (ValueError, OSError) as exc:
            ap.error(f"--cpus {args.cpus!r}: {exc}; expected CPU numbers such as 0 or 0,1 "
                     f"(this machine has {os.cpu_count()})")
    if args.mode == "udp":
        return main_udp(args)
    recorder = None
    trace = None
    if args.log:
        from vinjector.log.mcap_recorder import McapRecorder

        # The recorder recomputes each trace in its writer process (traces_in_writer);
        # --traces-in-device makes the device compute and hand them over instead.
        interval = args.trace_interval_us * 1e-6 or None
        recorder = McapRecorder(args.log, trace_interval_s=interval, trace_memo=args.shot_memo,
                                traces_in_writer=not args.traces_in_device)
        log_started = time.perf_counter()
        trace = interval if args.traces_in_device else None
    affinity = sorted(os.sched_getaffinity(0))
    print(f"vinjector device benchmark: virtual bus, immediate timing, {args.injectors} "
          f"{DEVICE['injector']} injectors, simulation {args.simulation} x {args.workers}"
          f"{', no overlap' if args.no_overlap else ''}, shot memo {args.shot_memo}, MAIN "
          f"{args.energizing_time_us} us at 800 bar, cylinders round robin, pacing "
          f"{args.pacing}" + (f", MCAP log {args.log}" if args.log else ""), flush=True)
    print(f"machine: {os.cpu_count()} CPUs (this process on {','.join(map(str, affinity))}), "
          f"load average {os.getloadavg()[0]:.1f}", flush=True)
    run_rate(200, 0.5)        # warm: numba's cache, first bus, first threads
    print_device_path(args)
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
