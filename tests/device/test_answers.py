"""The device's answers as bytes and records (``vinjector.device.answers``), decoded with
the codec: no thread, no bus, no clock."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from vinjector.device.answers import DeviceStats, ResultFrames, status_record, status_signals
from vinjector.wire import RESULT, RESULT2, STATUS, STATUS2, STATUS3, Codec, DeviceState
from vinjector.wire import Status

CODEC = Codec()


def shot(quantity_mg=9.754, hydraulic_delay_s=312.6e-6, injection_duration_s=701.2e-6):
    return SimpleNamespace(quantity_mg=quantity_mg, hydraulic_delay_s=hydraulic_delay_s,
                           injection_duration_s=injection_duration_s,
                           to_dict=lambda: {"quantity_mg": quantity_mg})


@pytest.fixture
def frames() -> ResultFrames:
    return ResultFrames(CODEC)


def decode_pair(pair):
    return CODEC.decode(RESULT, pair[0]), CODEC.decode(RESULT2, pair[1])


def test_a_shot_is_packed_with_the_dbc_scaling_and_the_echoed_fields(frames):
    pair = frames.pack(3, 7, 2, 2, 11, Status.OK, shot())
    r1, r2 = decode_pair(pair)          # CRCs good, counters as given
    assert (r1["Counter"], r2["Counter"]) == (3, 7)
    for r in (r1, r2):
        assert (r["Cylinder"], r["PulseType"], r["CmdCounter"], r["Status"]) == (
            2, "MAIN", 11, "OK")
    assert r1["Quantity"] == pytest.approx(9.75)
    assert r1["HydraulicDelay"] == 313
    assert r2["InjectionDuration"] == 701


def test_no_shot_is_quantity_0_and_not_injected(frames):
    r1, r2 = decode_pair(frames.pack(0, 0, 4, 0, 14, Status.BAD_CRC, None))
    assert r1["Status"] == r2["Status"] == "BAD_CRC"
    assert r1["Quantity"] == 0
    assert r1["HydraulicDelay"] == r2["InjectionDuration"] == "NOT_INJECTED"


def test_a_needle_that_never_opened_sends_its_times_not_injected(frames):
    r1, r2 = decode_pair(frames.pack(0, 0, 1, 2, 0, Status.INJECTOR_FAULT,
                                     shot(0.0, None, None)))
    assert r1["HydraulicDelay"] == r2["InjectionDuration"] == "NOT_INJECTED"
    assert r1["Status"] == "INJECTOR_FAULT"


def test_raw_fields_of_a_bad_command_are_masked_to_their_bits(frames):
    # a rejected frame echoes what it had, even values outside the contract
    r1, _ = decode_pair(frames.pack(0, 0, 0x1F, 0x13, 0x2E, Status.OUT_OF_RANGE))
    assert (r1["Cylinder"], r1["PulseType"], r1["CmdCounter"]) == (15, "POST1", 14)


def test_a_rejection_from_the_memo_is_the_pair_packed_afresh(frames, monkeypatch):
    """Rejections (no shot) are answered from a memo of packed pairs: each is, byte for byte,
    what packing it anew gives and says what was asked; the memo stays within its bound."""
    import itertools

    from vinjector.device import answers

    monkeypatch.setattr(answers, "REJECTION_MEMO_SIZE", 50)
    # every field varied on its own (values beyond 4 bits too), twice over: a pair kept for
    # other values of any one field would be answered for this one
    asked = list(itertools.product((0, 1), (0, 14), (1, 2, 17), (0, 2, 18), (3, 4, 19),
                                   (Status.OVERLOAD, Status.BAD_CRC)))
    for args in asked + asked[::-1] + asked[:40] * 2:
        pair = frames.pack(*args)
        assert pair == ResultFrames(CODEC).pack(*args)     # a fresh one has nothing kept
        r1, r2 = decode_pair(pair)
        counter, counter2, cylinder, pulse, cmd_counter, status = args
        assert (r1["Counter"], r2["Counter"]) == (counter, counter2)
        for r in (r1, r2):
            assert (r["Cylinder"], r["CmdCounter"], r["Status"]) == (
                cylinder & 0xF, cmd_counter & 0xF, status.name)
        assert len(frames._rejections) <= 50
    assert frames._rejections       # it was used


def test_the_record_is_what_was_sent(frames):
    record = frames.record(2, 2, 11, Status.OK, shot(), "", 5_000, 4_000, 250e-6)
    assert record["quantity_mg"] == 9.75                  # as sent, not as computed
    assert record["hydraulic_delay_us"] == 313.0
    assert record["injection_duration_us"] == 701.0
    assert (record["pulse_type"], record["status"]) == ("MAIN", "OK")
    assert (record["time_ns"], record["rx_time_ns"]) == (5_000, 4_000)
    assert record["latency_us"] == pytest.approx(250.0)
    assert record["shot"] == {"quantity_mg": 9.754}
    none = frames.record(1, 9, 0, Status.OVERLOAD, None, "queue full", 1, 0, -1e-6)
    assert none["hydraulic_delay_us"] is none["injection_duration_us"] is None
    assert none["pulse_type"] == 9 and none["shot"] is None       # no name: raw
    assert none["latency_us"] == 0.0 and none["reason"] == "queue full"


def test_status_signals_saturate_and_encode():
    stats = DeviceStats(shots_simulated=1 << 30, commands_rejected=5, overruns=70_000,
                        worst_latency_s=0.0123, frames_ignored=2, frames_lost=3,
                        rx_errors=1, foreign_frames=300)
    signals = status_signals(stats, DeviceState.SECOND_DEVICE, "immediate")
    s1, s2, s3 = signals
    assert s1 == {"DeviceState": 4, "ShotsSimulated": (1 << 24) - 1, "CommandsRejected": 5}
    assert s2 == {"TimingMode": 1, "Overruns": 65535, "WorstLatency": 12300,
                  "FramesIgnored": 2}
    assert s3 == {"FramesLost": 3, "RxErrors": 1, "ForeignFrames": 255}
    for name, values in ((STATUS, s1), (STATUS2, s2), (STATUS3, s3)):
        CODEC.encode(name, values, 0)                     # every value within the DBC's
    record = status_record(42, signals, DeviceState.SECOND_DEVICE, "immediate")
    assert record["time_ns"] == 42
    assert record["DeviceState"] == "SECOND_DEVICE" and record["TimingMode"] == "IMMEDIATE"
    assert record["ShotsSimulated"] == (1 << 24) - 1 and record["ForeignFrames"] == 255


def test_a_negative_worst_latency_is_sent_as_0_and_realtime_as_0():
    s1, s2, _ = status_signals(DeviceStats(worst_latency_s=-1e-3), DeviceState.READY,
                               "realtime")
    assert s2["WorstLatency"] == 0 and s2["TimingMode"] == 0
    assert s1["DeviceState"] == int(DeviceState.READY)
