"""c) Other processes on the bus at once: a ``candump`` logger and ``cangen`` flooding
unrelated IDs. The device's kernel receive filters (python-can ``set_filters`` on
socketcan) keep the flood away from it: it never sees those frames, counts none of them
as ignored, and keeps answering every command correctly."""

from __future__ import annotations

import pytest

from .vcan_support import (ANSWER_TIMEOUT_S, CHANNEL, LANE_DEVICE_OPTIONS, STATUS_TIMEOUT_S,
                           Candump, need_tools, require_vcan, wait_until)

require_vcan()      # skips this module unless a socketcan bus opens on vcan0

import subprocess
import time

from vinjector.log.recorder import Recorder
from vinjector.wire import Status

pytestmark = pytest.mark.vcan

RAIL_BAR = 1000.0
DEVICE_RX_IDS = {0x100, 0x110, 0x300}
DEVICE_TX_IDS = {0x180, 0x181, 0x190, 0x191}
# Unrelated traffic: a neighbour of the command ID, a diagnostic-like ID, random 29-bit IDs.
FLOODS = [["-I", "101", "-L", "8", "-D", "i"], ["-I", "7E0", "-L", "8", "-D", "r"],
          ["-e", "-L", "8"]]


class RxCounter(Recorder):
    """Counts the frames the device received (it reports each to its recorder)."""

    def __init__(self) -> None:
        self.rx_ids: dict[int, int] = {}

    def frame(self, direction, msg) -> None:
        if direction == "rx":
            key = msg.arbitration_id | (0x8000_0000 if msg.is_extended_id else 0)
            self.rx_ids[key] = self.rx_ids.get(key, 0) + 1


@pytest.fixture
def rx_counter():
    return RxCounter()


@pytest.fixture
def vinjector_device_options(rx_counter):
    return {**LANE_DEVICE_OPTIONS, "recorder": rx_counter}


def test_flood_and_logger_do_not_disturb_the_device(vinjector_device, ecu, rx_counter, tmp_path):
    need_tools("cangen", "candump")
    from vinjector import simulate_shot

    # The ECU helper's own socket listens only to the device's frames, so that this Python
    # process spends its (emulated) CPU on the device, not on reading the flood.
    ecu.bus.set_filters([{"can_id": i, "can_mask": 0x7FF, "extended": False}
                         for i in DEVICE_TX_IDS])
    logger = Candump(tmp_path / "all.log", extra=("-r", str(8 << 20)))   # 8 MiB socket buffer
    floods = [subprocess.Popen(["cangen", CHANNEL, "-g", "1", "-i", *args],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
              for args in FLOODS]
    try:
        time.sleep(1.0)
        assert all(p.poll() is None for p in floods), [p.stderr.read() for p in floods]
        ecu.send_engine_state(rail_pressure_bar=RAIL_BAR)
        results = []
        for round_ in range(3):
            for cylinder in (1, 2, 3, 4):
                energizing_us = 400 + 200 * cylinder + 50 * round_
                result = ecu.inject(cylinder, "MAIN", energizing_us, timeout=ANSWER_TIMEOUT_S)
                results.append((cylinder, energizing_us, result))
            time.sleep(0.05)        # every injector at rest again before the next round
        # The floods end before the status is awaited: on the lane's one emulated CPU three
        # cangen and a candump can starve this process for longer than a status timeout
        # (CI once saw 10 s without one). The status's counters are cumulative, so the one
        # after the flood still says whether any of it reached the device.
        for p in floods:
            p.terminate()
        # Every command counted, simulated or rejected: a rejection fails the checks below
        # with its status, not this wait with a timeout.
        status = ecu.await_status(
            timeout=STATUS_TIMEOUT_S,
            predicate=lambda s: s.shots_simulated + s.commands_rejected >= len(results))
    finally:
        for p in floods:
            p.terminate()
        for p in floods:
            p.wait(10)
        logged = logger.stop()

    for cylinder, energizing_us, result in results:
        shot = simulate_shot(energizing_time_s=energizing_us * 1e-6,
                             rail_pressure_pa=RAIL_BAR * 1e5,
                             params=vinjector_device.parameters[cylinder - 1])
        assert result.status == Status.OK
        assert result.quantity_mg == pytest.approx(round(shot.quantity_mg, 2), abs=1e-6)
    assert ecu.e2e_errors == []

    # The flood was really on the bus: the logger saw it, and our frames among it (a logger
    # on an emulated CPU may drop frames when its socket buffer overflows: not counted).
    seen: dict[int, int] = {}
    for f in logged:
        key = f.arbitration_id | (0x8000_0000 if f.is_extended_id else 0)
        seen[key] = seen.get(key, 0) + 1
    flood_frames = sum(n for k, n in seen.items() if k not in DEVICE_RX_IDS | DEVICE_TX_IDS)
    assert seen.get(0x101, 0) > 20 and seen.get(0x7E0, 0) > 20, seen.get(0x101)
    assert any(k & 0x8000_0000 for k in seen), "no extended-ID flood frames logged"
    assert 1 <= seen.get(0x100, 0) <= len(results)
    assert 1 <= seen.get(0x180, 0) <= len(results) and 1 <= seen.get(0x181, 0) <= len(results)

    # ...and none of it reached the device: it received only its own IDs, counted nothing
    # as ignored, and its VINJ_Status2.FramesIgnored says the same.
    assert set(rx_counter.rx_ids) <= DEVICE_RX_IDS, sorted(map(hex, rx_counter.rx_ids))
    assert rx_counter.rx_ids[0x100] == len(results)
    stats = vinjector_device.stats()
    assert stats.frames_ignored == 0, stats.ignored_by_reason
    assert status.frames_ignored == 0 and status.commands_rejected == 0
    assert flood_frames > 50
