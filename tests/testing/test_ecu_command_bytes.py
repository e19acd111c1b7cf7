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
