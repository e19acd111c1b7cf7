"""The device on virtual time (``Device(clock="virtual")``): every time is computed here by
hand (integer ns) or from ``vinjector.simulate_shot``, and compared exactly."""

from __future__ import annotations

import collections
import itertools

import pytest
from vinj_device_helpers import ListRecorder

import vinjector
from vinjector.clock import VirtualClock
from vinjector.device import Device
from vinjector.device.device import SERVICE_TIME_S
from vinjector.testing import EcuClient
from vinjector.wire import Status

MS = 1_000_000          # ns
_channels = itertools.count()


def ns(t_s: float) -> int:
    return round(t_s * 1e9)


def open_pair(clock: VirtualClock | None = None, recorder=None, **device_kw):
    """A started device and ECU client on a fresh channel of ``clock`` (default: new)."""
    clock = clock if clock is not None else VirtualClock()
    channel = f"vt-{next(_channels)}"
    device = Device(clock=clock, interface="virtual", channel=channel, recorder=recorder,
                    **device_kw)
    device.start()
    ecu = EcuClient(clock=clock, interface="virtual", channel=channel).start()
    assert device.clock is clock and ecu.clock is clock
    return clock, device, ecu


def close_pair(device, ecu):
    device.stop()
    ecu.close()


def shot_end_s(shot) -> float:
    """When a shot's answer is due after its start (the device's rule)."""
    if shot.end_of_injection_s is not None:
        return shot.end_of_injection_s
    return shot.end_time_s


# ---- (a) determinism ------------------------------------------------------------------------
def run_sequence(**device_kw):
    """One varied session: cyclic engine state, main and pilot pulses on every cylinder,
    start delays, a fault, a bad command, a burst at one instant; everything observed."""
    rec = ListRecorder()
    clock, device, ecu = open_pair(recorder=rec, **device_kw)
    try:
        ecu.start_engine_state(rail_pressure_bar=900, fuel_temperature_c=60)
        ecu.sleep(0.0213)
        handles = []
        for k in range(12):
            cyl = 1 + k % 4
            handles.append(ecu.send_command(cyl, "PILOT1" if k % 3 == 0 else "MAIN",
                                            300 + 97 * k, start_delay_us=250 * (k % 5)))
            ecu.sleep(0.0007 * (k % 3))
        ecu.send_fault(3, "NOZZLE_COKING", flow_loss_pct=30, settle_s=0.002)
        handles.append(ecu.send_command(3, "MAIN", 1500))
        handles.append(ecu.send_command(7, "MAIN", 1500))       # cylinder out of range
        ecu.update_engine_state(rail_pressure_bar=1600)
        ecu.sleep(0.05)
        handles += [ecu.send_command(1 + k % 4, "MAIN", 900) for k in range(10)]   # burst
        results = [ecu.await_result(h) for h in handles]
        ecu.sleep(0.3)
        statuses = [(s.received_time, dict(s.signals)) for s in ecu.statuses]
        stats = device.stats()
    finally:
        close_pair(device, ecu)
    answers = [(r.to_dict(), r.received_time, dict(r.signals)) for r in results]
    logged = [(r["time_ns"], r["rx_time_ns"], r["status"], r["quantity_mg"], r["latency_us"])
              for r in rec.results]
    shots = [(i, t, s.quantity_mg, s.end_of_injection_s) for i, t, s in rec.shots]
    counters = (stats.commands_received, stats.shots_simulated, stats.commands_rejected,
                stats.worst_latency_s, stats.worst_queue_wait_s, dict(stats.rejected_by_status))
    return answers, statuses, logged, shots, counters, clock.now_ns()


@pytest.mark.parametrize("device_kw", [{}, {"tolerance": 0.02, "seed": 7}],
                         ids=["nominal", "tolerance-seed7"])
