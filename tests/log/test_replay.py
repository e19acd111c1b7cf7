"""vinjector replay --verify and --to-bus."""

from __future__ import annotations

import json
import math
import threading
import time

import can
import pytest

from vinjector.cli import main
from vinjector.log import schema as S
from vinjector.log.reader import LogFile
from vinjector.log.replay import play, recorded_frames, verify
from vinjector.log.sink import McapSink, copy_log


def _altered_copy(src, dst, injector=2, name="nozzle_hole_diameter_m", factor=1.05):
    def edit(rec_name, data):
        if rec_name == f"injector.{injector}.parameters":
            data = dict(data)
            data[name] = repr(float(data[name]) * factor)
        return data

    sink = McapSink(dst)
    copy_log(src, sink, metadata=edit)
    sink.finish()
    return dst


def test_verify_clean_on_fresh_device_log(device_log, capsys):
    assert main(["replay", str(device_log), "--verify"]) == 0
    out = capsys.readouterr().out
    assert "16 shots re-run" in out and "0 mismatching" in out and "OK" in out
    report = verify(device_log)
    assert report.ok and report.shots == 16 and report.shots_with_trace == 16
    assert set(report.per_injector) == {1, 2, 3, 4}
    assert report.parameters_source[1] == "metadata injector.1.parameters"


def test_verify_fails_on_altered_parameters(device_log, tmp_path, capsys):
    altered = _altered_copy(device_log, tmp_path / "altered.mcap")
    assert main(["replay", str(altered), "--verify"]) == 1
    out = capsys.readouterr().out
    assert "MISMATCH" in out and "FAILED" in out
    report = verify(altered)
    assert report.mismatching_shots == 4  # the four shots of injector 2, nothing else
    assert {m.injector for m in report.mismatches} == {2}
    assert any(m.what == "quantity_mg" for m in report.mismatches)


def test_verify_fails_on_altered_result(device_log, tmp_path):
    """A logged result that the model does not reproduce (edited quantity)."""
    src = LogFile(device_log)
    dst = tmp_path / "edited.mcap"
    sink = McapSink(dst)
    for name, data in src.metadata_records:
        sink.add_metadata(name, data)
    edited = False
    for m in src.messages():
        data = m.data
        if m.topic == "/injector/3/shot" and not edited:
            data["result"]["quantity_mg"] += 1e-9
            edited = True
        sink.add(m.topic, src.schema_for(m.topic) or {}, m.log_time_ns, data)
    sink.finish()
    report = verify(dst)
    assert not report.ok and report.mismatching_shots == 1
    assert report.mismatches[0].what == "quantity_mg" and report.mismatches[0].injector == 3
    assert verify(dst, rtol=1e-6).ok


def test_parameter_metadata_is_json_and_old_repr_logs_still_verify(device_log, tmp_path):
    """The device writes each parameter as its JSON text; a log written before that has
    ``repr(float)`` text (the old encoding, rewritten here from the same values): both
    verify, from the same values."""
    from vinjector.log.replay import logged_parameters

    data = LogFile(device_log).metadata["injector.1.parameters"]
    values = {k: json.loads(v) for k, v in data.items()}     # JSON, every one of them
    assert values and all(isinstance(v, float) for v in values.values())

    def old_encoding(name, data):
        if name.endswith(".parameters"):
            return {k: repr(float(json.loads(v))) for k, v in data.items()}
        return data

    old = tmp_path / "old-repr.mcap"
    sink = McapSink(old)
    copy_log(device_log, sink, metadata=old_encoding)
    sink.finish()
    assert logged_parameters(LogFile(old))[1][0] == values
    report = verify(old)
    assert report.ok and report.shots == 16


def test_parameter_values_reads_the_legacy_repr_text_json_cannot():
    """``repr`` wrote ``nan``/``inf`` where JSON has none; only the legacy reader takes
    them. Neither: an error naming the field and its text."""
    from vinjector.log.replay import legacy_repr_value, parameter_values

    got = parameter_values({"a": "0.00022", "b": "1e-05", "c": "inf", "d": "-inf", "e": "nan"})
    assert got["a"] == 0.00022 and got["b"] == 1e-05
    assert got["c"] == math.inf and got["d"] == -math.inf and math.isnan(got["e"])
    with pytest.raises(ValueError):
        json.loads("inf")
    assert legacy_repr_value("inf") == math.inf
    with pytest.raises(ValueError, match=r"coil_resistance_ohm = 'None' is not a number"):
        parameter_values({"a": "1.5", "coil_resistance_ohm": "None"})


