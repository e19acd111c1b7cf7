"""EcuClient details: engine-state cycle, pairing, E2E checks of what the device sends."""

from __future__ import annotations

import time

import can
import pytest

from vinjector.testing import EcuClient
from vinjector.wire import ENGINE_STATE, Codec, Status


def test_cyclic_engine_state_every_10ms_with_counters(vinjector_bus_config):
    codec = Codec()
    cfg = vinjector_bus_config
    listener = can.Bus(interface="virtual", channel=cfg["channel"])
    try:
        with EcuClient(interface="virtual", channel=cfg["channel"]) as ecu:
            ecu.start_engine_state(650, 900)
            time.sleep(0.105)
            ecu.update_engine_state(rail_pressure_bar=700)
            time.sleep(0.03)
            ecu.stop_engine_state()
        frames = []
        while (msg := listener.recv(0.0)) is not None:
            frames.append(msg)
    finally:
        listener.shutdown()
    assert 9 <= len(frames) <= 20
    values = [codec.decode(ENGINE_STATE, bytes(m.data)) for m in frames]   # CRCs valid
    counters = [v["Counter"] for v in values]
    assert all((b - a) % 15 == 1 for a, b in zip(counters, counters[1:]))
    assert values[0]["RailPressure"] == 650 and values[-1]["RailPressure"] == 700
    gaps = [b.timestamp - a.timestamp for a, b in zip(frames[:9], frames[1:10])]
    assert 0.006 < sum(gaps) / len(gaps) < 0.02


def test_update_engine_state_checks_before_sending(ecu):
    ecu.start_engine_state(500)
    with pytest.raises(ValueError, match="RailPressure = 4000 bar is outside the allowed range"):
        ecu.update_engine_state(rail_pressure_bar=4000)
    ecu.stop_engine_state()


def test_await_by_counter_and_timeout(vinjector_device, ecu):
    ecu.send_engine_state(500)
    handle = ecu.send_command(1, "MAIN", 800)
    result = ecu.await_result(handle.counter)
    assert result.status == Status.OK and result.cmd_counter == handle.counter
    assert result.latency_s is not None and result.latency_s < 1.0
    assert result.signals["Quantity"] == result.quantity_mg
    vinjector_device.stop()
    late = ecu.send_command(1, "MAIN", 800)
    with pytest.raises(TimeoutError, match=f"counter {late.counter}"):
        ecu.await_result(late, timeout=0.2)


def test_results_of_many_commands_pair_in_order(vinjector_device, ecu):
    ecu.send_engine_state(900)
    handles = [ecu.send_command(1 + i % 4, "MAIN", 600 + 50 * i) for i in range(40)]
    results = [ecu.await_result(h) for h in handles]
    assert [r.cylinder for r in results] == [1 + i % 4 for i in range(40)]
    assert {r.status for r in results} <= {Status.OK, Status.OVERLOAD}   # queue_limit 32
    ok = [(h, r) for h, r in zip(handles, results) if r.ok]
    assert len(ok) >= 16
    # each its own ET: per cylinder, the longer pulse injects more (two cylinders may
    # coincide to 0.01 mg: pulses sent 0.1 ms apart interact, each injector from its state)
    for cyl in range(1, 5):
        q = [r.quantity_mg for _, r in ok if r.cylinder == cyl]
        assert q == sorted(q) and len(set(q)) == len(q)
    assert ecu.unmatched == [] and ecu.e2e_errors == []


def test_client_flags_a_bad_crc_from_the_device(vinjector_bus_config):
    codec = Codec()
    ch = vinjector_bus_config["channel"]
    fake = can.Bus(interface="virtual", channel=ch)
    try:
        with EcuClient(interface="virtual", channel=ch) as ecu:
            data = bytearray(codec.encode("VINJ_Status", {"DeviceState": "READY",
                                                          "ShotsSimulated": 1,
                                                          "CommandsRejected": 0}, 0))
            data[0] ^= 0xFF
            fake.send(can.Message(arbitration_id=0x190, data=bytes(data), is_extended_id=False))
            assert ecu.wait_for(lambda: ecu.e2e_errors, timeout=1)
            assert "VINJ_Status.CRC" in ecu.e2e_errors[0]
    finally:
        fake.shutdown()
