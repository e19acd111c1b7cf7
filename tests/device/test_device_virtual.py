"""The device end to end on the in-process bus (through the plugin's fixtures, in virtual
time unless a test asks for the wall clock)."""

from __future__ import annotations

import time

import pytest
from vinj_device_helpers import ListRecorder

import vinjector
from vinjector.device import Device
from vinjector.testing import EcuClient
from vinjector.wire import Status

REST_S = 0.03   # longer than any of these shots takes to come to rest


def expected_fields(ref):
    q = round(ref.quantity_mg, 2)
    hd = None if ref.hydraulic_delay_s is None else round(ref.hydraulic_delay_s * 1e6)
    dur = None if ref.injection_duration_s is None else round(ref.injection_duration_s * 1e6)
    return q, hd, dur


def test_results_match_simulate_shot(vinjector_device, ecu):
    ecu.start_engine_state(rail_pressure_bar=500)
    cases = [(1, 700), (2, 1000), (3, 2000), (4, 4000), (1, 1500), (2, 800)]
    for index, (cyl, et) in enumerate(cases):
        if index == 4:
            ecu.sleep(REST_S)      # cylinders 1 and 2 at rest again (on either clock)
        result = ecu.inject(cyl, "MAIN", et)
        ref = vinjector.simulate_shot(et * 1e-6, 500e5, vinjector_device.parameters[cyl - 1])
        q, hd, dur = expected_fields(ref)
        assert result.status == Status.OK
        assert result.cylinder == cyl and result.pulse_type == "MAIN"
        assert result.quantity_mg == pytest.approx(q, abs=0.006)
        assert result.hydraulic_delay_us == hd
        assert result.injection_duration_us == dur
    assert ecu.e2e_errors == []


def test_engine_state_inputs_reach_the_model(vinjector_device, ecu):
    ecu.send_engine_state(rail_pressure_bar=1000, fuel_temperature_c=80, supply_voltage_v=24)
    result = ecu.inject(1, "MAIN", 900)
    ref = vinjector.simulate_shot(900e-6, 1000e5, vinjector_device.parameters[0],
                                  fuel_temperature_c=80, supply_voltage_v=24)
    assert result.quantity_mg == pytest.approx(round(ref.quantity_mg, 2), abs=0.006)
    default = vinjector.simulate_shot(900e-6, 1000e5, vinjector_device.parameters[0])
    assert abs(ref.quantity_mg - default.quantity_mg) > 0.05   # the inputs matter


def test_pilot_main_continues_from_the_injector_state():
    # In virtual time both commands arrive at the same instant, as the test means them to
    # (on a loaded host's wall clock the main could come late enough to find the injector
    # at rest).
    rec = ListRecorder()
    with Device(interface="virtual", channel="pilot-main", timing="immediate",
                recorder=rec, clock="virtual") as dev, \
            EcuClient(interface="virtual", channel="pilot-main", clock="virtual") as ecu:
        ecu.send_engine_state(1200)
        pilot = ecu.send_command(1, "PILOT1", 250, 0)     # about 3 mg
        main = ecu.send_command(1, "MAIN", 700, 350)      # starts while the pilot still moves
        r_pilot, r_main = ecu.await_result(pilot), ecu.await_result(main)
        assert r_pilot.status == r_main.status == Status.OK
        ecu.sleep(0.05)
    (_, _, shot_pilot), (_, _, shot_main) = rec.shots
    assert shot_pilot.inputs["initial_state"] is None
    assert shot_main.inputs["initial_state"] is not None            # not reset
    # The logged inputs reproduce the shot exactly.
    again = vinjector.simulate_shot(params=dev.parameters[0], **shot_main.inputs)
    assert again.quantity_mg == shot_main.quantity_mg
    assert r_main.quantity_mg == pytest.approx(round(shot_main.quantity_mg, 2), abs=0.006)
    alone = vinjector.simulate_shot(700e-6, 1200e5, dev.parameters[0])
    assert shot_main.quantity_mg != pytest.approx(alone.quantity_mg, rel=1e-6)


def test_same_inputs_same_outputs_and_seeded_scatter():
    a = Device(interface="virtual", channel="s1", tolerance=0.02, seed=7)
    b = Device(interface="virtual", channel="s2", tolerance=0.02, seed=7)
    c = Device(interface="virtual", channel="s3", tolerance=0.02, seed=8)
    d = Device(interface="virtual", channel="s4")
    assert [p.to_dict() for p in a.parameters] == [p.to_dict() for p in b.parameters]
    assert a.parameters[0] != a.parameters[1]
    assert a.parameters[0] != c.parameters[0]
    assert d.parameters[0] == d.parameters[3]
    q = [vinjector.simulate_shot(1e-3, 800e5, p).quantity_mg for p in a.parameters]
    assert len(set(q)) == len(q)
    assert max(q) / min(q) < 1.3


