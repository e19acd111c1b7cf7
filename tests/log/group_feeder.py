"""A device-like feed until killed, and what a kill of its process group left in the file
(``tests/log/test_kill_group.py`` and ``benchmarks/bench_kill_group.py``).

Run as ``group_feeder.py PATH RATE``: at RATE commands/s, each command as the device
reports it (rx frame, command, shot, result, two tx frames) with real shots computed
without traces beforehand, so that the writer recomputes every trace. Command ``n``
carries ``n`` in its records and in its frames' first four bytes. Prints "ready", then
"n t_ns" (the wall-clock time command ``n`` was handed to the recorder) every 50 commands.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).parent


def feed(path: str, rate: float) -> None:
    import can
    import numpy as np

    from vinjector import default_parameters, simulate_shot
    from vinjector.log.mcap_recorder import McapRecorder

    rng = np.random.default_rng(7)
    pool = [simulate_shot(float(rng.uniform(200e-6, 1500e-6)),
                          float(rng.uniform(300e5, 1800e5))) for _ in range(64)]
    rec = McapRecorder(path, trace_memo=0)   # every trace re-run: the stage at its dearest
    assert rec.computes_traces
    for inj in range(1, 5):
        rec.injector_parameters(inj, default_parameters())
    print("ready", flush=True)
    start = time.perf_counter()
    n = 0
    while True:
        due = start + n / rate
        while time.perf_counter() < due:
            time.sleep(max(0.0, due - time.perf_counter() - 0.0002))
        now = time.time_ns()
        inj = 1 + n % 4
        data = n.to_bytes(4, "little") + bytes(4)
        rec.frame("rx", can.Message(arbitration_id=0x100, data=data, timestamp=now / 1e9))
        rec.command({"time_ns": now, "cylinder": inj, "counter": n, "status": "ACCEPTED"})
        rec.shot(inj, now, pool[n % len(pool)])
        rec.result({"time_ns": now, "cylinder": inj, "cmd_counter": n, "status": "OK"})
        for _ in range(2):
            rec.frame("tx", can.Message(arbitration_id=0x180, data=data, timestamp=now / 1e9))
        if n % 50 == 0:
            print(n, now, flush=True)
        n += 1


def hog() -> subprocess.Popen:
    """Background work at the lowest normal priority: CPUs are never idle, so a trace
    stage under SCHED_IDLE gets (almost) nothing."""
    return subprocess.Popen([sys.executable, "-c",
                             "import os\nos.nice(19)\nwhile True: pass"])


def run_and_kill(path: Path, rate: float, run_s: float, hogs: int) -> dict:
    """Feed ``path`` at ``rate`` for ``run_s`` with ``hogs`` busy processes beside, then
    SIGKILL the feeder's whole process group (feeder, writer and trace stage at once).
    Returns what the file holds of what was handed in more than 1 s before the kill."""
    from vinjector.log import schema as S
    from vinjector.log.reader import LogFile

    env = dict(os.environ, PYTHONPATH=str(HERE) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    busy = [hog() for _ in range(hogs)]
    proc = subprocess.Popen([sys.executable, str(HERE / "group_feeder.py"), str(path),
                             str(rate)], stdout=subprocess.PIPE, env=env,
                            start_new_session=True)
    try:
        assert proc.stdout.readline().strip() == b"ready"
        time.sleep(run_s)
        killed_at = time.time_ns()
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
        progress = [tuple(map(int, line.split())) for line in proc.stdout.read().splitlines()]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        for h in busy:
            h.kill()
            h.wait()
    # every command handed to the recorder more than 1 s before the kill
    due = max(n for n, t in progress if t < killed_at - 1e9)

    log = LogFile(path)
    commands, results, rx, tx, shots, traces = set(), set(), set(), [], [], set()
    for m in log.messages():
        parsed = S.parse_injector_topic(m.topic)
        kind = parsed[1] if parsed else m.topic
        if kind == "command":
            commands.add(m.data["counter"])
        elif kind == "result":
            results.add(m.data["cmd_counter"])
        elif kind == "shot":
            shots.append((parsed[0], m.data["start_time_ns"], m.data.get("has_trace")))
        elif kind == "trace":
            traces.add((parsed[0], m.data["start_time_ns"]))
        elif m.topic == S.TOPIC_RX:
            rx.add(int.from_bytes(bytes(m.data["data"][:4]), "little"))
        elif m.topic == S.TOPIC_TX:
            tx.append(int.from_bytes(bytes(m.data["data"][:4]), "little"))
    wanted = set(range(due + 1))
    return {
        "due": due, "progress": progress, "killed_at_ns": killed_at,
        "missing": {name: sorted(wanted - got) for name, got in (
            ("command", commands), ("result", results), ("rx frame", rx),
            ("tx frame", set(tx)))},
        "tx_not_twice": [n for n in range(due + 1) if tx.count(n) != 2],
        "commands": commands, "shots": shots, "traces": traces,
    }


if __name__ == "__main__":
    feed(sys.argv[1], float(sys.argv[2]))
