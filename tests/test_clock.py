"""vinjector.clock: the discrete-event scheduler checked against times computed by hand
(integer nanoseconds: every expected time below is exact, not approximate)."""

from __future__ import annotations

import math
import threading

import pytest

from vinjector.clock import WALL, ClockError, Timer, VirtualClock, WallClock, make_clock

MS = 1_000_000     # ns


# ---- event order ----------------------------------------------------------------------------
def test_events_run_in_time_order_then_in_scheduling_order():
    clock = VirtualClock()
    ran: list[tuple[str, int]] = []

    def note(name):
        ran.append((name, clock.now_ns()))

    # scheduled out of time order, three of them at the same instant
    clock.call_at(0.003, note, "c")
    clock.call_at(0.001, note, "a1")
    clock.call_at(0.002, note, "b")
    clock.call_at(0.001, note, "a2")
    clock.call_later(0.001, note, "a3")
    clock.run_until(0.010)
    assert ran == [("a1", 1 * MS), ("a2", 1 * MS), ("a3", 1 * MS), ("b", 2 * MS), ("c", 3 * MS)]


def test_call_soon_from_an_event_runs_after_what_is_already_due_now():
    clock = VirtualClock()
    ran: list[str] = []

    def first():
        ran.append("first")
        clock.call_soon(ran.append, "soon (scheduled by first)")
        clock.call_at(0.0, ran.append, "in the past: now")

    clock.call_at(0.005, first)
    clock.call_at(0.005, ran.append, "second")
    clock.call_at(0.006, ran.append, "later")
    clock.run_until(1.0)
    assert ran == ["first", "second", "soon (scheduled by first)", "in the past: now", "later"]


def test_call_at_in_the_past_runs_now_not_back_in_time():
    clock = VirtualClock()
    clock.sleep(0.5)
    seen = []
    clock.call_at(0.1, lambda: seen.append(clock.now_ns()))
    clock.run_until(0.6)
    assert seen == [500 * MS]


# ---- periodic calls -------------------------------------------------------------------------
def test_call_every_is_exact_over_a_million_periods():
    """1 ms x 1,000,000 = exactly 1000 s: times are integer ns, no accumulated float error
    (a float sum of 0.001 a million times is off by ~1e-10 s and would not compare equal)."""
    clock = VirtualClock()
    times: list[int] = []
    clock.call_every(0.001, lambda: times.append(clock.now_ns()))
    clock.run_until(1000.0)
    assert len(times) == 1_000_001                      # 0, 1 ms, ..., 1000 s
    assert times[-1] == 1000 * 10**9
    assert times[0] == 0
    assert all(t == k * MS for k, t in zip(range(0, 1_000_001, 99_991), times[::99_991]))
    float_sum = 0.0
    for _ in range(1_000_000):
        float_sum += 0.001
    assert float_sum != 1000.0                          # what the integer times avoid


def test_call_every_10ms_100k_periods_and_a_start_time():
    clock = VirtualClock()
    times: list[int] = []
    clock.call_every(0.010, lambda: times.append(clock.now_ns()), start_s=0.25)
    clock.run_until(0.25 + 1000.0)
    assert len(times) == 100_001
    assert times[0] == 250 * MS and times[-1] == 250 * MS + 1000 * 10**9
    assert times[12345] == 250 * MS + 12345 * 10 * MS


def test_call_every_refuses_a_period_that_is_not_positive():
    clock = VirtualClock()
    for bad in (0.0, -0.01, 1e-12):    # 1e-12 s rounds to 0 ns
        with pytest.raises(ValueError, match="period"):
            clock.call_every(bad, lambda: None)


# ---- cancel ---------------------------------------------------------------------------------
def test_cancel_a_single_call_and_a_periodic_call():
    clock = VirtualClock()
    ran: list[tuple[str, int]] = []
    t1 = clock.call_at(0.002, lambda: ran.append(("once", clock.now_ns())))
    assert isinstance(t1, Timer) and t1.t_s == pytest.approx(0.002, abs=0)
    t1.cancel()
    tick = clock.call_every(0.010, lambda: ran.append(("tick", clock.now_ns())))
    clock.call_at(0.035, tick.cancel)
    clock.run_until(1.0)
    assert ran == [("tick", 0), ("tick", 10 * MS), ("tick", 20 * MS), ("tick", 30 * MS)]
    assert clock.next_event_s is None     # cancelled timers are gone