def test_verify_without_parameters_fails(device_log, tmp_path):
    dst = tmp_path / "noparams.mcap"
    sink = McapSink(dst)
    copy_log(device_log, sink, metadata=lambda n, d: None if n.endswith(".parameters") else d)
    sink.finish()
    report = verify(dst)
    assert not report.ok
    assert "no usable parameters" in report.mismatches[0].describe()


def _receive_while(bus_channel, action):
    got = []
    with can.Bus(interface="virtual", channel=bus_channel) as rx:
        done = threading.Event()

        def loop():
            while not done.is_set():
                msg = rx.recv(0.05)
                if msg is not None:
                    got.append(msg)

        t = threading.Thread(target=loop)
        t.start()
        try:
            action()
            time.sleep(0.1)
        finally:
            done.set()
            t.join()
    return got


def _timing_errors(got, frames):
    t0 = got[0].timestamp
    return [abs((m.timestamp - t0) - f.offset_s) for m, f in zip(got, frames)]


# Timing tests on a shared machine: a run may be descheduled for milliseconds by unrelated
# load (less so under SCHED_FIFO, where permitted), and this VM also freezes now and then (a
# probe counts tens of freezes > 1 ms in 10 s at bad times). The player is correct when, in
# one of a few runs, every frame keeps within 1 ms but those one freeze can displace: at most
# 2 frames, or 5 % of them. A player that drifts, ignores --speed or sleeps relative to the
# last frame is off at most frames and fails.
ATTEMPTS = 5


def _late(errors, tolerance_s=1e-3) -> int:
    return sum(e >= tolerance_s for e in errors)