def test_status_is_cyclic_with_counters(vinjector_device, ecu):
    first = ecu.await_status(timeout=0.5)
    assert first.device_state == "NO_ENGINE_STATE"
    assert first["TimingMode"] == "IMMEDIATE"
    ecu.send_engine_state(800)
    for _ in range(3):
        ecu.inject(2, "MAIN", 800)
        time.sleep(REST_S)
    reports = [ecu.await_status(timeout=1.0) for _ in range(5)]
    period = (reports[-1].received_time - reports[0].received_time) / 4
    assert 0.07 < period < 0.2     # 100 ms (loose: shared CI machines stall now and then)
    last = reports[-1]
    assert last.device_state == "READY"
    assert last.shots_simulated == 3 and last.commands_rejected == 0
    assert 0 < last.worst_latency_us < 65535
    assert ecu.e2e_errors == []


@pytest.mark.vinjector(timing="realtime")
def test_realtime_sends_the_result_when_the_injection_has_ended(vinjector_device, ecu):
    ecu.send_engine_state(500)
    delay_us = 20_000
    result = ecu.inject(1, "MAIN", 1000, start_delay_us=delay_us)
    ref = vinjector.simulate_shot(1000e-6, 500e5, vinjector_device.parameters[0])
    due = delay_us * 1e-6 + ref.end_of_injection_s
    assert result.status == Status.OK
    # (reception time comes from the frame timestamp: allow 1 ms for the clocks)
    assert due - 0.001 <= result.latency_s < due + 0.2
    rejected = ecu.inject(5, "MAIN", 1000, start_delay_us=delay_us)   # answered at once
    assert rejected.status == Status.OUT_OF_RANGE and rejected.latency_s < due


@pytest.mark.parametrize("fault, kwargs, status, compare", [
    ("COIL_OPEN", {}, Status.INJECTOR_FAULT, "zero"),
    ("COIL_SHORT", {}, Status.INJECTOR_FAULT, "zero"),
    ("NEEDLE_STUCK_CLOSED", {}, Status.INJECTOR_FAULT, "zero"),
    ("NEEDLE_STUCK_OPEN", {}, Status.INJECTOR_FAULT, "more"),
    ("NOZZLE_COKING", {"flow_loss_pct": 30}, Status.OK, "less"),
    ("NONE", {"coil_temperature_c": 150}, Status.OK, "differs"),
])
def test_fault_injection(vinjector_device, ecu, fault, kwargs, status, compare):
    ecu.send_engine_state(800)
    normal = ecu.inject(3, "MAIN", 1200)
    time.sleep(REST_S)
    ecu.send_fault(3, fault, **kwargs)
    faulty = ecu.inject(3, "MAIN", 1200)
    other = ecu.inject(2, "MAIN", 1200)          # other cylinders are not affected
    assert normal.status == Status.OK and other.status == Status.OK
    assert other.quantity_mg == normal.quantity_mg
    assert faulty.status == status
    if compare == "zero":
        assert faulty.quantity_mg == 0.0
    elif compare == "more":
        assert faulty.quantity_mg > normal.quantity_mg
    elif compare == "less":
        assert 0 < faulty.quantity_mg < normal.quantity_mg
    else:
        assert faulty.quantity_mg != normal.quantity_mg
    time.sleep(REST_S)
    ecu.clear_faults()
    again = ecu.inject(3, "MAIN", 1200)
    assert again.status == Status.OK and again.quantity_mg == normal.quantity_mg
    assert vinjector_device.faults() == [None] * 4


def test_fault_for_all_cylinders(vinjector_device, ecu):
    ecu.send_engine_state(800)
    ecu.send_fault("ALL", "COIL_OPEN")
    assert {ecu.inject(c, "MAIN", 800).status for c in (1, 2, 3, 4)} == {Status.INJECTOR_FAULT}