def test_a_periodic_call_can_cancel_itself():
    clock = VirtualClock()
    count = []
    timer = None

    def tick():
        count.append(clock.now_ns())
        if len(count) == 3:
            timer.cancel()

    timer = clock.call_every(0.1, tick, start_s=0.1)
    clock.run_until(10.0)
    assert count == [100 * MS, 200 * MS, 300 * MS]


# ---- run_until ------------------------------------------------------------------------------
def test_run_until_stops_before_later_events_with_time_at_t_end():
    clock = VirtualClock()
    ran = []
    clock.call_at(0.100, ran.append, "in")
    clock.call_at(0.250, ran.append, "at t_end")
    clock.call_at(0.250000001, ran.append, "one ns after")
    assert clock.run_until(0.25) is False
    assert ran == ["in", "at t_end"]
    assert clock.now_ns() == 250 * MS and clock.now_s() == 0.25
    assert clock.next_event_s == pytest.approx(0.250000001, abs=0)
    assert clock.run_until(0.1) is False          # t_end in the past: time stays
    assert clock.now_ns() == 250 * MS


def test_run_until_none_runs_until_nothing_is_scheduled_or_the_predicate_holds():
    clock = VirtualClock()
    box = []
    clock.call_at(2.0, box.append, 1)
    clock.call_at(3.0, box.append, 2)
    clock.call_at(4.0, box.append, 3)
    assert clock.run_until(None, lambda: len(box) == 2) is True
    assert clock.now_ns() == 3 * 10**9
    assert clock.run_until(None) is False
    assert box == [1, 2, 3] and clock.now_ns() == 4 * 10**9     # no jump past the last event


def test_time_s_counts_from_the_epoch():
    clock = VirtualClock(epoch_ns=1_700_000_000 * 10**9)
    clock.sleep(1.5)
    assert clock.time_ns() == 1_700_000_001_500_000_000
    assert clock.now_ns() == 1_500_000_000


# ---- wait_for and sleep ---------------------------------------------------------------------
def test_wait_for_returns_when_the_predicate_holds_at_that_event_time():
    clock = VirtualClock()
    flag = []
    clock.call_at(0.0425, flag.append, True)
    clock.call_at(0.0500, flag.append, "after")
    assert clock.wait_for(lambda: bool(flag), timeout_s=1.0) is True
    assert clock.now_ns() == 42_500_000
    assert flag == [True]                         # the later event has not run


def test_wait_for_times_out_after_exactly_the_timeout():
    clock = VirtualClock()
    clock.sleep(0.1)
    clock.call_at(0.5, lambda: None)              # events that do not make it true
    assert clock.wait_for(lambda: False, timeout_s=0.25) is False
    assert clock.now_ns() == 350 * MS
    assert clock.wait_for(lambda: True, timeout_s=10.0) is True
    assert clock.now_ns() == 350 * MS             # already true: no time passes


@pytest.mark.parametrize("seconds", [0.067, 0.534, 2.011, 9 * 1e-3, 13 * 1e-3, 3 * 0.1,
                                     0.1, 0.7, 1.1, 0.0004])
def test_sleep_advances_by_exactly_the_duration(seconds):
    """Whole nanoseconds, not one more (``seconds * 1e9`` is often a hair above the
    integer: 0.067 * 1e9 = 67000000.00000001, 9 * 1e-3 * 1e9 = 9000000.000000002)."""
    clock = VirtualClock()
    clock.sleep(0.0001)
    start = clock.now_ns()
    clock.sleep(seconds)
    assert clock.now_ns() - start == round(seconds * 1e9)
    start = clock.now_ns()
    assert clock.wait_for(lambda: False, seconds) is False
    assert clock.now_ns() - start == round(seconds * 1e9)


@pytest.mark.parametrize("at_s", [0.0, 1.0, 1e6, 3e7, 3.2e8])     # up to ~10 years
def test_tiny_sleeps_always_advance(at_s):
    """A loop of tiny sleeps ends (each advances at least one ns), at any time."""
    clock = VirtualClock()
    clock.run_until(at_s)
    start = clock.now_ns()
    clock.sleep(1e-15)
    assert clock.now_ns() == start + 1
    clock.wait_for(lambda: False, 1e-12)
    assert clock.now_ns() == start + 2
    steps = 0
    while clock.now_ns() < start + 1000:
        clock.sleep(1e-13)
        steps += 1
        assert steps <= 998
    assert steps == 998


