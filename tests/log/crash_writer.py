"""Helper for test_crash: record until killed. Usage: crash_writer.py PATH WRITER

Prints "ready" once the recorder runs; then every millisecond logs a command carrying its
sequence number and wall-clock time, and a shot with a trace every tenth.
"""

import sys
import time

from log_fakes import FakeResult, fake_trace

from vinjector.log.mcap_recorder import McapRecorder

rec = McapRecorder(sys.argv[1], writer=sys.argv[2])
rec.metadata("run", {"test": "crash"})
print("ready", flush=True)
n = 0
while True:
    now = time.time_ns()
    rec.command({"cylinder": 1, "n": n, "t_ns": now})
    if n % 10 == 0:
        rec.shot(1, now, FakeResult(trace=fake_trace(100, seed=n)))
    n += 1
    time.sleep(0.001)
