"""``EcuClient.send_command``'s packed path gives the bytes and refusals ``Codec.encode``
gives (the path every scenario command takes)."""

from __future__ import annotations

import random

import pytest

from vinjector.clock import VirtualClock
from vinjector.testing import EcuClient
from vinjector.virtual_bus import VirtualTimeBus
from vinjector.wire import INJECTION_CMD, Codec, SignalError

CODEC = Codec()


@pytest.fixture
def ecu():
    bus = VirtualTimeBus("ecu-bytes", clock=VirtualClock())
    client = EcuClient(bus=bus, codec=CODEC).start()
    yield client
    client.close()
    bus.shutdown()


def test_the_same_bytes_as_the_codec(ecu):
    rng = random.Random(7)
    for _ in range(2000):
        cyl = rng.randint(1, 8)
        pulse = rng.choice(["MAIN", "PILOT1", "POST1", 0, 2, 4])
        et = rng.choice([rng.randint(0, 20000), rng.uniform(0, 20000)])
        sd = rng.randint(0, 1_000_000)
        counter = ecu.next_counter(INJECTION_CMD)
        expected = CODEC.encode(INJECTION_CMD, {"Cylinder": cyl, "PulseType": pulse,
                                                "EnergizingTime": et, "StartDelay": sd}, counter)
        handle = ecu.send_command(cyl, pulse, et, sd)
        assert handle.data == expected and handle.counter == counter


@pytest.mark.parametrize("bad", [{"cylinder": 9}, {"energizing_time_us": 25000},
                                 {"pulse_type": "NOPE"}, {"start_delay_us": -1}])
def test_the_same_refusals_as_the_codec(ecu, bad):
    args = {"cylinder": 1, "pulse_type": "MAIN", "energizing_time_us": 500, "start_delay_us": 0}
    args.update(bad)
    with pytest.raises(SignalError) as codec_error:
        CODEC.encode(INJECTION_CMD, {"Cylinder": args["cylinder"],
                                     "PulseType": args["pulse_type"],
                                     "EnergizingTime": args["energizing_time_us"],
                                     "StartDelay": args["start_delay_us"]}, 0)
    before = ecu.next_counter(INJECTION_CMD)
    with pytest.raises(SignalError) as ecu_error:
        ecu.send_command(**args)
    assert str(ecu_error.value) == str(codec_error.value)
    assert ecu.next_counter(INJECTION_CMD) == before        # nothing sent, nothing used up


def test_cyclic_engine_state_is_the_codecs_bytes():
    """The cyclic ECU_EngineState is packed from raw values kept per change: frame for frame
    the bytes ``Codec.encode`` gives for the values in force, counters in sequence."""
    from vinjector.wire import ENGINE_STATE, AliveCounter

    clock = VirtualClock()
    bus = VirtualTimeBus("ecu-engine-bytes", clock=clock)
    probe = VirtualTimeBus("ecu-engine-bytes", clock=clock)
    client = EcuClient(bus=bus, codec=CODEC).start()
    engine_id = CODEC.frame_id(ENGINE_STATE)
    try:
        rng = random.Random(3)
        expected_counter = AliveCounter()
        client.start_engine_state(1234.5, 2100.0, 35.0, None, period_s=0.01)
        values = {"RailPressure": 1234.5, "EngineSpeed": 2100.0, "FuelTemperature": 35.0,
                  "SupplyVoltage": "DEFAULT"}
        seen = 0
        for _ in range(20):
            clock.sleep(0.055)
            while (msg := probe.recv(0)) is not None:
                assert msg.arbitration_id == engine_id
                expected = CODEC.encode(ENGINE_STATE, values, expected_counter.next())
                assert bytes(msg.data) == expected
                seen += 1
            values = {"RailPressure": rng.uniform(0, 2500), "EngineSpeed": rng.randint(0, 8000),
                      "FuelTemperature": rng.choice([rng.uniform(-40, 150), "NOT_AVAILABLE"]),
                      "SupplyVoltage": rng.choice([rng.uniform(6, 32), "DEFAULT"])}
            client.update_engine_state(values["RailPressure"], values["EngineSpeed"],
                                       values["FuelTemperature"]
                                       if values["FuelTemperature"] != "NOT_AVAILABLE" else None,
                                       values["SupplyVoltage"]
                                       if values["SupplyVoltage"] != "DEFAULT" else None)
        assert seen >= 20 * 5
        with pytest.raises(SignalError):
            client.update_engine_state(rail_pressure_bar=99999.0)   # refused, nothing changed
        before = client._engine_signals
        clock.sleep(0.02)
        assert client._engine_signals is before
    finally:
        client.close()
        probe.shutdown()
        bus.shutdown()
