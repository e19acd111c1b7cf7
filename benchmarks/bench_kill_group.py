"""A SIGKILL of the whole process group while logging with traces (issue 14's target):
no command, result or frame handed to the recorder more than 1 s before the kill is missing
from the file.

The feed (``tests/log/group_feeder.py``) hands the recorder what the device would at
``--rate`` commands/s (rx frame, command, shot, result, two tx frames), with shots computed
without traces so that the writer's trace stage recomputes every one; ``--hogs`` busy
processes at nice 19 keep every CPU taken, so the stage (SCHED_IDLE) gets almost nothing.
After ``--seconds`` the feeder, the writer and the stage are killed at once, and the file is
read back. The shot's own cost in the same minute is printed beside.

    .venv/bin/python benchmarks/bench_kill_group.py [--rate 1000] [--seconds 5] [--runs 3]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "log"))

from group_feeder import run_and_kill  # noqa: E402


def shot_cost_us() -> float:
    from vinjector import InjectorParameters, simulate_shot

    params = InjectorParameters.preset("passenger-car")
    simulate_shot(600e-6, 400e5, params)
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(50):
            simulate_shot(600e-6, 400e5, params)
        best = min(best, (time.perf_counter() - t0) / 50)
    return best * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=1000.0, help="commands/s (target: 1000)")
    ap.add_argument("--seconds", type=float, default=5.0, help="feed this long, then kill")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--hogs", type=int, default=os.cpu_count() or 2,
                    help="busy processes beside (default: one per CPU)")
    args = ap.parse_args(argv)
    print(f"kill-group benchmark: {args.rate:g} commands/s with traces recomputed, killed after "
          f"{args.seconds:g} s, {args.hogs} busy processes beside; shot cost (passenger-car, "
          f"600 us at 400 bar) {shot_cost_us():.0f} us")
    held = 0
    for run in range(args.runs):
        with tempfile.TemporaryDirectory() as tmp:
            got = run_and_kill(Path(tmp) / "killed.mcap", args.rate, args.seconds, args.hogs)
        due = got["due"] + 1
        lost = {name: len(m) for name, m in got["missing"].items()}
        ok = not any(lost.values()) and not got["tx_not_twice"]
        held += ok
        newest = max(got["commands"]) if got["commands"] else -1
        last_n, last_t = got["progress"][-1]
        behind_ms = (got["killed_at_ns"] - last_t) / 1e6
        print(f"  run {run + 1}: {due} commands older than 1 s, missing {lost}; newest in the "
              f"file #{newest} of #{last_n} handed in {behind_ms:.0f} ms before the kill "
              f"({last_n - newest} commands behind); shots {len(got['shots'])}, traces "
              f"{len(got['traces'])}: {'held' if ok else 'NOT held'}")
    print(f"target (nothing older than 1 s missing) held in {held} of {args.runs} runs; "
          f"load average now {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
