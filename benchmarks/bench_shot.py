"""Shots per second of the fast and the reference solver, one core, and warm start time.

    .venv/bin/python benchmarks/bench_shot.py [--seconds 3]

Targets (issue 2): fast >= 2,000 shots/s for a 5 ms shot at 500 bar, >= 50x the reference;
a second process with the compile cache warm is ready to simulate within 3 s.
Issue 10: >= 4,000 shots/s (fast solver, one core) for a 1 ms passenger-car shot at 1600 bar,
and for a pilot (0.3 ms) followed by a main (1 ms, 0.3 ms dwell after the pilot's end) on one
``vinjector.Injector`` (a pair is two shots; the main continues from the pilot's state).

Issue 15: the same two on the device's own injector (``vinjector.device.simulation.
DeviceInjector``: the same numbers bit for bit, with the constants kept per engine state,
the buffers per injector and the result built only when asked for), beside ``Injector``;
every one integrated (``shot_memo=0``), and then the 1 ms shot repeated from rest as the
device answers it by default, from the injector's memo of shots from rest.

Shots per second are counted against the process's CPU time, so that other load on the machine
does not count against the solver.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

ET_S, RAIL_PA = 5e-3, 500e5
MODERN = "passenger-car"
MODERN_ET_S, MODERN_RAIL_PA = 1e-3, 1600e5
PILOT_ET_S, DWELL_S, MAIN_ET_S = 0.3e-3, 0.3e-3, 1e-3


def _rate(run, seconds: float, shots_per_run: int = 1) -> tuple[float, int]:
    run()                                                # compile / warm up
    n, start = 0, time.process_time()
    while time.process_time() - start < seconds or n < 3:
        run()
        n += 1
    return n * shots_per_run / (time.process_time() - start), n * shots_per_run


def shots_per_second(solver: str, seconds: float) -> tuple[float, int]:
    from vinjector import simulate_shot

    return _rate(lambda: simulate_shot(ET_S, RAIL_PA, solver=solver), seconds)


def modern_shots_per_second(seconds: float) -> tuple[float, int]:
    from vinjector import InjectorParameters, simulate_shot

    params = InjectorParameters.preset(MODERN)
    return _rate(lambda: simulate_shot(MODERN_ET_S, MODERN_RAIL_PA, params), seconds)


def device_shots_per_second(seconds: float, memo: bool = False) -> tuple[float, int]:
    """The 1 ms modern shot from rest on the device's injector, every one integrated, or
    (``memo``) answered from its memo of shots from rest as the device's default does."""
    from vinjector import InjectorParameters
    from vinjector.device.simulation import SHOT_MEMO_SIZE, DeviceInjector

    # shot_memo=0: every shot integrated (the memo would answer these repeats by a look-up)
    injector = DeviceInjector(InjectorParameters.preset(MODERN),
                              shot_memo=SHOT_MEMO_SIZE if memo else 0)
    clock = [0.0]

    def shot():
        clock[0] += 0.1                                     # each one from rest
        injector.fire(clock[0], MODERN_ET_S, MODERN_RAIL_PA)

    return _rate(shot, seconds)


def pilot_main_shots_per_second(seconds: float, device: bool = False) -> tuple[float, int]:
    from vinjector import Injector, InjectorParameters
    from vinjector.device.simulation import DeviceInjector

    params = InjectorParameters.preset(MODERN)
    injector = DeviceInjector(params, shot_memo=0) if device else Injector(params)
    clock = [0.0]

    def pair():
        start = clock[0]
        injector.fire(start, PILOT_ET_S, MODERN_RAIL_PA)
        main = injector.fire(start + PILOT_ET_S + DWELL_S, MAIN_ET_S, MODERN_RAIL_PA)
        if not device:      # (a DeviceShot builds its inputs only when asked)
            assert main.inputs["initial_state"] is not None     # really a continuation
        clock[0] = start + 0.1                              # the next cycle starts at rest

    return _rate(pair, seconds, shots_per_run=2)


def device_against_injector(seconds: float) -> tuple[float, float, float]:
    """CPU us per shot of ``Injector`` and of the device's ``DeviceInjector`` in the
    device's pattern (4 injectors round robin at 1,000 shots/s, 800 us at 800 bar),
    alternating in batches of 100 so that both see the same moments of the machine; and
    the ratio of their totals."""
    from vinjector import Injector, InjectorParameters
    from vinjector.device.simulation import DeviceInjector

    params = InjectorParameters.preset(MODERN)
    fleets = ([Injector(params) for _ in range(4)],
              [DeviceInjector(params, shot_memo=0) for _ in range(4)])
    spent, shots, clock = [0.0, 0.0], 0, 0.0
    for fleet in fleets:
        fleet[0].fire(0.0, 800e-6, 800e5)
        fleet[0].reset()
    start = time.process_time()
    while time.process_time() - start < 2 * seconds or shots < 200:
        for k, fleet in enumerate(fleets):
            t0 = time.process_time()
            for i in range(100):
                fleet[i % 4].fire(1.0 + clock + i / 1000.0, 800e-6, 800e5)
            spent[k] += time.process_time() - t0
        clock += 0.1
        shots += 100
    return spent[0] / shots * 1e6, spent[1] / shots * 1e6, spent[1] / spent[0]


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
    modern, n_modern = modern_shots_per_second(args.seconds)
    pair, n_pair = pilot_main_shots_per_second(args.seconds)
    device, n_device = device_shots_per_second(args.seconds)
    memo, n_memo = device_shots_per_second(args.seconds, memo=True)
    device_pair, n_device_pair = pilot_main_shots_per_second(args.seconds, device=True)
    general_us, device_us, ratio = device_against_injector(args.seconds)
    warm = warm_start_seconds()
    print("one core, shots per CPU second")
    print(f"5 ms shot at 500 bar (paper)")
    print(f"fast solver      {fast:10.0f} shots/s   ({n_fast} shots)   target >= 2000")
    print(f"reference solver {ref:10.1f} shots/s   ({n_ref} shots)")
    print(f"ratio            {fast / ref:10.0f} x                       target >= 50")
    print(f"1 ms {MODERN} shot at 1600 bar")
    print(f"fast solver      {modern:10.0f} shots/s   ({n_modern} shots)   target >= 4000")
    print(f"pilot 0.3 ms + main 1 ms after a 0.3 ms dwell, {MODERN}, 1600 bar (Injector)")
    print(f"fast solver      {pair:10.0f} shots/s   ({n_pair} shots)   target >= 4000")
    print(f"the same on the device's injector (DeviceInjector, same numbers)")
    print(f"1 ms shot        {device:10.0f} shots/s   ({n_device} shots)   "
          f"{device / modern:.2f} x Injector")
    print(f"pilot + main     {device_pair:10.0f} shots/s   ({n_device_pair} shots)   "
          f"{device_pair / pair:.2f} x Injector")
    print(f"1 ms shot repeated from rest, from the memo (the device's default): "
          f"{memo:.0f} shots/s ({n_memo} shots), {1e6 / memo:.1f} us a shot, "
          f"{memo / device:.0f} x integrating it")
    print(f"the device's pattern (4 round robin at 1000/s, 800 us at 800 bar), alternating: "
          f"Injector {general_us:.0f} us, DeviceInjector {device_us:.0f} us per shot: "
          f"{ratio:.2f}")
    print(f"warm process start to first shot: {warm:.2f} s      target <= 3 s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