def test_same_commands_same_results_statuses_and_latencies(device_kw):
    first = run_sequence(**device_kw)
    second = run_sequence(**device_kw)
    assert first == second
    answers, statuses, logged, _shots, counters, end = first
    assert len(answers) == 24 and len(logged) == 24
    # every valid command is accepted (at most 10 at once x 0.4 ms, far inside the 100 ms
    # bound); the coking fault only loses flow, it is not reported
    by_status = collections.Counter(a["status"] for a, _t, _s in answers)
    assert by_status == {"OK": 23, "OUT_OF_RANGE": 1}
    # the burst: the k-th is served after k x 400 us; from the 4th on that is later than
    # its end of injection (~1.3 ms), so it is answered then, late
    burst = [a["latency_s"] for a, _t, _s in answers[14:]]
    assert [ns(x) for x in burst[3:]] == [k * ns(SERVICE_TIME_S) for k in range(4, 11)]
    worst = max(r[4] for r in logged) * 1e-6               # the worst latency logged...
    assert counters[3] > 0 and counters[3] == pytest.approx(worst, rel=1e-12)   # ...counted
    # the run's length by hand: 21.3 ms, 12 commands with 0/0.7/1.4 ms gaps (8.4 ms), the
    # fault's 2 ms settle, 50 ms, the burst's last answer at 10 x 0.4 ms, then 300 ms
    assert end == ns(0.0213) + ns(0.0084) + ns(0.002) + ns(0.05) + 10 * ns(SERVICE_TIME_S) \
        + ns(0.3)
    assert [ns(t) for t, _ in statuses] == [0, 100 * MS, 200 * MS, 300 * MS]


def test_the_seed_matters_so_the_comparison_is_not_vacuous():
    seven = run_sequence(tolerance=0.02, seed=7)
    eight = run_sequence(tolerance=0.02, seed=8)
    q7 = [a["quantity_mg"] for a, _t, _s in seven[0]]
    q8 = [a["quantity_mg"] for a, _t, _s in eight[0]]
    assert q7 != q8


# ---- (b) the modelled server: OVERLOAD by hand ----------------------------------------------
def server_model(arrivals_ns, service_ns, queue_wait_ns, queue_limit):
    """The device's rule, in integer ns: each accepted command occupies the one server for
    ``service_ns`` after the previous ends; one arriving is refused (OVERLOAD, answered
    at once) when the time until the server is free exceeds ``queue_wait_ns`` or the
    commands waiting (not the one in service) reach ``queue_limit``. -> per command
    (status, answer time) with immediate timing."""
    in_system: collections.deque[int] = collections.deque()     # completion times
    free = 0
    out = []
    for t in arrivals_ns:
        while in_system and in_system[0] <= t:
            in_system.popleft()
        waiting = max(0, len(in_system) - 1)
        if waiting >= queue_limit or max(0, free - t) > queue_wait_ns:
            out.append(("OVERLOAD", t))
        else:
            free = max(free, t) + service_ns
            in_system.append(free)
            out.append(("OK", free))
    return out


@pytest.mark.parametrize("start_s", [0.0, 0.1, 0.7, 12.3])
@pytest.mark.parametrize("service_s,queue_wait_s,queue_limit", [
    (1e-3, 5e-3, 128),        # the wait bound: k * 1 ms > 5 ms -> 6 accepted
    (4e-4, 2e-3, 128),        # 6 accepted (5 * 0.4 ms = 2 ms is not above the bound)
    (1e-3, 1.0, 3),           # the queue bound: 1 in service + 3 waiting
    (7e-4, 2.1e-3, 2),        # both: the queue bound binds first
])
def test_burst_at_one_instant_first_n_ok_rest_overload(start_s, service_s, queue_wait_s,
                                                       queue_limit):
    rec = ListRecorder()
    clock = VirtualClock()
    _, device, ecu = open_pair(clock, recorder=rec, timing="immediate",
                               service_time_s=service_s, queue_wait_s=queue_wait_s,
                               queue_limit=queue_limit)
    try:
        ecu.send_engine_state(800)
        clock.sleep_until(start_s if start_s > 0 else 0.001)
        t = clock.now_ns()
        # 20 commands at one instant; (counter, cylinder) differ for each, so every answer
        # matches its own command
        handles = [ecu.send_command(1 + k % 4, "MAIN", 400) for k in range(20)]
        results = [ecu.await_result(h, timeout=5.0) for h in handles]
    finally:
        close_pair(device, ecu)
    expected = server_model([t] * 20, ns(service_s), ns(queue_wait_s), queue_limit)
    n_ok = sum(1 for s, _ in expected if s == "OK")
    # the hand count: the first refused is the first k whose wait k * service exceeds
    # the bound or whose waiting count k - 1 reaches the limit
    by_hand = next(k for k in range(21) if k * ns(service_s) > ns(queue_wait_s)
                   or k - 1 >= queue_limit)
    assert n_ok == by_hand
    assert [r.status.name for r in results] == ["OK"] * n_ok + ["OVERLOAD"] * (20 - n_ok)
    assert [ns(r.received_time) - t for r in results[:n_ok]] == \
        [k * ns(service_s) for k in range(1, n_ok + 1)]
    assert all(ns(r.received_time) == t for r in results[n_ok:])
    for r in results[n_ok:]:
        assert r.quantity_mg == 0 and r.hydraulic_delay_us is None
    stats = device.stats()
    assert stats.overruns == 20 - n_ok and stats.shots_simulated == n_ok
    assert stats.worst_queue_wait_s == pytest.approx((n_ok - 1) * service_s, abs=1e-9)


