"""One test per bad-input kind of the issue: the documented answer, and the next good
command is still answered."""

from __future__ import annotations

import pytest

from vinjector.wire import ENGINE_STATE, FAULT_CONTROL, INJECTION_CMD, Status

CMD = 0x100
GOOD = {"Cylinder": 1, "PulseType": "MAIN", "EnergizingTime": 800, "StartDelay": 0}


@pytest.fixture
def ready(vinjector_device, ecu):
    """Device with an engine state, and one good command answered (counters in sync)."""
    ecu.send_engine_state(600)
    assert ecu.inject(2, "MAIN", 800).status == Status.OK
    return ecu


def good_command_still_answered(ecu, status=Status.OK):
    result = ecu.inject(1, "MAIN", 800)
    assert result.status == status
    return result


def ignored(vinjector_device):
    return vinjector_device.stats().frames_ignored


def encoded(ecu, **changes):
    """A command frame with the client's next counter (not sent), checks off."""
    return ecu.codec.encode(INJECTION_CMD, {**GOOD, **changes},
                            ecu.next_counter(INJECTION_CMD), check=False)


@pytest.mark.parametrize("length", [0, 1, 5, 7])
def test_wrong_dlc(ready, vinjector_device, length):
    data = encoded(ready)[:length]
    result = ready.await_result(ready.send_raw(CMD, data))
    assert result.status == Status.BAD_LENGTH
    good_command_still_answered(ready)
    assert vinjector_device.stats().rejected_by_status == {"BAD_LENGTH": 1}


def test_unknown_signal_value(ready):
    result = ready.await_result(ready.send_command(1, 6, 800, check=False))
    assert result.status == Status.UNKNOWN_VALUE
    assert result.pulse_type == 6           # echoed raw
    good_command_still_answered(ready)


@pytest.mark.parametrize("changes", [
    {"EnergizingTime": 20001}, {"EnergizingTime": 65535}, {"StartDelay": 1_000_001},
    {"Cylinder": 0}, {"Cylinder": 9}, {"Cylinder": 15},
    {"Cylinder": 5},                          # the device has 4 injectors
])
def test_out_of_range(ready, vinjector_device, changes):
    result = ready.await_result(ready.send_command(
        **{"cylinder": GOOD["Cylinder"], "pulse_type": "MAIN", "energizing_time_us": 800,
           "start_delay_us": 0} | _kw(changes), check=False))
    assert result.status == Status.OUT_OF_RANGE
    good_command_still_answered(ready)
    assert vinjector_device.stats().commands_rejected == 1


def _kw(changes):
    names = {"EnergizingTime": "energizing_time_us", "StartDelay": "start_delay_us",
             "Cylinder": "cylinder"}
    return {names[k]: v for k, v in changes.items()}


def test_bad_crc(ready):
    data = encoded(ready)
    result = ready.await_result(ready.send_raw(CMD, bytes([data[0] ^ 0x5A]) + data[1:]))
    assert result.status == Status.BAD_CRC
    # A frame that failed its CRC does not count for the counter check: the next good
    # frame with the same counter is accepted.
    good_command_still_answered(ready)


def test_bad_crc_through_the_client(ready):
    wrong = encoded(ready)[0] ^ 0xFF
    handle = ready.send_command(1, "MAIN", 800, crc=wrong)
    assert handle.data[0] == wrong
    assert ready.await_result(handle).status == Status.BAD_CRC
    good_command_still_answered(ready)      # the client did not use up the counter


def test_counter_jump(ready):
    counter = (ready.next_counter(INJECTION_CMD) + 3) % 15
    result = ready.await_result(ready.send_command(1, "MAIN", 800, counter=counter))
    assert result.status == Status.BAD_COUNTER
    good_command_still_answered(ready)          # resynchronised on the jumped counter


def test_counter_repeat(ready):
    counter = (ready.next_counter(INJECTION_CMD) - 1) % 15
    result = ready.await_result(ready.send_command(1, "MAIN", 800, counter=counter))
    assert result.status == Status.BAD_COUNTER
    good_command_still_answered(ready)


