"""The MCAP writer process behind ``McapRecorder(writer="process")``.

Run as ``python -m vinjector.log.writer_process``; the recorder talks to it through its
stdin/stdout:

- stdin: frames of ``<u32 little-endian length><pickle>``; the first is the config dict,
  then lists of items (see ``vinjector.log.sink``) and control tuples ``("flush", token)``
  and ``("finish", stats)``;
- stdout: lines ``ready`` (or ``error <message>``), ``written <json>`` (the items by kind
  that reached the file, after every write-out), ``failed <message>`` (once: from now on
  nothing is written, everything is counted), ``flushed <token>``, ``done <json>``.

Commands, results, frames, status and shot summaries are written as they come, and the
chunk in progress is finished and written out every ``flush_interval_s`` whatever else is
going on: traces the writer recomputes (``config["traces"]``) are computed by a process of
their own (``vinjector.log.trace_stage``, under ``SCHED_IDLE``) and written when they come
back, so they never hold the rest of the log back. If the recorder's process dies (stdin
closes without ``finish``), the file is still finished properly, with the traces still
due, summary and indexes. SIGINT and SIGTERM are ignored: the recorder decides when the
log ends. A write that fails (disk full, file or directory removed) does not stop the
process: it reads on and counts every item it could not write.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import sys
import threading
import time
from typing import Any

from vinjector.log.framing import read_frame
from vinjector.log.items import FINISH, FLUSH, LOSSLESS, TRACES

def write_stats(sink, stats: dict[str, Any]) -> None:
    """The ``/log/stats`` message and ``vinjector.log.stats`` metadata (at close)."""
    from vinjector.log import schema as S
    from vinjector.log.sink import metadata_value

    stats = dict(stats)
    stats["written"] = dict(sink.written + sink._pending)  # these stats go out with them
    # A virtual run stamps them with its simulated end and leaves out what is the host's
    # (the queue depth): the message stream of a virtual run is the same on every run.
    log_time = stats.pop("stats_time_ns", None) or time.time_ns()
    host_only = set(stats.pop("host_only", ()))
    msg = {k: stats[k] for k in ("written", "dropped", "dropped_total", "max_queue_depth",
                                 "queue_size", "traces") if k in stats and k not in host_only}
    sink.add(S.TOPIC_LOG_STATS, S.LOG_STATS_SCHEMA, log_time, msg)
    sink.add_metadata(
        S.METADATA_STATS,
        {k: metadata_value(v) for k, v in stats.items()}
        | {"stop_time_ns": str(time.time_ns())},
    )


def main() -> int:
    code = _main()
    try:
        sys.stdout.flush()
    except (OSError, ValueError):
        pass  # the recorder is gone
    os._exit(code)  # no interpreter shutdown with the reader thread possibly still in read()


def _start_trace_stage(config: dict[str, Any], frames: queue.SimpleQueue):
    """The process that recomputes traces; its results come into ``frames``."""
    from vinjector.log.trace_stage import TRACE_MEMO_SIZE, TraceStage

    return TraceStage(
        {"nice": config.get("trace_nice", 0), "idle_priority": config.get("idle_priority"),
         "trace_samples": config.get("trace_samples"),
         "trace_memo": config.get("trace_memo", TRACE_MEMO_SIZE)},
        lambda results: frames.put((TRACES, results)),
        max_backlog=int(config.get("trace_backlog", 20_000)))


class _Traces:
    """The writer's side of the trace stage: what was asked, written, lost."""

    def __init__(self, sink, stage) -> None:
        self.sink = sink
        # "written" is the sink's (``report``): a trace that came back counts once it is
        # in the file, not when it is handed to a sink that has failed or fails later
        self.counts = {"requested": 0, "not_recomputed": 0, "skipped": 0, "missing": 0}
        self._next_id = 0
        self._params_sent: dict[int, Any] = {}
        self.stage = stage
        sink.trace_stage = self.submit

    def submit(self, injector: int, log_time: int, start_time_ns: int, shot: dict[str, Any],
               interval_s: float) -> bool:
        params = self.sink._injector_params.get(injector)
        if params is None:
            self.counts["not_recomputed"] += 1
            return False
        stage = self.stage
        if self._params_sent.get(injector) is not params:
            stage.params(injector, params)
            self._params_sent[injector] = params
        self._next_id += 1
        if not stage.submit(("job", self._next_id, injector, log_time, start_time_ns,
                             shot.get("inputs") or {}, shot.get("result") or {}, interval_s)):
            self.counts["skipped"] += 1   # the shot is written with has_trace false
            return False
        self.counts["requested"] += 1
        return True

    def results(self, results: list | None) -> None:
        if results is None:  # the stage ended (or died): what it still owed is missing
            self.counts["missing"] += self.stage.in_flight
            self.stage.in_flight = 0
            return
        for _jid, injector, messages in results:
            self.stage.in_flight -= 1
            if messages is None:
                self.counts["not_recomputed"] += 1
            else:
                self.sink.add_trace_messages(injector, messages)

    def report(self, *, pending: bool = False) -> dict[str, int]:
        """The counts; ``pending``: the traces added since the last write-out count as
        written (the statistics written with them)."""
        sink = self.sink
        written = sink.recomputed_written + (sink.recomputed_pending if pending else 0)
        return {"requested": self.counts["requested"], "written": written,
                **{k: n for k, n in self.counts.items() if k != "requested"}}

    @property
    def done(self) -> bool:
        return self.stage.in_flight == 0 or not self.stage.alive

    def finish(self, next_frame, flush, drain_s: float, interval_s: float) -> None:
        """At the end of the log: the traces still due, then the stage stopped.

        ``next_frame(timeout)`` is the writer's next input (None when none came),
        ``flush()`` a write-out. The stage is waited for only while it owes traces (at most
        ``drain_s``; those not back then are missing). With none due -- none asked for, or
        all back -- it is killed, not waited for: it may still be loading the model
        (seconds on a busy machine, the whole of a short run), and it holds nothing of the
        log.
        """
        stage = self.stage
        if stage.in_flight:
            stage.hurry()   # the device has stopped: the stage may take a CPU now
            stage.close()
            # lossless (a virtual run): every trace is due, however far behind
            deadline = time.monotonic() + (3600.0 if stage.lossless else drain_s)
            last = time.monotonic()
            while not self.done and time.monotonic() < deadline:
                obj = next_frame(interval_s)
                if isinstance(obj, tuple) and obj and obj[0] == TRACES:
                    self.results(obj[1])
                if time.monotonic() - last >= interval_s:
                    flush()
                    last = time.monotonic()
        # what it still owes (time is up, or its output ended unread) will not come
        self.counts["missing"] += stage.in_flight
        stage.in_flight = 0
        stage.kill()
        stage.wait(5.0)   # reaped: its CPU time counts as ours (os.times)