def test_recorder_sees_everything():
    rec = ListRecorder()
    with Device(interface="virtual", channel="rec", timing="immediate", recorder=rec,
                injectors=2) as dev, EcuClient(interface="virtual", channel="rec") as ecu:
        ecu.send_engine_state(600)
        ecu.inject(1, "MAIN", 800)
        ecu.inject(5, "MAIN", 800)       # rejected: the device has 2 injectors
        ecu.await_status()
    assert rec.metadatas["vinjector.device"]["injectors"] == "2"
    assert rec.metadatas["vinjector.device"]["timing"] == "immediate"
    assert set(rec.metadatas) >= {"injector.1.parameters", "injector.2.parameters"}
    assert float(rec.metadatas["injector.1.parameters"]["nozzle_hole_diameter_m"]) == \
        dev.parameters[0].nozzle_hole_diameter_m
    assert rec.attachments[0][0] == "vinjector.dbc" and b"ECU_InjectionCmd" in rec.attachments[0][1]
    assert [c["status"] for c in rec.commands] == ["ACCEPTED", "OUT_OF_RANGE"]
    assert "allowed range 1..2" in rec.commands[1]["reason"]
    assert [r["status"] for r in rec.results] == ["OK", "OUT_OF_RANGE"]
    assert rec.results[0]["shot"]["quantity_mg"] > 0
    assert len(rec.shots) == 1 and rec.shots[0][0] == 1
    assert rec.statuses and rec.statuses[-1]["ShotsSimulated"] == 1
    rx = [m for d, m in rec.frames if d == "rx"]
    tx = [m for d, m in rec.frames if d == "tx"]
    assert len(rx) == 3                                      # engine state + 2 commands
    assert sum(m.arbitration_id in (0x180, 0x181) for m in tx) == 4
    assert not rec.closed                                    # the owner closes it


def test_every_command_answered_exactly_once_under_overload():
    with Device(interface="virtual", channel="overload", timing="immediate",
                queue_limit=2) as dev, EcuClient(interface="virtual", channel="overload") as ecu:
        ecu.send_engine_state(1500)
        handles = [ecu.send_command(1 + i % 4, "MAIN", 3000) for i in range(60)]
        results = [ecu.await_result(h, timeout=10) for h in handles]
        time.sleep(0.1)
        statuses = [r.status for r in results]
        assert Status.OVERLOAD in statuses and Status.OK in statuses
        assert set(statuses) <= {Status.OK, Status.OVERLOAD}
        assert len(ecu.results) == 60 and ecu.unmatched == []        # once each, no more
        stats = dev.stats()
        assert stats.overruns == statuses.count(Status.OVERLOAD)
        assert stats.shots_simulated == statuses.count(Status.OK)
        report = ecu.await_status()
        assert report.overruns == stats.overruns
        assert report.commands_rejected == stats.overruns
        # and it keeps serving
        assert ecu.inject(2, "MAIN", 800).status == Status.OK


def test_the_receiver_leaves_the_shots_to_the_worker_while_it_sheds_load():
    # A flood already waiting when the device starts: the receiver reads it in one batch,
    # takes the first command and answers the rest OVERLOAD (queue_limit 1); shedding, it
    # hands the shot to the worker instead of simulating with the socket unread. A lone
    # command afterwards (nothing waiting, the worker idle) it simulates itself.
    import can

    bus = can.Bus(interface="virtual", channel="receiver-sheds")
    # (queue_wait 10 s: however slowly the threads start, the first command is taken)
    dev = Device(bus=bus, timing="immediate", queue_limit=1, queue_wait_s=10.0)
    try:
        with EcuClient(interface="virtual", channel="receiver-sheds") as ecu:
            ecu.send_engine_state(800)
            handles = [ecu.send_command(1 + i % 4, "MAIN", 800) for i in range(20)]
            dev.start()
            statuses = [ecu.await_result(h, timeout=10).status for h in handles]
            assert statuses == [Status.OK] + [Status.OVERLOAD] * 19
            stats = dev.stats()
            assert (stats.shots_simulated, stats.shots_by_receiver) == (1, 0)
            time.sleep(0.2)         # the worker back to waiting: nothing is its own now
            assert ecu.inject(2, "MAIN", 800).status == Status.OK
            stats = dev.stats()
            assert (stats.shots_simulated, stats.shots_by_receiver) == (2, 1)
    finally:
        dev.stop()
        bus.shutdown()


def test_stop_answers_queued_commands():
    dev = Device(interface="virtual", channel="stopq", timing="realtime")
    dev.start()
    with EcuClient(interface="virtual", channel="stopq") as ecu:
        ecu.send_engine_state(800)
        time.sleep(0.01)
        handles = [ecu.send_command(1 + i % 4, "MAIN", 800, start_delay_us=900_000)
                   for i in range(8)]
        time.sleep(0.05)
        t0 = time.perf_counter()
        dev.stop()
        assert time.perf_counter() - t0 < 2.0
        results = [ecu.await_result(h, timeout=2) for h in handles]
    assert all(r.status in (Status.OK, Status.OVERLOAD) for r in results)
    assert dev.stats().results_sent == 8
    dev.stop()      # idempotent


