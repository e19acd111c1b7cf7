"""The admission rules, frame by frame: every row of the README's answers table that a
frame decides (OK, OUT_OF_RANGE, UNKNOWN_VALUE, BAD_CRC, BAD_COUNTER, BAD_LENGTH, BAD_FRAME,
NO_RAIL_PRESSURE, OVERLOAD), with no thread, bus or clock."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from vinjector.bus import FD, REMOTE
from vinjector.device.admission import (CommandAdmission, ReceiverLag, ReceptionTimes,
                                        check_frame, queue_problem)
from vinjector.wire import ENGINE_STATE, INJECTION_CMD, Codec, CounterChecker, Status

CODEC = Codec()
CMD_ID = CODEC.frame_id(INJECTION_CMD)
RANGE_PA = (100e5, 2500e5)
ENGINE = SimpleNamespace(rail_pressure_pa=800e5)


def command(counter=0, cylinder=1, pulse="MAIN", et=500, sd=0, **kw) -> bytes:
    return CODEC.encode(INJECTION_CMD, {"Cylinder": cylinder, "PulseType": pulse,
                                        "EnergizingTime": et, "StartDelay": sd}, counter, **kw)


def frame(data: bytes, flags: int = 0) -> tuple:
    return (CMD_ID, data, flags, 0.0, None)


@pytest.fixture
def admission() -> CommandAdmission:
    return CommandAdmission(CODEC, injector_count=4, rail_pressure_range_pa=RANGE_PA)


def test_a_good_command_is_accepted_with_its_values(admission):
    a = admission.admit(frame(command(0, 3, "PILOT1", 250, 1200)), ENGINE)
    assert a.problem is None
    cyl, pulse, et_us, sd_us = a.values
    assert (cyl, et_us, sd_us) == (3, 250, 1200)
    assert a.echo[:3] == (3, pulse, 0)


@pytest.mark.parametrize("signals, status, words", [
    ({"et": 25000}, Status.OUT_OF_RANGE, "EnergizingTime"),
    ({"cylinder": 6}, Status.OUT_OF_RANGE, "the device has 4 injectors"),
    ({"pulse": 14}, Status.UNKNOWN_VALUE, "PulseType"),
])
def test_values_outside_the_contract(admission, signals, status, words):
    a = admission.admit(frame(command(0, check=False, **signals)), ENGINE)
    assert a.problem is not None and a.problem[0] == status, a.problem
    assert words in a.problem[1]


def test_e2e_checks(admission):
    bad_crc = bytearray(command(0))
    bad_crc[0] ^= 0x5A
    assert admission.admit(frame(bytes(bad_crc)), ENGINE).problem[0] == Status.BAD_CRC
    # a spoilt frame does not use up the counter: 0 is still next
    assert admission.admit(frame(command(0)), ENGINE).problem is None
    jump = admission.admit(frame(command(5)), ENGINE).problem
    assert jump[0] == Status.BAD_COUNTER and "Counter = 5 after 0" in jump[1]
    assert "the allowed value is 1" in jump[1]


def test_a_short_frame_is_bad_length_with_the_fields_it_has(admission):
    data = command(0, 2, "MAIN", 700)[:5]
    a = admission.admit(frame(data), ENGINE)
    assert a.problem[0] == Status.BAD_LENGTH and "DLC 5" in a.problem[1]
    assert a.echo[0] == 2 and a.values is None


@pytest.mark.parametrize("flags, words", [(REMOTE, "remote frame"), (FD, "CAN FD")])
def test_remote_and_fd_frames_are_bad_frames(admission, flags, words):
    a = admission.admit(frame(command(0), flags), ENGINE)
    assert a.problem[0] == Status.BAD_FRAME and words in a.problem[1]


@pytest.mark.parametrize("engine, status, words", [
    (None, Status.NO_RAIL_PRESSURE, "no valid ECU_EngineState"),
    (SimpleNamespace(rail_pressure_pa=50e5), Status.NO_RAIL_PRESSURE, "below"),
    (SimpleNamespace(rail_pressure_pa=3000e5), Status.OUT_OF_RANGE, "above"),
])
def test_rail_pressure(admission, engine, status, words):
    a = admission.admit(frame(command(0)), engine)
    assert a.problem[0] == status and words in a.problem[1]
    assert a.values is not None            # decoded: the answer echoes its fields


def test_unanswered_frames_have_the_same_checks():
    checker = CounterChecker()
    data = CODEC.encode(ENGINE_STATE, {"RailPressure": 800, "EngineSpeed": 900,
                                       "FuelTemperature": "NOT_AVAILABLE",
                                       "SupplyVoltage": "DEFAULT"}, 0)
    fid = CODEC.frame_id(ENGINE_STATE)
    assert check_frame(CODEC, checker, (fid, data, 0, 0.0, None), ENGINE_STATE) is None
    again = check_frame(CODEC, checker, (fid, data, 0, 0.0, None), ENGINE_STATE)
    assert again[0] == Status.BAD_COUNTER
    assert check_frame(CODEC, checker, (fid, data[:4], 0, 0.0, None),
                       ENGINE_STATE)[0] == Status.BAD_LENGTH


LIMITS = dict(queue_limit=128, queue_wait_s=0.1, max_in_flight=4096)


@pytest.mark.parametrize("state, words", [
    (dict(accepting=False, waiting=0, wait_s=0.0, in_flight=0), "device stopping"),
    (dict(accepting=True, waiting=128, wait_s=0.0, in_flight=0), "the allowed queue is 128"),
    (dict(accepting=True, waiting=10, wait_s=0.1001, in_flight=0), "the allowed wait is 100 ms"),
    (dict(accepting=True, waiting=0, wait_s=0.0, in_flight=4096), "the allowed number is 4096"),
    # the receiver persistently behind (ReceiverLag), one command queued
    (dict(accepting=True, waiting=1, wait_s=0.027, in_flight=0, behind_s=0.026),
     "read 26 ms after its reception with 1 commands waiting for simulation: the receiver "
     "has been behind the bus for 100 ms or more"),
])
def test_overload(state, words):
    problem = queue_problem(**state, **LIMITS)
    assert problem[0] == Status.OVERLOAD and words in problem[1]
    # unexplained (nothing logs or records the reason): the same decision
    quiet = queue_problem(**state, **LIMITS, explain=False)
    assert quiet[0] == Status.OVERLOAD and (quiet[1] == "" or quiet[1] == problem[1])


def test_room_in_the_queue_is_no_problem():
    assert queue_problem(accepting=True, waiting=127, wait_s=0.1, in_flight=4095,
                         **LIMITS) is None


def test_a_lagging_receiver_sheds_only_what_is_queued_behind():
    """With nothing queued there is no simulation to shed: the command is taken."""
    assert queue_problem(accepting=True, waiting=0, wait_s=0.09, in_flight=0, behind_s=0.09,
                         **LIMITS) is None


def test_receiver_lag_is_a_standing_backlog_not_a_freeze():
    """Lagging beyond 25 ms (a quarter of 100) for 100 ms counts; a freeze that the
    receiver works off within a few reads does not."""
    lag = ReceiverLag.for_wait(0.1)
    assert (lag.limit_s, lag.hold_s) == (0.025, 0.1)
    # a 60 ms freeze: the reads after it are late, then on time again within 5 ms
    assert [lag.behind(late, t) for late, t in
            [(0.060, 1.000), (0.040, 1.002), (0.020, 1.005), (0.001, 1.006)]] == [False] * 4
    # a standing backlog: late on every read from t = 2.0 s
    reads = [(0.030 + 0.001 * k, 2.0 + 0.01 * k) for k in range(15)]
    answers = [lag.behind(late, t) for late, t in reads]
    assert answers == [False] * 10 + [True] * 5         # from 100 ms on (t = 2.10 s)
    assert lag.behind(0.025, 2.2) is False               # caught up: it starts again
    assert lag.behind(0.030, 2.21) is False


# ---- reception times: where the allowed wait begins ----------------------------------------
WALL = 1_800_000_000.0      # epoch seconds "now" on the wall clock


def test_a_recent_timestamp_dates_the_reception_back_by_its_age():
    times = ReceptionTimes()
    # read at device time 10.0 s, stamped 30 ms before the wall clock's now
    assert times.of(WALL - 0.030, 10.0, WALL) == pytest.approx(9.970, abs=1e-6)


@pytest.mark.parametrize("timestamp,why", [
    (WALL - 1.5, "older than the trusted 1 s: another time base (a replay, a hardware clock)"),
    (WALL + 0.5, "in the future by more than 1 ms: another time base"),
    (0.0, "no timestamp"),
    (None, "no timestamp"),
])
def test_an_untrusted_timestamp_gives_the_moment_of_reading(timestamp, why):
    assert ReceptionTimes().of(timestamp, 10.0, WALL) == 10.0, why


def test_virtual_time_ignores_timestamps():
    assert ReceptionTimes().of(WALL - 0.030, 10.0, None) == 10.0


def test_a_timestamp_within_a_millisecond_ahead_counts_as_now():
    assert ReceptionTimes().of(WALL + 0.0005, 10.0, WALL) == 10.0


def test_reception_times_never_go_back():
    times = ReceptionTimes()
    assert times.of(WALL - 0.010, 10.0, WALL) == pytest.approx(9.990)
    # the next frame read later, but stamped earlier still: it cannot precede the first
    assert times.of(WALL - 0.500, 10.001, WALL + 0.001) == pytest.approx(9.990)
    # nor can a frame precede the device's start
    assert ReceptionTimes(not_before_s=0.0).of(WALL - 0.5, 0.2, WALL) == 0.0
