"""f) ``vinjector replay --to-bus`` onto vcan0 drives the device, and what ``candump -L``
logged of it, read back with python-can's ``.log`` reader, matches the recording."""

from __future__ import annotations

import pytest

from .vcan_support import (ANSWER_TIMEOUT_S, CHANNEL, LANE_DEVICE_OPTIONS, Candump, require_vcan,
                           wait_until)

require_vcan()      # skips this module unless a socketcan bus opens on vcan0

import subprocess
import sys
import time

import can

from vinjector.device import Device
from vinjector.log import McapRecorder
from vinjector.log.replay import recorded_frames
from vinjector.testing import EcuClient
from vinjector.wire import Status

pytestmark = pytest.mark.vcan

RAIL_BAR = 700.0
SHOTS = [(1, "PILOT1", 300), (1, "MAIN", 900), (2, "MAIN", 1100), (3, "POST1", 350)]


def record(path) -> list:
    """A device log on vcan0: engine state and SHOTS from the ECU helper."""
    rec = McapRecorder(path, writer="thread", trace_interval_s=None)
    try:
        with Device(interface="socketcan", channel=CHANNEL, **LANE_DEVICE_OPTIONS,
                    recorder=rec), \
                EcuClient(interface="socketcan", channel=CHANNEL) as ecu:
            ecu.send_engine_state(rail_pressure_bar=RAIL_BAR)
            results = []
            for cylinder, pulse, energizing_us in SHOTS:
                results.append(ecu.inject(cylinder, pulse, energizing_us,
                                          timeout=ANSWER_TIMEOUT_S))
                time.sleep(0.05)        # the injector at rest again
    finally:
        rec.close()
    assert [r.status for r in results] == [Status.OK] * len(SHOTS)
    return results


def comparable(result) -> dict:
    d = result.to_dict()
    d.pop("latency_s")
    return d


def signature(msg: can.Message) -> tuple:
    return (msg.arbitration_id, msg.is_extended_id, msg.is_fd, bytes(msg.data))


def test_replay_to_bus_drives_the_device(tmp_path):
    recording = tmp_path / "run.mcap"
    recorded_results = record(recording)
    played = recorded_frames(recording)
    assert len(played) == 1 + len(SHOTS)            # engine state + commands

    dump = Candump(tmp_path / "replay.log")
    with Device(interface="socketcan", channel=CHANNEL, **LANE_DEVICE_OPTIONS) as device, \
            EcuClient(interface="socketcan", channel=CHANNEL) as listener:
        proc = subprocess.run(
            [sys.executable, "-m", "vinjector", "replay", str(recording), "--to-bus",
             "--interface", "socketcan", "--channel", CHANNEL],
            capture_output=True, text=True, timeout=240)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert f"sent {len(played)} frames" in proc.stdout, proc.stdout
        assert wait_until(lambda: len(listener.results) >= len(SHOTS), ANSWER_TIMEOUT_S)
        stats = device.stats()
    frames = dump.stop()

    # The replay drove a fresh device to the same answers as the recorded run.
    assert stats.commands_received == len(SHOTS) and stats.shots_simulated == len(SHOTS)
    assert [comparable(r) for r in listener.results] == [comparable(r) for r in recorded_results]

    # candump -L's file, read back with python-can's .log reader, holds exactly the
    # recorded ECU frames, in order, followed each by the device's answer.
    with can.LogReader(str(dump.path)) as reader:
        logged = list(reader)
    assert len(logged) == len(frames) and all(m.channel == CHANNEL for m in logged)
    ecu_frames = [m for m in logged if m.arbitration_id in (0x100, 0x110, 0x300)]
    assert [signature(m) for m in ecu_frames] == [signature(p.message) for p in played]
    answers = [m for m in logged if m.arbitration_id in (0x180, 0x181)]
    assert len(answers) == 2 * len(SHOTS)
    # The spacing was kept (speed 1): the span of the replayed frames is the recorded one,
    # give or take the emulated machine's scheduling.
    span = ecu_frames[-1].timestamp - ecu_frames[0].timestamp
    assert span >= 0.9 * played[-1].offset_s