def test_two_workers_are_two_servers():
    """Worker w serves the cylinders with (cylinder - 1) % 2 == w: each is its own server
    under the same rule."""
    rec = ListRecorder()
    clock, device, ecu = open_pair(recorder=rec, timing="immediate", workers=2,
                                   service_time_s=1e-3, queue_wait_s=3e-3)
    try:
        ecu.send_engine_state(800)
        ecu.sleep(0.0042)
        t = clock.now_ns()
        handles = [ecu.send_command(1 + k % 4, "MAIN", 400) for k in range(20)]
        results = [ecu.await_result(h, timeout=5.0) for h in handles]
    finally:
        close_pair(device, ecu)
    expected = [None] * 20
    for w in (0, 1):
        mine = [k for k in range(20) if (k % 4) % 2 == w]
        for k, answer in zip(mine, server_model([t] * len(mine), MS, 3 * MS, 128)):
            expected[k] = answer
    assert [(r.status.name, ns(r.received_time)) for r in results] == expected
    assert sum(1 for s, _ in expected if s == "OK") == 8       # 4 per server: 0..3 ms wait


def test_max_in_flight_bounds_the_realtime_results_pending():
    """Realtime results due 1 s after reception, one command per ms, at most 5 pending:
    the 6th and later are refused until the first is answered."""
    clock, device, ecu = open_pair(max_in_flight=5)
    try:
        ecu.send_engine_state(800)
        ecu.sleep(0.001)
        handles = []
        for k in range(8):
            handles.append(ecu.send_command(1 + k % 4, "MAIN", 300 + 10 * k,
                                            start_delay_us=1_000_000))
            ecu.sleep(0.001)
        results = [ecu.await_result(h, timeout=3.0) for h in handles]
    finally:
        close_pair(device, ecu)
    assert [r.status.name for r in results] == ["OK"] * 5 + ["OVERLOAD"] * 3
    assert all(ns(r.latency_s) == 0 for r in results[5:])           # refused at once
    assert all(r.latency_s > 1.0 for r in results[:5])


def flood():
    """5,000 commands/s for 0.2 s (one every 200 us) at the default 400 us service time:
    the queue fills until its 128-command bound, then every other command is refused."""
    rec = ListRecorder()
    clock, device, ecu = open_pair(recorder=rec, timing="immediate")
    try:
        ecu.send_engine_state(1000)
        ecu.sleep(0.001)
        arrivals = []
        for k in range(1000):
            arrivals.append(clock.now_ns())
            ecu.send_command(1 + k % 4, "MAIN", 600)
            ecu.sleep(200e-6)
        ecu.sleep(0.2)          # all answered (128 * 0.4 ms = 51 ms of backlog)
    finally:
        close_pair(device, ecu)
    answers = {r["rx_time_ns"] - device.wall_ns(0): (r["status"], r["time_ns"] - device.wall_ns(0))
               for r in rec.results}
    return arrivals, [answers[t] for t in arrivals], device.stats()


def test_a_5000_per_s_flood_overloads_by_the_rule_the_same_way_twice():
    arrivals, first, stats = flood()
    _, second, _ = flood()
    assert first == second
    assert arrivals == [MS + k * 200_000 for k in range(1000)]
    expected = server_model(arrivals, ns(SERVICE_TIME_S), ns(0.1), 128)
    assert first == expected
    refused = sum(1 for s, _ in first if s == "OVERLOAD")
    # by hand: two arrive per service time, so the queue grows by one every 400 us until
    # 128 wait (after ~2 * 129 arrivals); from then on every other command is refused
    assert abs(refused - (1000 - 2 * 129) / 2) <= 2
    assert stats.overruns == refused and stats.shots_simulated == 1000 - refused


