"""vinjector.virtual_bus: endpoints on a channel of a virtual clock (delivery at the sending
instant, recv advancing simulated time), and python-can user code against a virtual-time
device."""

from __future__ import annotations

import threading

import can
import cantools
import pytest

import vinjector
from vinjector.clock import ClockError, VirtualClock
from vinjector.device import Device
from vinjector.virtual_bus import VirtualTimeBus, bus_on_clock, channel_clock
from vinjector.wire import (
    ENGINE_STATE,
    INJECTION_CMD,
    RESULT,
    RESULT2,
    STATUS,
    default_dbc_path,
    e2e_crc,
)

MS = 1_000_000


def msg(arbitration_id: int, *data: int) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=bytes(data), is_extended_id=False)


def drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(0)) is not None:
        out.append(m)
    return out


# ---- who hears what -------------------------------------------------------------------------
def test_endpoints_hear_each_other_not_themselves():
    clock = VirtualClock()
    a, b, c = (VirtualTimeBus("three", clock=clock) for _ in range(3))
    a.send(msg(0x10, 1))
    b.send(msg(0x20, 2))
    got = {name: [(m.arbitration_id, bytes(m.data)) for m in drain(bus)]
           for name, bus in (("a", a), ("b", b), ("c", c))}
    assert got == {"a": [(0x20, b"\x02")], "b": [(0x10, b"\x01")],
                   "c": [(0x10, b"\x01"), (0x20, b"\x02")]}
    assert clock.now_ns() == 0                    # delivery takes no time
    for bus in (a, b, c):
        bus.shutdown()


def test_receive_own_messages_hears_itself_as_tx():
    clock = VirtualClock()
    a = VirtualTimeBus("own", clock=clock, receive_own_messages=True)
    b = VirtualTimeBus("own", clock=clock)
    a.send(msg(0x33, 9, 8))
    (echo,), (heard,) = drain(a), drain(b)
    assert (echo.arbitration_id, bytes(echo.data), echo.is_rx) == (0x33, b"\x09\x08", False)
    assert (heard.arbitration_id, heard.is_rx) == (0x33, True)
    a.shutdown()
    b.shutdown()


def test_channels_and_clocks_are_separate():
    clock, other = VirtualClock(), VirtualClock()
    a, b = VirtualTimeBus("left", clock=clock), VirtualTimeBus("right", clock=clock)
    c = VirtualTimeBus("left", clock=other)       # same name, another clock: another bus
    a.send(msg(0x1))
    assert drain(b) == [] and drain(c) == []
    for bus in (a, b, c):
        bus.shutdown()


def test_a_channel_shares_one_clock_while_it_lives():
    a = VirtualTimeBus("shared-by-name")
    b = VirtualTimeBus("shared-by-name")
    assert a.clock is b.clock is channel_clock("shared-by-name")
    c = VirtualTimeBus("another-name")
    assert c.clock is not a.clock
    a.send(msg(0x7))
    assert [m.arbitration_id for m in drain(b)] == [0x7] and drain(c) == []
    for bus in (a, b, c):
        bus.shutdown()


# ---- time -----------------------------------------------------------------------------------
def test_timestamps_are_the_clock_time_of_sending():
    clock = VirtualClock(epoch_ns=1_000 * 10**9)
    a, b = VirtualTimeBus("ts", clock=clock), VirtualTimeBus("ts", clock=clock)
    clock.call_at(0.125, a.send, msg(0x1))
    clock.call_at(2.5, a.send, msg(0x2))
    first = b.recv(10.0)
    assert first.timestamp == 1000.125 and clock.now_ns() == 125 * MS
    second = b.recv(10.0)
    assert second.timestamp == 1002.5 and clock.now_ns() == 2500 * MS
    a.shutdown()
    b.shutdown()


@pytest.mark.parametrize("timeout", [0.001, 0.067, 0.25, 3.0])
def test_recv_with_nothing_coming_advances_exactly_the_timeout(timeout):
    clock = VirtualClock()
    a, b = VirtualTimeBus("quiet", clock=clock), VirtualTimeBus("quiet", clock=clock)
    clock.sleep(0.0105)
    start = clock.now_ns()
    assert b.recv(timeout) is None
    assert clock.now_ns() - start == round(timeout * 1e9)
    clock.call_at(clock.now_s() + 2 * timeout, a.send, msg(0x5))   # comes too late
    assert b.recv(timeout) is None
    assert clock.now_ns() - start == round(2 * timeout * 1e9)
    assert b.recv(timeout).arbitration_id == 0x5
    assert clock.now_ns() - start == round(3 * timeout * 1e9)      # at its arrival
    a.shutdown()
    b.shutdown()


