"""Issue 14: SIGKILL of the whole process group (recorder, writer and trace stage) at
500 commands/s (see RATE) with traces recomputed by the writer, on a machine kept busy: no
command, result or frame older than 1 s is missing from the file. Traces may be missing;
their shots say ``has_trace`` and the file shows which."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from vinjector.log import schema as S
from vinjector.log.reader import LogFile

HERE = Path(__file__).parent
# 1,000 commands/s held on this 2-core VM at its usual speed; on a day it ran ~4x slower the
# writer could not keep up with that rate (old code and new alike), so the test keeps to 500.
RATE = 500.0
RUN_S = 5.0


def _hog() -> subprocess.Popen:
    """Background work at the lowest normal priority: CPUs are never idle, so a trace
    stage under SCHED_IDLE gets (almost) nothing."""
    return subprocess.Popen([sys.executable, "-c",
                             "import os\nos.nice(19)\nwhile True: pass"])


def test_sigkill_of_the_group_loses_nothing_older_than_1s(tmp_path):
    path = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONPATH=str(HERE) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    hogs = [_hog() for _ in range(os.cpu_count() or 2)]
    proc = subprocess.Popen([sys.executable, str(HERE / "group_feeder.py"), str(path), str(RATE)],
                            stdout=subprocess.PIPE, env=env, start_new_session=True)
    try:
        assert proc.stdout.readline().strip() == b"ready"
        time.sleep(RUN_S)
        killed_at = time.time_ns()
        os.killpg(proc.pid, signal.SIGKILL)   # feeder, writer and trace stage at once
        proc.wait(10)
        progress = [tuple(map(int, line.split())) for line in proc.stdout.read().splitlines()]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        for h in hogs:
            h.kill()
            h.wait()
    # every command handed to the recorder more than 1 s before the kill
    due = max(n for n, t in progress if t < killed_at - 1e9)
    assert due > 0.5 * RATE * (RUN_S - 1), f"the feeder itself fell behind: {due}"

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
    for name, got in (("command", commands), ("result", results), ("rx frame", rx),
                      ("tx frame", set(tx))):
        missing = set(range(due + 1)) - got
        assert not missing, f"{len(missing)} {name}s older than 1 s missing, e.g. {min(missing)}"
    assert all(tx.count(n) == 2 for n in range(due + 1))
    assert len(shots) >= due + 1
    # every shot announces its trace; those not in the file are plain to see
    assert all(has for _, _, has in shots)
    without = [s for s in shots if (s[0], s[1]) not in traces]
    newest = max(commands)
    print(f"kill after {RUN_S:.0f} s at {RATE:.0f}/s: commands due {due + 1}, in file {len(commands)} "
          f"(newest {(killed_at - progress[-1][1]) / 1e6:.0f} ms before the kill at #{progress[-1][0]}, "
          f"newest in file #{newest}); shots {len(shots)}, traces {len(traces)}, "
          f"shots without trace {len(without)}")