def test_usage_errors_name_the_value():
    with pytest.raises(ValueError, match="timing = 'fast' is not one of: realtime, immediate"):
        Device(timing="fast")
    with pytest.raises(ValueError, match="injectors = 9 is outside the allowed range 1..8"):
        Device(injectors=9)
    with pytest.raises(ValueError, match="tolerance = 0.5 is outside"):
        Device(tolerance=0.5)
    with pytest.raises(ValueError, match="CAN interface 'nosuch' is not one of"):
        Device(interface="nosuch")


class BrokenRecorder(ListRecorder):
    def frame(self, direction, msg):
        raise RuntimeError("disk full")

    def result(self, record):
        raise RuntimeError("disk full")


def test_a_failing_recorder_costs_no_answer():
    with Device(interface="virtual", channel="broken-rec", timing="immediate",
                recorder=BrokenRecorder()), \
            EcuClient(interface="virtual", channel="broken-rec") as ecu:
        ecu.send_engine_state(600)
        assert ecu.inject(1, "MAIN", 800).status == Status.OK
        assert ecu.inject(1, "MAIN", 800).status == Status.OK


def test_kernel_filters_where_the_interface_has_them(monkeypatch):
    import can

    from vinjector import bus as busmod

    applied = []

    class KernelFilterBus(can.interfaces.virtual.VirtualBus):
        def _apply_filters(self, filters):
            applied.append(filters)

    b = KernelFilterBus(channel="kf")
    try:
        assert busmod.supports_kernel_filters(b)
        plain = can.Bus(interface="virtual", channel="kf2")
        assert not busmod.supports_kernel_filters(plain)
        plain.shutdown()
        dev = Device(bus=b, timing="immediate")
        dev.start()
        dev.stop()
    finally:
        b.shutdown()
    ids = sorted(f["can_id"] for f in applied[-1])
    # its three receive IDs, and its own five (to hear a second device answering there)
    assert ids == [0x100, 0x110, 0x180, 0x181, 0x190, 0x191, 0x192, 0x300]
    assert all(f["can_mask"] == 0x7FF and f["extended"] is False for f in applied[-1])


def test_stuck_open_needle_keeps_being_answered_after_a_long_gap(monkeypatch):
    import vinjector.device.device as devmod

    monkeypatch.setattr(devmod, "REST_AFTER_S", 0.05)
    with Device(interface="virtual", channel="stuck-gap", timing="immediate") as dev, \
            EcuClient(interface="virtual", channel="stuck-gap") as ecu:
        ecu.send_engine_state(800)
        ecu.send_fault(1, "NEEDLE_STUCK_OPEN")
        first = ecu.inject(1, "MAIN", 800)
        time.sleep(0.1)
        second = ecu.inject(1, "MAIN", 800)
        assert first.status == second.status == Status.INJECTOR_FAULT
        assert second.quantity_mg == first.quantity_mg
        assert dev.stats().rejected_by_status == {}


@pytest.mark.vinjector(workers=2, clock="wall")     # the worker threads are the point
def test_two_workers_keep_each_injector_in_order(vinjector_device, ecu):
    ecu.send_engine_state(900)
    handles = [ecu.send_command(1 + i % 4, "MAIN", 700 + 10 * i) for i in range(24)]
    results = [ecu.await_result(h) for h in handles]
    assert all(r.status == Status.OK for r in results)
    assert [r.cylinder for r in results] == [1 + i % 4 for i in range(24)]
    assert vinjector_device.stats().shots_simulated == 24
    assert len(vinjector_device._worker_threads) == 2


def test_simulation_in_child_processes_gives_the_same_results():
    outcomes = {}
    for simulation in ("thread", "process"):
        channel = f"sim-{simulation}"
        with Device(interface="virtual", channel=channel, timing="immediate",
                    simulation=simulation, workers=2, tolerance=0.02, seed=5) as dev, \
                EcuClient(interface="virtual", channel=channel) as ecu:
            ecu.send_engine_state(1100)
            ecu.send_fault(2, "NOZZLE_COKING", flow_loss_pct=20)
            results = []
            for round_ in range(2):      # injectors at rest between rounds: deterministic
                handles = [ecu.send_command(c, "MAIN", 600 + 100 * (c + 4 * round_))
                           for c in (1, 2, 3, 4)]
                results += [ecu.await_result(h, timeout=5) for h in handles]
                time.sleep(REST_S)
            outcomes[simulation] = [(r.status, r.quantity_mg, r.hydraulic_delay_us)
                                    for r in results]
            bad = ecu.inject(1, "MAIN", 800, start_delay_us=0)     # still answered after
            assert bad.status == Status.OK
        if simulation == "process":
            assert all(not b.process.is_alive() for b in dev._backends.backends)
    assert outcomes["thread"] == outcomes["process"]
    assert all(s == Status.OK for s, _, _ in outcomes["process"])


