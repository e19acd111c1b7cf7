"""The device's time-driven parts that are not threads: the calls it schedules on its
clock and, in virtual time, the modelled service of each worker. No threads, no bus; the
scheduler and the times are passed in.

``PendingCalls`` schedules a call at a device time on the device's scheduler (a
``vinjector.clock.VirtualClock`` or ``WallScheduler``: realtime answers at their due time,
virtual-time completions) and keeps it until it ran, so that stopping can run everything
still pending at once, in its order (``flush``). ``VirtualService`` is the virtual clock's
model of a worker: one command at a time, each occupying it ``service_time_s``
(``SERVICE_TIME_S`` by default), so a flood overloads the device the same way on every run.
``tests/device/test_service.py`` drives both with a ``VirtualClock``.
"""

from __future__ import annotations

import itertools
from typing import Any, Callable

# Simulated time one command occupies the device in virtual time (its receive, simulation
# and answer): what benchmarks/bench_device.py measured as the device's CPU per command on
# the passenger-car preset (see the README). Simulation costs no virtual time, so this is
# what makes a flood overload the device the same way on every run.
SERVICE_TIME_S = 400e-6


class PendingCalls:
    """Calls at device times (seconds since ``t0_s`` on ``scheduler``'s time base), each
    run at most once: by the scheduler when due, or by ``flush``."""

    def __init__(self, scheduler: Any, t0_s: float) -> None:
        self.scheduler = scheduler
        self.t0_s = float(t0_s)
        self._timers: dict[int, tuple[Any, Callable[..., Any], tuple]] = {}
        self._keys = itertools.count()

    def __len__(self) -> int:
        return len(self._timers)

    def schedule(self, device_time_s: float, fn: Callable[..., Any], *args: Any) -> None:
        """Call ``fn(*args)`` at device time ``device_time_s``."""
        key = next(self._keys)
        self._timers[key] = (self.scheduler.call_at(self.t0_s + device_time_s, self._run, key),
                             fn, args)

    def _run(self, key: int) -> None:
        entry = self._timers.pop(key, None)
        if entry is not None:           # (None: flush ran it already)
            entry[1](*entry[2])

    def flush(self) -> None:
        """Run what is pending now, in its order (stopping), including what that schedules
        in turn; their timers are cancelled."""
        timers = self._timers
        while timers:
            # (sorted once per pass: a min() per timer made stopping quadratic, 15 s for
            # 4000 pending)
            for key in sorted(timers, key=lambda k: timers[k][0]):
                entry = timers.pop(key, None)
                if entry is None:
                    continue
                timer, fn, args = entry
                timer.cancel()
                fn(*args)


class VirtualService:
    """The modelled server of each of ``workers`` workers on a virtual clock: the command
    in service is its queue's head, the rest wait; each takes ``service_time_s``. Times in
    integer ns of the clock, so the bounds are exact."""

    def __init__(self, workers: int, service_time_s: float = SERVICE_TIME_S) -> None:
        if not 0.0 <= service_time_s <= 1.0:
            raise ValueError(f"service_time_s = {service_time_s} is outside 0..1 s")
        self.service_time_s = float(service_time_s)
        self._service_ns = round(self.service_time_s * 1e9)
        self.free_at_ns = [0] * int(workers)

    def wait_s(self, w: int, now_ns: int) -> float:
        """How long a command arriving at ``now_ns`` waits for worker ``w``."""
        return max(0, self.free_at_ns[w] - now_ns) / 1e9

    def book(self, w: int, now_ns: int) -> int:
        """A command arriving at ``now_ns`` joins worker ``w``: the time (ns) its service
        ends."""
        done_ns = max(now_ns, self.free_at_ns[w]) + self._service_ns
        self.free_at_ns[w] = done_ns
        return done_ns
