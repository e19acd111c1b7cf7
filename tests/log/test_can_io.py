"""The .mcap python-can plugin: Logger / LogReader / can.logger, no vinjector code."""

from __future__ import annotations

import _thread
import signal
import subprocess
import sys
import threading
import time
from importlib.metadata import entry_points

import can

from vinjector.log.can_io import McapReader, McapWriter
from vinjector.log.validate import check_file

MESSAGES = [
    can.Message(timestamp=1700000000.000001 + i * 1e-3, arbitration_id=0x100 + i,
                data=bytes([i] * (i % 9)), is_rx=i % 3 != 0, channel="vcan0")
    for i in range(20)
] + [
    can.Message(timestamp=1700000001.0, arbitration_id=0x1ABCDEF0, is_extended_id=True, is_fd=True,
                bitrate_switch=True, error_state_indicator=True, data=bytes(range(64)), channel=1),
    can.Message(timestamp=1700000001.5, arbitration_id=0x7, is_remote_frame=True, dlc=3),
    can.Message(timestamp=1700000001.6, is_error_frame=True, dlc=0),
]


def _same(a: can.Message, b: can.Message) -> bool:
    return a.equals(b, timestamp_delta=None) and a.timestamp == b.timestamp


def test_entry_points_registered():
    writers = {ep.name: ep.value for ep in entry_points(group="can.io.message_writer")}
    readers = {ep.name: ep.value for ep in entry_points(group="can.io.message_reader")}
    assert writers[".mcap"] == "vinjector.log.can_io:McapWriter"
    assert readers[".mcap"] == "vinjector.log.can_io:McapReader"
    assert issubclass(McapWriter, can.io.generic.FileIOMessageWriter)
    assert issubclass(McapReader, can.io.generic.MessageReader)


def test_logger_logreader_round_trip(tmp_path):
    path = tmp_path / "x.mcap"
    with can.Logger(path) as writer:
        assert isinstance(writer, McapWriter)
        for m in MESSAGES:
            writer(m)
    with can.LogReader(path) as reader:
        assert isinstance(reader, McapReader)
        back = list(reader)
    assert len(back) == len(MESSAGES)
    assert all(_same(a, b) for a, b in zip(MESSAGES, back))
    check = check_file(path)
    assert check.ok, check.describe()


def test_append_keeps_previous_frames(tmp_path):
    path = tmp_path / "x.mcap"
    with can.Logger(path) as w:
        for m in MESSAGES[:5]:
            w(m)
    with can.Logger(path, append=True) as w:
        for m in MESSAGES[5:8]:
            w(m)
    back = list(can.LogReader(path))
    assert [m.arbitration_id for m in back] == [m.arbitration_id for m in MESSAGES[:8]]
    assert check_file(path).ok


def test_file_objects(tmp_path):
    path = tmp_path / "f.mcap"
    with open(path, "wb") as f:
        w = McapWriter(f)
        for m in MESSAGES[:3]:
            w.on_message_received(m)
        assert w.file_size() > 0
        w.stop()
    with open(path, "rb") as f:
        back = list(McapReader(f))
    assert all(_same(a, b) for a, b in zip(MESSAGES[:3], back))


def test_player_and_notifier_on_virtual_bus(tmp_path):
    """Record live traffic through a Notifier, then play it with can.MessageSync."""
    path = tmp_path / "live.mcap"
    with can.Bus(interface="virtual", channel="mcap-live") as rx_bus, \
            can.Bus(interface="virtual", channel="mcap-live") as tx_bus:
        writer = can.Logger(path)
        notifier = can.Notifier(rx_bus, [writer])
        for m in MESSAGES[:10]:
            tx_bus.send(can.Message(arbitration_id=m.arbitration_id, data=m.data))
        time.sleep(0.2)
        notifier.stop()
        writer.stop()
    back = list(can.LogReader(path))
    assert [m.arbitration_id for m in back] == [m.arbitration_id for m in MESSAGES[:10]]
    assert len(list(can.MessageSync(can.LogReader(path), gap=0))) == 10


def test_python_m_can_logger_in_process(tmp_path, monkeypatch):
    """``python -m can.logger -f x.mcap`` (its main(), on the virtual bus, stopped by ^C)."""
    from can import logger as can_logger

    path = tmp_path / "cli.mcap"
    monkeypatch.setattr(sys, "argv", ["can.logger", "-i", "virtual", "-c", "mcap-cli", "-f", str(path)])

    def send():
        time.sleep(0.5)
        with can.Bus(interface="virtual", channel="mcap-cli") as bus:
            for m in MESSAGES[:5]:
                bus.send(can.Message(arbitration_id=m.arbitration_id, data=m.data))
        time.sleep(0.5)
        _thread.interrupt_main()

    t = threading.Thread(target=send)
    t.start()
    can_logger.main()
    t.join()
    back = list(can.LogReader(path))
    assert [m.arbitration_id for m in back] == [m.arbitration_id for m in MESSAGES[:5]]
    assert check_file(path).ok


SENDER = """
import runpy, sys, threading, time
import can
from can.interfaces import virtual
def send():
    # Not a fixed sleep: on a slow host can.logger may open its bus later than that, and
    # the virtual bus keeps nothing for a receiver that is not there yet.
    deadline = time.monotonic() + 60
    while not virtual.channels.get("mcap-sub") and time.monotonic() < deadline:
        time.sleep(0.01)
    with can.Bus(interface="virtual", channel="mcap-sub") as bus:
        for i in range(5):
            bus.send(can.Message(arbitration_id=0x100 + i, data=bytes([i])))
    # ...and SIGINT comes only once the logger has taken every frame from its queue
    while (any(q.qsize() for q in virtual.channels.get("mcap-sub", []))
           and time.monotonic() < deadline):
        time.sleep(0.01)
    print("sent", flush=True)
threading.Thread(target=send, daemon=True).start()
sys.argv = ["can.logger", "-i", "virtual", "-c", "mcap-sub", "-f", sys.argv[1]]
runpy.run_module("can.logger", run_name="__main__")
"""


def test_python_m_can_logger_subprocess(tmp_path):
    """``python -m can.logger -f x.mcap`` run as a module in its own process, stopped by
    SIGINT; a thread in that process feeds the virtual bus (which is per process)."""
    path = tmp_path / "sub.mcap"
    proc = subprocess.Popen([sys.executable, "-c", SENDER, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        lines = []
        while "sent" not in lines:
            line = proc.stdout.readline()
            assert line, "can.logger exited early"
            lines.append(line.strip())
        time.sleep(0.3)
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=20)
    back = list(can.LogReader(path))
    assert [m.arbitration_id for m in back] == [0x100 + i for i in range(5)]
    assert check_file(path).ok
