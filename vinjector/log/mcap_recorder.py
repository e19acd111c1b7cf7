"""``McapRecorder``: the device's log, written to an MCAP file off the hot path.

The device calls the ``Recorder`` methods on its command-to-result path; each of them only
puts a tuple of the values handed in on a queue (no copying, encoding or I/O). A feeder
thread turns queued items into compact plain tuples (``vinjector.log.sink``) and hands
them to the writer, which expands them:

- ``writer="process"`` (default): a child process (``vinjector.log.writer_process``) that
  encodes JSON, compresses and writes, so the encoding of full traces neither holds the
  device's GIL nor shares its core. Traces it recomputes come from a stage of their own
  (``vinjector.log.trace_stage``) and never hold the rest of the log back. If the device
  process is killed, the child still finishes the file (summary and indexes) with
  everything it had received.
- ``writer="thread"``: the same in a thread of this process (no child; for small logs).

Either way everything received is written out every ``flush_interval_s`` (0.25 s): a run
killed with SIGKILL, writer included, leaves a file whose commands, results, frames,
status and shots older than about that are readable by ``vinjector.log.reader`` (which
copes with the missing summary); traces may be missing for the last shots (their shot
says ``has_trace`` and no ``/injector/N/trace`` message has its ``start_time_ns``).
``close()`` drains the queue and writes the summary and indexes.

Nothing is lost silently: an item the queue could not take (full or closed) is dropped and
counted; a write that fails (disk full, the file or its directory removed) stops the
writing and every item not written from then on is counted. ``close()`` returns a
``LogFailures`` (None when everything reached the file; also ``failures``), whose
``line()`` is what the commands print on stderr before exiting with status 1.
"""

from __future__ import annotations

import atexit
import json
import logging
import math
import os
import platform
import queue
import shlex
import subprocess
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from vinjector.device.records import parameters_metadata
from vinjector.log import schema as S
from vinjector.log.child import module_command
from vinjector.log.items import (
    ATTACHMENT,
    COMMAND,
    CONTROL,
    FINISH,
    FLUSH,
    FRAME,
    LOSSLESS,
    METADATA,
    RESULT,
    SHOT,
    SHOT_COMPACT,
    STATUS,
    STOP,
)
from vinjector.log.recorder import Recorder
from vinjector.log.sink import (
    COMPRESSIONS,
    FlushTimer,
    McapSink,
    ParamsTracker,
    compact_shot,
    dist_version,
    make_picklable,
    metadata_value,
    shot_item,
)
from vinjector.log.trace_stage import TRACE_MEMO_SIZE

if TYPE_CHECKING:  # pragma: no cover
    import can

    from vinjector.device.records import CommandRecord, ResultRecord, StatusRecord
    from vinjector.physics.result import ShotResult

log = logging.getLogger(__name__)

_BATCH_COST = 64  # feeder batch size (a shot with trace costs 8, anything else 1)
# How long the first record waits for the writer process to start (it takes 1-5 s; far
# more means it hangs).
WRITER_START_TIMEOUT_S = 300.0
_GATHER_S = 0.005  # the feeder wakes at most ~200 times/s: fewer GIL hand-overs on the hot path


@dataclass
class LogFailures:
    """What a log could not record: items by kind (``frame``, ``command``, ``result``,
    ``shot``, ``status``, ``metadata``, ``attachment``; ``trace`` for a trace a shot
    announces that is not in the file) and why."""

    path: str
    not_written: dict[str, int]
    first_error: str | None = None

    @property
    def total(self) -> int:
        return sum(self.not_written.values())

    def line(self) -> str:
        """One line for stderr."""
        kinds = ", ".join(f"{n:,} {kind}" for kind, n in sorted(self.not_written.items()))
        why = self.first_error or "the writer could not keep up (queue full) or stopped"
        return f"vinjector: log {self.path}: {self.total:,} records not written ({kinds}): {why}"


def report_failures(recorder: Recorder, stream=None) -> int:
    """Close ``recorder``; print its ``LogFailures`` line on ``stream`` (stderr) if any.
    -> the exit status the commands use for it: 1, else 0."""
    failures = recorder.close()
    if failures is None:
        failures = getattr(recorder, "failures", None)
    if not failures:
        return 0
    print(failures.line(), file=stream or sys.stderr, flush=True)
    return 1