# ---- (c) realtime answer times --------------------------------------------------------------
CASES = [(1, 700, 0), (2, 1200, 1500), (3, 2500, 40_000), (4, 300, 999_000)]


def test_realtime_answer_at_reception_plus_start_delay_plus_end_of_injection():
    rec = ListRecorder()
    clock, device, ecu = open_pair(recorder=rec)     # service 400 us: shorter than any
    try:
        ecu.send_engine_state(1400, fuel_temperature_c=70, supply_voltage_v=24)
        ecu.sleep(0.0031)
        sent, handles = [], []
        for cyl, et_us, sd_us in CASES:
            sent.append(clock.now_s())
            handles.append(ecu.send_command(cyl, "MAIN", et_us, start_delay_us=sd_us))
            ecu.sleep(0.0005)
        results = [ecu.await_result(h, timeout=2.0) for h in handles]
    finally:
        close_pair(device, ecu)
    for (cyl, et_us, sd_us), t_rx, result in zip(CASES, sent, results):
        ref = vinjector.simulate_shot(et_us * 1e-6, 1400e5, device.parameters[cyl - 1],
                                      fuel_temperature_c=70, supply_voltage_v=24)
        wait = sd_us * 1e-6 + shot_end_s(ref)
        assert wait > SERVICE_TIME_S
        assert result.status == Status.OK
        assert ns(result.received_time) == ns(t_rx + wait)
        assert result.latency_s == pytest.approx(wait, abs=1e-9)
        assert result.quantity_mg == pytest.approx(round(ref.quantity_mg, 2), abs=0.006)
        assert result.hydraulic_delay_us == round(ref.hydraulic_delay_s * 1e6)
    assert max(r["latency_us"] for r in rec.results) < 1e-3   # none late
    assert device.stats().worst_latency_s < 1e-9


def test_realtime_answer_waits_for_a_service_longer_than_the_injection():
    clock, device, ecu = open_pair(service_time_s=0.010)
    try:
        ecu.send_engine_state(1000)
        ecu.sleep(0.001)
        t_rx = clock.now_s()
        first = ecu.send_command(1, "MAIN", 800, start_delay_us=0)
        second = ecu.send_command(2, "MAIN", 800, start_delay_us=25_000)
        r1, r2 = ecu.await_result(first), ecu.await_result(second)
        status = ecu.await_status()
    finally:
        close_pair(device, ecu)
    ref = vinjector.simulate_shot(800e-6, 1000e5, device.parameters[0])
    # the first: service ends at +10 ms, after its injection ended (~1 ms): late by that
    assert ns(r1.received_time) == ns(t_rx) + 10 * MS
    # the second: served 10..20 ms, due at 25 ms + end of injection
    assert ns(r2.received_time) == ns(t_rx + 0.025 + shot_end_s(ref))
    late_us = round((0.010 - shot_end_s(ref)) * 1e6)
    assert status.worst_latency_us == late_us


# ---- (d) the status cycle -------------------------------------------------------------------
@pytest.mark.parametrize("start_s,period_s", [(0.0, 0.1), (0.0123, 0.1), (0.5, 0.025)])
def test_statuses_at_exact_multiples_of_the_period_from_start(start_s, period_s):
    rec = ListRecorder()
    clock = VirtualClock()
    clock.sleep(start_s)
    _, device, ecu = open_pair(clock, recorder=rec, status_period_s=period_s)
    try:
        ecu.start_engine_state(600)
        end = start_s + 40 * period_s
        clock.sleep_until(end)
    finally:
        close_pair(device, ecu)
    times = [ns(s.received_time) for s in ecu.statuses]
    expected = [ns(start_s) + k * ns(period_s) for k in range(41)]
    assert times[:41] == expected
    assert times[41:] == [ns(end)]                       # the last one, at stop
    assert [r["time_ns"] for r in rec.statuses] == times
    assert ecu.statuses[0].device_state == "NO_ENGINE_STATE"
    assert {s.device_state for s in ecu.statuses[1:-1]} == {"READY"}
    assert ecu.statuses[-1].device_state == "STOPPING"


