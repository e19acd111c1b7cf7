"""Helper for test_kill_group: a device-like feed until killed.
Usage: group_feeder.py PATH RATE

At RATE commands/s, each command as the device reports it (rx frame, command, shot, result,
two tx frames) with real shots computed without traces beforehand, so that the writer
recomputes every trace. Command ``n`` carries ``n`` in its records and in its frames' first
four bytes. Prints "ready", then "n t_ns" (the wall-clock time command ``n`` was handed to
the recorder) every 50 commands.
"""

import sys
import time

import can
import numpy as np

from vinjector import default_parameters, simulate_shot
from vinjector.log.mcap_recorder import McapRecorder

rng = np.random.default_rng(7)
pool = [simulate_shot(float(rng.uniform(200e-6, 1500e-6)), float(rng.uniform(300e5, 1800e5)))
        for _ in range(64)]
rec = McapRecorder(sys.argv[1])
assert rec.computes_traces
for inj in range(1, 5):
    rec.injector_parameters(inj, default_parameters())
rate = float(sys.argv[2])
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