def test_a_dead_simulation_process_still_gets_every_command_answered():
    with Device(interface="virtual", channel="sim-dead", timing="immediate",
                simulation="process") as dev, \
            EcuClient(interface="virtual", channel="sim-dead") as ecu:
        ecu.send_engine_state(800)
        assert ecu.inject(1, "MAIN", 800).status == Status.OK
        child = dev._backends.backends[0].process
        child.kill()
        child.join(5)
        results = [ecu.inject(c, "MAIN", 800) for c in (1, 2)]
        assert [r.status for r in results] == [Status.OVERLOAD, Status.OVERLOAD]
        assert len(ecu.results) == 3


def test_a_frame_that_could_not_be_sent_is_counted_not_logged_as_sent():
    import can

    class BrokenSendBus(can.BusABC):
        """Receives nothing; every send fails as on a link that is down."""

        def __init__(self):
            super().__init__(channel="broken")

        def send(self, msg, timeout=None):
            raise can.CanOperationError("Network is down")

        def _recv_internal(self, timeout):
            time.sleep(min(timeout or 0.01, 0.01))
            return None, False

    rec = ListRecorder()
    bus = BrokenSendBus()
    with Device(bus=bus, recorder=rec) as dev:
        time.sleep(0.35)                      # a few VINJ_Status cycles
        stats = dev.stats()
    bus.shutdown()
    assert stats.send_errors >= 2
    assert [m for d, m in rec.frames if d == "tx"] == []
    assert rec.statuses                       # the device still says what it decided


def test_freeze_gc_moves_the_loaded_libraries_out_of_the_collector_only_when_asked():
    import gc

    before = gc.get_freeze_count()
    with Device(interface="virtual", channel="gc-default", timing="immediate"):
        assert gc.get_freeze_count() == before         # in-process default: hands off
    try:
        with Device(interface="virtual", channel="gc-freeze", timing="immediate",
                    freeze_gc=True) as dev, \
                EcuClient(interface="virtual", channel="gc-freeze") as ecu:
            assert gc.get_freeze_count() > max(before, 10_000)   # numba, scipy, cantools...
            ecu.send_engine_state(800)
            assert ecu.inject(1, "MAIN", 800).status == Status.OK
            assert dev.stats().shots_simulated == 1
    finally:
        gc.unfreeze()


def test_an_unexpected_error_in_the_simulation_path_still_answers_and_the_device_serves_on():
    with Device(interface="virtual", channel="internal-error", timing="immediate") as dev, \
            EcuClient(interface="virtual", channel="internal-error") as ecu:
        ecu.send_engine_state(800)
        real = dev._backends.for_worker
        calls = []

        def broken(w):
            calls.append(w)
            if len(calls) == 1:
                raise RuntimeError("boom")
            return real(w)

        dev._backends.for_worker = broken
        first = ecu.inject(1, "MAIN", 800)
        assert first.status == Status.OVERLOAD
        assert ecu.inject(2, "MAIN", 800).status == Status.OK
        assert dev.stats().results_sent == 2 and dev.stats().overruns == 1


def test_a_peak_and_hold_parameter_file_drives_the_device(tmp_path):
    """Pilot-sized pulses with a peak-and-hold driver set in a params file over the paper
    preset (the file is read over the injector the device is given)."""
    from vinjector import InjectorParameters, default_parameters, simulate_shot

    path = tmp_path / "ph.toml"
    path.write_text("[parameters]\ndrive_peak_current_a = 19.0\n")
    params = InjectorParameters.from_toml(path, base=default_parameters())
    with Device(interface="virtual", channel="ph-device", timing="immediate",
                injector="paper", params=str(path), injectors=1) as dev, \
            EcuClient(interface="virtual", channel="ph-device") as ecu:
        ecu.send_engine_state(800)
        result = ecu.inject(1, "PILOT1", 200)
        assert dev.parameters[0].drive_peak_current_a == 19.0
    expected = simulate_shot(200e-6, 800e5, params)
    assert result.status == Status.OK and expected.quantity_mg > 0.5
    assert result.quantity_mg == pytest.approx(round(expected.quantity_mg, 2), abs=1e-9)
