"""The device under load and on a shared bus: floods shed in bounded time, every command
answered once, receive errors and losses counted, a second device noticed."""

from __future__ import annotations

import random
import socket
import threading
import time

import can
import pytest
from vinj_device_helpers import ListRecorder

from vinjector.cli import main
from vinjector.device import Device
from vinjector import bus as busmod
from vinjector.testing import EcuClient
from vinjector.wire import Codec, DeviceState, Status

GROUP = "239.74.163.2"


def _udp(port: int) -> dict:
    return dict(interface="udp_multicast", channel=GROUP, bus_kwargs={"port": port})


def _free_port() -> int:
    # a port no other test (of other helpers running at the same time) is likely to use
    return random.randrange(20000, 60000)


class _SlowFire:
    """Wraps a device's backend so that every shot takes ``delay_s`` more."""

    def __init__(self, device: Device, delay_s: float) -> None:
        self.delay_s = delay_s
        self.real = device._backends.for_worker
        device._backends.for_worker = self.for_worker

    def for_worker(self, w):
        backend = self.real(w)
        outer = self

        class Slow:
            def fire(self, *args, **kwargs):
                time.sleep(outer.delay_s)
                return backend.fire(*args, **kwargs)

            def reset(self, index):
                backend.reset(index)

        return Slow()


def test_a_flood_on_a_tiny_queue_is_answered_once_each():
    with Device(interface="virtual", channel="flood-tiny", timing="immediate",
                queue_limit=2) as dev, \
            EcuClient(interface="virtual", channel="flood-tiny") as ecu:
        ecu.send_engine_state(800)
        handles = [ecu.send_command(1 + i % 4, "MAIN", 600 + i % 50) for i in range(600)]
        assert ecu.wait_for(lambda: ecu.results_received >= 600, timeout=30)
        time.sleep(0.05)
        stats = dev.stats()
    assert ecu.results_received == 600                  # exactly once: no more
    statuses = [r.status for r in ecu.results]
    assert set(statuses) <= {Status.OK, Status.OVERLOAD}
    assert statuses.count(Status.OVERLOAD) == stats.overruns
    assert stats.commands_received == stats.results_sent == 600
    assert stats.shots_simulated == statuses.count(Status.OK) >= 2
    assert all(h.done for h in handles[:1])


def test_a_queued_command_waits_no_longer_than_the_bound():
    """Shots of 30 ms and a 50 ms bound: the commands behind the first two are answered
    OVERLOAD when their turn comes rather than simulated ever later."""
    with Device(interface="virtual", channel="flood-wait", timing="immediate",
                queue_limit=64, queue_wait_s=0.05) as dev, \
            EcuClient(interface="virtual", channel="flood-wait") as ecu:
        _SlowFire(dev, 0.03)
        ecu.send_engine_state(800)
        handles = [ecu.send_command(1 + i % 4, "MAIN", 700) for i in range(20)]
        results = [ecu.await_result(h, timeout=10) for h in handles]
        stats = dev.stats()
    ok = [r for r in results if r.status == Status.OK]
    late = [r for r in results if r.status == Status.OVERLOAD]
    assert len(ok) + len(late) == 20 and 1 <= len(ok) <= 4
    assert stats.rejected_by_status == {"OVERLOAD": len(late)}
    # every answer came in bounded time: the bound, a shot, and the answering itself
    assert stats.worst_queue_wait_s < 0.05 + 0.03 + 0.5


class _SlowReader(ListRecorder):
    """Holds the receiver ``delay_s`` on each frame of ``frame_id`` it reads (only the first
    if ``once``): a receiver far behind a flood, or one that cannot keep up, so the frames
    sent meanwhile wait in the interface's queue."""

    def __init__(self, frame_id: int, delay_s: float, once: bool = False) -> None:
        super().__init__()
        self.frame_id, self.delay_s, self.once = frame_id, delay_s, once
        self.stalled = threading.Event()

    def frame(self, direction, msg):
        super().frame(direction, msg)
        if (direction == "rx" and msg.arbitration_id == self.frame_id
                and not (self.once and self.stalled.is_set())):
            self.stalled.set()
            time.sleep(self.delay_s)


