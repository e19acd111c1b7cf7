"""McapRecorder -> LogFile round trip, file validity, drop accounting."""

from __future__ import annotations

import json
import time

import can
import numpy as np
import pytest
from log_fakes import FakeParams, FakeResult, fake_trace

from vinjector.log import schema as S
from vinjector.log.mcap_recorder import McapRecorder
from vinjector.log.reader import LogFile
from vinjector.log.recorder import Recorder
from vinjector.log.validate import check_file, validate_instance


def _frames():
    return [
        can.Message(timestamp=time.time(), arbitration_id=0x100, data=bytes([1, 2, 3, 4, 5, 6, 7, 8])),
        can.Message(timestamp=time.time(), arbitration_id=0x1ABCDE, is_extended_id=True, dlc=2, data=b"\x01\x02"),
        can.Message(timestamp=time.time(), arbitration_id=0x7FF, is_fd=True, bitrate_switch=True,
                    data=bytes(range(12))),
        can.Message(timestamp=time.time(), arbitration_id=0x123, is_remote_frame=True, dlc=4),
        can.Message(timestamp=time.time(), is_error_frame=True, channel="vcan0"),
    ]


def _record_run(path, writer):
    params = [FakeParams({"a": 1.0 + i, "b": [1, 2]}) for i in range(2)]
    sent = {"frames": [], "commands": [], "results": [], "status": [], "shots": []}
    with McapRecorder(path, writer=writer, run_metadata={"interface": "virtual"}) as rec:
        assert isinstance(rec, Recorder)
        rec.metadata("run", {"channel": "vinjector", "timing": "immediate"})
        rec.attachment("vinjector.dbc", b'VERSION ""\n', S.DBC_MEDIA_TYPE)
        for i, msg in enumerate(_frames()):
            rec.frame("rx" if i % 2 == 0 else "tx", msg)
            sent["frames"].append((i % 2 == 0, msg))
        for i in range(40):
            inj = 1 + i % 2
            cmd = {"cylinder": inj, "pulse_type": "MAIN", "energizing_time_us": 300 + i,
                   "status": "OK" if i % 5 else "BAD_CRC", "reason": None if i % 5 else "crc mismatch"}
            rec.command(cmd)
            sent["commands"].append(cmd)
            trace = fake_trace(50 + i, seed=i) if i % 3 else None
            result = FakeResult(quantity_mg=0.5 * i, trace=trace, params=params[inj - 1],
                                inputs={"energizing_time_s": (300 + i) * 1e-6, "rail_pressure_pa": 1e8 + i})
            start = time.time_ns()
            rec.shot(inj, start, result)
            sent["shots"].append((inj, start, result))
            res = {"cylinder": inj, "status": "OK", "quantity_mg": 0.5 * i, "cmd_counter": np.int64(i % 15)}
            rec.result(res)
            sent["results"].append(res)
        rec.command({"status": "BAD_DLC", "reason": "dlc 3"})  # no cylinder: unassigned
        rec.status({"state": "RUNNING", "shots": 40, "worst_latency_us": np.float64(123.5)})
        sent["status"].append({"state": "RUNNING", "shots": 40, "worst_latency_us": 123.5})
    return rec, sent


@pytest.mark.parametrize("writer", ["process", "thread"])
def test_round_trip(tmp_path, writer):
    path = tmp_path / "run.mcap"
    rec, sent = _record_run(path, writer)
    assert rec.stats()["dropped_total"] == 0
    log = LogFile(path)
    assert log.complete and not log.truncated

    rx = [m.data for m in log.messages(S.TOPIC_RX)]
    tx = [m.data for m in log.messages(S.TOPIC_TX)]
    for is_rx, msg in sent["frames"]:
        got = S.frame_message((rx if is_rx else tx).pop(0))
        assert got.equals(msg, timestamp_delta=None, check_direction=False)
        assert got.timestamp == msg.timestamp
        assert got.is_rx == is_rx

    commands = [m.data for m in log.messages(topic_filter=lambda t: t.endswith("/command"))]
    # JSON null is never written: None-valued fields come back absent
    assert sorted(map(json.dumps, commands)) == sorted(json.dumps(S.plain(c)) for c in sent["commands"])
    unassigned = [m.data for m in log.messages(S.TOPIC_COMMAND_UNASSIGNED)]
    assert unassigned == [{"status": "BAD_DLC", "reason": "dlc 3"}]
    results = [m.data for m in log.messages(topic_filter=lambda t: t.endswith("/result"))]
    assert len(results) == 40 and results[0]["cmd_counter"] == 0
    assert [m.data for m in log.messages(S.TOPIC_STATUS)] == sent["status"]

    shots = {(m.data["injector"], m.data["start_time_ns"]): m for m in log.messages(
        topic_filter=lambda t: t.endswith("/shot"))}
    traces = {(m.data["injector"], m.data["start_time_ns"]): m.data for m in log.messages(
        topic_filter=lambda t: t.endswith("/trace"))}
    assert len(shots) == 40
    for inj, start, result in sent["shots"]:
        m = shots[(inj, start)]
        assert m.topic == f"/injector/{inj}/shot"
        assert m.log_time_ns == start
        assert m.data["result"] == S.plain(result.to_dict())
        assert m.data["inputs"] == S.plain(result.inputs)
        assert m.data["quantity_mg"] == result.quantity_mg
        assert m.data["parameters_id"] == 1
        if result.trace is None:
            assert (inj, start) not in traces and m.data["has_trace"] is False
            continue
        arrays = S.trace_from_stored(traces[(inj, start)])
        for name in S.TRACE_SIGNALS:
            scale = S.TRACE_FIELDS[name][1]
            np.testing.assert_allclose(arrays[name], getattr(result.trace, name), rtol=0, atol=0.5 / scale)

    params = {m.data["injector"]: m.data for m in log.messages(topic_filter=lambda t: t.endswith("/parameters"))}
    assert params[1]["parameters"] == {"a": 1.0, "b": [1, 2]}
    assert params[2]["parameters"] == {"a": 2.0, "b": [1, 2]}

    meta = log.metadata
    assert meta["vinjector"]["interface"] == '"virtual"' or meta["vinjector"]["interface"] == "virtual"
    assert meta["run"] == {"channel": "vinjector", "timing": "immediate"}
    assert json.loads(meta["injector.1.parameters"]["a"]) == 1.0
    assert meta["vinjector.log.stats"]["dropped_total"] == "0"
    assert [(a.name, a.data) for a in log.attachments] == [("vinjector.dbc", b'VERSION ""\n')]
    assert "vinjector" in (log.library or "")


