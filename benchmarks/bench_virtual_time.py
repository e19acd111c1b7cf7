"""Virtual time: simulated seconds per wall second, whole process, start-up included.

Two runs of ``vinjector scenario run`` in a child process pinned to one core (issue 11's
targets):

- idle: five simulated minutes of a 4-cylinder engine at 800 rpm, pilot + main per firing
  (8,000 commands, 30,000 engine-state frames, 3,000 status pairs); target >= 20x real time;
- soak: ``scenarios/soak.toml``, 60 s at 1,000 commands/s (60,000 commands); target >= 3x.

Each line gives the simulated time the run reports, the wall time of the whole process and
their ratio; ``--log`` adds an MCAP log (traces recomputed in the log writer, lossless in
virtual time). Each run is made twice: as users get it (the device's memo of shots from
rest on: both runs repeat their pulses, so from the second firing on a shot costs a
look-up) and with ``[device] shot_memo = 0`` (every shot integrated: the figure that
scales with the shot's cost); ``--memo on|off`` makes one of them. The shot's own cost in the same minute (``simulate_shot`` on the
passenger-car preset) is printed beside, so figures compare across machines as ratios.

    .venv/bin/python benchmarks/bench_virtual_time.py [--only idle|soak] [--memo on|off]
        [--log] [--cpus 0]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

IDLE = """\
    [scenario]
    name = "idle-5min"
    description = "5 simulated minutes: 4 cylinders at 800 rpm, pilot + main"

    [device]
    injectors = 4

    [[steps]]
    kind = "engine_state"
    RailPressure = "400bar"
    EngineSpeed = 800

    [[steps]]
    kind = "engine_cycle"
    label = "idle"
    firing_order = [1, 3, 4, 2]
    speed = "800rpm"
    cycles = 2000               # 2000 x 150 ms = 300 s
    pattern = [
      { PulseType = "PILOT1", EnergizingTime = "280us" },
      { PulseType = "MAIN", EnergizingTime = "600us", dwell = "1ms" },
    ]
    expect = { Status = "OK", deadline = "3ms" }
"""


def shot_cost_us() -> float:
    from vinjector import InjectorParameters, simulate_shot

    params = InjectorParameters.preset("passenger-car")
    simulate_shot(600e-6, 400e5, params)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < 1.0:
        simulate_shot(600e-6, 400e5, params)
        n += 1
    return (time.perf_counter() - t0) / n * 1e6


def run(scenario: Path, cpus: str | None, log: Path | None) -> tuple[float, float, str]:
    cmd = [sys.executable, "-m", "vinjector", "scenario", "run", "--clock", "virtual",
           "--no-progress", str(scenario)]
    if log is not None:
        cmd += ["--log", str(log)]
    if cpus is not None:
        cmd = ["taskset", "-c", cpus] + cmd
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    summary = next((line for line in out.stdout.splitlines() if "of virtual time" in line), "")
    m = re.search(r"([\d.]+) s of virtual time in ([\d.]+) s", summary)
    if out.returncode != 0 or m is None:
        sys.exit(f"{scenario.name}: exit {out.returncode}\n{out.stdout[-2000:]}\n{out.stderr[-2000:]}")
    return float(m.group(1)), wall, summary.split(":", 1)[1].strip()


def without_memo(scenario: Path, out: Path) -> Path:
    """A copy of ``scenario`` with ``shot_memo = 0`` in its ``[device]`` table."""
    text = scenario.read_text()
    if "\n[device]\n" not in text:
        sys.exit(f"{scenario}: no [device] table to add shot_memo = 0 to")
    out.write_text(text.replace("\n[device]\n", "\n[device]\nshot_memo = 0\n", 1))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", choices=("idle", "soak"), default=None)
    ap.add_argument("--memo", choices=("on", "off", "both"), default="both",
                    help="the device's shot memo: on (its default), off (shot_memo = 0), "
                         "both (default)")
    ap.add_argument("--log", action="store_true", help="record each run to MCAP")
    ap.add_argument("--cpus", default="0",
                    help="taskset CPU list for the run (default 0: one core); '' = no pinning")
    args = ap.parse_args()
    cpus = args.cpus or None
    print(f"shot cost (passenger-car, 600 us at 400 bar, this process): {shot_cost_us():.0f} us")
    with tempfile.TemporaryDirectory() as tmp:
        idle = Path(tmp) / "idle-5min.toml"
        idle.write_text(textwrap.dedent(IDLE))
        runs = {"idle": (idle, 20.0), "soak": (ROOT / "scenarios" / "soak.toml", 3.0)}
        memos = ("on", "off") if args.memo == "both" else (args.memo,)
        for name, (path, target) in runs.items():
            if args.only and name != args.only:
                continue
            for memo in memos:
                if memo == "off":
                    path = without_memo(path, Path(tmp) / f"{name}-no-memo.toml")
                log = Path(tmp) / f"{name}-{memo}.mcap" if args.log else None
                simulated, wall, summary = run(path, cpus, log)
                size = f", log {log.stat().st_size / 1e6:.1f} MB" if log else ""
                print(f"{name}, shot memo {memo}: {simulated:.1f} s simulated in {wall:.1f} s "
                      f"wall (whole process{', one core' if cpus else ''}{size}): "
                      f"{simulated / wall:.1f}x real time (target >= {target:g}x)")
                print(f"  {summary}")


if __name__ == "__main__":
    main()