def _on_time(errors) -> bool:
    return _late(errors) <= max(2, len(errors) // 20)


def test_to_bus_timing_within_1ms(device_log):
    frames = recorded_frames(device_log)
    rx_topic = [m.data for m in LogFile(device_log).messages(S.TOPIC_RX)]
    assert len(frames) == len(rx_topic) > 20  # every ECU->device frame, nothing else
    assert {f.message.arbitration_id for f in frames} <= {0x100, 0x110, 0x300}

    def action():
        with can.Bus(interface="virtual", channel="replay-timing") as tx:
            play(frames, tx, priority=True)

    runs = []
    for _ in range(ATTEMPTS):
        got = _receive_while("replay-timing", action)
        assert [m.arbitration_id for m in got] == [f.message.arbitration_id for f in frames]
        assert [bytes(m.data) for m in got] == [bytes(f.message.data) for f in frames]
        errors = _timing_errors(got, frames)
        runs.append((_late(errors), round(max(errors) * 1e3, 3)))
        if _on_time(errors):
            break
    assert _on_time(errors), (f"frames >= 1 ms off and the worst error (ms) per run, of "
                              f"{len(frames)} frames: {runs}")


def test_to_bus_cli_speed_and_python_can_formats(tmp_path, capsys):
    """A candump .log / .asc / .blf (and a python-can .mcap) with both directions: only ECU frames are played,
    at --speed 2 half the spacing."""
    base = 1700000000.0
    recorded = []
    for i in range(10):
        recorded.append(can.Message(timestamp=base + i * 0.02, arbitration_id=0x110, data=bytes(8)))
        recorded.append(can.Message(timestamp=base + i * 0.02 + 0.005, arbitration_id=0x180, data=bytes(8)))
    for suffix in (".log", ".asc", ".blf", ".mcap"):
        path = tmp_path / f"rec{suffix}"
        with can.Logger(path) as w:
            for m in recorded:
                w(m)
        frames = recorded_frames(path)
        assert [f.message.arbitration_id for f in frames] == [0x110] * 10, suffix
        channel = f"replay-{suffix[1:]}"

        def action():
            rc = main(["replay", str(path), "--to-bus", "--interface", "virtual",
                       "--channel", channel, "--speed", "2", "--priority"])
            assert rc == 0

        runs = []
        for _ in range(ATTEMPTS):
            got = _receive_while(channel, action)
            assert len(got) == 10, suffix
            spacing = [(b.timestamp - a.timestamp) for a, b in zip(got, got[1:])]
            errors = [abs(s - 0.01) for s in spacing]
            runs.append((_late(errors), round(max(errors) * 1e3, 3)))
            if _on_time(errors):
                break
        assert _on_time(errors), (suffix, runs)
    assert "sent 10 frames" in capsys.readouterr().out


def test_to_bus_as_fast_as_possible(device_log):
    frames = recorded_frames(device_log)
    got = _receive_while("replay-fast", lambda: main(
        ["replay", str(device_log), "--to-bus", "--interface", "virtual", "--channel", "replay-fast",
         "--as-fast-as-possible"]))
    assert len(got) == len(frames)
    assert got[-1].timestamp - got[0].timestamp < frames[-1].offset_s


def test_replay_usage_errors(device_log, tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["replay", str(device_log)])  # neither --verify nor --to-bus
    assert main(["replay", str(device_log), "--to-bus", "--speed", "0"]) == 2
    assert main(["replay", str(tmp_path / "missing.mcap"), "--verify"]) == 2
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file")
    assert main(["replay", str(tmp_path / "junk.mcap"), "--verify"]) == 2


def test_verify_reproduces_pilot_main_interaction(tmp_path):
    """Shots that start while the injector still moves carry their initial state in
    ``inputs``; the re-run from the log reproduces them exactly."""
    from vinjector import Injector, default_parameters
    from vinjector.log.mcap_recorder import McapRecorder

    params = default_parameters()
    injector = Injector(params)
    path = tmp_path / "pm.mcap"
    with McapRecorder(path, writer="thread") as rec:
        rec.injector_parameters(1, params)
        t0 = time.time_ns()
        for k, (start, et) in enumerate([(0.0, 1.5e-3), (1.0e-3, 0.5e-3), (10e-3, 0.4e-3), (10.6e-3, 1e-3)]):
            shot = injector.fire(start, et, 800e5, sample_interval_s=10e-6)
            rec.shot(1, t0 + int(start * 1e9), shot)
    shots = [m.data for m in LogFile(path).messages("/injector/1/shot")]
    assert shots[1]["inputs"]["initial_state"] is not None  # continued from a moving injector
    report = verify(path)
    assert report.ok and report.shots == 4 and report.shots_with_trace == 4


def test_traces_recomputed_by_the_writer_match_traces_made_by_the_device(tmp_path):
    """The default recorder has its writer process recompute every trace from the shot's
    exact inputs (the device then simulates without traces): the same traces as when the
    device computes them, for shots that continue from the previous pulse too."""
    from vinjector.device import Device
    from vinjector.log.mcap_recorder import McapRecorder
    from vinjector.physics import Injector, default_parameters

    probe = McapRecorder(tmp_path / "probe.mcap")
    assert probe.computes_traces
    assert Device(recorder=probe, channel="traces-probe").trace_interval_s is None
    probe.close()

    params = default_parameters()
    pulses = [(0.0, 300e-6), (0.0008, 700e-6), (0.01, 1500e-6)]    # pilot, main (overlap)
    logs = {}
    for name, in_writer in (("writer", True), ("device", False)):
        rec = McapRecorder(tmp_path / f"{name}.mcap", traces_in_writer=in_writer)
        assert rec.computes_traces is in_writer
        rec.injector_parameters(1, params)
        inj = Injector(params)
        for start, et in pulses:
            shot = inj.fire(start, et, 900e5, sample_interval_s=None if in_writer else 10e-6)
            rec.shot(1, 1_700_000_000_000_000_000 + int(start * 1e9), shot)
        rec.close()
        logs[name] = [(m.topic, m.data) for m in LogFile(tmp_path / f"{name}.mcap").messages()
                      if m.topic in ("/injector/1/trace", "/injector/1/shot")]
    assert len(logs["writer"]) == 2 * len(pulses)
    assert logs["writer"] == logs["device"]
    for name in logs:
        report = verify(tmp_path / f"{name}.mcap")
        assert report.ok and report.shots_with_trace == len(pulses), report
