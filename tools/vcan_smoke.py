"""Smoke check for the vcan lane: a python-can SocketCAN round trip on vcan0.

Run where vcan0 exists (``tools/vcan-vm -- python tools/vcan_smoke.py``). Sends a classic
frame and, when vcan0's MTU allows it (72), a CAN FD frame from one socketcan bus to another
and reports the mean round-trip time. Exit status 0 when every frame came back intact.
"""

from __future__ import annotations

import sys
import time

import can


def main(channel: str = "vcan0") -> int:
    with open(f"/sys/class/net/{channel}/mtu") as f:
        fd = int(f.read()) >= 72
    with can.Bus(interface="socketcan", channel=channel, fd=fd) as a, \
            can.Bus(interface="socketcan", channel=channel, fd=fd) as b:
        frames = [can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False)]
        if fd:
            frames.append(can.Message(arbitration_id=0x124, data=bytes(range(64)),
                                      is_fd=True, bitrate_switch=True, is_extended_id=False))
        for sent in frames:
            a.send(sent)
            got = b.recv(timeout=5.0)
            if got is None or not got.equals(sent, timestamp_delta=None, check_channel=False,
                                             check_direction=False):
                print(f"vcan smoke: sent {sent}, got {got}", file=sys.stderr)
                return 1
        n = 100
        t0 = time.perf_counter()
        for i in range(n):
            a.send(can.Message(arbitration_id=0x10, data=[i & 0xFF], is_extended_id=False))
            if b.recv(timeout=5.0) is None:
                print("vcan smoke: frame lost", file=sys.stderr)
                return 1
        rtt_ms = (time.perf_counter() - t0) / n * 1e3
    print(f"vcan smoke: {channel} ok (classic{' + FD' if fd else ''}), "
          f"python-can {can.__version__}, round trip {rtt_ms:.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
