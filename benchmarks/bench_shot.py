"""Shots per second of the fast and the reference solver, one core, and warm start time.

    .venv/bin/python benchmarks/bench_shot.py [--seconds 3]

Targets (issue 2): fast >= 2,000 shots/s for a 5 ms shot at 500 bar, >= 50x the reference;
a second process with the compile cache warm is ready to simulate within 3 s.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

ET_S, RAIL_PA = 5e-3, 500e5


def shots_per_second(solver: str, seconds: float) -> tuple[float, int]:
    from vinjector import simulate_shot

    simulate_shot(ET_S, RAIL_PA, solver=solver)          # compile / warm up
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds or n < 3:
        simulate_shot(ET_S, RAIL_PA, solver=solver)
        n += 1
    return n / (time.perf_counter() - start), n


def warm_start_seconds() -> float:
    code = ("import time; t = time.perf_counter(); import vinjector; "
            "vinjector.simulate_shot(5e-3, 500e5); print(time.perf_counter() - t)")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)  # fill cache
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})   # one core
    fast, n_fast = shots_per_second("fast", args.seconds)
    ref, n_ref = shots_per_second("reference", args.seconds)
    warm = warm_start_seconds()
    print(f"5 ms shot at 500 bar, one core")
    print(f"fast solver      {fast:10.0f} shots/s   ({n_fast} shots)   target >= 2000")
    print(f"reference solver {ref:10.1f} shots/s   ({n_ref} shots)")
    print(f"ratio            {fast / ref:10.0f} x                       target >= 50")
    print(f"warm process start to first shot: {warm:.2f} s      target <= 3 s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
