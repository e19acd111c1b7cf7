"""The clock a run's device, ECU side and log share: the wall clock, or virtual time.

``WallClock`` is time as the host keeps it (``time.perf_counter`` for durations,
``time.time`` for timestamps): the only choice on a real bus. ``VirtualClock`` is simulated
time for everything in one process: a discrete-event scheduler whose time jumps from one
scheduled event to the next (frames delivered, results due, the status and engine-state
cycles, a scenario's waits and deadlines). Nothing in a virtual run waits on the wall clock
and nothing depends on thread scheduling, so one run with one seed is one sequence of
events, on any machine at any load, and usually faster than real time.

Virtual time advances only while someone waits on it (``sleep``, ``wait_for``: an
``EcuClient`` awaiting a result, a scenario step, ``bus.recv`` on a ``VirtualTimeBus``),
always on the one thread that drives it. Both clocks offer the same calls:

- ``now_s()``: seconds on the clock's monotonic time base;
- ``time_s()`` / ``time_ns()``: timestamps (Unix time; virtual time counts from
  ``epoch_ns``, by default 0, so a virtual log starts at 1970-01-01T00:00:00 = run start);
- ``sleep(seconds)``, ``wait_for(predicate, timeout_s, cv=None)``;
- ``call_at(t_s, fn, *args)``, ``call_every(period_s, fn, start_s=None)`` (virtual only:
  on the wall clock the device and the ECU side keep their own threads).
"""

from __future__ import annotations

import heapq
import itertools
import math
import threading
import time
from typing import Any, Callable

CLOCKS = ("wall", "virtual")


class ClockError(RuntimeError):
    """Virtual time used the wrong way (from a second thread, or waiting inside one of
    its own events)."""


class WallClock:
    """The host's clock (what every run on a real bus uses)."""

    name = "wall"
    virtual = False

    def now_s(self) -> float:
        return time.perf_counter()

    def time_s(self) -> float:
        return time.time()

    def time_ns(self) -> int:
        return time.time_ns()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)

    def sleep_until(self, t_s: float) -> None:
        """Sleep until ``now_s()`` reaches ``t_s`` (plain sleeps, no spinning: a device
        may share this process and its GIL)."""
        while True:
            delay = t_s - time.perf_counter()
            if delay <= 0:
                return
            time.sleep(delay)

    def wait_for(self, predicate: Callable[[], Any], timeout_s: float,
                 cv: threading.Condition | None = None, poll_s: float = 0.05) -> bool:
        """Wait until ``predicate()`` is true (True) or ``timeout_s`` passed (False). With
        ``cv`` (which the caller holds) the predicate is checked whenever ``cv`` is
        notified; without, every ``poll_s``."""
        if cv is not None:
            return bool(cv.wait_for(predicate, timeout_s))
        deadline = time.perf_counter() + timeout_s
        while not predicate():
            left = deadline - time.perf_counter()
            if left <= 0:
                return False
            time.sleep(min(left, poll_s))
        return True

    def __repr__(self) -> str:
        return "WallClock()"


class Timer:
    """A scheduled call of a ``VirtualClock``; ``cancel()`` takes it back."""

    __slots__ = ("t_ns", "seq", "fn", "args", "period_ns", "cancelled")

    def __init__(self, t_ns: int, seq: int, fn: Callable[..., Any], args: tuple,
                 period_ns: int = 0) -> None:
        self.t_ns, self.seq, self.fn, self.args = t_ns, seq, fn, args
        self.period_ns = period_ns
        self.cancelled = False

    def cancel(self) -> None:
        self.cancelled = True

    @property
    def t_s(self) -> float:
        return self.t_ns / 1e9

    def __lt__(self, other: "Timer") -> bool:
        return (self.t_ns, self.seq) < (other.t_ns, other.seq)