def test_counter_15_is_bad(ready):
    data = bytearray(encoded(ready))
    data[1] = (data[1] & 0xF0) | 15
    from vinjector.wire.e2e import e2e_crc

    data[0] = e2e_crc(CMD, data)
    result = ready.await_result(ready.send_raw(CMD, bytes(data)))
    assert result.status == Status.BAD_COUNTER
    good_command_still_answered(ready)


def test_command_before_any_engine_state(vinjector_device, ecu):
    assert ecu.inject(1, "MAIN", 800).status == Status.NO_RAIL_PRESSURE
    ecu.send_engine_state(600)
    good_command_still_answered(ecu)


@pytest.mark.parametrize("rail_bar, status", [(0, Status.NO_RAIL_PRESSURE),
                                              (5, Status.NO_RAIL_PRESSURE),
                                              (2500, Status.OUT_OF_RANGE)])
def test_rail_pressure_outside_the_model(ready, rail_bar, status):
    ready.send_engine_state(rail_bar)
    result = ready.inject(1, "MAIN", 800)
    assert result.status == status
    ready.send_engine_state(600)
    good_command_still_answered(ready)


def test_error_frames_are_ignored_and_counted(ready, vinjector_device):
    before = ignored(vinjector_device)
    assert ready.send_raw(0x20000004, b"\0" * 8, is_error_frame=True, is_extended_id=True) is None
    good_command_still_answered(ready)
    assert ignored(vinjector_device) == before + 1
    assert vinjector_device.stats().ignored_by_reason["error frame"] == 1
    report = ready.await_status()
    assert report.frames_ignored == before + 1


def test_remote_frame(ready):
    result = ready.await_result(ready.send_raw(CMD, b"", is_remote_frame=True, dlc=8))
    assert result.status == Status.BAD_FRAME
    good_command_still_answered(ready)


def test_fd_frame(ready):
    data = encoded(ready) + bytes(4)
    result = ready.await_result(ready.send_raw(CMD, data, is_fd=True))
    assert result.status == Status.BAD_FRAME
    good_command_still_answered(ready)


@pytest.mark.parametrize("frame_id, extended", [(0x123, False), (0x7FF, False),
                                                 (0x100, True), (0x1ABCDEF, True)])
def test_unknown_ids_are_ignored_and_counted(ready, vinjector_device, frame_id, extended):
    before = ignored(vinjector_device)
    assert ready.send_raw(frame_id, bytes(8), is_extended_id=extended) is None
    good_command_still_answered(ready)
    assert ignored(vinjector_device) == before + 1
    assert len(ready.unmatched) == 0


def test_bad_engine_state_is_discarded_and_the_last_good_one_kept(ready, vinjector_device):
    state = ready.codec.encode(ENGINE_STATE, {"RailPressure": 1800, "EngineSpeed": 800,
                                              "FuelTemperature": 40, "SupplyVoltage": 14},
                               ready.next_counter(ENGINE_STATE))
    before = ignored(vinjector_device)
    ready.send_raw(0x110, bytes([state[0] ^ 1]) + state[1:])        # bad CRC
    ready.send_raw(0x110, state[:6])                                  # short
    ready.send_engine_state(3100, check=False)                        # beyond the DBC range
    good_command_still_answered(ready)
    assert vinjector_device.engine_state.rail_pressure_pa == 600e5
    assert ignored(vinjector_device) == before + 3
    ready.send_engine_state(1800)   # the out-of-range one used a counter; this one is next
    good_command_still_answered(ready)
    assert vinjector_device.engine_state.rail_pressure_pa == 1800e5


def test_bad_fault_control_is_discarded(ready, vinjector_device):
    before = ignored(vinjector_device)
    ready.send_signals(FAULT_CONTROL, {"Cylinder": 7, "FaultType": "COIL_OPEN", "FlowLoss": 0,
                                       "CoilTemperature": "NO_OVERRIDE"})   # only 4 injectors
    ready.send_signals(FAULT_CONTROL, {"Cylinder": 1, "FaultType": 9, "FlowLoss": 0,
                                       "CoilTemperature": "NO_OVERRIDE"}, check=False)
    good_command_still_answered(ready)
    assert ignored(vinjector_device) == before + 2
    assert vinjector_device.faults() == [None] * 4