def test_sleep_zero_and_negative_do_not_move_time():
    clock = VirtualClock()
    clock.sleep(0.3)
    for seconds in (0.0, -1.0):
        clock.sleep(seconds)
        assert clock.now_ns() == 300 * MS


def test_sleep_until():
    clock = VirtualClock()
    clock.sleep_until(1.25)
    assert clock.now_ns() == 1_250_000_000
    clock.sleep_until(0.5)                         # the past: nothing
    assert clock.now_ns() == 1_250_000_000


# ---- misuse ---------------------------------------------------------------------------------
def test_a_second_thread_cannot_drive_the_clock():
    clock = VirtualClock()
    clock.sleep(0.001)                             # this thread drives it now
    errors: list[BaseException] = []

    def other():
        try:
            clock.sleep(0.001)
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    thread = threading.Thread(target=other, name="intruder")
    thread.start()
    thread.join(10)
    assert len(errors) == 1 and isinstance(errors[0], ClockError)
    assert "intruder" in str(errors[0]) and "MainThread" in str(errors[0])
    assert clock.now_ns() == 1 * MS                # the refused sleep did not advance it
    clock.sleep(0.001)                             # the owner still can
    assert clock.now_ns() == 2 * MS


def test_an_event_must_not_wait_on_the_clock():
    clock = VirtualClock()
    for wait in (lambda: clock.sleep(0.01), lambda: clock.wait_for(lambda: True, 1.0),
                 lambda: clock.run_until(5.0), lambda: clock.sleep_until(3.0)):
        clock.call_at(clock.now_s() + 0.001, wait)
        with pytest.raises(ClockError, match="must not wait"):
            clock.run_until(clock.now_s() + 1.0)
    # still usable afterwards, and run_due from inside an event is a no-op
    hits = []
    clock.call_soon(lambda: (clock.run_due(), hits.append(clock.now_ns())))
    before = clock.now_ns()
    clock.run_due()
    assert hits == [before]


NON_FINITE = [math.nan, math.inf, -math.inf]


@pytest.mark.parametrize("value", NON_FINITE, ids=repr)
@pytest.mark.parametrize("call", ["call_at", "call_later", "call_every", "call_every_start",
                                  "run_until", "sleep", "sleep_until", "wait_for"])
def test_non_finite_times_are_refused_naming_the_value(call, value):
    clock = VirtualClock()
    clock.sleep(0.002)
    calls = {
        "call_at": lambda: clock.call_at(value, lambda: None),
        "call_later": lambda: clock.call_later(value, lambda: None),
        "call_every": lambda: clock.call_every(value, lambda: None),
        "call_every_start": lambda: clock.call_every(0.1, lambda: None, start_s=value),
        "run_until": lambda: clock.run_until(value),
        "sleep": lambda: clock.sleep(value),
        "sleep_until": lambda: clock.sleep_until(value),
        "wait_for": lambda: clock.wait_for(lambda: False, value),
    }
    with pytest.raises(ValueError, match=rf"{value!r} s is not a finite number"):
        calls[call]()
    assert clock.now_ns() == 2 * MS and clock.next_event_s is None


# ---- make_clock -----------------------------------------------------------------------------
def test_make_clock_names_and_objects():
    assert make_clock(None) is WALL and make_clock("wall") is WALL
    assert isinstance(WALL, WallClock) and WALL.virtual is False and WALL.name == "wall"
    a, b = make_clock("virtual"), make_clock("virtual")
    assert isinstance(a, VirtualClock) and a is not b and a.virtual and a.name == "virtual"
    given = VirtualClock()
    assert make_clock(given) is given
    for bad in ("Virtual", "simulated", 3):
        with pytest.raises(ValueError, match=r"clock = .* is not one of: wall, virtual"):
            make_clock(bad)


def test_wall_clock_sleeps_and_waits():
    start = WALL.now_s()
    WALL.sleep(0.02)
    assert WALL.now_s() - start >= 0.02
    assert WALL.wait_for(lambda: False, 0.03, poll_s=0.01) is False
    assert WALL.now_s() - start >= 0.05
    assert WALL.wait_for(lambda: True, 5.0) is True
    assert abs(WALL.time_ns() / 1e9 - WALL.time_s()) < 1.0