class VirtualClock:
    """Simulated time: a discrete-event scheduler on integer nanoseconds.

    Events at the same time run in the order they were scheduled. Time is advanced by
    whoever waits (``sleep``, ``wait_for``, ``run_until``) on the one thread that drives
    the clock (the first one that waits); an event must not wait itself."""

    name = "virtual"
    virtual = True

    def __init__(self, epoch_ns: int = 0) -> None:
        self.epoch_ns = int(epoch_ns)
        self.wall_start_ns = time.time_ns()
        """The wall-clock time the clock was made (for the log's metadata)."""
        self._now_ns = 0
        # (t_ns, seq, timer): compared as tuples, in C (seq is unique)
        self._heap: list[tuple[int, int, Timer]] = []
        self._seq = itertools.count()
        self._owner: threading.Thread | None = None
        self._in_event = False
        self.events_run = 0
        self.channels: dict[Any, list[Any]] = {}
        """The ``VirtualTimeBus`` endpoints on this clock, per channel."""

    # ---- reading ------------------------------------------------------------------------
    def now_s(self) -> float:
        return self._now_ns / 1e9

    def now_ns(self) -> int:
        return self._now_ns

    def time_s(self) -> float:
        return (self.epoch_ns + self._now_ns) / 1e9

    def time_ns(self) -> int:
        return self.epoch_ns + self._now_ns

    @staticmethod
    def _finite(t_s: float) -> float:
        if not math.isfinite(t_s):
            raise ValueError(f"virtual time {t_s!r} s is not a finite number")
        return t_s

    @classmethod
    def _ns(cls, t_s: float) -> int:
        return int(round(cls._finite(t_s) * 1e9))

    @classmethod
    def _wait_ns(cls, seconds: float) -> int:
        # a wait in whole ns: up, unless within 1e-3 ns of one (float noise: 0.067 s is
        # 67000000.00000001 ns), and at least 1 ns when > 0 (a wait always ends)
        s = cls._finite(float(seconds))
        return max(1, math.ceil(s * 1e9 - 1e-3)) if s > 0 else 0

    # ---- scheduling ---------------------------------------------------------------------
    def call_at(self, t_s: float, fn: Callable[..., Any], *args: Any) -> Timer:
        """Call ``fn(*args)`` at time ``t_s`` (now if that has passed)."""
        # (_ns inline: the device schedules two calls per command)
        t_ns = int(round(t_s * 1e9)) if math.isfinite(t_s) else self._ns(t_s)
        if t_ns < self._now_ns:
            t_ns = self._now_ns
        seq = next(self._seq)
        timer = Timer(t_ns, seq, fn, args)
        heapq.heappush(self._heap, (t_ns, seq, timer))
        return timer

    def call_soon(self, fn: Callable[..., Any], *args: Any) -> Timer:
        """Call ``fn(*args)`` now, after the events already due now."""
        t_ns, seq = self._now_ns, next(self._seq)
        timer = Timer(t_ns, seq, fn, args)
        heapq.heappush(self._heap, (t_ns, seq, timer))
        return timer

    def call_later(self, delay_s: float, fn: Callable[..., Any], *args: Any) -> Timer:
        timer = Timer(self._now_ns + max(0, self._ns(delay_s)), next(self._seq), fn, args)
        heapq.heappush(self._heap, (timer.t_ns, timer.seq, timer))
        return timer

    def call_every(self, period_s: float, fn: Callable[[], Any],
                   start_s: float | None = None) -> Timer:
        """Call ``fn()`` at ``start_s`` (default: now) and every ``period_s`` after, until
        the returned timer is cancelled (the times are exact multiples: no drift)."""
        period_ns = self._ns(period_s)
        if period_ns <= 0:
            raise ValueError(f"period {period_s!r} s is not > 0")
        start = self._now_ns if start_s is None else max(self._now_ns, self._ns(start_s))
        timer = Timer(start, next(self._seq), fn, (), period_ns)
        heapq.heappush(self._heap, (timer.t_ns, timer.seq, timer))
        return timer

    @property
    def next_event_s(self) -> float | None:
        """Time of the next scheduled event (None: nothing is scheduled)."""
        self._drop_cancelled()
        return self._heap[0][2].t_s if self._heap else None

    def _drop_cancelled(self) -> None:
        heap = self._heap
        while heap and heap[0][2].cancelled:
            heapq.heappop(heap)

    # ---- running ------------------------------------------------------------------------
    def _enter(self) -> None:
        me = threading.current_thread()
        owner = self._owner
        if owner is not me:          # (the owner waiting again, every wait: nothing to do)
            if owner is None or not owner.is_alive():
                self._owner = me
            else:
                raise ClockError(f"virtual time is driven by thread {owner.name!r}; "
                                 f"thread {me.name!r} cannot wait on it (a virtual run is "
                                 "one thread: no Notifier or thread of its own may receive)")
        if self._in_event:
            raise ClockError("a virtual-time event must not wait on the clock (it would "
                             "nest one run inside another): schedule a call instead")

    def run_until(self, t_end_s: float | None,
                  predicate: Callable[[], Any] | None = None) -> bool:
        """Run events in order until ``predicate()`` holds (True) or the next event lies
        after ``t_end_s`` (time is then ``t_end_s``, False). ``t_end_s`` None: until the
        predicate holds or nothing is scheduled any more."""
        self._enter()
        end_ns = (None if t_end_s is None
                  else max(self._now_ns, math.ceil(self._finite(t_end_s) * 1e9 - 1e-3)))
        return self._run(end_ns, predicate)

    def _run(self, end_ns: int | None, predicate: Callable[[], Any] | None) -> bool:
        heap = self._heap
        heappop, heappush = heapq.heappop, heapq.heappush
        last_ns = end_ns if end_ns is not None else math.inf
        while True:
            if predicate is not None and predicate():
                return True
            while heap and heap[0][2].cancelled:
                heappop(heap)
            if not heap or heap[0][0] > last_ns:
                break
            t_ns, _seq, timer = heappop(heap)
            self._now_ns = t_ns
            if timer.period_ns:
                timer.t_ns += timer.period_ns
                timer.seq = next(self._seq)
                heappush(heap, (timer.t_ns, timer.seq, timer))
            self._in_event = True
            try:
                timer.fn(*timer.args)
            finally:
                self._in_event = False
            self.events_run += 1
        if end_ns is not None:
            self._now_ns = end_ns
        return bool(predicate()) if predicate is not None else False

    def run_due(self) -> None:
        """Run the events due now (frames sent at this instant reach their receivers);
        nothing when called from inside an event."""
        if not self._in_event:
            self.run_until(self.now_s())

    def sleep(self, seconds: float) -> None:
        # the end in integer ns (not via float seconds: at 1e7 s a float no longer
        # resolves 1 ns, and a tiny sleep would not advance)
        self._enter()
        self._run(self._now_ns + self._wait_ns(seconds), None)

    def sleep_until(self, t_s: float) -> None:
        self.run_until(self._finite(t_s))

    def wait_for(self, predicate: Callable[[], Any], timeout_s: float,
                 cv: Any = None, poll_s: float = 0.0) -> bool:
        """Run events until ``predicate()`` holds (True) or ``timeout_s`` of virtual time
        passed (False). ``cv`` and ``poll_s`` are for the wall clock and ignored."""
        self._enter()
        return self._run(self._now_ns + self._wait_ns(timeout_s), predicate)

    def __repr__(self) -> str:
        return f"VirtualClock(now={self.now_s():.6f} s, {len(self._heap)} scheduled)"


