"""Frames on the device's own IDs (``vinjector.device.own_ids``): its echo told from a
second device's frame, and the second-device episodes, with no thread, bus or clock."""

from __future__ import annotations

import pytest

from vinjector.device.own_ids import SECOND_DEVICE_HOLD_S, EchoWindow, SecondDeviceWatch
from vinjector.wire import RESULT, Codec

CODEC = Codec()
RESULT_ID = CODEC.frame_id(RESULT)


def test_each_frame_sent_explains_one_echo():
    echo = EchoWindow()
    echo.sent(RESULT_ID, b"\x01" * 8)
    echo.sent(RESULT_ID, b"\x01" * 8)
    assert echo.take(RESULT_ID, b"\x01" * 8)
    assert echo.take(RESULT_ID, b"\x01" * 8)
    assert not echo.take(RESULT_ID, b"\x01" * 8)      # a third: not ours
    assert not echo.take(RESULT_ID + 1, b"\x02" * 8)


def test_the_window_forgets_the_oldest():
    echo = EchoWindow(size=3)
    for i in range(4):
        echo.sent(RESULT_ID, bytes([i]) * 8)
    assert not echo.take(RESULT_ID, bytes([0]) * 8)   # pushed out
    assert all(echo.take(RESULT_ID, bytes([i]) * 8) for i in (1, 2, 3))


def test_the_window_counts_frames_sent_echoed_or_not():
    echo = EchoWindow(size=2)
    echo.sent(RESULT_ID, b"a")
    assert echo.take(RESULT_ID, b"a")
    echo.sent(RESULT_ID, b"b")
    echo.sent(RESULT_ID, b"c")                       # "a" leaves the window: no effect
    assert echo.take(RESULT_ID, b"b") and echo.take(RESULT_ID, b"c")
    assert not echo.take(RESULT_ID, b"a")


def test_a_window_of_nothing_is_refused():
    with pytest.raises(ValueError, match="size = 0"):
        EchoWindow(size=0)


def test_a_second_device_episode_is_reported_once_per_hold():
    watch = SecondDeviceWatch(CODEC)
    assert not watch.active(0.0)
    text = watch.heard(RESULT_ID, bytes.fromhex("aabb"), 10.0)
    assert "VINJ_InjectionResult frame (ID 0x180, data aabb)" in text
    assert watch.active(10.0 + SECOND_DEVICE_HOLD_S)
    assert watch.heard(RESULT_ID, b"\x00", 11.0) is None          # the same episode
    assert watch.heard(RESULT_ID, b"\x00", 11.0 + SECOND_DEVICE_HOLD_S) is None
    assert watch.count == 3
    assert not watch.active(11.0 + 2 * SECOND_DEVICE_HOLD_S + 0.001)
    assert watch.heard(RESULT_ID, b"\x00", 20.0) is not None      # a new one
    assert watch.count == 4 and watch.last_s == 20.0


def test_the_hold_is_given():
    watch = SecondDeviceWatch(CODEC, hold_s=0.5)
    watch.heard(RESULT_ID, b"", 1.0)
    assert watch.active(1.5) and not watch.active(1.6)
    with pytest.raises(ValueError, match="hold_s = -1"):
        SecondDeviceWatch(CODEC, hold_s=-1)
