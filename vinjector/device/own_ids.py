"""Frames on the device's own IDs (the results and the status it sends): its own echo, or
a second device answering on the same bus. Plain classes, no threads, no bus; the caller
gives the time and holds the locks.

``EchoWindow`` remembers the last ``ECHO_WINDOW`` frames sent, so that a frame coming back
(udp_multicast hands every sender its own datagrams) is told from another device's.
``SecondDeviceWatch`` counts the frames no echo explains and says when one starts a new
episode (none within ``SECOND_DEVICE_HOLD_S`` before it: warn, record an event, send a
status) and whether DeviceState is SECOND_DEVICE at a time. The device (``device.py``)
calls them from its send and receive paths; ``tests/device/test_own_ids.py`` walks them
frame by frame.
"""

from __future__ import annotations

import collections

from vinjector.wire import Codec

# How long DeviceState stays SECOND_DEVICE after the last frame of another device.
SECOND_DEVICE_HOLD_S = 2.0
# Frames sent whose echo is still expected; older ones are forgotten.
ECHO_WINDOW = 8192


class EchoWindow:
    """The frames sent whose echo may still come back, at most ``size`` of them."""

    def __init__(self, size: int = ECHO_WINDOW) -> None:
        if size < 1:
            raise ValueError(f"size = {size} is outside the allowed range >= 1")
        self.size = int(size)
        self._pending: dict[tuple[int, bytes], int] = {}
        self._order: collections.deque[tuple[int, bytes]] = collections.deque()

    def sent(self, frame_id: int, data: bytes) -> None:
        """``data`` was sent on ``frame_id``: its echo is expected (the oldest beyond
        ``size`` is forgotten)."""
        key = (frame_id, data)
        pending = self._pending
        pending[key] = pending.get(key, 0) + 1
        order = self._order
        order.append(key)
        if len(order) > self.size:
            old = order.popleft()
            left = pending.get(old, 0) - 1
            if left > 0:
                pending[old] = left
            else:
                pending.pop(old, None)

    def take(self, frame_id: int, data: bytes) -> bool:
        """Whether a frame received on ``frame_id`` is the echo of one sent (each frame
        sent explains one echo)."""
        key = (frame_id, data)
        pending = self._pending
        left = pending.get(key, 0)
        if not left:
            return False
        if left > 1:
            pending[key] = left - 1
        else:
            del pending[key]
        return True


class SecondDeviceWatch:
    """Frames on the device's IDs that it did not send, for the contract in ``codec``:
    ``count`` since start, ``last_s`` the time of the last one (None: never)."""

    def __init__(self, codec: Codec, hold_s: float = SECOND_DEVICE_HOLD_S) -> None:
        if not hold_s >= 0.0:
            raise ValueError(f"hold_s = {hold_s!r} is outside the allowed range >= 0 s")
        self.codec = codec
        self.hold_s = float(hold_s)
        self.count = 0
        self.last_s: float | None = None

    def heard(self, frame_id: int, data: bytes, now_s: float) -> str | None:
        """A foreign frame at ``now_s``: counted; the warning text when it starts a new
        episode (no foreign frame within ``hold_s`` before it), else None."""
        self.count += 1
        last, self.last_s = self.last_s, now_s
        if last is not None and now_s - last <= self.hold_s:
            return None
        name = self.codec.by_id[frame_id].name
        return (f"a second device is on the bus: a {name} frame (ID {frame_id:#x}, data "
                f"{data.hex()}) that this device did not send; ECUs get two answers per "
                "command")

    def active(self, now_s: float) -> bool:
        """Whether a foreign frame came within ``hold_s`` before ``now_s``."""
        last = self.last_s
        return last is not None and now_s - last <= self.hold_s
