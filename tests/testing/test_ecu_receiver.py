"""The ECU helper's receiver thread on the wall clock: a frame whose handling fails is
counted and the frames after it still arrive; a status timeout says what was seen."""

from __future__ import annotations

import can
import pytest

from vinjector.testing import EcuClient
from vinjector.wire import STATUS, Status


def test_a_failing_frame_handler_does_not_silence_later_frames():
    from vinjector.device import Device

    with Device(interface="virtual", channel="ecu-rx-fails", timing="immediate") as _device, \
            EcuClient(interface="virtual", channel="ecu-rx-fails") as ecu:
        failed = []

        status_id = ecu.codec.specs[STATUS].frame_id

        def on_frame(msg: can.Message) -> None:
            if not failed and msg.arbitration_id == status_id:
                failed.append(msg)
                raise RuntimeError("listener broke")

        ecu.on_frame = on_frame
        ecu.send_engine_state(rail_pressure_bar=800)
        assert ecu.inject(1, "MAIN", 700, timeout=10).status == Status.OK
        status = ecu.await_status(timeout=5, predicate=lambda s: s.shots_simulated == 1)
        assert status.shots_simulated == 1
        assert len(failed) == 1
        assert len(ecu.rx_errors) == 1 and "RuntimeError: listener broke" in ecu.rx_errors[0]


def test_a_status_timeout_says_what_was_received():
    with EcuClient(interface="virtual", channel="ecu-no-device") as ecu:
        with pytest.raises(TimeoutError, match=r"no matching VINJ_Status within 0.05 s "
                                               r"\(no status pair received at all; "
                                               r"0 frames received\)"):
            ecu.await_status(timeout=0.05)

    from vinjector.device import Device

    with Device(interface="virtual", channel="ecu-status-says", timing="immediate") as _device, \
            EcuClient(interface="virtual", channel="ecu-status-says") as ecu:
        ecu.await_status(timeout=5)
        with pytest.raises(TimeoutError, match=r"status pairs received, the last [0-9.]+ s "
                                               r"ago with ShotsSimulated = 0"):
            ecu.await_status(timeout=0.3, predicate=lambda s: s.shots_simulated > 5)
