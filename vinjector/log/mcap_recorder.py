"""``McapRecorder``: the device's log, written to an MCAP file off the hot path.

The device calls the ``Recorder`` methods on its command-to-result path; each of them only
puts a tuple on a queue (no encoding, no I/O). A feeder thread turns queued items into
plain data (``vinjector.log.sink``) and hands them to the writer:

- ``writer="process"`` (default): a child process (``vinjector.log.writer_process``) that
  encodes JSON, compresses and writes, so the encoding of full traces neither holds the
  device's GIL nor shares its core. If the device process is killed, the child still
  finishes the file (summary and indexes) with everything it had received.
- ``writer="thread"``: the same in a thread of this process (no child; for small logs).

Either way the chunk in progress is finished and flushed every ``flush_interval_s``
(0.5 s): a run killed with SIGKILL, writer included, leaves a file whose messages older than
about that are readable by ``vinjector.log.reader`` (which copes with the missing summary).
``close()`` drains the queue and writes the summary and indexes.

The queue is bounded (``queue_size`` items). When it is full the new item is dropped and
counted -- never silently: the counts are in ``stats()``, in the ``/log/stats`` message and
the ``vinjector.log.stats`` metadata written at close, and a warning is logged.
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
from typing import TYPE_CHECKING, Any

from vinjector.log import schema as S
from vinjector.log.recorder import Recorder
from vinjector.log.sink import (
    COMPRESSIONS,
    McapSink,
    ParamsTracker,
    dist_version,
    make_picklable,
    metadata_value,
    shot_item,
)

if TYPE_CHECKING:  # pragma: no cover
    import can

    from vinjector.physics.result import ShotResult

log = logging.getLogger(__name__)

# queue item kinds (index into _KIND_NAMES)
_FRAME, _COMMAND, _RESULT, _SHOT, _STATUS, _METADATA, _ATTACHMENT, _FLUSH, _STOP = range(9)
_KIND_NAMES = ("frame", "command", "result", "shot", "status", "metadata", "attachment")
_BATCH_COST = 64  # feeder batch size (a shot with trace costs 8, anything else 1)
_GATHER_S = 0.005  # the feeder wakes at most ~200 times/s: fewer GIL hand-overs on the hot path


class McapRecorder(Recorder):
    """Log everything the device reports to an MCAP file.

    :param path: the ``.mcap`` file to write (overwritten).
    :param chunk_size: uncompressed bytes after which a chunk is finished early.
    :param flush_interval_s: the chunk in progress is finished and flushed to the file at
        least this often (crash safety: what is older survives a SIGKILL).
    :param queue_size: items the writer may fall behind by before new ones are dropped
        (and counted). The default holds more than 30 s of the device benchmark
        (1,000 commands/s, ~5 items per command) even if the writer stood still.
    :param trace_samples: also write every trace sample as its own message on
        ``/injector/N/trace_sample`` (time-series plots of traces in Foxglove; large).
    :param trace_interval_s: the trace sample interval the device should use for the shots
        it reports here (the device reads ``recorder.trace_interval_s``); None: no traces.
    :param writer: ``"process"`` (default) or ``"thread"``.
    :param writer_idle_priority: run the writer process under Linux's ``SCHED_IDLE``
        policy (default True): it gets a CPU only when nothing else wants one, so it never
        delays the device; the queue absorbs its lag (and counts drops if it overflows).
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
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        chunk_size: int = 256 * 1024,
        flush_interval_s: float = 0.5,
        queue_size: int = 200_000,
        trace_samples: bool = False,
        trace_interval_s: float | None = 10e-6,
        writer: str = "process",
        compression: str = "zstd",
        run_metadata: dict[str, Any] | None = None,
        writer_nice: int = 10,
        traces_in_writer: bool = True,
        writer_idle_priority: bool = True,
    ) -> None:
        if not (flush_interval_s > 0 and math.isfinite(flush_interval_s)):
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size!r}")
        if writer not in ("process", "thread"):
            raise ValueError(f"writer must be 'process' or 'thread', got {writer!r}")
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {sorted(COMPRESSIONS)}, got {compression!r}")
        self.path = os.fspath(path)
        self.flush_interval_s = float(flush_interval_s)
        self.queue_size = int(queue_size)
        self.trace_samples = bool(trace_samples)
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
        self._params = ParamsTracker()
        self._child_result: dict[str, Any] = {}

        started_ns = time.time_ns()
        run = {
            "vinjector_version": _vinjector_version(),
            "python": sys.version.split()[0],
            "platform": platform.platform(),
            "python_can_version": dist_version("python-can"),
            "mcap_version": dist_version("mcap"),
            "command_line": shlex.join(sys.argv),
            "argv": json.dumps(sys.argv),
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
            self._sink.flush()
            target = self._run_thread
        self._thread = threading.Thread(target=target, name="vinjector-mcap-writer", daemon=True)
        self._thread.start()
        atexit.register(self.close)

    # ---------------------------------------------------------------- hot path (enqueue)

    def _put(self, item: tuple) -> None:
        depth = self._queue.qsize()
        if self._closed or depth >= self.queue_size:
            self._count_drop(_KIND_NAMES[item[0]])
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

    def frame(self, direction: str, msg: "can.Message") -> None:
        self._put((_FRAME, time.time_ns(), direction, msg))

    def command(self, record: dict[str, Any]) -> None:
        self._put((_COMMAND, time.time_ns(), dict(record)))

    def result(self, record: dict[str, Any]) -> None:
        self._put((_RESULT, time.time_ns(), dict(record)))

    def shot(self, injector: int, start_time_ns: int, result: "ShotResult") -> None:
        self._put((_SHOT, time.time_ns(), injector, start_time_ns, result))

    def status(self, record: dict[str, Any]) -> None:
        self._put((_STATUS, time.time_ns(), dict(record)))

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._put((_METADATA, time.time_ns(), str(name), dict(data)))

    def attachment(self, name: str, data: bytes, media_type: str) -> None:
        self._put((_ATTACHMENT, time.time_ns(), str(name), bytes(data), str(media_type)))

    def injector_parameters(self, injector: int, params: Any) -> None:
        """Record an injector's full parameter set as the device does (metadata
        ``injector.N.parameters``, each value ``repr(float)``), which ``replay --verify``
        uses. For logs written without a device (e.g. ``vinjector shot --log``)."""
        values = params.to_dict() if hasattr(params, "to_dict") else dict(params)
        self.metadata(S.parameters_metadata_name(injector), {k: repr(v) for k, v in values.items()})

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
        self._queue.put((_FLUSH, done))
        return done.wait(timeout)

    def stats(self) -> dict[str, Any]:
        """Counters: items handed to the writer and dropped, by kind; queue depth."""
        with self._drop_lock:
            dropped = dict(self._dropped)
        return {
            "sent": dict(self._sent),
            "written": dict(self._child_result.get("written", {})),
            "dropped": dropped,
            "dropped_total": sum(dropped.values()),
            "queue_depth": self._queue.qsize(),
            "max_queue_depth": self._max_depth,
            "queue_size": self.queue_size,
        }

    @property
    def dropped(self) -> int:
        with self._drop_lock:
            return sum(self._dropped.values())

    def close(self) -> None:
        """Drain the queue, write statistics, summary and indexes, close the file."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
            atexit.unregister(self.close)
            self._queue.put((_STOP,))
            self._thread.join()
        if self.dropped:
            log.warning("McapRecorder(%s): %d items dropped: %s", self.path, self.dropped,
                        self.stats()["dropped"])
        if self._error is not None:
            raise OSError(f"writing {self.path} failed: {self._error}") from self._error

    def _final_stats(self) -> dict[str, Any]:
        stats = self.stats()
        del stats["queue_depth"], stats["written"]
        return stats

    # ---------------------------------------------------------------- normalizing

    def _plain(self, item: tuple) -> tuple:
        kind, t = item[0], item[1]
        if kind == _FRAME:
            return ("frame", t, item[2], S.frame_tuple(item[3], item[2] == "rx"))
        if kind == _SHOT:
            return shot_item(t, item[2], item[3], item[4], self._params,
                             recompute_trace_s=self.trace_interval_s if self.computes_traces
                             else None)
        if kind in (_COMMAND, _RESULT, _STATUS):
            return (_KIND_NAMES[kind], t, item[2])  # made JSON-able by the writer
        if kind == _METADATA:
            return ("metadata", t, item[2], {str(k): metadata_value(v) for k, v in item[3].items()})
        if kind == _ATTACHMENT:
            return ("attachment", t, item[2], item[3], item[4])
        raise AssertionError(kind)

    def _drain_after_failure(self, exc: BaseException, pending: list[tuple] = ()) -> None:
        """The writer failed: log it, count what cannot be written, keep the hot path free."""
        self._error = exc
        log.error("McapRecorder(%s): writer failed: %r", self.path, exc)
        for item in pending:
            self._count_drop(item[0] if isinstance(item[0], str) else _KIND_NAMES[item[0]])
        while True:
            item = self._queue.get()
            if item[0] == _STOP:
                return
            if item[0] == _FLUSH:
                item[1].set()
                continue
            self._count_drop(_KIND_NAMES[item[0]])

    # ---------------------------------------------------------------- thread writer

    def _run_thread(self) -> None:
        q, sink = self._queue, self._sink
        interval = self.flush_interval_s
        last_flush = time.monotonic()
        dirty = False
        try:
            while True:
                timeout = max(0.0, last_flush + interval - time.monotonic()) if dirty else interval
                try:
                    item = q.get(timeout=timeout)
                except queue.Empty:
                    item = None
                if item is not None:
                    if item[0] == _STOP:
                        break
                    if item[0] == _FLUSH:
                        sink.flush()
                        last_flush, dirty = time.monotonic(), False
                        item[1].set()
                        continue
                    sink.handle(self._plain(item))
                    self._sent[_KIND_NAMES[item[0]]] += 1
                    dirty = True
                if dirty and time.monotonic() - last_flush >= interval:
                    sink.flush()
                    last_flush, dirty = time.monotonic(), False
            from vinjector.log.writer_process import write_stats

            write_stats(sink, self._final_stats())
            self._child_result = {"written": dict(sink.written)}
            sink.finish()
        except BaseException as exc:  # noqa: BLE001 - reported at close
            try:
                sink.flush()
            except Exception:  # noqa: BLE001
                pass
            sink.abandon()
            self._drain_after_failure(exc)

    # ---------------------------------------------------------------- process writer

    def _start_process(self, config: dict[str, Any]) -> None:
        from vinjector.log.writer_process import frame_bytes

        env = dict(os.environ)
        # the child must import this same vinjector, wherever it came from
        pkg_root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env["PYTHONPATH"] = pkg_root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "vinjector.log.writer_process"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
            bufsize=0,
            close_fds=True,
        )
        self._stdin_fd = self._proc.stdin.fileno()
        self._write_all(frame_bytes(config))
        line = self._proc.stdout.readline().decode().strip()
        if line != "ready":
            self._proc.wait()
            raise OSError(f"cannot write {self.path}: {line[6:] if line.startswith('error') else 'log writer did not start'}")

    def _write_all(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self._stdin_fd, view)
            view = view[n:]

    def _feed_process(self) -> None:
        from vinjector.log.writer_process import frame_bytes

        q = self._queue
        batch: list[tuple] = []
        try:
            while True:
                item = q.get()
                if item[0] < _FLUSH and q.qsize() < _BATCH_COST:
                    # let a batch gather instead of waking (and taking the GIL) for every
                    # item; with a backlog, no pause
                    time.sleep(_GATHER_S)
                cost = 0
                stop = flush = None
                while True:
                    kind = item[0]
                    if kind == _STOP:
                        stop = item
                        break
                    if kind == _FLUSH:
                        flush = item
                        break
                    batch.append(self._plain(item))
                    self._sent[_KIND_NAMES[kind]] += 1
                    cost += 8 if kind == _SHOT else 1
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
                    self._write_all(frame_bytes(("flush", token)))
                    self._expect(f"flushed {token}")
                    flush[1].set()
                if stop is not None:
                    self._write_all(frame_bytes(("finish", self._final_stats())))
                    line = self._expect("done ")
                    self._child_result = json.loads(line[5:])
                    self._proc.stdin.close()
                    self._proc.wait()
                    return
        except BaseException as exc:  # noqa: BLE001 - reported at close
            try:
                self._proc.stdin.close()
            except OSError:
                pass
            self._drain_after_failure(exc, batch)
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()

    def _expect(self, prefix: str) -> str:
        line = self._proc.stdout.readline().decode().rstrip("\n")
        if not line.startswith(prefix):
            raise OSError(f"log writer: expected {prefix!r}, got {line or 'EOF'!r}")
        return line


def _vinjector_version() -> str:
    from vinjector import __version__

    return __version__
