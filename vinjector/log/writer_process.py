"""The MCAP writer process behind ``McapRecorder(writer="process")``.

Run as ``python -m vinjector.log.writer_process``; the recorder talks to it through its
stdin/stdout:

- stdin: frames of ``<u32 little-endian length><pickle>``; the first is the config dict,
  then lists of items (see ``vinjector.log.sink``) and control tuples ``("flush", token)``
  and ``("finish", stats)``;
- stdout: lines ``ready`` (or ``error <message>``), ``flushed <token>``, ``done <json>``.

JSON encoding and compression run here, on another core and under another GIL, so the
device's command-to-result path does not wait for them. The chunk in progress is finished
and flushed every ``flush_interval_s``. If the recorder's process dies (stdin closes
without ``finish``), the file is still finished properly, with summary and indexes.
SIGINT and SIGTERM are ignored: the recorder decides when the log ends.
"""

from __future__ import annotations

import json
import os
import pickle
import queue
import signal
import struct
import sys
import threading
import time
from typing import Any, BinaryIO

_HEADER = struct.Struct("<I")


def read_frame(stream: BinaryIO) -> Any | None:
    head = _read_exact(stream, 4)
    if head is None:
        return None
    (length,) = _HEADER.unpack(head)
    body = _read_exact(stream, length)
    if body is None:
        return None
    return pickle.loads(body)


def _read_exact(stream: BinaryIO, n: int) -> bytes | None:
    chunks = []
    while n:
        data = stream.read(n)
        if not data:
            return None
        chunks.append(data)
        n -= len(data)
    return b"".join(chunks)


def frame_bytes(obj: Any) -> bytes:
    body = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    return _HEADER.pack(len(body)) + body


def write_stats(sink, stats: dict[str, Any]) -> None:
    """The ``/log/stats`` message and ``vinjector.log.stats`` metadata (at close)."""
    from vinjector.log import schema as S

    stats = dict(stats)
    stats["written"] = dict(sink.written)
    msg = {k: stats[k] for k in ("written", "dropped", "dropped_total", "max_queue_depth", "queue_size") if k in stats}
    sink.add(S.TOPIC_LOG_STATS, S.LOG_STATS_SCHEMA, time.time_ns(), msg)
    sink.add_metadata(
        S.METADATA_STATS,
        {k: (v if isinstance(v, str) else json.dumps(v)) for k, v in stats.items()}
        | {"stop_time_ns": str(time.time_ns())},
    )


def main() -> int:
    code = _main()
    sys.stdout.flush()
    os._exit(code)  # no interpreter shutdown with the reader thread possibly still in read()


def _main() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    stdin = sys.stdin.buffer
    out = sys.stdout

    def say(line: str) -> None:
        out.write(line + "\n")
        out.flush()

    config = read_frame(stdin)
    if config is None:
        return 1
    nice = int(config.get("nice", 0))
    if nice and hasattr(os, "nice"):
        try:  # the device comes first when CPUs are short; the queue absorbs the lag
            os.nice(nice)
        except OSError:
            pass
    if config.get("idle_priority") and hasattr(os, "SCHED_IDLE"):
        try:  # run only on a CPU nothing else wants: the device never waits for the log
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        except OSError:
            pass
    try:
        from vinjector.log.sink import McapSink

        sink = McapSink(
            config["path"],
            chunk_size=config["chunk_size"],
            compression=config["compression"],
            trace_samples=config["trace_samples"],
        )
        for name, data in config.get("metadata", []):
            sink.add_metadata(name, data)
        sink.flush()
    except Exception as exc:  # noqa: BLE001 - reported to the recorder
        say(f"error {type(exc).__name__}: {exc}")
        return 1
    say("ready")

    interval = float(config["flush_interval_s"])
    frames: queue.SimpleQueue = queue.SimpleQueue()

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

    reader_thread = threading.Thread(target=reader, daemon=True)
    reader_thread.start()
    last_flush = time.monotonic()
    dirty = False
    try:
        while True:
            timeout = max(0.0, last_flush + interval - time.monotonic()) if dirty else interval
            try:
                obj = frames.get(timeout=timeout)
            except queue.Empty:
                obj = ()
            if obj is None:  # the recorder's process went away: finish what we have
                write_stats(sink, {"dropped": {}, "dropped_total": 0, "parent_lost": True})
                sink.finish()
                return 0
            if isinstance(obj, tuple) and obj:
                if obj[0] == "flush":
                    sink.flush()
                    last_flush, dirty = time.monotonic(), False
                    say(f"flushed {obj[1]}")
                    continue
                if obj[0] == "finish":
                    write_stats(sink, obj[1])
                    sink.finish()
                    say("done " + json.dumps({"written": dict(sink.written), "messages": sink.messages}))
                    # the recorder closes our stdin now; exit only after the reader saw it
                    # (a daemon thread blocked in read() aborts interpreter shutdown)
                    reader_thread.join(10.0)
                    return 0
            elif isinstance(obj, list):
                for item in obj:
                    sink.handle(item)
                dirty = dirty or bool(obj)
            if dirty and time.monotonic() - last_flush >= interval:
                sink.flush()
                last_flush, dirty = time.monotonic(), False
    except BaseException as exc:  # noqa: BLE001
        print(f"vinjector log writer: failed: {exc!r}", file=sys.stderr)
        try:
            sink.flush()
        except Exception:  # noqa: BLE001
            pass
        say(f"error {type(exc).__name__}: {exc}")
        return 1


if __name__ == "__main__":
    sys.exit(main())