def test_time_in_the_interfaces_queue_counts_towards_the_allowed_wait():
    """Commands that already waited 300 ms in the bus's queue, with 100 ms allowed, are
    answered OVERLOAD as they are read, not queued to be refused when their turn comes;
    the next command is simulated."""
    rec = _SlowReader(0x110, 0.3, once=True)        # the first engine state
    with Device(interface="virtual", channel="queue-counts", timing="immediate",
                queue_wait_s=0.1, recorder=rec) as dev, \
            EcuClient(interface="virtual", channel="queue-counts") as ecu:
        ecu.send_engine_state(800)
        assert rec.stalled.wait(10)
        behind = [ecu.send_command(1 + i, "MAIN", 700) for i in range(2)]
        assert [ecu.await_result(h, timeout=10).status for h in behind] == [Status.OVERLOAD] * 2
        assert ecu.inject(3, "MAIN", 700, timeout=10).status == Status.OK
        assert dev.stats().shots_simulated == 1
    reasons = [c["reason"] for c in rec.commands if c["status"] == "OVERLOAD"]
    assert len(reasons) == 2 and all("would take" in r and "the allowed wait is 100 ms" in r
                                     for r in reasons), reasons


def test_a_receiver_that_stays_behind_sheds_queued_work():
    """Commands sent at once and read 30 ms apart (each lags 30 ms more; 75 ms is a quarter
    of the 300 ms allowed wait), with 0.5 s shots on two workers keeping some queued (the
    receiver only reads): once the lag has lasted 300 ms, a command that finds another
    waiting is refused as one read by a receiver behind the bus. Every command is answered
    once."""
    rec = _SlowReader(0x100, 0.03)                  # every command
    with Device(interface="virtual", channel="receiver-behind", timing="immediate",
                queue_wait_s=0.3, workers=2, recorder=rec) as dev, \
            EcuClient(interface="virtual", channel="receiver-behind") as ecu:
        _SlowFire(dev, 0.5)
        ecu.send_engine_state(800)
        ecu.sleep(0.05)
        handles = [ecu.send_command(1 + i % 4, "MAIN", 700) for i in range(16)]
        results = [ecu.await_result(h, timeout=30) for h in handles]
    assert {r.status for r in results} <= {Status.OK, Status.OVERLOAD}
    assert results[0].status == Status.OK
    reasons = [c["reason"] for c in rec.commands if c["status"] == "OVERLOAD"]
    assert any("the receiver has been behind the bus for 300 ms or more" in r
               for r in reasons), reasons


def test_commands_behind_a_flood_of_unknown_frames_are_simulated_during_it():
    """The receiver reads at most a batch before it simulates: frames streaming in
    without end do not keep a queued command waiting."""
    # (queue_wait_s: the point is that the command is answered at all while the flood
    # goes on; with the default 100 ms a busy host can make it OVERLOAD behind the flood)
    with Device(interface="virtual", channel="flood-noise", timing="immediate",
                queue_wait_s=5.0) as dev, \
            EcuClient(interface="virtual", channel="flood-noise") as ecu:
        ecu.send_engine_state(800)
        stop = threading.Event()
        noise = can.Bus(interface="virtual", channel="flood-noise")

        def flood():
            msg = can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False)
            while not stop.is_set():
                for _ in range(200):
                    noise.send(msg)
                time.sleep(0)

        thread = threading.Thread(target=flood, daemon=True)
        thread.start()
        try:
            time.sleep(0.1)
            result = ecu.inject(1, "MAIN", 800, timeout=5)
            assert result.status == Status.OK
            assert thread.is_alive()            # answered while the flood went on
        finally:
            stop.set()
            thread.join(5)
            noise.shutdown()
        assert dev.stats().ignored_by_reason["unknown ID"] > 200


def test_error_frames_count_as_receive_errors(vinjector_device, ecu):
    ecu.send_raw(0x0, b"", is_error_frame=True)
    ecu.send_engine_state(800)
    assert ecu.inject(1, "MAIN", 800).status == Status.OK
    stats = vinjector_device.stats()
    assert stats.rx_errors_by_kind == {"error frame": 1} and stats.rx_errors == 1
    assert stats.ignored_by_reason["error frame"] == 1          # as before


def test_a_second_device_is_noticed_within_a_second():
    rec = ListRecorder()
    with Device(interface="virtual", channel="twins", timing="immediate",
                recorder=rec) as first, \
            EcuClient(interface="virtual", channel="twins") as ecu:
        assert not first.second_device.wait(0.3)           # alone: nothing to notice
        t0 = time.monotonic()
        with Device(interface="virtual", channel="twins", timing="immediate") as second:
            assert first.second_device.wait(1.0) and second.second_device.wait(1.0)
            assert time.monotonic() - t0 < 1.0 + 0.5
            assert first.state == DeviceState.SECOND_DEVICE
            report = ecu.await_status(timeout=1.0,
                                      predicate=lambda r: r.device_state == "SECOND_DEVICE")
            assert report is not None
        stats = first.stats()
    assert stats.second_device and stats.foreign_frames >= 2
    events = [e for e in rec.events if e["kind"] == "second_device"]
    assert len(events) == 1 and "second device" in events[0]["text"]
    assert any(s["DeviceState"] == "SECOND_DEVICE" and s["ForeignFrames"] >= 1
               for s in rec.statuses)


