"""Fill numba's on-disk cache for the vcan lane's guest, on the (fast) host.

The lane's guest (QEMU TCG) runs ~30x slower than the host, and compiling the physics
there takes minutes. numba keys its cache by CPU name and features, which differ between
host and guest; with ``NUMBA_CPU_NAME=generic`` set on both sides (``.ci/vcan-lane`` does)
the key is the same, so the guest loads what this script compiled here.

It runs the device with the ECU helper on python-can's in-process virtual bus, with and
without traces, so the same compiled paths the tests use are in the cache.
"""

from __future__ import annotations

import os
import sys
import time


def main() -> int:
    if os.environ.get("NUMBA_CPU_NAME") != "generic":
        print("vcan warm-up: set NUMBA_CPU_NAME=generic (the guest uses it too)", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    from vinjector import simulate_shot
    from vinjector.device import Device
    from vinjector.testing import EcuClient

    simulate_shot(energizing_time_s=8e-4, rail_pressure_pa=800e5)
    simulate_shot(energizing_time_s=8e-4, rail_pressure_pa=800e5, sample_interval_s=10e-6)
    for trace in (None, 10e-6):
        channel = f"vcan-warmup-{trace}"
        with Device(interface="virtual", channel=channel, timing="immediate",
                    trace_interval_s=trace) as _device, \
                EcuClient(interface="virtual", channel=channel) as ecu:
            ecu.send_engine_state(rail_pressure_bar=800)
            for cylinder in (1, 2):
                ecu.inject(cylinder, "PILOT1", 300, timeout=30)
                ecu.inject(cylinder, "MAIN", 900, timeout=30)     # pilot-main interaction
    print(f"vcan warm-up: numba cache filled in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
