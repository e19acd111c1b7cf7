"""Issue 14: SIGKILL of the whole process group (recorder, writer and trace stage) at
500 commands/s (see RATE) with traces recomputed by the writer, on a machine kept busy: no
command, result or frame older than 1 s is missing from the file. Traces may be missing;
their shots say ``has_trace`` and the file shows which. The rate of the target, 1,000
commands/s, is measured by ``benchmarks/bench_kill_group.py``."""

from __future__ import annotations

import os

from group_feeder import run_and_kill

# 1,000 commands/s held on this 2-core VM at its usual speed; on a day it ran ~4x slower the
# writer could not keep up with that rate (old code and new alike), so the test keeps to 500.
RATE = 500.0
RUN_S = 5.0


def test_sigkill_of_the_group_loses_nothing_older_than_1s(tmp_path):
    got = run_and_kill(tmp_path / "killed.mcap", RATE, RUN_S, os.cpu_count() or 2)
    due = got["due"]
    assert due > 0.5 * RATE * (RUN_S - 1), f"the feeder itself fell behind: {due}"
    for name, missing in got["missing"].items():
        assert not missing, f"{len(missing)} {name}s older than 1 s missing, e.g. {missing[0]}"
    assert not got["tx_not_twice"]
    shots, traces = got["shots"], got["traces"]
    assert len(shots) >= due + 1
    # every shot announces its trace; those not in the file are plain to see
    assert all(has for _, _, has in shots)
    without = [s for s in shots if (s[0], s[1]) not in traces]
    last_n, last_t = got["progress"][-1]
    print(f"kill after {RUN_S:.0f} s at {RATE:.0f}/s: commands due {due + 1}, in file "
          f"{len(got['commands'])} (newest {(got['killed_at_ns'] - last_t) / 1e6:.0f} ms "
          f"before the kill at #{last_n}, newest in file #{max(got['commands'])}); shots "
          f"{len(shots)}, traces {len(traces)}, shots without trace {len(without)}")
