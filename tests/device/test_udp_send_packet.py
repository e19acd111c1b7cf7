"""The device's udp_multicast sender puts a frame's datagram together from pieces packed
once: the bytes are python-can's (msgpack of its message dict), and python-can reads them
back as the frame sent."""

from __future__ import annotations

import random
import time

import can
import msgpack
import pytest

from vinjector.bus import FrameIO

GROUP = "239.74.163.2"


@pytest.fixture
def buses():
    port = random.randrange(20000, 60000)
    device = can.Bus(interface="udp_multicast", channel=GROUP, port=port)
    ecu = can.Bus(interface="udp_multicast", channel=GROUP, port=port)
    try:
        yield FrameIO.open(device), ecu
    finally:
        device.shutdown()
        ecu.shutdown()


def test_packet_bytes_are_msgpack_of_pythoncans_message_dict(buses):
    io, _ = buses
    assert type(io).__name__ == "UdpMulticastIO"
    template = {"timestamp": 0.0, "arbitration_id": 0, "is_extended_id": False,
                "is_remote_frame": False, "is_error_frame": False, "channel": None,
                "dlc": 8, "data": b"", "is_fd": False, "bitrate_switch": False,
                "error_state_indicator": False}
    for frame_id in (0, 1, 127, 128, 255, 256, 0x180, 0x181, 0x7FF):
        for data in (b"", b"\x01", bytes(range(3)), bytes(range(250, 256)) + b"\0\xff"):
            ts = time.time() + random.random()
            expected = msgpack.packb(dict(template, timestamp=ts, arbitration_id=frame_id,
                                          data=data, dlc=len(data)), use_bin_type=True)
            assert io.packet(frame_id, data, ts) == expected, (frame_id, data)


def test_pythoncan_receives_what_was_sent(buses):
    io, ecu = buses
    sent = [(0x180, bytes([1, 2, 3, 4, 5, 6, 7, 8])), (0x181, b"\x10\x20"), (0x7FF, b"")]
    for frame_id, data in sent:
        io.send(frame_id, data, 0.1)
    got = []
    deadline = time.monotonic() + 5
    while len(got) < len(sent) and time.monotonic() < deadline:
        msg = ecu.recv(timeout=0.5)
        if msg is not None:
            got.append(msg)
    assert [(m.arbitration_id, bytes(m.data), m.dlc, m.is_extended_id) for m in got] == [
        (fid, data, len(data), False) for fid, data in sent]
    assert all(abs(m.timestamp - time.time()) < 5 for m in got)
    io.close()
