"""The device's reader/sender on python-can's virtual bus (``VirtualIO``) reads and writes
the bus's queues itself: what its peers receive is what python-can's own ``send`` gives
them, and it reads what they send, in order, in batches."""

from __future__ import annotations

import uuid

import can
import pytest

from vinjector.bus import EXTENDED, FrameIO, VirtualIO

FRAMES = [(0x180, bytes(range(8))), (0x181, b"\x01\x02"), (0x7FF, b""), (0x000, b"\xff" * 8)]


@pytest.fixture(params=[False, True], ids=["plain", "preserve_timestamps"])
def channel(request):
    name = f"vio-{uuid.uuid4().hex[:8]}"
    buses = [can.Bus(interface="virtual", channel=name,
                     preserve_timestamps=request.param) for _ in range(4)]
    yield buses
    for bus in buses:
        bus.shutdown()


def _drain(bus: can.BusABC) -> list[can.Message]:
    got = []
    while (msg := bus.recv(timeout=0.2)) is not None:
        got.append(msg)
    return got


def test_peers_receive_what_pythoncans_send_gives_them(channel):
    device, other, peer_a, peer_b = channel
    io = FrameIO.open(device)
    assert isinstance(io, VirtualIO)
    for frame_id, data in FRAMES:
        io.send(frame_id, data, 0.1)                 # ours
    for frame_id, data in FRAMES:                    # python-can's own, from another bus
        other.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False,
                               dlc=len(data), check=False))
    for peer in (peer_a, peer_b):
        got = _drain(peer)
        assert len(got) == 2 * len(FRAMES)
        ours, theirs = got[:len(FRAMES)], got[len(FRAMES):]
        for mine, reference in zip(ours, theirs):
            assert mine.equals(reference, timestamp_delta=None, check_channel=True,
                               check_direction=True)
            assert type(mine.data) is type(reference.data)
            assert (mine.timestamp == 0.0) == (reference.timestamp == 0.0)
    # the sender gets none of its own (receive_own_messages is off), only the other's
    assert [m.arbitration_id for m in _drain(device)] == [f for f, _ in FRAMES]


def test_reads_in_order_in_batches_and_honours_filters(channel):
    device, other, _, _ = channel
    io = FrameIO.open(device)
    for i in range(10):
        other.send(can.Message(arbitration_id=0x100 + i, data=bytes([i]),
                               is_extended_id=i == 9, check=False))
    out: list = []
    io.recv_batch(0.5, 4, out)
    assert [f[0] for f in out] == [0x100, 0x101, 0x102, 0x103]
    io.recv_batch(0.5, 64, out)
    assert [f[0] for f in out] == [0x100 + i for i in range(10)]
    assert out[9][2] & EXTENDED and not out[0][2] & EXTENDED
    assert out[3][1] == b"\x03" and out[3][4] is not None
    out.clear()
    io.recv_batch(0.05, 64, out)                     # nothing waiting: returns empty
    assert out == []
    device.set_filters([{"can_id": 0x200, "can_mask": 0x7FF, "extended": False}])
    other.send(can.Message(arbitration_id=0x300, is_extended_id=False, check=False))
    other.send(can.Message(arbitration_id=0x200, is_extended_id=False, check=False))
    io.recv_batch(0.5, 64, out)
    assert [f[0] for f in out] == [0x200]


def test_a_closed_bus_is_counted_not_raised_on_reading(channel):
    device = channel[0]
    io = FrameIO.open(device)
    device.shutdown()
    out: list = []
    io.recv_batch(0.0, 8, out)
    assert out == [] and io.rx_errors == 1
    with pytest.raises(can.CanOperationError):
        io.send(0x180, b"\x00", 0.1)
