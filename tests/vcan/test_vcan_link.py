"""e) ``ip link set vcan0 down`` while the device serves, then ``up``: the device reports the
bus error (its log), survives, answers again once the link is back, and its MCAP log has
lost nothing (every frame, command, result and shot it handled is in the file)."""

from __future__ import annotations

import pytest

from .vcan_support import (ANSWER_TIMEOUT_S, LANE_DEVICE_OPTIONS, Candump, link, require_vcan,
                           wait_until)

require_vcan()      # skips this module unless a socketcan bus opens on vcan0

import logging


from vinjector.log import LogFile, McapRecorder
from vinjector.log import schema as S
from vinjector.wire import Status

pytestmark = pytest.mark.vcan

RAIL_BAR = 900.0


@pytest.fixture
def recorder(tmp_path):
    rec = McapRecorder(tmp_path / "link.mcap", writer="thread", trace_interval_s=None)
    yield rec
    rec.close()


@pytest.fixture
def vinjector_device_options(recorder):
    return {**LANE_DEVICE_OPTIONS, "recorder": recorder}


@pytest.fixture
def link_restored():
    yield
    link("up")          # whatever happened in the test, vcan0 is up for the next one


def bus_errors(caplog) -> list[logging.LogRecord]:
    return [r for r in caplog.records
            if r.name.startswith("vinjector.device") and r.levelno >= logging.WARNING]


def test_link_down_and_up_while_serving(vinjector_device, ecu, recorder, caplog, link_restored,
                                       tmp_path):
    caplog.set_level(logging.WARNING, logger="vinjector.device")
    dump = Candump(tmp_path / "bus.log", filters=("180:7FE", "190:7FE"))  # the device's IDs
    ecu.send_engine_state(rail_pressure_bar=RAIL_BAR)
    before = [ecu.inject(c, "MAIN", 800, timeout=ANSWER_TIMEOUT_S) for c in (1, 2)]
    assert [r.status for r in before] == [Status.OK, Status.OK]
    assert bus_errors(caplog) == []

    link("down")
    # The device notices: its receive fails (ENETDOWN) and/or its cyclic status cannot be
    # sent; either way it says so in its log and keeps running.
    assert wait_until(lambda: bus_errors(caplog), 30.0), "no bus error reported"
    assert vinjector_device.running
    link("up")

    after = [ecu.inject(c, "MAIN", 800, timeout=ANSWER_TIMEOUT_S) for c in (3, 4)]
    assert [r.status for r in after] == [Status.OK, Status.OK]
    assert after[0].quantity_mg == before[0].quantity_mg     # same inputs, same shot
    messages = " | ".join(r.getMessage() for r in bus_errors(caplog))
    assert "Network is down" in messages or "cannot send" in messages, messages

    # The log: stop the device, close the file, and find everything in it.
    vinjector_device.stop()
    stats = vinjector_device.stats()
    recorder.close()
    assert recorder.stats()["dropped_total"] == 0, recorder.stats()
    log = LogFile(recorder.path)
    assert log.complete
    topics = log.topics()
    results = [m.data for t in topics if t.endswith("/result") for m in log.messages(t)]
    commands = [m.data for t in topics if t.endswith("/command") for m in log.messages(t)]
    shots = [m.data for t in topics if t.endswith("/shot") for m in log.messages(t)]
    assert len(commands) == stats.commands_received == 4
    assert len(results) == stats.results_sent == 4
    assert len(shots) == stats.shots_simulated == 4
    assert sorted(r["cylinder"] for r in results) == [1, 2, 3, 4]
    assert all(r["status"] == "OK" for r in results)
    logged_q = {r["cylinder"]: r["quantity_mg"] for r in results}
    assert logged_q == {r.cylinder: r.quantity_mg for r in before + after}
    rx = [m.data for m in log.messages(S.TOPIC_RX)]
    tx = [m.data for m in log.messages(S.TOPIC_TX)]
    assert sum(1 for f in rx if S.frame_message(f).arbitration_id == 0x100) == 4
    assert sum(1 for f in tx if S.frame_message(f).arbitration_id == 0x180) == 4
    assert sum(1 for f in tx if S.frame_message(f).arbitration_id == 0x181) == 4
    statuses = list(log.messages(S.TOPIC_STATUS))
    assert len(statuses) >= 1
    # Every frame of the device that was on the bus (candump saw it) is in the log.
    on_bus = [(f.arbitration_id, f.data) for f in dump.stop()
              if f.arbitration_id in (0x180, 0x181, 0x190, 0x191)]
    in_log = {(m.arbitration_id, bytes(m.data)) for m in map(S.frame_message, tx)}
    assert on_bus and [f for f in on_bus if f not in in_log] == []
    # (The converse, nothing logged as sent that failed, is a host test in
    # tests/device: candump under emulation drops frames, so it cannot vouch for all.)
