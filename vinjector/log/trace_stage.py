"""The trace stage of the log writer: traces recomputed in a process of their own.

The writer process (``vinjector.log.writer_process``) writes commands, results, frames,
status and shot summaries as they come and flushes them every ``flush_interval_s``; the
traces, which cost most of its CPU, are recomputed here, under ``SCHED_IDLE`` (a CPU only
when nothing else wants one), and written by the writer process as they come back. So a
slow or starved trace stage delays traces only, never the rest of the log, and it never
takes a CPU from the device.

Run as ``python -m vinjector.log.trace_stage``; frames as in ``writer_process`` (``<u32
length><pickle>``):

- stdin: the config dict, then lists of ``("params", injector, InjectorParameters)`` and
  ``("job", job_id, injector, log_time, start_time_ns, inputs, logged_summary,
  interval_s)``; ``("hurry",)`` once the device has stopped (leave ``SCHED_IDLE`` if
  permitted); end of input: finish what is queued and exit;
- stdout: lists of ``(job_id, injector, messages)``, ``messages`` the trace's
  ``(kind, log_time, JSON payload)`` (``trace_codec.trace_messages``) or None when the trace could
  not be recomputed (its summary differs from the logged one, or the re-run failed).
"""

from __future__ import annotations

import collections
import os
import subprocess
import sys
import threading
from typing import Any, Callable

from vinjector.log.child import module_command

_BATCH = 16  # results per frame back to the writer

# How many recomputed traces the stage keeps per injector, by the shot's exact inputs: a
# scripted run repeats its shots (the device answers those from its own memo), and the
# same inputs give the same trace bit for bit, so a repeat costs its encoding (~0.1 ms)
# instead of a re-run (~1 ms). 0 = keep none.
TRACE_MEMO_SIZE = 64


def rerun(params: Any, inputs: dict[str, Any], interval_s: float):
    """A logged shot re-run from its exact inputs at ``interval_s``: its summary
    (``ShotResult.to_dict()``) and its trace stacked as ``schema.TRACE_SIGNALS``.
    ``simulate_shot`` itself: replay --verify re-runs the same call."""
    import numpy as np

    from vinjector.log import schema as S
    from vinjector.physics import simulate_shot

    again = simulate_shot(params=params, **dict(inputs, sample_interval_s=interval_s))
    tr = again.trace
    return again.to_dict(), np.stack([getattr(tr, name) for name in S.TRACE_SIGNALS])


def matches(summary: dict[str, Any], logged: dict[str, Any]) -> bool:
    """Whether a re-run's summary is the logged one (all but the inputs)."""
    return not any(summary.get(k) != logged.get(k) for k in logged if k != "inputs")


def recompute(params: Any, inputs: dict[str, Any], logged: dict[str, Any],
              interval_s: float):
    """The trace (stacked as ``schema.TRACE_SIGNALS``) of a logged shot re-run from its
    exact inputs at ``interval_s``; None when the re-run's summary differs from the logged
    one."""
    summary, trace = rerun(params, inputs, interval_s)
    return trace if matches(summary, logged) else None


def _frozen(value: Any) -> Any:
    """``value`` (the JSON-like inputs of a shot) as a hashable key: dicts as sorted item
    tuples, lists as tuples; a type that cannot be a key raises TypeError."""
    if isinstance(value, dict):
        return tuple(sorted((k, _frozen(v)) for k, v in value.items()))
    if isinstance(value, (list, tuple)):
        return tuple(_frozen(v) for v in value)
    hash(value)
    return value


class TraceMemo:
    """``recompute`` with the last ``size`` re-runs of each injector kept by their exact
    inputs and interval; a kept one is checked against each shot's logged summary as a
    fresh one is. ``forget(injector)`` when its parameters change."""

    def __init__(self, size: int = TRACE_MEMO_SIZE) -> None:
        self.size = int(size)
        self.hits = 0
        self._kept: dict[int, dict] = {}

    def forget(self, injector: int) -> None:
        self._kept.pop(injector, None)

    def trace(self, injector: int, params: Any, inputs: dict[str, Any],
              logged: dict[str, Any], interval_s: float):
        if self.size <= 0:
            return recompute(params, inputs, logged, interval_s)
        try:
            key = (_frozen(inputs), interval_s)
        except TypeError:
            return recompute(params, inputs, logged, interval_s)
        kept = self._kept.setdefault(injector, {})
        entry = kept.get(key)
        if entry is None:
            entry = rerun(params, inputs, interval_s)
            if len(kept) >= self.size:
                del kept[next(iter(kept))]          # the oldest
            kept[key] = entry
        else:
            self.hits += 1
        summary, trace = entry
        return trace if matches(summary, logged) else None


def _set_priority(config: dict[str, Any]) -> None:
    nice = int(config.get("nice", 0))
    if nice and hasattr(os, "nice"):
        try:
            os.nice(nice)
        except OSError:
            pass
    if config.get("idle_priority") and hasattr(os, "SCHED_IDLE"):
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        except OSError:
            pass


def _warm_up() -> None:
    """Load the model's compiled code and the trace encoder (a shot and its message)."""
    from vinjector.log.trace_codec import trace_messages
    from vinjector.physics import simulate_shot

    shot = simulate_shot(500e-6, 800e5, sample_interval_s=10e-6)
    trace_messages(1, 0, 0, recompute(None, shot.inputs, shot.to_dict(), 10e-6))


def _leave_idle() -> None:
    if hasattr(os, "SCHED_OTHER"):
        try:  # permitted where RLIMIT_NICE allows (and for root)
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass


def main() -> int:
    import signal

    from vinjector.log.framing import frame_bytes, read_frame
    from vinjector.log.trace_codec import trace_messages

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    stdin, out = sys.stdin.buffer, sys.stdout.buffer
    config = read_frame(stdin)
    if config is None:
        return 1
    _warm_up()   # at the writer's priority: under SCHED_IDLE on a busy machine this could
    _set_priority(config)   # take many seconds, and the first traces with it
    samples = bool(config.get("trace_samples"))
    memo = TraceMemo(int(config.get("trace_memo", TRACE_MEMO_SIZE)))
    params: dict[int, Any] = {}
    # read ahead in a thread: the writer never waits on a full pipe for us
    inbox: collections.deque = collections.deque()
    ready = threading.Condition()

    def reader() -> None:
        while True:
            try:
                obj = read_frame(stdin)
            except Exception:  # noqa: BLE001 - a broken stream ends the input
                obj = None
            with ready:
                inbox.append(obj)
                ready.notify()
            if obj is None:
                return

    threading.Thread(target=reader, daemon=True).start()
    results: list[tuple] = []

    def send() -> None:
        out.write(frame_bytes(results))
        out.flush()
        results.clear()

    while True:
        with ready:
            while not inbox:
                ready.wait()
            obj = inbox.popleft()
        if obj is None:
            if results:
                send()
            return 0
        for item in obj:
            tag = item[0]
            if tag == "job":
                _, jid, injector, log_time, start_ns, inputs, logged, interval = item
                p = params.get(injector)
                messages = None
                if p is not None:
                    try:
                        trace = memo.trace(injector, p, inputs, logged, interval)
                        if trace is not None:
                            messages = trace_messages(injector, log_time, start_ns, trace,
                                                      samples)
                    except Exception:  # noqa: BLE001 - a log without this trace beats none
                        messages = None
                results.append((jid, injector, messages))
                if len(results) >= _BATCH:
                    send()
            elif tag == "params":
                params[item[1]] = item[2]
                memo.forget(item[1])
            elif tag == "hurry":
                _leave_idle()
        if results and not inbox:
            send()


class TraceStage:
    """The writer process's handle on the trace stage: ``submit`` never blocks; results
    come back through ``on_results(list)`` on a thread of its own."""

    def __init__(self, config: dict[str, Any], on_results: Callable[[list | None], None],
                 max_backlog: int) -> None:
        argv, env = module_command("vinjector.log.trace_stage")
        self._proc = subprocess.Popen(
            argv,
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, bufsize=0, close_fds=True)
        self.max_backlog = int(max_backlog)
        self.in_flight = 0       # jobs submitted, result not yet back
        self.alive = True
        # Lossless (a virtual run): a full backlog makes submit wait for the stage instead
        # of skipping the trace. Counted apart from in_flight, which the writer's main
        # thread lowers as it writes results (it is the thread that would be waiting).
        self.lossless = False
        self._submitted = 0
        self._returned = 0
        self._back_cv = threading.Condition()
        self._outbox: collections.deque = collections.deque()
        self._cv = threading.Condition()
        self._closing = False
        self._on_results = on_results
        from vinjector.log.framing import frame_bytes

        self._frame_bytes = frame_bytes
        self._outbox.append(config)
        self._feeder = threading.Thread(target=self._feed, daemon=True)
        self._feeder.start()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def params(self, injector: int, params: Any) -> None:
        self._push(("params", injector, params))

    def submit(self, job: tuple) -> bool:
        """Queue a ``("job", ...)`` tuple; False when the backlog is full or the stage died."""
        if self.lossless:
            with self._back_cv:
                while self.alive and self._submitted - self._returned >= self.max_backlog:
                    self._back_cv.wait(0.1)
        if not self.alive or (self.in_flight >= self.max_backlog and not self.lossless):
            return False
        self._submitted += 1
        self.in_flight += 1
        self._push(job)
        return True

    def hurry(self) -> None:
        self._push(("hurry",))

    def close(self) -> None:
        """No more jobs: the stage finishes those queued, then its output ends."""
        with self._cv:
            self._closing = True
            self._cv.notify()

    def wait(self, timeout: float) -> bool:
        self._reader.join(timeout)
        return not self._reader.is_alive()

    def kill(self) -> None:
        try:
            self._proc.kill()
        except OSError:
            pass

    def _push(self, obj: Any) -> None:
        with self._cv:
            self._outbox.append(obj)
            self._cv.notify()

    def _feed(self) -> None:
        first = True
        stdin = self._proc.stdin
        try:
            while True:
                with self._cv:
                    while not self._outbox and not self._closing:
                        self._cv.wait()
                    items = list(self._outbox)
                    self._outbox.clear()
                    closing = self._closing
                if first:
                    stdin.write(self._frame_bytes(items.pop(0)))
                    first = False
                if items:
                    stdin.write(self._frame_bytes(items))
                if closing and not self._outbox:
                    stdin.close()
                    return
        except (OSError, ValueError):
            self.alive = False

    def _read(self) -> None:
        from vinjector.log.framing import read_frame

        stdout = self._proc.stdout
        while True:
            try:
                obj = read_frame(stdout)
            except Exception:  # noqa: BLE001
                obj = None
            if obj is None:
                self.alive = False
                with self._back_cv:
                    self._back_cv.notify_all()
                self._on_results(None)
                try:
                    self._proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self.kill()
                return
            with self._back_cv:
                self._returned += len(obj) if isinstance(obj, list) else 1
                self._back_cv.notify_all()
            self._on_results(obj)


if __name__ == "__main__":
    sys.exit(main())