def test_udp_multicast_echoes_are_not_a_second_device_but_a_twin_is():
    port = _free_port()
    with Device(**_udp(port), timing="immediate") as dev, \
            EcuClient(**_udp(port)) as ecu:
        ecu.send_engine_state(800)
        results = [ecu.inject(1 + i % 4, "MAIN", 800, timeout=5) for i in range(40)]
        assert all(r.status == Status.OK for r in results)
        time.sleep(0.3)                                     # a few status cycles echoed
        assert not dev.second_device.is_set()
        assert dev.stats().foreign_frames == 0
        with Device(**_udp(port), timing="immediate"):
            assert dev.second_device.wait(1.0)
        assert dev.stats().foreign_frames >= 1


def test_undecodable_datagrams_are_counted_without_a_pause(monkeypatch):
    pauses = []
    monkeypatch.setattr(busmod, "_pause", lambda s: pauses.append(s))
    port = _free_port()
    rec = ListRecorder()
    # (queue_wait_s: the commands among the datagrams are checks that the device serves
    # on, not latency bounds, which a busy host could break)
    with Device(**_udp(port), timing="immediate", recorder=rec, queue_wait_s=5.0) as dev, \
            EcuClient(**_udp(port)) as ecu:
        ecu.send_engine_state(800)
        assert type(dev._io).__name__ == "UdpMulticastIO"
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        try:
            for i in range(1000):
                raw.sendto(b"not msgpack \xc1" + bytes([i % 256]), (GROUP, port))
                if i % 100 == 0:
                    assert ecu.inject(1 + i % 4, "MAIN", 800, timeout=5).status == Status.OK
        finally:
            raw.close()
        assert ecu.wait_for(lambda: dev.stats().rx_errors + dev.stats().frames_dropped
                            >= 1000, timeout=5)
        time.sleep(dev.status_period_s * 2)
        stats = dev.stats()
        # The status reports the count: a pair sent before the last errors were counted
        # may still be on its way to the ECU's receiver (on a busy host, for longer than
        # two status periods), so take statuses until one does (it fails if none comes
        # within 5 s). RxErrors is in VINJ_Status3, which follows its pair.
        deadline = time.monotonic() + 5.0
        while True:
            report = ecu.await_status(timeout=5)
            time.sleep(0.05)                                # VINJ_Status3 right after
            if (report.signals.get("RxErrors") == stats.rx_errors
                    or time.monotonic() > deadline):
                break
    assert stats.rx_errors_by_kind.get("undecodable datagram", 0) + stats.frames_dropped == 1000
    assert pauses == []
    assert report["RxErrors"] == stats.rx_errors
    assert any(e["kind"] == "rx_errors" and "undecodable datagram" in e["text"]
               for e in rec.events)


def test_frames_the_kernel_dropped_are_counted_as_lost():
    """The receiver held up (a recorder that blocks on the first frame) while a flood
    overruns the socket's receive buffer: the kernel's drop count reaches VINJ_Status3."""
    port = _free_port()
    gate = threading.Event()

    class Blocking(ListRecorder):
        def frame(self, direction, msg):
            if direction == "rx" and not gate.is_set():
                gate.wait(10)
            super().frame(direction, msg)

    rec = Blocking()
    from can.interfaces.udp_multicast.utils import pack_message

    datagram = pack_message(can.Message(arbitration_id=0x555, data=bytes(8),
                                        is_extended_id=False))
    with Device(**_udp(port), timing="immediate", recorder=rec) as dev:
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        try:
            for _ in range(40_000):
                raw.sendto(datagram, (GROUP, port))
        finally:
            raw.close()
        time.sleep(0.05)
        gate.set()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and dev.stats().frames_lost == 0:
            time.sleep(0.05)
        time.sleep(dev.status_period_s * 3)
    # (after stop, which reads what is still in the socket: a loaded host may not have
    # caught up with the backlog by now)
    stats = dev.stats()
    lost = stats.frames_lost
    assert lost > 0 and stats.frames_dropped == lost
    # (the device's own status frames, echoed, may be among those dropped)
    assert 40_000 <= stats.ignored_by_reason.get("unknown ID", 0) + lost <= 40_000 + 200
    assert any(s["FramesLost"] > 0 for s in rec.statuses)
    assert any(e["kind"] == "frames_lost" for e in rec.events)


def test_serve_exclusive_exits_2_when_another_device_answers(capsys):
    with Device(interface="virtual", channel="exclusive", timing="immediate"):
        t0 = time.monotonic()
        rc = main(["serve", "--interface", "virtual", "--channel", "exclusive",
                   "--exclusive", "--duration", "20s", "--timing", "immediate"])
        took = time.monotonic() - t0
    err = capsys.readouterr().err
    assert rc == 2 and took < 10
    assert "another device answers on this bus" in err
    assert "frames of another device" in err and "receive errors" in err