class McapRecorder(Recorder):
    """Log everything the device reports to an MCAP file.

    :param path: the ``.mcap`` file to write (overwritten).
    :param chunk_size: uncompressed bytes after which a chunk is finished early.
    :param flush_interval_s: everything received is written to the file at least this
        often (crash safety: what is older survives a SIGKILL of the whole process group).
    :param queue_size: items the writer may fall behind by before new ones are dropped
        (and counted). The default holds more than 30 s of the device benchmark
        (1,000 commands/s, ~5 items per command) even if the writer stood still.
    :param trace_samples: also write every trace sample as its own message on
        ``/injector/N/trace_sample`` (time-series plots of traces in Foxglove; large).
    :param trace_interval_s: the trace sample interval the device should use for the shots
        it reports here (the device reads ``recorder.trace_interval_s``); None: no traces.
    :param writer: ``"process"`` (default) or ``"thread"``.
    :param writer_idle_priority: run the trace stage (the process that recomputes traces)
        under Linux's ``SCHED_IDLE`` policy (default True): it gets a CPU only when nothing
        else wants one, so it never delays the device; traces then come late, never the
        rest of the log. (The writer process itself runs at ``writer_nice``.)
    :param trace_backlog: traces the trace stage may fall behind by; shots beyond it are
        written without trace (``has_trace`` false, counted as ``skipped``).
    :param trace_drain_timeout_s: at ``close()``, how long to wait for the traces still
        due; those not back by then are counted as missing.
    :param traces_in_writer: with the process writer and a ``trace_interval_s``, the device
        computes its shots without traces and the writer process recomputes each trace from
        the shot's exact logged inputs and parameters (the model is deterministic, and
        sampling does not change its steps: the recomputed summary is checked against the
        logged one). Sampling, stacking and pickling ~11 kB of trace per shot then cost the
        device's process nothing. Shots handed in with a trace are written as they are.
        Default True; ``computes_traces`` tells whether it is in effect.
    :param compression: ``"zstd"`` (default), ``"lz4"`` or ``""``.
    :param run_metadata: extra entries for the ``vinjector`` metadata record.
    :param writer_nice: niceness added to the writer process (default 10): where CPUs are
        short the device runs first and the writer catches up from the queue.
    :param trace_memo: recomputed traces the trace stage keeps per injector by the shot's
        exact inputs (default ``trace_stage.TRACE_MEMO_SIZE``, 64; 0 = none): a repeated
        shot's trace is the kept one, bit for bit, checked against its logged summary as a
        fresh one is, for its encoding instead of a re-run.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        chunk_size: int = 256 * 1024,
        flush_interval_s: float = 0.25,
        queue_size: int = 200_000,
        trace_samples: bool = False,
        trace_interval_s: float | None = 10e-6,
        writer: str = "process",
        compression: str = "zstd",
        run_metadata: dict[str, Any] | None = None,
        writer_nice: int = 10,
        traces_in_writer: bool = True,
        writer_idle_priority: bool = True,
        trace_backlog: int = 20_000,
        trace_drain_timeout_s: float = 60.0,
        trace_memo: int = TRACE_MEMO_SIZE,
    ) -> None:
        if not (flush_interval_s > 0 and math.isfinite(flush_interval_s)):
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size!r}")
        if isinstance(trace_memo, bool) or not isinstance(trace_memo, int) \
                or not 0 <= trace_memo <= 100_000:
            raise ValueError(f"trace_memo must be a whole number 0..100000, got {trace_memo!r}")
        if writer not in ("process", "thread"):
            raise ValueError(f"writer must be 'process' or 'thread', got {writer!r}")
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {sorted(COMPRESSIONS)}, got {compression!r}")
        self.path = os.fspath(path)
        self.flush_interval_s = float(flush_interval_s)
        self.queue_size = int(queue_size)
        self.trace_samples = bool(trace_samples)
        self.trace_memo = trace_memo
        self.trace_interval_s = trace_interval_s
        self.writer = writer
        self.computes_traces = bool(traces_in_writer and writer == "process"
                                    and trace_interval_s)
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._sent: Counter[str] = Counter()
        self._dropped: Counter[str] = Counter()
        self._drop_lock = threading.Lock()
        self._max_depth = 0
        self._closed = False
        self._close_lock = threading.Lock()
        self._error: BaseException | None = None
        self._writer_error: str | None = None   # the writer's first write failure
        self._written: dict[str, int] = {}        # confirmed in the file, by kind
        self._failures: LogFailures | None = None
        self._flush_waiters: dict[int, threading.Event] = {}
        self._done = threading.Event()   # the writer said "done", or its output ended
        self._drain_timeout_s = float(trace_drain_timeout_s)
        self._params = ParamsTracker()
        self._child_result: dict[str, Any] = {}
        # The clock records are stamped on (``use_clock``: the device's, virtual time in a
        # virtual run); lossless: a full queue makes the caller wait instead of dropping.
        self._now_ns = time.time_ns
        self.clock = None
        self._lossless = False
        # The writer process starts in the background (imports, compiled encoders: 1-5 s)
        # while the caller goes on (a device compiles its physics meanwhile); the first
        # record waits for it, so nothing is held outside the file's reach any longer than
        # once it runs.
        self._writer_ready = True
        self._writer_started = threading.Event()

        started_ns = time.time_ns()
        run = {
            "vinjector_version": _vinjector_version(),
            "python": sys.version.split()[0],
            "platform": platform.platform(),
            "python_can_version": dist_version("python-can"),
            "mcap_version": dist_version("mcap"),
            "command_line": shlex.join(sys.argv),
            "argv": metadata_value(sys.argv),
            "pid": str(os.getpid()),
            "start_time_ns": str(started_ns),
            "start_time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(started_ns / 1e9)),
            "log_writer": writer,
            **{str(k): metadata_value(v) for k, v in (run_metadata or {}).items()},
        }
        config = {
            "path": self.path,
            "chunk_size": int(chunk_size),
            "compression": compression,
            "trace_samples": self.trace_samples,
            "flush_interval_s": self.flush_interval_s,
            "nice": int(writer_nice),
            "idle_priority": bool(writer_idle_priority),
            "traces": self.computes_traces,
            "trace_backlog": int(trace_backlog),
            "trace_memo": trace_memo,
            "trace_drain_timeout_s": float(trace_drain_timeout_s),
            "metadata": [(S.METADATA_RUN, run)],
        }
        if writer == "process":
            self._start_process(config)
            target = self._feed_process
        else:
            self._sink = McapSink(
                self.path, chunk_size=int(chunk_size), compression=compression,
                trace_samples=self.trace_samples,
            )
            self._sink.add_metadata(S.METADATA_RUN, run)
            if not self._sink.flush():
                self._sink.abandon()
                raise OSError(f"cannot write {self.path}: {self._sink.first_error}")
            # The compiled trace encoder now, not at the first trace, where loading it
            # (1-2 s without the physics loaded) would hold everything after it off the disk.
            from vinjector.log.trace_codec import warm_up

            warm_up()
            target = self._run_thread
        self._thread = threading.Thread(target=target, name="vinjector-mcap-writer", daemon=True)
        self._thread.start()
        atexit.register(self.close)

    # ---------------------------------------------------------------- hot path (enqueue)

    def use_clock(self, clock: Any) -> None:
        """Stamp what is recorded on ``clock`` (the device calls this when it starts). On
        a virtual clock the log is lossless and deterministic: a full queue makes the run
        wait (it costs no simulated time) instead of dropping, traces are never skipped."""
        self.clock = clock
        self._now_ns = clock.time_ns
        if getattr(clock, "virtual", False) and not self._lossless:
            self._lossless = True
            self._queue.put((LOSSLESS,))

    def _put(self, item: tuple) -> None:
        if not self._writer_ready:
            self._await_writer()
        depth = self._queue.qsize()
        if self._lossless and depth >= self.queue_size:
            while (depth >= self.queue_size and not self._closed and self._error is None
                   and self._thread.is_alive()):
                time.sleep(0.001)
                depth = self._queue.qsize()
        if self._closed or depth >= self.queue_size:
            self._count_drop(item[0])
            return
        if depth > self._max_depth:
            self._max_depth = depth
        self._queue.put(item)

    def _count_drop(self, kind: str, n: int = 1) -> None:
        with self._drop_lock:
            first = not self._dropped
            self._dropped[kind] += n
        if first:
            log.warning("McapRecorder(%s): dropping %s items (queue full, closed or writer failed); counted",
                        self.path, kind)

    # The records handed in are the recorder's from then on (they are not copied: the
    # device builds a new one per event).

    def frame(self, direction: str, msg: "can.Message") -> None:
        self._put((FRAME, self._now_ns(), direction, msg))

    def command(self, record: "CommandRecord") -> None:
        self._put((COMMAND, self._now_ns(), record))

    def result(self, record: "ResultRecord") -> None:
        self._put((RESULT, self._now_ns(), record))

    def shot(self, injector: int, start_time_ns: int, result: "ShotResult") -> None:
        self._put((SHOT, self._now_ns(), injector, start_time_ns, result))

    def status(self, record: "StatusRecord") -> None:
        self._put((STATUS, self._now_ns(), record))

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._put((METADATA, self._now_ns(), str(name), dict(data)))

    def attachment(self, name: str, data: bytes, media_type: str) -> None:
        self._put((ATTACHMENT, self._now_ns(), str(name), bytes(data), str(media_type)))

    def injector_parameters(self, injector: int, params: Any) -> None:
        """Record an injector's full parameter set as the device does (metadata
        ``injector.N.parameters``, each value its JSON text: ``parameters_metadata``),
        which ``replay --verify`` uses. For logs written without a device (e.g.
        ``vinjector shot --log``)."""
        values = params.to_dict() if hasattr(params, "to_dict") else dict(params)
        self.metadata(S.parameters_metadata_name(injector), parameters_metadata(values))

    def attach_file(self, path: str | os.PathLike, media_type: str | None = None) -> None:
        """Attach a file (e.g. the DBC) under its base name."""
        p = os.fspath(path)
        if media_type is None:
            media_type = S.DBC_MEDIA_TYPE if p.lower().endswith(".dbc") else "application/octet-stream"
        with open(p, "rb") as f:
            self.attachment(os.path.basename(p), f.read(), media_type)

    # ---------------------------------------------------------------- control

    def flush(self, timeout: float | None = 30.0) -> bool:
        """Wait until everything enqueued so far is in the file (chunk finished, flushed)."""
        if self._closed:
            return True
        done = threading.Event()
        self._queue.put((FLUSH, done))
        return done.wait(timeout)

    def stats(self) -> dict[str, Any]:
        """Counters: items handed to the writer, confirmed written and dropped, by kind;
        queue depth."""
        with self._drop_lock:
            dropped = dict(self._dropped)
        return {
            "sent": dict(self._sent),
            "written": dict(self._child_result.get("written", self._written)),
            "dropped": dropped,
            "dropped_total": sum(dropped.values()),
            "queue_depth": self._queue.qsize(),
            "max_queue_depth": self._max_depth,
            "queue_size": self.queue_size,
            "traces": self._child_result.get("traces"),
            "cpu_s": self._child_result.get("cpu_s"),   # writer and trace stage, at close
        }

    @property
    def dropped(self) -> int:
        with self._drop_lock:
            return sum(self._dropped.values())

    @property
    def failures(self) -> LogFailures | None:
        """After ``close()``: what could not be recorded, or None when everything was."""
        return self._failures

    def close(self) -> LogFailures | None:
        """Drain the queue, write statistics, summary and indexes, close the file.
        -> ``LogFailures`` when anything could not be recorded (also ``failures``)."""
        with self._close_lock:
            if self._closed:
                return self._failures
            self._closed = True
            atexit.unregister(self.close)
            self._queue.put((STOP,))
            self._thread.join()
            self._failures = self._account()
        return self._failures   # the commands print its line (the writer's first failure
                                # was logged when it happened)

    def _account(self) -> LogFailures | None:
        """Every item offered (sent to the writer or dropped) that is not confirmed in the
        file, by kind; and the traces announced (``has_trace``) that are not there."""
        with self._drop_lock:
            offered = Counter(self._sent) + Counter(self._dropped)
        written = Counter(self._child_result.get("written", self._written))
        missing = {k: n - written.get(k, 0) for k, n in offered.items() if n > written.get(k, 0)}
        traces = self._child_result.get("traces") or {}
        # recomputed traces asked for against those written (a shot's own trace is in the
        # file's "trace" count too)
        lost_traces = traces.get("requested", 0) - traces.get("written", written.get("trace", 0))
        if lost_traces > 0:
            missing["trace"] = lost_traces
        if not missing:
            return None
        why = self._writer_error or self._child_result.get("first_error")
        if why is None and self._error is not None:
            why = f"the log writer stopped: {self._error}"
        if why is None and self.dropped:
            why = "the writer could not keep up (queue full)"
        if why is None and set(missing) == {"trace"}:
            why = "traces not recomputed in time, or their re-run disagreed with the shot"
        return LogFailures(self.path, missing, why)

    def _final_stats(self) -> dict[str, Any]:
        stats = self.stats()
        del stats["queue_depth"], stats["written"], stats["traces"], stats["cpu_s"]
        if self._lossless:
            # a virtual run: the stats message goes at the run's (simulated) end, and
            # without the queue depth, which is the host's, not the run's
            stats["stats_time_ns"] = self._now_ns()
            stats["host_only"] = ["max_queue_depth"]
        return stats

    # ---------------------------------------------------------------- normalizing

    def _plain(self, item: tuple) -> tuple:
        kind, t = item[0], item[1]
        if kind == FRAME:
            return (FRAME, t, item[2], S.frame_tuple(item[3], item[2] == "rx"))
        if kind == SHOT:
            recompute = self.trace_interval_s if self.computes_traces else None
            compact = compact_shot(t, item[2], item[3], item[4], self._params, recompute)
            if compact is not None:
                return compact
            return shot_item(t, item[2], item[3], item[4], self._params,
                             recompute_trace_s=recompute)
        if kind == COMMAND or kind == RESULT or kind == STATUS:
            return item  # made plain by the writer
        if kind == METADATA:
            return (METADATA, t, item[2], {str(k): metadata_value(v) for k, v in item[3].items()})
        if kind == ATTACHMENT:
            return item
        raise AssertionError(kind)

    def _drain_after_failure(self, exc: BaseException, pending: list[tuple] = (),
                             stopped: bool = False) -> None:
        """The writer failed: log it, count what cannot be written, keep the hot path free
        (until ``close()``'s stop; ``stopped``: that was already taken)."""
        self._error = exc
        log.error("McapRecorder(%s): writer failed: %r", self.path, exc)
        for item in pending:
            kind = SHOT if item[0] == SHOT_COMPACT else item[0]
            self._sent[kind] -= 1   # counted as dropped instead
            self._count_drop(kind)
        while True:
            if stopped:
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    return
            else:
                item = self._queue.get()
            if item[0] == STOP:
                return
            if item[0] == FLUSH:
                item[1].set()
                continue
            if item[0] == LOSSLESS:
                continue
            self._count_drop(item[0])

    def _note_failure(self, message: str) -> None:
        if self._writer_error is None:
            self._writer_error = message
            log.error("McapRecorder(%s): cannot write the log: %s; every record from now "
                      "on is counted as not written", self.path, message)

    # ---------------------------------------------------------------- thread writer

    def _run_thread(self) -> None:
        q, sink = self._queue, self._sink
        timer = FlushTimer(self.flush_interval_s)

        def flush() -> None:
            sink.flush()
            self._written = dict(sink.written)
            if sink.failed:
                self._note_failure(sink.first_error)
            timer.done()

        try:
            while True:
                item = timer.get(q)
                if item is not None:
                    if item[0] == STOP:
                        break
                    if item[0] == FLUSH:
                        flush()
                        item[1].set()
                        continue
                    if item[0] == LOSSLESS:   # traces are computed here, in line
                        continue
                    self._sent[item[0]] += 1
                    sink.handle(self._plain(item))
                    timer.dirty = True
                if timer.due:
                    flush()
            from vinjector.log.writer_process import write_stats

            write_stats(sink, self._final_stats())
            sink.finish()
            flush()
            self._child_result = {"written": dict(sink.written),
                                  "first_error": sink.first_error}
        except BaseException as exc:  # noqa: BLE001 - reported at close
            sink.flush()
            self._written = dict(sink.written)
            sink.abandon()
            self._drain_after_failure(exc)

    # ---------------------------------------------------------------- process writer

    def _start_process(self, config: dict[str, Any]) -> None:
        from vinjector.log.framing import frame_bytes

        try:  # the common mistakes (no such directory, no permission) said at once
            with open(self.path, "ab"):
                pass
        except OSError as exc:
            raise OSError(f"cannot write {self.path}: {exc}") from None
        # the child must import this same vinjector, wherever it came from
        argv, env = module_command("vinjector.log.writer_process")
        self._proc = subprocess.Popen(
            argv,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
            bufsize=0,
            close_fds=True,
        )
        self._stdin_fd = self._proc.stdin.fileno()
        self._write_all(frame_bytes(config))
        self._writer_ready = False
        # the writer's reports ("ready", written counts, failures, flush and finish
        # replies) are read as they come: it must never wait on a full pipe
        self._listener = threading.Thread(target=self._listen, name="vinjector-mcap-replies",
                                          daemon=True)
        self._listener.start()

    def _await_writer(self) -> None:
        """Until the writer process is ready (or has failed: its reason is then the log's
        failure, and what follows is counted as not written)."""
        if not self._writer_started.wait(WRITER_START_TIMEOUT_S):
            self._note_failure(f"the log writer did not start within "
                               f"{WRITER_START_TIMEOUT_S:g} s")
        self._writer_ready = True

    def _listen(self) -> None:
        try:
            for raw in self._proc.stdout:
                try:
                    self._on_reply(raw.decode(errors="replace").rstrip("\n"))
                except Exception:  # noqa: BLE001 - a bad reply must not stop the listening
                    log.exception("McapRecorder(%s): bad reply from the writer: %r",
                                  self.path, raw)
        except (OSError, ValueError):
            pass
        finally:
            if not self._writer_started.is_set():
                self._note_failure("the log writer ended before it was ready")
                self._writer_started.set()
            for waiter in list(self._flush_waiters.values()):  # the writer is gone
                waiter.set()
            self._done.set()

    def _on_reply(self, line: str) -> None:
        tag, _, rest = line.partition(" ")
        if tag == "ready":
            self._writer_started.set()
        elif tag == "written":
            self._written = json.loads(rest)
        elif tag == "flushed":
            waiter = self._flush_waiters.pop(int(rest), None)
            if waiter is not None:
                waiter.set()
        elif tag == "failed":
            self._note_failure(rest)
        elif tag == "done":
            self._child_result = json.loads(rest)
            self._done.set()
        elif tag == "error":
            self._note_failure(f"cannot write {self.path}: {rest}"
                               if not self._writer_started.is_set()
                               else f"the log writer failed: {rest}")
            self._writer_started.set()

    def _write_all(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self._stdin_fd, view)
            view = view[n:]

    def _feed_process(self) -> None:
        from vinjector.log.framing import frame_bytes

        q = self._queue
        batch: list[tuple] = []
        stop = None
        try:
            while True:
                item = q.get()
                if item[0] not in CONTROL and q.qsize() < _BATCH_COST:
                    # let a batch gather instead of waking (and taking the GIL) for every
                    # item; with a backlog, no pause
                    time.sleep(_GATHER_S)
                cost = 0
                stop = flush = None
                while True:
                    kind = item[0]
                    if kind == STOP:
                        stop = item
                        break
                    if kind == FLUSH:
                        flush = item
                        break
                    if kind == LOSSLESS:
                        batch.append(item)
                        try:
                            item = q.get_nowait()
                        except queue.Empty:
                            break
                        continue
                    batch.append(self._plain(item))
                    self._sent[kind] += 1
                    cost += 8 if kind == SHOT else 1
                    if cost >= _BATCH_COST:
                        break
                    try:
                        item = q.get_nowait()
                    except queue.Empty:
                        break
                if batch:
                    try:
                        data = frame_bytes(batch)
                    except Exception:  # noqa: BLE001 - something the device handed us does not pickle
                        data = frame_bytes([make_picklable(it) for it in batch])
                    self._write_all(data)
                    batch = []
                if flush is not None:
                    token = id(flush[1])
                    self._flush_waiters[token] = flush[1]
                    self._write_all(frame_bytes((FLUSH, token)))
                if stop is not None:
                    self._write_all(frame_bytes((FINISH, self._final_stats())))
                    # the writer waits up to trace_drain_timeout_s for traces still due
                    # (lossless, a virtual run: the traces may be far behind, all are due)
                    limit = 3600.0 if self._lossless else self._drain_timeout_s + 60.0
                    if not self._done.wait(limit):
                        self._proc.kill()
                    self._proc.stdin.close()
                    self._proc.wait()
                    self._listener.join()
                    if not self._child_result:
                        raise OSError("the log writer ended without finishing the file")
                    return
        except BaseException as exc:  # noqa: BLE001 - reported at close
            try:
                self._proc.stdin.close()
            except OSError:
                pass
            self._drain_after_failure(exc, batch, stopped=stop is not None)
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()


def _vinjector_version() -> str:
    from vinjector import __version__

    return __version__