def _cpu_s() -> dict[str, float]:
    """CPU seconds of this process and of the trace stage (once it has ended)."""
    t = os.times()
    return {"writer": t.user + t.system, "trace_stage": t.children_user + t.children_system}


def _main() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    stdin = sys.stdin.buffer
    out = sys.stdout

    def say(line: str) -> None:
        # The recorder's process may be gone (killed): nobody is left to tell, but the file
        # must still be finished, so a broken pipe here is not an error.
        try:
            out.write(line + "\n")
            out.flush()
        except (BrokenPipeError, ValueError):
            pass
        except OSError as exc:
            print(f"vinjector log writer: cannot report to the recorder: {exc!r}",
                  file=sys.stderr)

    config = read_frame(stdin)
    if config is None:
        return 1
    nice = int(config.get("nice", 0))
    if nice and hasattr(os, "nice"):
        try:  # the device comes first when CPUs are short
            os.nice(nice)
        except OSError:
            pass
    frames: queue.SimpleQueue = queue.SimpleQueue()
    # The trace stage first (at our niceness, which it inherits): its start-up (the
    # physics, compiled) then runs beside ours instead of after it. Its threads unpickle
    # nothing of ours, so they may run while we import.
    stage = _start_trace_stage(config, frames) if config.get("traces") else None
    # The physics before our reader thread starts: it unpickles shot results
    # (vinjector.physics.result) while the writer may import vinjector.physics; two threads
    # importing one package's modules at once can see it half initialised (ImportError).
    import vinjector.physics  # noqa: F401

    try:
        from vinjector.log.sink import FlushTimer, McapSink

        sink = McapSink(
            config["path"],
            chunk_size=config["chunk_size"],
            compression=config["compression"],
            trace_samples=config["trace_samples"],
        )
        for name, data in config.get("metadata", []):
            sink.add_metadata(name, data)
        if not sink.flush():
            raise OSError(sink.first_error)
    except Exception as exc:  # noqa: BLE001 - reported to the recorder
        say(f"error {type(exc).__name__}: {exc}")
        if stage is not None:
            stage.kill()
        return 1
    traces = _Traces(sink, stage) if stage is not None else None
    # The trace encoder is compiled (numba); loading it takes ~1 s, longer on a busy
    # machine. Loaded at the first trace, it would hold everything behind that trace off
    # the disk for that long, so it is loaded before the recorder is told we are ready.
    from vinjector.log.trace_codec import warm_up

    warm_up()
    say("ready")

    interval = float(config["flush_interval_s"])
    drain_s = float(config.get("trace_drain_timeout_s", 60.0))

    def reader() -> None:
        try:
            while True:
                obj = read_frame(stdin)
                frames.put(obj)
                if obj is None:
                    return
        except Exception as exc:  # noqa: BLE001
            print(f"vinjector log writer: bad input: {exc!r}", file=sys.stderr)
            frames.put(None)

    reported: dict[str, int] = {}
    failure_said = False

    def flush() -> None:
        nonlocal failure_said
        sink.flush()
        if sink.written != reported:
            reported.clear()
            reported.update(sink.written)
            say("written " + json.dumps(reported))
        if sink.failed and not failure_said:
            failure_said = True
            say("failed " + sink.first_error)
        timer.done()

    def next_frame(timeout: float) -> Any:
        try:
            return frames.get(timeout=timeout)
        except queue.Empty:
            return None

    def end(stats: dict[str, Any]) -> None:
        """Traces still due, then statistics, summary and indexes."""
        if traces is not None:
            traces.finish(next_frame, flush, drain_s, interval)
            stats = dict(stats, traces=traces.report(pending=True))
        write_stats(sink, stats)
        sink.finish()
        flush()

    def summary() -> str:
        return json.dumps({"written": dict(sink.written), "messages": sink.messages,
                           "not_written": dict(sink.not_written),
                           "first_error": sink.first_error,
                           "traces": traces.report() if traces is not None else None,
                           "cpu_s": _cpu_s()})

    reader_thread = threading.Thread(target=reader, daemon=True)
    reader_thread.start()
    timer = FlushTimer(interval)
    try:
        while True:
            obj = timer.get(frames, ())
            if obj is None:  # the recorder's process went away: finish what we have
                end({"dropped": {}, "dropped_total": 0, "parent_lost": True})
                return 0
            if isinstance(obj, tuple) and obj:
                tag = obj[0]
                if tag == TRACES:
                    traces.results(obj[1])
                    timer.dirty = True
                elif tag == FLUSH:
                    flush()
                    say(f"flushed {obj[1]}")
                    continue
                elif tag == FINISH:
                    end(obj[1])
                    say("done " + summary())
                    # the recorder closes our stdin now; exit only after the reader saw it
                    # (a daemon thread blocked in read() aborts interpreter shutdown)
                    reader_thread.join(10.0)
                    return 0
            elif isinstance(obj, list):
                for item in obj:
                    if item[0] == LOSSLESS:
                        if traces is not None:
                            traces.stage.lossless = True
                        continue
                    sink.handle(item)
                timer.dirty = timer.dirty or bool(obj)
            if timer.due:
                flush()
    except BaseException as exc:  # noqa: BLE001
        print(f"vinjector log writer: failed: {exc!r}", file=sys.stderr)
        sink.flush()
        say(f"error {type(exc).__name__}: {exc}")
        return 1


if __name__ == "__main__":
    sys.exit(main())
