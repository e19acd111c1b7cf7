"""Shared helpers of the vcan lane's tests (``tests/vcan``, marker ``vcan``).

The tests need a real SocketCAN ``vcan0`` (Linux, ``ip link add dev vcan0 type vcan``) and
run in ``tools/vcan-vm`` where the machine's kernel has none. ``require_vcan()`` skips the
calling module unless a python-can ``socketcan`` bus can really be opened on the channel
(``VINJECTOR_VCAN_CHANNEL``, default ``vcan0``).

Deadlines are generous: under the lane's emulated CPU (QEMU TCG) everything runs tens of
times slower than on a desk, so nothing here asserts latency.
"""

from __future__ import annotations

import functools
import os
import re
import shutil
import subprocess
import time
from dataclasses import dataclass

import can
import pytest

CHANNEL = os.environ.get("VINJECTOR_VCAN_CHANNEL", "vcan0")
#: Deadline for one command's answer (generous for the emulated CPU of the lane).
ANSWER_TIMEOUT_S = 20.0
#: Deadline for a cyclic VINJ_Status pair.
STATUS_TIMEOUT_S = 10.0
#: ``Device`` keywords of every device in the lane. The device's default allowed queue wait
#: (100 ms from reception to simulation) is a latency bound, and the lane asserts none: on
#: its emulated CPU a command behind three ``cangen`` floods once waited 106 ms and was
#: rightly answered OVERLOAD, which is not what the lane's tests check.
LANE_DEVICE_OPTIONS = {"timing": "immediate", "queue_wait_s": 30.0}


@functools.lru_cache(maxsize=None)
def vcan_problem(channel: str = CHANNEL) -> str | None:
    """None when a socketcan bus opens on ``channel``; else why not."""
    try:
        bus = can.Bus(interface="socketcan", channel=channel)
    except Exception as exc:  # noqa: BLE001 - any failure means: no vcan here
        return f"no SocketCAN {channel} here ({exc}); run the lane: tools/vcan-vm"
    bus.shutdown()
    return None


def require_vcan(channel: str = CHANNEL) -> None:
    """Skip the calling test module unless SocketCAN ``channel`` works here."""
    problem = vcan_problem(channel)
    if problem is not None:
        pytest.skip(problem, allow_module_level=True)


def fd_capable(channel: str = CHANNEL) -> bool:
    try:
        with open(f"/sys/class/net/{channel}/mtu") as fh:
            return int(fh.read()) >= 72
    except OSError:
        return False


def need_tools(*names: str) -> None:
    """Fail (not skip) when can-utils are missing: the lane installs them."""
    missing = [n for n in names if shutil.which(n) is None]
    if missing:
        pytest.fail(f"{', '.join(missing)} not found: apt-get install can-utils")


def link(state: str, channel: str = CHANNEL) -> None:
    """``ip link set <channel> up|down`` (needs root, as in the lane's guest)."""
    subprocess.run(["ip", "link", "set", "dev", channel, state], check=True)


# ---------------------------------------------------------------- can-utils

_LOG_LINE = re.compile(r"^\((?P<ts>[0-9.]+)\)\s+(?P<ch>\S+)\s+(?P<frame>\S+)")


@dataclass
class DumpedFrame:
    timestamp: float
    channel: str
    arbitration_id: int
    data: bytes
    is_extended_id: bool
    is_fd: bool
    is_remote_frame: bool


def parse_candump_log_line(line: str) -> DumpedFrame | None:
    """One line of ``candump -L`` (``(ts) vcan0 123#DEAD``, FD ``123##1DEAD``)."""
    m = _LOG_LINE.match(line.strip())
    if not m:
        return None
    frame = m["frame"]
    ident, sep, rest = frame.partition("#")
    if not sep:
        return None
    is_fd = rest.startswith("#")
    remote = rest.startswith("R")
    if is_fd:
        rest = rest[2:]          # flags nibble
    elif remote:
        rest = ""
    return DumpedFrame(timestamp=float(m["ts"]), channel=m["ch"],
                       arbitration_id=int(ident, 16), data=bytes.fromhex(rest),
                       is_extended_id=len(ident) > 3, is_fd=is_fd, is_remote_frame=remote)


class Candump:
    """``candump -L`` in the background, writing to ``path``; ``stop()`` returns the
    frames it logged. ``filters`` are candump filters (``"180:7FE"``)."""

    def __init__(self, path, channel: str = CHANNEL, filters: tuple[str, ...] = (),
                 extra: tuple[str, ...] = ()) -> None:
        need_tools("candump")
        self.path = path
        spec = channel + ("," + ",".join(filters) if filters else "")
        self._out = open(path, "w")
        self.proc = subprocess.Popen(["candump", "-L", *extra, spec], stdout=self._out,
                                     stderr=subprocess.PIPE, text=True)
        time.sleep(0.5)          # the socket is bound before anything is sent
        if self.proc.poll() is not None:
            raise RuntimeError(f"candump exited: {self.proc.stderr.read()}")

    def stop(self) -> list[DumpedFrame]:
        time.sleep(0.3)
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._out.close()
        return self.frames()

    def frames(self) -> list[DumpedFrame]:
        with open(self.path) as fh:
            return [f for f in map(parse_candump_log_line, fh) if f is not None]


def cansend(frame: str, channel: str = CHANNEL) -> None:
    """``cansend <channel> <frame>`` (``123#DEADBEEF``, FD ``123##1<data>``)."""
    need_tools("cansend")
    subprocess.run(["cansend", channel, frame], check=True, timeout=30)


def frame_text(arbitration_id: int, data: bytes, fd: bool = False) -> str:
    """A frame in can-utils' notation."""
    ident = f"{arbitration_id:03X}" if arbitration_id <= 0x7FF else f"{arbitration_id:08X}"
    return f"{ident}##0{data.hex().upper()}" if fd else f"{ident}#{data.hex().upper()}"


def wait_until(predicate, timeout: float, interval: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()
