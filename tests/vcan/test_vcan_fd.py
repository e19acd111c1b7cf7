"""d) CAN FD frames on the classic-only device get their documented answer.

vcan0 carries FD frames (MTU 72). The DBC: an FD frame on ``ECU_InjectionCmd`` is answered
``BAD_FRAME``; FD frames of the device's other IDs are ignored and counted in
``VINJ_Status2.FramesIgnored``. A device whose socket is opened without FD (python-can's
default) never receives FD frames at all (the kernel does not deliver them) and answers
classic commands as before."""

from __future__ import annotations

import pytest

from .vcan_support import (ANSWER_TIMEOUT_S, CHANNEL, LANE_DEVICE_OPTIONS, STATUS_TIMEOUT_S,
                           cansend, fd_capable, frame_text, require_vcan, wait_until)

require_vcan()      # skips this module unless a socketcan bus opens on vcan0

from typing import Any

from vinjector.wire import ENGINE_STATE, INJECTION_CMD, Status

pytestmark = pytest.mark.vcan
if not fd_capable():
    pytest.skip(f"{CHANNEL} is not CAN FD capable: ip link set {CHANNEL} mtu 72",
                allow_module_level=True)

RAIL_BAR = 600.0


@pytest.fixture
def vinjector_bus_config() -> dict[str, Any]:
    # The device's and the ECU helper's sockets receive FD frames too.
    return {"interface": "socketcan", "channel": CHANNEL, "bus_kwargs": {"fd": True}}


def test_fd_frames_are_ignored_counted_or_answered(vinjector_device, ecu):
    ecu.send_engine_state(rail_pressure_bar=RAIL_BAR)
    assert ecu.inject(1, "MAIN", 700, timeout=ANSWER_TIMEOUT_S).status == Status.OK
    before = vinjector_device.stats().frames_ignored

    # An FD ECU_EngineState (valid content otherwise) is ignored and counted: the rail
    # pressure it carries is not taken.
    engine = ecu.codec.encode(ENGINE_STATE, {"RailPressure": 1500.0, "EngineSpeed": 800,
                                             "FuelTemperature": "NOT_AVAILABLE",
                                             "SupplyVoltage": "DEFAULT"}, 9)
    ecu.send_raw(ecu.codec.frame_id(ENGINE_STATE), engine, is_fd=True)
    # The same from an independent process: cansend's FD notation (ID##flags data).
    cansend(frame_text(ecu.codec.frame_id(ENGINE_STATE), engine, fd=True))
    assert wait_until(lambda: vinjector_device.stats().frames_ignored >= before + 2,
                      ANSWER_TIMEOUT_S)
    stats = vinjector_device.stats()
    assert stats.frames_ignored == before + 2
    assert stats.ignored_by_reason.get("ECU_EngineState BAD_FRAME") == 2, stats.ignored_by_reason
    assert vinjector_device.engine_state.rail_pressure_pa == pytest.approx(RAIL_BAR * 1e5)
    report = ecu.await_status(timeout=STATUS_TIMEOUT_S,
                              predicate=lambda s: s.frames_ignored >= before + 2)
    assert report.frames_ignored == before + 2

    # An FD ECU_InjectionCmd (8 and 12 bytes) is answered BAD_FRAME, without a shot.
    cmd = ecu.codec.encode(INJECTION_CMD, {"Cylinder": 2, "PulseType": "MAIN",
                                           "EnergizingTime": 600, "StartDelay": 0}, 3)
    for data in (cmd, cmd + b"\x00" * 4):
        result = ecu.await_result(ecu.send_raw(ecu.codec.frame_id(INJECTION_CMD), data,
                                               is_fd=True), timeout=ANSWER_TIMEOUT_S)
        assert result.status == Status.BAD_FRAME
        assert result.quantity_mg == 0 and result.hydraulic_delay_us is None
        assert result.cylinder == 2 and result.cmd_counter == 3
    # An FD frame of an unknown ID is kept away by the kernel filters: not counted.
    ecu.send_raw(0x555, bytes(16), is_fd=True)
    # Classic commands are still served.
    assert ecu.inject(3, "MAIN", 700, timeout=ANSWER_TIMEOUT_S).status == Status.OK
    stats = vinjector_device.stats()
    assert stats.frames_ignored == before + 2
    assert stats.rejected_by_status.get("BAD_FRAME") == 2
    assert ecu.e2e_errors == []


def test_classic_socket_never_receives_fd_frames():
    from vinjector.device import Device
    from vinjector.testing import EcuClient

    # The device on a classic socket (python-can's default fd=False); the ECU on FD.
    with Device(interface="socketcan", channel=CHANNEL, **LANE_DEVICE_OPTIONS) as device, \
            EcuClient(interface="socketcan", channel=CHANNEL, bus_kwargs={"fd": True}) as ecu:
        ecu.send_engine_state(rail_pressure_bar=RAIL_BAR)
        assert ecu.inject(1, "MAIN", 700, timeout=ANSWER_TIMEOUT_S).status == Status.OK
        cmd = ecu.codec.encode(INJECTION_CMD, {"Cylinder": 2, "PulseType": "MAIN",
                                               "EnergizingTime": 600, "StartDelay": 0}, 1)
        ecu.send_raw(ecu.codec.frame_id(INJECTION_CMD), cmd, is_fd=True,
                     expect_result=False)
        cansend(frame_text(ecu.codec.frame_id(INJECTION_CMD), cmd, fd=True))
        # Not delivered: the next classic command (counter 1 after 0) is simply OK.
        result = ecu.inject(2, "MAIN", 600, timeout=ANSWER_TIMEOUT_S)
        assert result.status == Status.OK
        stats = device.stats()
        assert stats.commands_received == 2 and stats.frames_ignored == 0
        assert [r.status for r in ecu.results] == [Status.OK, Status.OK]