class WallScheduler:
    """Timers on the wall clock (``time.perf_counter`` seconds), run by one thread of its
    own: the same ``call_at``/``call_every``/``Timer.cancel`` as ``VirtualClock``, so the
    device schedules its answers and its status cycle one way on either clock. Safe to call
    from any thread; a callback that raises is logged, the thread goes on. A periodic timer
    that fell behind (a stalled host) skips to now instead of firing a burst."""

    def __init__(self, name: str = "vinjector-timer",
                 on_start: Callable[[], Any] | None = None) -> None:
        self._heap: list[Timer] = []
        self._seq = itertools.count()
        self._cv = threading.Condition()
        self._stopped = False
        self._on_start = on_start
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> "WallScheduler":
        self._thread.start()
        return self

    def call_at(self, t_s: float, fn: Callable[..., Any], *args: Any) -> Timer:
        timer = Timer(int(t_s * 1e9), next(self._seq), fn, args)
        with self._cv:
            heapq.heappush(self._heap, timer)
            if self._heap[0] is timer:
                self._cv.notify()
        return timer

    def call_every(self, period_s: float, fn: Callable[[], Any],
                   start_s: float | None = None) -> Timer:
        if not period_s > 0:
            raise ValueError(f"period {period_s!r} s is not > 0")
        start = time.perf_counter() if start_s is None else start_s
        timer = Timer(int(start * 1e9), next(self._seq), fn, (), int(period_s * 1e9))
        with self._cv:
            heapq.heappush(self._heap, timer)
            self._cv.notify()
        return timer

    def stop(self, timeout: float | None = None) -> None:
        """End the thread; timers not yet run stay unrun (the caller flushes its own)."""
        with self._cv:
            self._stopped = True
            self._cv.notify()
        if self._thread.is_alive():
            self._thread.join(timeout)

    def _run(self) -> None:
        import logging

        log = logging.getLogger("vinjector.clock")
        if self._on_start is not None:
            self._on_start()
        heap, cv = self._heap, self._cv
        while True:
            with cv:
                while True:
                    if self._stopped:
                        return
                    while heap and heap[0].cancelled:
                        heapq.heappop(heap)
                    now_ns = time.perf_counter_ns()
                    if heap and heap[0].t_ns <= now_ns:
                        timer = heapq.heappop(heap)
                        if timer.period_ns:
                            timer.t_ns = max(timer.t_ns + timer.period_ns, now_ns)
                            timer.seq = next(self._seq)
                            heapq.heappush(heap, timer)
                        break
                    cv.wait(None if not heap else (heap[0].t_ns - now_ns) / 1e9)
            try:
                timer.fn(*timer.args)
            except Exception:  # noqa: BLE001 - the timer thread must not die
                log.exception("timer callback %r failed", timer.fn)


def make_clock(clock: "str | WallClock | VirtualClock | None") -> "WallClock | VirtualClock":
    """A clock from a name (``"wall"``, ``"virtual"``) or a clock object (None: wall)."""
    if clock is None or clock == "wall":
        return WALL
    if clock == "virtual":
        return VirtualClock()
    if isinstance(clock, (WallClock, VirtualClock)):
        return clock
    raise ValueError(f"clock = {clock!r} is not one of: {', '.join(CLOCKS)} (or a clock object)")


WALL = WallClock()