# ---- (e) stop answers everything ------------------------------------------------------------
def test_stop_answers_queued_and_pending_commands_at_the_present_time():
    clock, device, ecu = open_pair(service_time_s=0.004, queue_wait_s=1.0)
    try:
        ecu.send_engine_state(1100)
        ecu.sleep(0.002)
        handles = [ecu.send_command(1 + k % 4, "MAIN", 500 + 50 * k,
                                    start_delay_us=200_000 + 100_000 * k) for k in range(6)]
        ecu.sleep(0.009)                 # two served (4 and 8 ms), four still queued
        assert list(ecu.results) == []   # ... and nothing due yet (start delays >= 200 ms)
        # sent at the instant of stopping (starting after cylinder 3's pending pulse: an
        # injector's pulses must come in time order)
        late = ecu.send_command(3, "MAIN", 500, start_delay_us=900_000)
        stop_at = clock.now_ns()
        device.stop()
        assert clock.now_ns() == stop_at
        results = [ecu.await_result(h, timeout=0.0) for h in handles + [late]]
        final = ecu.latest_status
    finally:
        close_pair(device, ecu)
    assert [r.status for r in results] == [Status.OK] * 7
    assert {ns(r.received_time) for r in results} == {stop_at}
    assert final.device_state == "STOPPING" and ns(final.received_time) == stop_at
    assert final.shots_simulated == 7
    # the physics of each is unchanged by being answered early
    ref = vinjector.simulate_shot(500e-6, 1100e5, device.parameters[0])
    assert results[0].quantity_mg == pytest.approx(round(ref.quantity_mg, 2), abs=0.006)


def test_after_stop_nothing_is_answered():
    clock, device, ecu = open_pair()
    ecu.send_engine_state(800)
    ecu.sleep(0.001)
    device.stop()
    try:
        handle = ecu.send_command(1, "MAIN", 500)
        with pytest.raises(TimeoutError):
            ecu.await_result(handle, timeout=0.5)
    finally:
        ecu.close()


# ---- (f) virtual time needs the in-process bus ----------------------------------------------
@pytest.mark.parametrize("interface,channel", [("udp_multicast", None),
                                               ("udp_multicast", "239.74.163.2"),
                                               ("socketcan", None), ("socketcan", "vcan0")])
def test_virtual_time_on_a_real_interface_is_a_value_error(interface, channel):
    with pytest.raises(ValueError, match=rf"interface '{interface}'"):
        Device(clock="virtual", interface=interface, channel=channel)
    with pytest.raises(ValueError, match=rf"interface '{interface}'"):
        EcuClient(clock="virtual", interface=interface, channel=channel)


def test_device_and_client_opened_by_name_share_the_channel_clock():
    device = Device(clock="virtual", interface="virtual", channel="vt-by-name")
    ecu = EcuClient(clock="virtual", interface="virtual", channel="vt-by-name")
    try:
        assert device.clock is ecu.clock and device.clock.virtual
        device.start()
        ecu.start()
        ecu.send_engine_state(700)
        result = ecu.inject(2, "MAIN", 600)
        assert result.status == Status.OK
        # sent at 0: served by 400 us, answered at the end of injection (later)
        end = shot_end_s(vinjector.simulate_shot(600e-6, 700e5, device.parameters[1]))
        assert end > SERVICE_TIME_S
        assert ns(ecu.clock.now_s()) == ns(result.received_time) == ns(end)
    finally:
        close_pair(device, ecu)


# ---- (g) the MCAP log on simulated time -----------------------------------------------------
def record_run(path, writer):
    from vinjector.log.mcap_recorder import McapRecorder
    from vinjector.log.reader import LogFile

    rec = McapRecorder(path, writer=writer)
    clock = VirtualClock()
    device = Device(clock=clock, interface="virtual", channel="vt-mcap", recorder=rec,
                    trace_interval_s=20e-6)
    device.start()
    ecu = EcuClient(clock=clock, interface="virtual", channel="vt-mcap").start()
    try:
        ecu.start_engine_state(800)
        ecu.sleep(0.0105)
        sent = []
        for k in range(6):
            sent.append(clock.now_ns())
            ecu.inject(1 + k % 4, "MAIN", 400 + 150 * k, start_delay_us=100 * k)
        ecu.inject(7, "MAIN", 500)        # refused: OUT_OF_RANGE (4 injectors)
        ecu.sleep(0.25)
        end = clock.now_ns()
    finally:
        close_pair(device, ecu)
        failures = rec.close()
    assert not failures
    log = LogFile(path)
    return [(m.topic, m.log_time_ns, m.data) for m in log.messages()], sent, ecu, end


