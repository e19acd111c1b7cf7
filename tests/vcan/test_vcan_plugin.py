"""a) The device on vcan0 through python-can's socketcan interface, driven by the pytest
plugin's ECU helper (``ecu`` / ``vinjector_device`` fixtures): every answer matches
``vinjector.simulate_shot`` for the same inputs."""

from __future__ import annotations

import pytest

from .vcan_support import ANSWER_TIMEOUT_S, CHANNEL, STATUS_TIMEOUT_S, require_vcan

require_vcan()      # skips this module unless a socketcan bus opens on vcan0

from vinjector.wire import INJECTION_CMD, Status

pytestmark = pytest.mark.vcan

RAIL_BAR = 800.0
# (cylinder, pulse type, energizing time us): one shot per cylinder, so each injector is
# at rest when it fires and the device's answer is exactly a fresh simulate_shot.
SHOTS = [(1, "PILOT1", 250), (2, "MAIN", 800), (3, "MAIN", 1500), (4, "POST1", 400)]


def expected(energizing_us: float, rail_bar: float, params):
    from vinjector import simulate_shot

    # The device's own parameter set (its preset: passenger-car unless told otherwise).
    return simulate_shot(energizing_time_s=energizing_us * 1e-6, rail_pressure_pa=rail_bar * 1e5,
                         params=params)


def check_against_physics(result, energizing_us: float, rail_bar: float, params) -> None:
    shot = expected(energizing_us, rail_bar, params)
    assert result.status == Status.OK, result
    assert result.quantity_mg == pytest.approx(min(655.34, round(shot.quantity_mg, 2)), abs=1e-6)
    if shot.injected:
        assert result.hydraulic_delay_us == round(shot.hydraulic_delay_s * 1e6)
        assert result.injection_duration_us == round(shot.injection_duration_s * 1e6)
    else:
        assert result.hydraulic_delay_us is None and result.injection_duration_us is None


def test_device_is_on_socketcan(vinjector_device, ecu):
    assert vinjector_device.bus_config["interface"] == "socketcan"
    assert vinjector_device.bus_config["channel"] == CHANNEL
    assert type(vinjector_device.bus).__name__ == "SocketcanBus"
    assert type(ecu.bus).__name__ == "SocketcanBus"


def test_results_match_simulate_shot(vinjector_device, ecu):
    ecu.send_engine_state(rail_pressure_bar=RAIL_BAR)
    for cylinder, pulse, energizing_us in SHOTS:
        result = ecu.inject(cylinder, pulse, energizing_us, timeout=ANSWER_TIMEOUT_S)
        assert result.cylinder == cylinder and result.pulse_type == pulse
        check_against_physics(result, energizing_us, RAIL_BAR,
                              vinjector_device.parameters[cylinder - 1])
    assert ecu.e2e_errors == []
    assert ecu.unmatched == []
    status = ecu.await_status(timeout=STATUS_TIMEOUT_S,
                              predicate=lambda s: s.shots_simulated >= len(SHOTS))
    assert status.device_state == "READY"
    assert status.commands_rejected == 0
    stats = vinjector_device.stats()
    assert stats.shots_simulated == len(SHOTS) and stats.results_sent == len(SHOTS)


def test_rejections_are_answered(vinjector_device, ecu):
    # Before any engine state: NO_RAIL_PRESSURE; a bad CRC: BAD_CRC (both without a shot).
    result = ecu.inject(1, "MAIN", 500, timeout=ANSWER_TIMEOUT_S)
    assert result.status == Status.NO_RAIL_PRESSURE and result.quantity_mg == 0
    ecu.send_engine_state(rail_pressure_bar=RAIL_BAR)
    data = bytearray(ecu.codec.encode(INJECTION_CMD, {
        "Cylinder": 2, "PulseType": "MAIN", "EnergizingTime": 500, "StartDelay": 0}, 7))
    data[0] ^= 0xFF              # a wrong CRC
    bad = ecu.send_raw(ecu.codec.frame_id(INJECTION_CMD), bytes(data))
    result = ecu.await_result(bad, timeout=ANSWER_TIMEOUT_S)
    assert result.status == Status.BAD_CRC
    check_against_physics(ecu.inject(2, "MAIN", 500, timeout=ANSWER_TIMEOUT_S), 500, RAIL_BAR,
                          vinjector_device.parameters[1])
