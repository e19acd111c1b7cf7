"""``McapRecorder.close()`` with traces recomputed by the trace stage: it waits for the
traces still due, not for the stage itself.

The stage starts in the background and loads the model (seconds on a busy machine), so a
short run may end before it is up. ``held_trace_stage`` (conftest) holds its start-up
until released, as such a machine would."""

from __future__ import annotations

import threading
import time

from log_fakes import FakeResult, fake_trace

from vinjector import default_parameters, simulate_shot
from vinjector.log import schema as S
from vinjector.log.mcap_recorder import McapRecorder
from vinjector.log.reader import LogFile
from vinjector.log.validate import check_file

NO_TRACES = {"requested": 0, "written": 0, "not_recomputed": 0, "skipped": 0, "missing": 0}


def _stats(log: LogFile) -> dict:
    return [m.data for m in log.messages(S.TOPIC_LOG_STATS)][-1]


def _timed_close(rec: McapRecorder):
    t0 = time.monotonic()
    failures = rec.close()
    return failures, time.monotonic() - t0


def test_close_does_not_wait_for_the_trace_stage_to_start(tmp_path, held_trace_stage):
    """No trace is due from the stage (the shot brings its own): close() does not wait
    for the stage's start-up. It did, until the stage ended or for 5 s."""
    path = tmp_path / "short.mcap"
    rec = McapRecorder(path)
    assert rec.computes_traces
    rec.command({"cylinder": 1, "counter": 1, "status": "ACCEPTED"})  # the writer is up
    rec.shot(1, time.time_ns(), FakeResult(trace=fake_trace(50)))
    failures, took_s = _timed_close(rec)
    assert failures is None
    # the old close took >= 5 s here (its limit for the held stage)
    assert took_s < 3.0, f"close took {took_s:.2f} s with the trace stage still starting"
    log = LogFile(path)
    assert log.complete
    check = check_file(path)
    assert check.ok, check.describe()
    stats = _stats(log)
    assert stats["written"] == {"command": 1, "shot": 1, "trace": 1}
    assert stats["traces"] == NO_TRACES
    assert rec.stats()["traces"] == NO_TRACES


def _recomputed_shot(rec: McapRecorder) -> int:
    """A real shot without trace, which the trace stage is to recompute; -> its start."""
    params = default_parameters()
    rec.injector_parameters(1, params)
    start = time.time_ns()
    rec.shot(1, start, simulate_shot(500e-6, 800e5, params))
    assert rec.flush()   # the shot is in the file, its trace due from the stage
    return start


def test_close_waits_for_the_traces_still_due(tmp_path, held_trace_stage):
    path = tmp_path / "due.mcap"
    rec = McapRecorder(path)
    start = _recomputed_shot(rec)
    threading.Timer(1.0, held_trace_stage.release).start()
    failures, took_s = _timed_close(rec)
    assert failures is None
    assert took_s >= 1.0   # it waited for the stage, which owed a trace
    log = LogFile(path)
    assert log.complete
    (shot,) = [m.data for m in log.messages("/injector/1/shot")]
    assert shot["has_trace"] is True
    assert [m.data["start_time_ns"] for m in log.messages("/injector/1/trace")] == [start]
    assert _stats(log)["traces"] == dict(NO_TRACES, requested=1, written=1)


def test_traces_not_back_in_time_are_counted_missing(tmp_path, held_trace_stage):
    """The stage never starts within ``trace_drain_timeout_s``: its trace is missing
    (the shot says has_trace, no trace message has its start) and counted, promptly."""
    path = tmp_path / "late.mcap"
    rec = McapRecorder(path, trace_drain_timeout_s=0.5)
    start = _recomputed_shot(rec)
    failures, took_s = _timed_close(rec)
    assert took_s < 3.5, f"close took {took_s:.2f} s for a 0.5 s drain limit"
    assert failures is not None and failures.not_written == {"trace": 1}
    assert "traces not recomputed in time" in failures.line()
    log = LogFile(path)
    assert log.complete
    (shot,) = [m.data for m in log.messages("/injector/1/shot")]
    assert shot["start_time_ns"] == start and shot["has_trace"] is True
    assert not list(log.messages("/injector/1/trace"))
    assert _stats(log)["traces"] == dict(NO_TRACES, requested=1, missing=1)
