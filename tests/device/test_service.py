"""The device's scheduled calls and its virtual-time service model
(``vinjector.device.service``), driven by a ``VirtualClock``: no thread, no bus."""

from __future__ import annotations

import pytest

from vinjector.clock import VirtualClock
from vinjector.device.service import SERVICE_TIME_S, PendingCalls, VirtualService


def test_a_call_runs_at_its_device_time_once():
    clock = VirtualClock()
    clock.run_until(5.0)
    pending = PendingCalls(clock, t0_s=5.0)           # device time 0 = clock 5 s
    ran = []
    pending.schedule(0.25, ran.append, "a")
    assert len(pending) == 1
    clock.run_until(5.2)
    assert ran == []
    clock.run_until(5.3)
    assert ran == ["a"] and len(pending) == 0
    pending.flush()
    assert ran == ["a"]                               # not again


def test_flush_runs_everything_pending_in_time_order_and_what_that_schedules():
    clock = VirtualClock()
    pending = PendingCalls(clock, 0.0)
    ran = []

    def later(name):
        ran.append(name)
        if name == "b":
            pending.schedule(9.0, ran.append, "c")      # scheduled while stopping

    pending.schedule(2.0, later, "b")
    pending.schedule(1.0, later, "a")
    pending.flush()
    assert ran == ["a", "b", "c"] and len(pending) == 0
    clock.run_until(10.0)                             # their timers were cancelled
    assert ran == ["a", "b", "c"]


def test_the_modelled_server_serves_one_at_a_time():
    service = VirtualService(workers=2, service_time_s=400e-6)
    assert service.wait_s(0, 1_000_000) == 0.0
    assert service.book(0, 1_000_000) == 1_400_000
    assert service.book(0, 1_100_000) == 1_800_000            # waits for the first
    assert service.wait_s(0, 1_200_000) == pytest.approx(600e-6)
    assert service.wait_s(1, 1_200_000) == 0.0                # the other worker is free
    assert service.book(0, 5_000_000) == 5_400_000            # idle since: starts now


def test_the_default_and_the_bounds_of_the_service_time():
    assert VirtualService(1).service_time_s == SERVICE_TIME_S
    with pytest.raises(ValueError, match="service_time_s = 2 is outside 0..1 s"):
        VirtualService(1, 2)
