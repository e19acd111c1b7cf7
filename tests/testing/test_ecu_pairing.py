"""``EcuClient`` pairs each result with its command by the echo (counter, cylinder, pulse
type), the oldest such command first, failing that the oldest with the same counter; a
result nobody waits for is unmatched. A fake device on the same virtual-time channel sends
hand-made result frames in the order each case needs. Also: what the client's frame hooks
get in virtual time, where frames arrive as the bus's tuples."""

from __future__ import annotations

import can
import pytest

from vinjector.clock import VirtualClock
from vinjector.testing import EcuClient
from vinjector.virtual_bus import VirtualTimeBus
from vinjector.wire import RESULT, RESULT2, STATUS, AliveCounter, Codec, Status

CODEC = Codec()


class FakeDevice:
    """Answers by hand on the channel: result frames with good CRCs and counters."""

    def __init__(self, bus: VirtualTimeBus) -> None:
        self.bus = bus
        self.counters = {RESULT: AliveCounter(), RESULT2: AliveCounter()}

    def frame(self, name: str, cylinder: int, pulse: str, cmd_counter: int,
              status: str = "OK") -> None:
        signals = {"Cylinder": cylinder, "PulseType": pulse, "CmdCounter": cmd_counter,
                   "Status": status}
        if name == RESULT:
            signals.update(Quantity=cylinder + cmd_counter / 100, HydraulicDelay=300)
        else:
            signals.update(InjectionDuration=700)
        data = CODEC.encode(name, signals, self.counters[name].next())
        self.bus.send_data(CODEC.frame_id(name), data)

    def answer(self, cylinder: int, pulse: str, cmd_counter: int, second_first: bool = False):
        order = (RESULT2, RESULT) if second_first else (RESULT, RESULT2)
        for name in order:
            self.frame(name, cylinder, pulse, cmd_counter)


@pytest.fixture
def pair():
    clock = VirtualClock()
    device_bus = VirtualTimeBus("ecu-pairing", clock=clock)
    ecu_bus = VirtualTimeBus("ecu-pairing", clock=clock)
    ecu = EcuClient(bus=ecu_bus, codec=CODEC).start()
    yield ecu, FakeDevice(device_bus)
    ecu.close()
    ecu_bus.shutdown()
    device_bus.shutdown()


def test_a_result_goes_to_the_oldest_command_with_its_echo(pair):
    ecu, device = pair
    # 17 commands: the alive counter wraps after 15, so counters 0 and 1 are used twice
    pulses = ["MAIN", "PILOT1", "POST1"]
    handles = [ecu.send_command(1 + k % 4, pulses[k % 3], 500) for k in range(17)]
    assert [h.counter for h in handles] == list(range(15)) + [0, 1]
    first0, second0 = handles[0], handles[15]             # counter 0: cyl 1 MAIN, cyl 4 MAIN
    assert (first0.cylinder, second0.cylinder) == (1, 4)
    ecu.sleep(0.001)
    device.answer(4, "MAIN", 0)                          # the echo of the second: not the first
    ecu.sleep(0.001)
    assert second0.done and not first0.done
    assert second0.result.cylinder == 4 and second0.result.cmd_counter == 0
    device.answer(3, "POST1", 1, second_first=True)      # no echo matches: the oldest counter 1
    ecu.sleep(0.001)
    assert handles[1].done and not handles[16].done
    assert handles[1].result.cylinder == 3 and handles[1].result.latency_s == pytest.approx(0.002)
    device.answer(1, "MAIN", 0)
    device.answer(1, "MAIN", 0)                          # nobody waits for it any more
    ecu.sleep(0.001)
    assert first0.done and first0.result.status == Status.OK
    assert len(ecu.unmatched) == 1 and ecu.unmatched[0].cmd_counter == 0
    # by counter: the oldest command still waiting with it; else an unmatched result (once)
    device.answer(2, "PILOT1", 1)
    assert ecu.await_result(1, timeout=0.01) is handles[16].result
    stray = ecu.unmatched[0]
    assert ecu.await_result(0, timeout=0.01) is stray and ecu.unmatched == []
    with pytest.raises(ValueError, match="no command with counter 0 is waiting"):
        ecu.await_result(0, timeout=0.01)
    assert ecu.results_received == 5 and ecu.e2e_errors == []


def test_a_command_given_up_on_is_not_paired_later(pair):
    ecu, device = pair
    handle = ecu.send_command(2, "MAIN", 500)
    with pytest.raises(TimeoutError, match=f"counter {handle.counter}"):
        ecu.await_result(handle, timeout=0.01)
    device.answer(2, "MAIN", handle.counter)
    ecu.sleep(0.001)
    assert not handle.done and len(ecu.unmatched) == 1


def test_frame_hooks_in_virtual_time(pair):
    ecu, device = pair
    messages: list[can.Message] = []
    data: list[tuple] = []
    ecu.on_frame = messages.append
    ecu.on_frame_data = lambda *frame: data.append(frame)
    ecu.sleep(0.002)
    device.frame(RESULT, 1, "MAIN", 0)
    device.bus.send(can.Message(arbitration_id=CODEC.frame_id(STATUS), data=b"\x01",
                                is_extended_id=True))
    ecu.sleep(0.001)
    # on_frame: the message python-can's virtual bus would give; on_frame_data the same
    # frames as (now, id, data); an extended frame on a device ID is not the device's
    assert [(m.arbitration_id, bytes(m.data), m.is_extended_id, m.timestamp, m.is_rx,
             m.channel) for m in messages] == [
        (CODEC.frame_id(RESULT), data[0][2], False, 0.002, True, "ecu-pairing"),
        (CODEC.frame_id(STATUS), b"\x01", True, 0.002, True, "ecu-pairing")]
    assert data == [(0.002, CODEC.frame_id(RESULT), data[0][2]),
                    (0.002, CODEC.frame_id(STATUS), b"\x01")]
    assert ecu.frames_received == 1 and ecu.e2e_errors == []


def test_a_malformed_result_is_an_e2e_error_with_the_codecs_words(pair):
    ecu, device = pair
    spec = CODEC.spec(RESULT)
    good = CODEC.encode(RESULT, {"Cylinder": 1, "PulseType": "MAIN", "CmdCounter": 0,
                                 "Status": "OK", "Quantity": 1.0, "HydraulicDelay": 300}, 0)
    bad_crc = bytes([good[0] ^ 1]) + good[1:]
    device.bus.send_data(spec.frame_id, bad_crc)
    device.bus.send_data(spec.frame_id, good[:7])
    ecu.sleep(0.001)
    expected = []
    for data in (bad_crc, good[:7]):
        try:
            CODEC.decode(RESULT, data)
        except ValueError as exc:
            expected.append(str(exc))
    assert ecu.e2e_errors == expected and len(expected) == 2