def test_recv_zero_gets_what_was_sent_at_this_instant_without_advancing():
    clock = VirtualClock()
    a, b = VirtualTimeBus("now", clock=clock), VirtualTimeBus("now", clock=clock)
    clock.call_at(0.001, a.send, msg(0x9))       # later: not there yet
    a.send(msg(0x8))
    assert b.recv(0).arbitration_id == 0x8
    assert b.recv(0) is None and clock.now_ns() == 0
    a.shutdown()
    b.shutdown()


def test_recv_with_filters_times_out_in_virtual_time_despite_other_traffic():
    """python-can's BusABC.recv counts a filtered-out frame's time on the wall clock; here
    the timeout is simulated time, so frames that do not pass the filter must not make it
    wait longer."""
    clock = VirtualClock()
    sender, ecu = VirtualTimeBus("filtered", clock=clock), VirtualTimeBus("filtered", clock=clock)
    ecu.set_filters([{"can_id": 0x180, "can_mask": 0x7FF, "extended": False}])
    sent = []
    noise = clock.call_every(0.1, lambda: (sent.append(1), sender.send(msg(0x190))),
                             start_s=0.05)
    clock.call_at(20.0, noise.cancel)              # bounded, should the timeout be missed
    assert ecu.recv(0.35) is None
    assert clock.now_ns() == 350 * MS and len(sent) == 4
    clock.call_at(0.42, sender.send, msg(0x180, 1))
    got = ecu.recv(1.0)
    assert got.arbitration_id == 0x180 and clock.now_ns() == 420 * MS
    noise.cancel()
    sender.shutdown()
    ecu.shutdown()


def test_recv_forever_with_nothing_scheduled_is_an_error_not_a_hang():
    """One thread drives virtual time: with nothing scheduled, nothing can ever arrive."""
    outcome: list[BaseException | object] = []

    def run():
        clock = VirtualClock()
        bus = VirtualTimeBus("nothing", clock=clock)
        try:
            outcome.append(bus.recv(None))
        except BaseException as exc:  # noqa: BLE001
            outcome.append(exc)
        finally:
            bus.shutdown()

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(20)
    assert not thread.is_alive(), "recv(None) with nothing scheduled hung"
    (result,) = outcome
    assert isinstance(result, ClockError) and "nothing is scheduled" in str(result)


# ---- listener and shutdown ------------------------------------------------------------------
def test_listener_gets_frames_in_the_delivery_event():
    clock = VirtualClock()
    a, b = VirtualTimeBus("push", clock=clock), VirtualTimeBus("push", clock=clock)
    heard: list[tuple[int, int]] = []
    b.set_listener(lambda m: heard.append((m.arbitration_id, clock.now_ns())))
    clock.call_at(0.003, a.send, msg(0x41))
    clock.call_at(0.007, a.send, msg(0x42))
    clock.run_until(0.005)
    assert heard == [(0x41, 3 * MS)]
    b.set_listener(None)                          # queued for recv again
    assert b.recv(1.0).arbitration_id == 0x42 and clock.now_ns() == 7 * MS
    assert heard == [(0x41, 3 * MS)]
    a.shutdown()
    b.shutdown()


def test_shutdown_stops_delivery_and_sending():
    clock = VirtualClock()
    a, b, c = (VirtualTimeBus("close", clock=clock) for _ in range(3))
    heard = []
    b.set_listener(heard.append)
    a.send(msg(0x1))                              # scheduled for b and c, not yet delivered
    b.shutdown()
    clock.run_due()
    assert heard == []                            # not delivered after shutdown
    assert [m.arbitration_id for m in drain(c)] == [0x1]
    assert clock.channels["close"] == [a, c]
    with pytest.raises(can.CanOperationError, match="shut down"):
        b.send(msg(0x2))
    a.send(msg(0x3))
    clock.run_due()
    assert heard == [] and [m.arbitration_id for m in drain(c)] == [0x3]
    a.shutdown()
    c.shutdown()
    assert clock.channels["close"] == []


# ---- bus_on_clock ---------------------------------------------------------------------------
def test_bus_on_clock_choices():
    clock = VirtualClock()
    bus, got, opened = bus_on_clock(None, "virtual", "boc", clock)
    assert isinstance(bus, VirtualTimeBus) and got is clock and opened and bus.clock is clock
    same, got2, opened2 = bus_on_clock(bus, None, None, None)
    assert same is bus and got2 is clock and not opened2
    with pytest.raises(ValueError, match="its own virtual clock"):
        bus_on_clock(bus, None, None, VirtualClock())
    plain = can.Bus(interface="virtual", channel="boc-plain")
    try:
        with pytest.raises(ValueError, match="VirtualBus, which runs on the wall clock"):
            bus_on_clock(plain, None, None, "virtual")
        kept, wall, opened3 = bus_on_clock(plain, None, None, None)
        assert kept is plain and wall.name == "wall" and not opened3
    finally:
        plain.shutdown()
    bus.shutdown()