def test_mcap_log_times_are_simulated_time_and_two_runs_are_identical(tmp_path):
    """Two runs, one with the writer in its own process (the default), one in a thread:
    the same messages at the same (simulated) log times. (The process writer's /log/stats
    also counts its trace stage, which the thread writer does not have.)"""
    first, sent, ecu, end = record_run(tmp_path / "a.mcap", "process")
    second, _, _, _ = record_run(tmp_path / "b.mcap", "thread")
    assert len(first) == len(second)
    assert first[:-1] == second[:-1]
    (topic, t1, stats1), (_, t2, stats2) = first[-1], second[-1]
    assert topic == "/log/stats" and t1 == t2 == end        # at the simulated end
    assert stats1.pop("traces")["skipped"] == 0
    assert stats1 == stats2 and stats1["dropped_total"] == 0
    status_times = [lt for t, lt, _ in first if t == "/device/status"]
    # every 100 ms from the start at 0, and one at the stop
    assert status_times == list(range(0, end + 1, 100 * MS)) + [end]
    topics = collections.Counter(t for t, _, _ in first)
    assert sum(n for t, n in topics.items() if t.endswith("/shot")) == 6
    assert sum(n for t, n in topics.items() if t.endswith("/result")) == 7
    results = [(lt, d) for t, lt, d in first if t.endswith("/result")]
    answered = [ns(r.received_time) for r in ecu.results]
    assert [lt for lt, _ in results] == answered   # a result is logged when it is sent
    assert all(d["time_ns"] == lt for lt, d in results)
    commands = [(lt, d) for t, lt, d in first if t.endswith("/command")]
    assert [lt for lt, _ in commands][:6] == sent  # a command at its reception
    rx = [(lt, d) for t, lt, d in first if t == "/can/rx"]
    assert all(ns(d["timestamp"]) == lt for lt, d in rx)
    assert [lt for t, lt, _ in first] == sorted(lt for _, lt, _ in first)


# ---- (c) the shot memo: the same answers, logs and statuses ---------------------------------
def run_cycles(**device_kw):
    """Ten engine cycles of pilot + main on four cylinders at a fixed state: from the second
    cycle on every pulse repeats one fired from rest."""
    rec = ListRecorder()
    clock, device, ecu = open_pair(recorder=rec, **device_kw)
    try:
        ecu.start_engine_state(rail_pressure_bar=700)
        ecu.sleep(0.02)
        handles = []
        for cycle in range(10):
            for cyl in (1, 3, 4, 2):
                handles.append(ecu.send_command(cyl, "PILOT1", 250))
                ecu.sleep(0.0015)
                handles.append(ecu.send_command(cyl, "MAIN", 700 + 100 * (cycle % 2)))
                ecu.sleep(0.006)
        results = [ecu.await_result(h) for h in handles]
        ecu.sleep(0.2)
        stats = device.stats()
        statuses = [(s.received_time, dict(s.signals)) for s in ecu.statuses]
    finally:
        close_pair(device, ecu)
    seen = ([(r.to_dict(), r.received_time, dict(r.signals)) for r in results], statuses,
            rec.results, [(i, t, s.to_dict()) for i, t, s in rec.shots],
            clock.now_ns())
    return seen, stats


def test_shots_answered_from_the_memo_change_nothing_observable():
    kept, kept_stats = run_cycles()
    none, none_stats = run_cycles(shot_memo=0)
    assert kept == none
    assert kept_stats.shots_simulated == none_stats.shots_simulated == 80
    assert none_stats.shots_from_memo == 0
    # all but the first of each (cylinder, pulse) from rest: 80 - 4 x 3 (pilot, two mains)
    assert kept_stats.shots_from_memo == 80 - 12


def test_the_memo_size_is_checked():
    for bad in (-1, 1.5, True, 100_001):
        with pytest.raises(ValueError, match=r"shot_memo = .* is outside the allowed range"):
            Device(clock="virtual", interface="virtual", channel="memo-size", shot_memo=bad)