def test_serve_without_exclusive_warns_and_serves_on(capsys, caplog):
    with Device(interface="virtual", channel="not-exclusive", timing="immediate"):
        rc = main(["serve", "--interface", "virtual", "--channel", "not-exclusive",
                   "--duration", "600ms", "--timing", "immediate"])
    err = capsys.readouterr().err
    # (the warning goes to stderr through logging; pytest captures it in caplog)
    warnings = [r for r in caplog.records if "a second device is on the bus" in r.message]
    assert rc == 0 and warnings and warnings[0].levelname == "WARNING"
    assert "frames of another device" in err


def test_serve_takes_an_injector_preset(capsys):
    assert main(["serve", "--interface", "virtual", "--channel", "preset",
                 "--injector", "paper", "--duration", "100ms"]) == 0
    assert main(["serve", "--injector", "nosuch", "--duration", "100ms"]) == 2
    assert "nosuch" in capsys.readouterr().err


def test_the_socketcan_reader_parses_frames_and_the_drop_count():
    import struct

    from can.interfaces.socketcan.socketcan import build_can_frame

    class FakeBus:
        def __init__(self):
            self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    fake = FakeBus()
    try:
        io = busmod.SocketcanIO(fake)
        cf = build_can_frame(can.Message(arbitration_id=0x100, data=bytes(range(8)),
                                         is_extended_id=False))
        anc = [(socket.SOL_SOCKET, busmod.SO_TIMESTAMPNS, struct.pack("@ll", 100, 5)),
               (socket.SOL_SOCKET, busmod.SO_RXQ_OVFL, struct.pack("=I", 7))]
        fid, data, flags, ts, msg = io.parse(cf, anc)
        assert (fid, data, flags, msg) == (0x100, bytes(range(8)), 0, None)
        assert ts == pytest.approx(100 + 5e-9) and io.dropped == 7
        ext = build_can_frame(can.Message(arbitration_id=0x1234567, data=b"\x01",
                                          is_extended_id=True))
        assert io.parse(ext, [])[:3] == (0x1234567, b"\x01", busmod.EXTENDED)
        assert io.dropped == 7
    finally:
        fake.socket.close()


def test_frame_tuples_round_trip_to_messages():
    msg = can.Message(arbitration_id=0x100, data=b"\x01\x02", is_extended_id=False,
                      is_remote_frame=False, timestamp=5.0)
    frame = busmod.frame_of(msg)
    assert frame[:4] == (0x100, b"\x01\x02", 0, 5.0) and busmod.message_of(frame) is msg
    made = busmod.message_of((0x7FF, b"", busmod.REMOTE, 1.0, None))
    assert made.is_remote_frame and made.arbitration_id == 0x7FF and made.timestamp == 1.0
    assert Codec().spec("VINJ_Status3").frame_id == 0x192


def test_a_dbc_without_vinj_status3_serves_without_it(tmp_path):
    from vinjector.wire import default_dbc_path

    text = open(default_dbc_path()).read()
    text = text[:text.index("BO_ 402 VINJ_Status3")] + text[text.index("BO_ 768"):]
    text = "\n".join(line for line in text.splitlines() if " 402 " not in line)
    path = tmp_path / "old.dbc"
    path.write_text(text)
    rec = ListRecorder()
    with Device(interface="virtual", channel="old-dbc", timing="immediate", dbc=str(path),
                recorder=rec) as dev, \
            EcuClient(interface="virtual", channel="old-dbc", dbc=str(path)) as ecu:
        ecu.send_engine_state(800)
        assert ecu.inject(1, "MAIN", 800).status == Status.OK
        report = ecu.await_status(timeout=1)
        assert report.frames_lost is None              # no VINJ_Status3 on this bus
        assert dev.stats().foreign_frames == 0
    assert rec.statuses and not any(f.arbitration_id == 0x192 for d, f in rec.frames)


def test_a_bus_that_hands_back_our_own_frames_is_not_a_second_device():
    bus = can.Bus(interface="virtual", channel="own-echo", receive_own_messages=True)
    try:
        with Device(bus=bus, timing="immediate") as dev, \
                EcuClient(interface="virtual", channel="own-echo") as ecu:
            ecu.send_engine_state(800)
            assert all(ecu.inject(1 + i % 4, "MAIN", 800).status == Status.OK
                       for i in range(20))
            time.sleep(0.35)                       # status frames, handed back too
            assert not dev.second_device.is_set() and dev.stats().foreign_frames == 0
    finally:
        bus.shutdown()