@pytest.mark.parametrize("interface,channel", [("udp_multicast", "239.74.163.2"),
                                               ("socketcan", "vcan0")])
def test_virtual_time_on_a_real_bus_is_a_value_error(interface, channel):
    with pytest.raises(ValueError, match=rf"interface '{interface}' runs on the wall clock"):
        bus_on_clock(None, interface, channel, "virtual")


# ---- python-can user code against a virtual-time device --------------------------------------
class PlainEcu:
    """An ECU written against python-can and cantools only (what a user would write):
    frames encoded from the packaged DBC, the E2E counter and CRC done by hand."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.db = cantools.database.load_file(default_dbc_path())
        self.counters: dict[str, int] = {}

    def send(self, name: str, **signals) -> None:
        message = self.db.get_message_by_name(name)
        counter = self.counters.get(name, -1) + 1
        self.counters[name] = counter % 15
        data = bytearray(message.encode({"CRC": 0, "Counter": counter % 15, **signals}))
        data[0] = e2e_crc(message.frame_id, data, 0)
        self.bus.send(can.Message(arbitration_id=message.frame_id, data=bytes(data),
                                  is_extended_id=False))

    def result(self, timeout: float) -> tuple[dict, float]:
        """Both result frames of the next answer: merged signals and the arrival time."""
        parts = {}
        wanted = {self.db.get_message_by_name(n).frame_id: n for n in (RESULT, RESULT2)}
        while len(parts) < 2:
            frame = self.bus.recv(timeout)
            assert frame is not None, "no result within the timeout"
            if frame.arbitration_id in wanted:
                parts[wanted[frame.arbitration_id]] = (
                    self.db.decode_message(frame.arbitration_id, frame.data), frame.timestamp)
        (r1, t1), (r2, t2) = parts[RESULT], parts[RESULT2]
        assert t1 == t2
        return {**r1, **r2}, t1


@pytest.mark.parametrize("timing", ["realtime", "immediate"])
def test_python_can_user_code_against_a_virtual_time_device(timing):
    clock = VirtualClock()
    device_bus = VirtualTimeBus("plain-ecu", clock=clock)
    device = Device(bus=device_bus, timing=timing)
    device.start()
    bus = VirtualTimeBus("plain-ecu", clock=clock)
    try:
        ecu = PlainEcu(bus)
        ecu.send(ENGINE_STATE, RailPressure=1200.0, EngineSpeed=1500.0, FuelTemperature=40,
                 SupplyVoltage=13.6)
        status = bus.recv(0.5)
        assert status.arbitration_id == ecu.db.get_message_by_name(STATUS).frame_id
        assert status.timestamp == 0.0            # the device's first status, at its start
        assert ecu.db.decode_message(status.arbitration_id, status.data)["DeviceState"] \
            == "NO_ENGINE_STATE"                  # sent before the engine state arrived
        assert {m.timestamp for m in drain(bus)} == {0.0}   # the rest of the status
        assert bus.recv(0.010) is None            # 10 ms pass, nothing else is sent
        assert clock.now_ns() == 10 * MS
        sent_at = clock.now_s()
        ecu.send(INJECTION_CMD, Cylinder=2, PulseType="MAIN", EnergizingTime=800,
                 StartDelay=1500)
        signals, arrived = ecu.result(timeout=1.0)
        ref = vinjector.simulate_shot(800e-6, 1200e5, device.parameters[1],
                                      supply_voltage_v=13.6, fuel_temperature_c=40)
        assert str(signals["Status"]) == "OK" and signals["CmdCounter"] == 0
        assert signals["Cylinder"] == 2 and str(signals["PulseType"]) == "MAIN"
        assert signals["Quantity"] == pytest.approx(round(ref.quantity_mg, 2), abs=0.006)
        assert signals["HydraulicDelay"] == round(ref.hydraulic_delay_s * 1e6)
        assert signals["InjectionDuration"] == round(ref.injection_duration_s * 1e6)
        if timing == "realtime":
            # answered at reception + StartDelay + end of injection
            expected = sent_at + 1500e-6 + ref.end_of_injection_s
            assert arrived == pytest.approx(expected, abs=1e-9)
        else:
            assert arrived == pytest.approx(sent_at + device.service_time_s, abs=1e-9)
        assert clock.now_s() == arrived
    finally:
        device.stop()
        bus.shutdown()
        device_bus.shutdown()


def test_frame_listener_gets_tuples_and_keeps_what_a_tuple_cannot_say():
    """A frame listener (the device's path) gets ``(id, data, flags, timestamp, msg)``
    tuples: no message for a classic data frame, the whole message for anything a tuple
    does not say (FD with bit rate switch, a DLC other than the data's length)."""
    from vinjector.bus import EXTENDED, FD, REMOTE, message_of

    clock = VirtualClock()
    tx = VirtualTimeBus("frames", clock=clock)
    rx = VirtualTimeBus("frames", clock=clock)
    other = VirtualTimeBus("frames", clock=clock)
    got: list[tuple] = []
    rx.set_frame_listener(got.append)
    clock.sleep(0.001)
    tx.send(msg(0x100, 1, 2, 3))
    tx.send_data(0x101, b"\x04\x05")
    tx.send(can.Message(arbitration_id=0x1ABCDE, data=b"\x06", is_extended_id=True))
    tx.send(can.Message(arbitration_id=0x102, is_remote_frame=True, dlc=4, data=b"",
                        is_extended_id=False))
    tx.send(can.Message(arbitration_id=0x103, data=bytes(12), is_fd=True, bitrate_switch=True,
                        is_extended_id=False))
    clock.run_due()
    assert [f[:4] for f in got] == [(0x100, b"\x01\x02\x03", 0, 0.001),
                                    (0x101, b"\x04\x05", 0, 0.001),
                                    (0x1ABCDE, b"\x06", EXTENDED, 0.001),
                                    (0x102, b"", REMOTE, 0.001),
                                    (0x103, bytes(12), FD, 0.001)]
    assert [f[4] is None for f in got] == [True, True, True, False, False]  # remote, FD+BRS
    assert got[3][4].dlc == 4 and got[4][4].bitrate_switch
    # the message a receiver without a frame listener gets is the one made from the tuple
    queued = drain(other)
    for frame, m in zip(got[:3], queued[:3]):
        made = message_of(frame, rx.channel)
        assert made.equals(m, timestamp_delta=0) and made.channel == m.channel
    rx.set_frame_listener(None)
    tx.send(msg(0x104, 7))
    clock.run_due()
    assert len(got) == 5 and [m.arbitration_id for m in drain(rx)] == [0x104]
    for bus in (tx, rx, other):
        bus.shutdown()


def test_a_frame_in_flight_when_the_frame_listener_goes_is_queued_as_a_message():
    """Delivery happens in an event after the send: a frame listener removed in between
    (``EcuClient.close``) leaves the frame to ``recv``, as a frame sent after it (what a
    message listener removed in between always did)."""
    clock = VirtualClock()
    tx = VirtualTimeBus("in-flight", clock=clock)
    rx = VirtualTimeBus("in-flight", clock=clock)
    got: list[tuple] = []
    rx.set_frame_listener(got.append)
    clock.sleep(0.003)
    tx.send_data(0x180, b"\x01\x02")
    rx.set_frame_listener(None)                 # before the delivery event ran
    tx.send_data(0x181, b"\x03")
    clock.run_due()
    queued = drain(rx)
    assert got == []
    assert [(m.arbitration_id, bytes(m.data), m.timestamp, m.is_rx, m.channel)
            for m in queued] == [(0x180, b"\x01\x02", 0.003, True, "in-flight"),
                                 (0x181, b"\x03", 0.003, True, "in-flight")]
    for bus in (tx, rx):
        bus.shutdown()


def test_send_data_delivers_what_send_delivers():
    """``send_data`` (the device's and the ECU client's path) is ``send`` of a classic data
    frame: the same tuple to a frame listener, the same message to any other receiver."""
    clock = VirtualClock()
    tx = VirtualTimeBus("same-frame", clock=clock)
    tuples = VirtualTimeBus("same-frame", clock=clock)
    messages = VirtualTimeBus("same-frame", clock=clock)
    got: list[tuple] = []
    tuples.set_frame_listener(got.append)
    clock.sleep(0.002)
    tx.send(msg(0x100, 1, 2, 3))
    tx.send_data(0x100, b"\x01\x02\x03")
    clock.run_due()
    assert got[0] == got[1] == (0x100, b"\x01\x02\x03", 0, 0.002, None)
    a, b = drain(messages)
    assert a.equals(b, timestamp_delta=0) and a.channel == b.channel and a.is_rx and b.is_rx
    for bus in (tx, tuples, messages):
        bus.shutdown()
