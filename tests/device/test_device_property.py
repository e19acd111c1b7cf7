"""Random frames thrown at the device: it must keep answering, each command frame exactly
once."""

from __future__ import annotations

import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vinjector.device import Device
from vinjector.testing import EcuClient
from vinjector.wire import Status
from vinjector.wire.e2e import e2e_crc

DEVICE_IDS = [0x100, 0x110, 0x300, 0x180, 0x181, 0x190, 0x191]


@st.composite
def frames(draw):
    kind = draw(st.sampled_from(["device_id", "device_id", "device_id", "any_id"]))
    frame_id = (draw(st.sampled_from(DEVICE_IDS)) if kind == "device_id"
                else draw(st.integers(0, 0x7FF)))
    extended = draw(st.booleans()) if kind == "any_id" else draw(st.sampled_from([False] * 5 + [True]))
    if extended:
        frame_id = draw(st.integers(0, 0x1FFFFFFF))
    fd = draw(st.sampled_from([False] * 8 + [True]))
    length = draw(st.sampled_from([0, 1, 2, 3, 4, 5, 6, 7, 8, 8, 8, 8, 8] + ([12, 16, 64] if fd else [])))
    data = bytearray(draw(st.binary(min_size=length, max_size=length)))
    if length >= 2 and draw(st.booleans()):
        data[0] = e2e_crc(frame_id & 0xFFFF, data)        # a valid CRC: reach the value checks
    remote = not fd and draw(st.sampled_from([False] * 9 + [True]))
    error = draw(st.sampled_from([False] * 19 + [True]))
    return dict(arbitration_id=frame_id, data=bytes(data) if not remote else b"",
                is_extended_id=extended, is_fd=fd, is_remote_frame=remote,
                is_error_frame=error, dlc=length)


@pytest.fixture(scope="module")
def device_and_ecu():
    with Device(interface="virtual", channel="hypothesis", timing="immediate",
                queue_limit=8) as dev, \
            EcuClient(interface="virtual", channel="hypothesis") as ecu:
        ecu.send_engine_state(700)
        yield dev, ecu


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(batch=st.lists(frames(), min_size=1, max_size=4))
def test_random_frames_keep_the_device_answering(device_and_ecu, batch):
    dev, ecu = device_and_ecu
    expected = 0
    before = len(ecu.results)
    for frame in batch:
        answered = (frame["arbitration_id"] == 0x100 and not frame["is_extended_id"]
                    and not frame["is_error_frame"])
        ecu.send_raw(**frame, expect_result=False)
        expected += answered
    # A good command after the noise is answered. Its status may be anything the noise
    # made it (a random valid fault, engine state or counter) but it is answered.
    ecu.send_engine_state(700)
    ecu.clear_faults()
    result = ecu.inject(1, "MAIN", 800, timeout=5)
    assert isinstance(result.status, Status)
    assert ecu.wait_for(lambda: len(ecu.results) >= before + expected + 1, timeout=5)
    time.sleep(0.002)
    # exactly once: one result per command frame, no more
    assert len(ecu.results) == before + expected + 1
    assert dev.running and all(t.is_alive() for t in dev._threads)
    assert ecu.e2e_errors == []