@pytest.mark.parametrize("writer", ["process", "thread"])
def test_file_passes_python_mcap_validation(tmp_path, writer):
    path = tmp_path / "run.mcap"
    _record_run(path, writer)
    check = check_file(path)
    assert check.ok, check.describe()
    assert check.messages_linear == LogFile(path).message_count() > 100


def test_trace_samples_topic(tmp_path):
    path = tmp_path / "s.mcap"
    with McapRecorder(path, writer="thread", trace_samples=True) as rec:
        start = time.time_ns()
        rec.shot(3, start, FakeResult(trace=fake_trace(20)))
    log = LogFile(path)
    samples = list(log.messages("/injector/3/trace_sample"))
    assert len(samples) == 20
    assert [m.log_time_ns - start for m in samples] == [m.data["time_ns"] for m in samples]
    assert check_file(path).ok


@pytest.mark.parametrize("writer", ["process", "thread"])
def test_drops_are_counted_never_silent(tmp_path, caplog, writer):
    path = tmp_path / "d.mcap"
    rec = McapRecorder(path, writer=writer, queue_size=1)
    # fill the queue faster than anything can be written
    for i in range(2000):
        rec.command({"cylinder": 1, "n": i})
    rec.close()
    stats = rec.stats()
    assert stats["dropped_total"] > 0
    written = len(list(LogFile(path).messages("/injector/1/command")))
    assert written + stats["dropped"]["command"] == 2000
    meta = LogFile(path).metadata["vinjector.log.stats"]
    assert json.loads(meta["dropped"])["command"] == stats["dropped"]["command"]
    assert any("dropping" in r.message for r in caplog.records)
    # after close, calls are counted as dropped too, never raise
    rec.command({"cylinder": 1})
    assert rec.stats()["dropped"]["command"] == stats["dropped"]["command"] + 1


def test_close_is_idempotent_and_flush_works(tmp_path):
    path = tmp_path / "c.mcap"
    rec = McapRecorder(path)
    rec.status({"state": "IDLE"})
    assert rec.flush()
    # flushed: readable now although not closed
    assert [m.data for m in LogFile(path).messages(S.TOPIC_STATUS)] == [{"state": "IDLE"}]
    rec.close()
    rec.close()
    assert LogFile(path).complete


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError):
        McapRecorder(tmp_path / "x.mcap", flush_interval_s=0)
    with pytest.raises(ValueError):
        McapRecorder(tmp_path / "x.mcap", writer="fork")
    with pytest.raises(OSError):
        McapRecorder(tmp_path / "no" / "such" / "dir.mcap")


def test_validator_subset():
    schema = S.FRAME_SCHEMA
    good = S.frame_dict(can.Message(arbitration_id=1, data=b"\x01"))
    assert validate_instance(good, schema) == []
    assert validate_instance({**good, "data": [256]}, schema)
    assert validate_instance({**good, "extra": 1}, schema)
    assert validate_instance({k: v for k, v in good.items() if k != "dlc"}, schema)
    assert validate_instance(True, {"type": "integer"})
    assert validate_instance({}, {"type": "object", "patternProperties": {}})  # unsupported keyword


def test_every_schema_is_readable_by_foxglove():
    from vinjector.log.validate import foxglove_schema_errors

    schemas = [v for k, v in vars(S).items() if k.endswith("_SCHEMA") and isinstance(v, dict)]
    assert len(schemas) >= 9
    for schema in schemas:
        assert foxglove_schema_errors(schema) == [], schema["title"]
    # what Foxglove's parseJsonSchema rejects
    assert foxglove_schema_errors({"type": "object", "properties": {"x": {"type": ["number", "null"]}}})
    assert foxglove_schema_errors({"type": "object"})
    assert foxglove_schema_errors({"type": "object", "properties": {"o": {"type": "object"}}})
    assert foxglove_schema_errors({"type": "object", "properties": {"a": {"type": "array", "items": {}}}})


@pytest.mark.parametrize("writer", ["thread", "process"])
def test_stats_count_the_traces_shots_bring_with_them(tmp_path, writer):
    """/log/stats `written` counts every trace in the file, a shot's own ones too (it
    counted only those the writer recomputed)."""
    path = tmp_path / "t.mcap"
    rec = McapRecorder(path, writer=writer)
    now = time.time_ns()
    for n in range(3):
        rec.shot(1, now + n, FakeResult(trace=fake_trace(50, seed=n)))
    rec.shot(1, now + 3, FakeResult())   # no trace
    assert rec.close() is None
    log = LogFile(path)
    written = [m.data for m in log.messages("/log/stats")][-1]["written"]
    assert written == {"shot": 4, "trace": 3}
    assert len(list(log.messages("/injector/1/trace"))) == 3
