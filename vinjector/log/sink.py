"""``McapSink``: turns plain records into JSON messages in an MCAP file (synchronous).

The recorder's writer (thread or process) and the python-can writer both use it. Items are
plain data, so they can cross a process boundary by pickle: ``vinjector.log.items`` lists
them.
"""

from __future__ import annotations

import json
import math
import os
import queue
import time
from collections import Counter
from typing import IO, Any

import numpy as np
from mcap.writer import CompressionType, Writer

from vinjector.device.records import metadata_text, parameters_metadata
from vinjector.log import schema as S
from vinjector.log.items import (
    ATTACHMENT,
    COMMAND,
    FRAME,
    METADATA,
    RESULT,
    SHOT,
    SHOT_COMPACT,
    STATUS,
    RecomputeTrace,
)
from vinjector.log.trace_codec import trace_messages

COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}
_YEAR_NS = 365 * 24 * 3600 * 10**9


def library_id() -> str:
    from vinjector import __version__

    return f"vinjector {__version__} (mcap-python {dist_version('mcap')})"


def dist_version(name: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return "?"


class _Spool:
    """What the MCAP writer writes goes here first; ``McapSink.flush`` moves it to the real
    output in one go. So a failed write (disk full) is known to cost exactly the records
    added since the last successful flush -- and nothing is half-counted."""

    def __init__(self) -> None:
        self.buffer = bytearray()
        self.offset = 0  # bytes handed to us so far (the MCAP writer's file offsets)

    def write(self, data: bytes) -> int:
        self.buffer += data
        self.offset += len(data)
        return len(data)

    def tell(self) -> int:
        return self.offset

    def flush(self) -> None:  # the sink decides when bytes go out
        pass


class McapSink:
    """Plain items -> MCAP messages. Never raises on a write failure: from the first
    ``OSError`` on (disk full, file gone) it counts, by kind, every item it could not write
    (``not_written``, ``first_error``) and writes nothing more. ``written`` counts only items
    that reached the output (at a successful ``flush``)."""

    def __init__(
        self,
        output: str | os.PathLike | IO[bytes],
        *,
        chunk_size: int = 256 * 1024,
        compression: str = "zstd",
        trace_samples: bool = False,
        library: str | None = None,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(
                f"compression must be one of {sorted(COMPRESSIONS)}, got {compression!r}"
            )
        self.path: str | None = None
        if isinstance(output, (str, os.PathLike)):
            self.path = os.fspath(output)
            self._file: IO[bytes] = open(self.path, "wb", buffering=0)  # noqa: SIM115
            self._owns_file = True
        else:
            self._file = output
            self._owns_file = False
        self._identity = _identity(self._file) if self.path else None
        self.trace_samples = trace_samples
        self._injector_params: dict[int, Any] = {}
        self.traces_not_recomputed = 0
        #: ``trace_stage(injector, log_time, start_time_ns, shot, interval_s) -> bool``:
        #: where a shot's trace is recomputed out of line (the writer process's trace
        #: stage); False: not taken (backlog), the shot is written without trace.
        self.trace_stage = None
        self.chunk_size = int(chunk_size)
        self._spool = _Spool()
        # The MCAP writer's own chunking never comes first: this sink finishes chunks (in
        # flush) so that each write-out covers whole items.
        self._writer = Writer(
            self._spool, chunk_size=2 * self.chunk_size + (1 << 20),
            compression=COMPRESSIONS[compression]
        )
        self._writer.start(profile="", library=library or library_id())
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._sequence: Counter[int] = Counter()
        self.written: Counter[str] = Counter()      # reached the output
        self._pending: Counter[str] = Counter()     # added since the last write-out
        self.not_written: Counter[str] = Counter()  # lost to a failed write-out
        # Of the traces (``written["trace"]`` has every one, a shot's own too), those
        # recomputed out of line (``add_trace_messages``): written out, and added since.
        self.recomputed_written = 0
        self.recomputed_pending = 0
        self.first_error: str | None = None
        self._chunk_bytes = 0
        self.messages = 0
        self.finished = False

    @property
    def bytes_out(self) -> int:
        """Bytes of the file so far (finished chunks, written out or about to be)."""
        return self._spool.offset

    @property
    def failed(self) -> bool:
        return self.first_error is not None

    def fail(self, exc: BaseException | str) -> None:
        """Stop writing: everything not yet written out, and all that follows, is counted
        in ``not_written``."""
        if self.first_error is None:
            self.first_error = exc if isinstance(exc, str) else _describe(exc)
        self.not_written.update(self._pending)
        self._pending.clear()
        self.recomputed_pending = 0
        self._spool.buffer.clear()

    # ------------------------------------------------------------------ primitives

    def channel(self, topic: str, schema: dict[str, Any]) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            title = schema.get("title") or topic
            sid = self._schemas.get(title)
            if sid is None:
                sid = self._writer.register_schema(
                    name=title, encoding="jsonschema", data=json.dumps(schema).encode()
                )
                self._schemas[title] = sid
            cid = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid
            )
            self._channels[topic] = cid
        return cid

    def add_raw(self, topic: str, schema: dict[str, Any], log_time: int, payload: bytes) -> None:
        cid = self.channel(topic, schema)
        seq = self._sequence[cid]
        self._sequence[cid] = seq + 1
        self._writer.add_message(
            channel_id=cid, log_time=log_time, data=payload, publish_time=log_time, sequence=seq
        )
        self.messages += 1
        self._chunk_bytes += len(payload) + 31  # + the message record's own fields

    def add_trace_messages(self, injector: int, messages: list[tuple[str, int, bytes]]) -> None:
        """A trace recomputed out of line: ``(kind, log_time, JSON payload)`` messages,
        kind ``"trace"`` or ``"trace_sample"``."""
        if self.failed:
            self.not_written["trace"] += 1
            return
        for kind, log_time, payload in messages:
            schema = S.TRACE_SCHEMA if kind == "trace" else S.TRACE_SAMPLE_SCHEMA
            self.add_raw(S.injector_topic(injector, kind), schema, log_time, payload)
        self._pending["trace"] += 1
        self.recomputed_pending += 1
        self._maybe_flush()

    def add(self, topic: str, schema: dict[str, Any], log_time: int, obj: Any) -> None:
        self.add_raw(topic, schema, log_time, S.dumps(obj))

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        self._writer.add_metadata(name, {str(k): metadata_value(v) for k, v in data.items()})

    def add_attachment(self, t: int, name: str, data: bytes, media_type: str) -> None:
        self._writer.add_attachment(
            create_time=t, log_time=t, name=name, media_type=media_type, data=data
        )

    def flush(self) -> bool:
        """Finish the chunk in progress and write everything out (crash safety). False
        (and from then on nothing is written) when that failed or the file is gone."""
        if self.failed:
            return False
        try:
            self._writer.flush()
            self._write_out()
        except OSError as exc:
            self.fail(exc)
            return False
        return True

    def _maybe_flush(self) -> None:
        if self._chunk_bytes >= self.chunk_size:
            self.flush()

    def _write_out(self) -> None:
        buf = self._spool.buffer
        if buf:
            view = memoryview(buf)
            good = self._out_offset()
            try:
                if self._owns_file:
                    fd = self._file.fileno()
                    while view:
                        view = view[os.write(fd, view):]
                else:
                    while view:
                        n = self._file.write(view)
                        if n is None:  # a buffered file takes it all
                            break
                        view = view[n:]
                    self._file.flush()
            except OSError:
                # a write-out cut short (disk full) is taken back: the file ends after the
                # last complete one, so exactly the items of this one are not in it
                self._truncate(good)
                raise
            finally:
                view.release()
            buf.clear()
        self._chunk_bytes = 0
        if self._identity is not None and _identity_at(self.path) != self._identity:
            # the directory (or the file) was removed or replaced: what we write goes
            # nowhere anyone can read
            raise FileNotFoundError(
                f"{self.path} no longer exists (the file or its directory was removed "
                "while the log was written)")
        self.written.update(self._pending)
        self._pending.clear()
        self.recomputed_written += self.recomputed_pending
        self.recomputed_pending = 0

    def _out_offset(self) -> int | None:
        try:
            return self._file.tell() if self._file.seekable() else None
        except (OSError, ValueError, AttributeError):
            return None

    def _truncate(self, offset: int | None) -> None:
        if offset is None:
            return
        try:
            self._file.truncate(offset)
            self._file.seek(offset)
        except (OSError, ValueError, AttributeError):
            pass

    def finish(self) -> None:
        """Write the summary and indexes; close the file if we opened it."""
        if self.finished:
            return
        self.finished = True
        try:
            if not self.failed:
                try:
                    self._writer.finish()
                    self._write_out()
                except OSError as exc:
                    self.fail(exc)
        finally:
            if self._owns_file:
                try:
                    self._file.close()
                except OSError as exc:
                    self.fail(exc)

    def abandon(self) -> None:
        """Close without a summary (after a failure)."""
        self.finished = True
        if self._owns_file:
            try:
                self._file.close()
            except OSError:
                pass

    def failure_summary(self) -> dict[str, Any]:
        return {"not_written": dict(self.not_written), "first_error": self.first_error}

    # ------------------------------------------------------------------ items

    def handle(self, item: tuple) -> None:
        """Write one item (see the module doc); after a failure, count it as not written."""
        kind = item[0]
        if kind == SHOT_COMPACT:
            kind = SHOT
        if self.failed:
            self.not_written[kind] += 1
            return
        self._handle(item)
        self._pending[kind] += 1
        if self._chunk_bytes >= self.chunk_size:
            self.flush()

    def _handle(self, item: tuple) -> None:
        kind, t = item[0], item[1]
        if kind == FRAME:
            topic = S.TOPIC_RX if item[2] == "rx" else S.TOPIC_TX
            frame = item[3]
            if isinstance(frame, tuple):
                frame = S.frame_dict_from_tuple(frame)
            self.add(topic, S.FRAME_SCHEMA, t, frame)
        elif kind == COMMAND or kind == RESULT:
            schema = S.COMMAND_SCHEMA if kind == COMMAND else S.RESULT_SCHEMA
            rec = S.plain(item[2], schema)
            self.add(record_topic(rec, kind), schema, record_time(rec, t), rec)
        elif kind == STATUS:
            rec = S.plain(item[2], S.STATUS_SCHEMA)
            self.add(S.TOPIC_STATUS, S.STATUS_SCHEMA, record_time(rec, t), rec)
        elif kind == SHOT:
            self._shot(*item[1:])
        elif kind == SHOT_COMPACT:
            self._shot(*expand_shot(item)[1:])
        elif kind == METADATA:
            self.add_metadata(item[2], item[3])
            self._note_parameters(item[2], item[3])
        elif kind == ATTACHMENT:
            self.add_attachment(t, item[2], item[3], item[4])
        else:
            raise ValueError(f"unknown item kind {kind!r}")

    def _note_parameters(self, name: str, data: dict[str, str]) -> None:
        """Keep each injector's parameter set (metadata ``injector.N.parameters``) for
        recomputing traces."""
        parts = str(name).split(".")
        if len(parts) == 3 and parts[0] == "injector" and parts[2] == "parameters" \
                and parts[1].isdigit():
            from vinjector.log.replay import parameter_values
            from vinjector.physics import InjectorParameters

            try:
                self._injector_params[int(parts[1])] = InjectorParameters.from_dict(
                    parameter_values(data))
            except (ValueError, TypeError):
                self._injector_params.pop(int(parts[1]), None)

    def _recompute(self, injector: int, shot: dict[str, Any], interval_s: float):
        params = self._injector_params.get(injector)
        trace = None
        if params is not None:
            try:
                trace = recompute_trace(shot, params, interval_s)
            except Exception:  # noqa: BLE001 - a log without this trace beats no log
                trace = None
        if trace is None:
            self.traces_not_recomputed += 1
        return trace

    def _shot(
        self,
        t_enqueue: int,
        injector: int,
        start_time_ns: int,
        shot: dict[str, Any],
        trace: dict[str, Any] | None,
        params: tuple[int, dict[str, Any]] | None,
    ) -> None:
        # log time = start of energizing when it is on the wall clock; otherwise (a
        # monotonic or run-relative clock) the time the shot was reported.
        log_time = start_time_ns if abs(start_time_ns - t_enqueue) < _YEAR_NS else t_enqueue
        if params is not None:
            pid, values = params
            self.add(
                S.injector_topic(injector, "parameters"),
                S.PARAMETERS_SCHEMA,
                log_time,
                {"injector": injector, "parameters_id": pid, "parameters": values},
            )
            name = S.parameters_metadata_name(injector) + ("" if pid == 1 else f".{pid}")
            self.add_metadata(name, parameters_metadata(values))
            try:
                from vinjector.physics import InjectorParameters

                self._injector_params[injector] = InjectorParameters.from_dict(values)
            except (ValueError, TypeError):
                pass
        if type(trace) is RecomputeTrace:
            interval = trace.interval_s
            if self.trace_stage is not None:
                # out of line: the shot goes out now, its trace when it is ready
                queued = self.trace_stage(injector, log_time, start_time_ns, shot, interval)
                trace = trace if queued else None
            else:
                trace = self._recompute(injector, shot, interval)
            shot["has_trace"] = trace is not None
            if trace is not None:
                # The logged inputs say how the logged trace was made: simulate_shot(**inputs)
                # reproduces summary and trace.
                shot["inputs"] = dict(shot.get("inputs") or {}, sample_interval_s=interval)
                if isinstance(shot.get("result"), dict) and "inputs" in shot["result"]:
                    shot["result"] = dict(shot["result"], inputs=shot["inputs"])
        inputs = shot.get("inputs") or {}
        shot["energizing_time_us"] = _scaled(inputs.get("energizing_time_s"), 1e6)
        shot["rail_pressure_bar"] = _scaled(inputs.get("rail_pressure_pa"), 1e-5)
        shot = S.plain(shot, S.SHOT_SCHEMA)
        self.add(S.injector_topic(injector, "shot"), S.SHOT_SCHEMA, log_time, shot)
        if trace is None or type(trace) is RecomputeTrace:
            return
        for kind, t, payload in trace_messages(injector, log_time, start_time_ns, trace,
                                               self.trace_samples):
            schema = S.TRACE_SCHEMA if kind == "trace" else S.TRACE_SAMPLE_SCHEMA
            self.add_raw(S.injector_topic(injector, kind), schema, t, payload)
        self._pending["trace"] += 1   # counted as the recomputed ones are


class FlushTimer:
    """When a writer (the recorder's thread, the writer process) writes out: everything it
    received, at most ``interval_s`` after it came (what a crash can cost). ``get(q)``: the
    next item of ``q``, waiting no longer than until a write-out is due (``empty`` if none
    came); set ``dirty`` when something was added; ``due``: a write-out is due now;
    ``done()``: one was made."""

    def __init__(self, interval_s: float) -> None:
        self.interval_s = interval_s
        self.last = time.monotonic()
        self.dirty = False

    def get(self, q: queue.SimpleQueue, empty: Any = None) -> Any:
        wait = (max(0.0, self.last + self.interval_s - time.monotonic()) if self.dirty
                else self.interval_s)
        try:
            return q.get(timeout=wait)
        except queue.Empty:
            return empty

    @property
    def due(self) -> bool:
        return self.dirty and time.monotonic() - self.last >= self.interval_s

    def done(self) -> None:
        self.last = time.monotonic()
        self.dirty = False


# ---------------------------------------------------------------------- normalizing


class ParamsTracker:
    """Gives each distinct parameter set of an injector an id (1, 2, ...)."""

    def __init__(self) -> None:
        self._seen: dict[int, tuple[Any, int, Any]] = {}
        self._next: Counter[int] = Counter()

    def check(self, injector: int, params: Any) -> tuple[int | None, tuple[int, dict] | None]:
        """-> (parameters_id, (id, dict) when new else None)."""
        if params is None:
            return None, None
        seen = self._seen.get(injector)
        if seen is not None and seen[0] is params:
            return seen[1], None
        values = S.plain(params.to_dict() if hasattr(params, "to_dict") else params)
        if seen is not None and seen[2] == values:
            self._seen[injector] = (params, seen[1], values)
            return seen[1], None
        self._next[injector] += 1
        pid = self._next[injector]
        self._seen[injector] = (params, pid, values)
        return pid, (pid, values)


def recompute_trace(shot: dict[str, Any], params: Any, interval_s: float) -> np.ndarray | None:
    """The trace of a logged shot, recomputed from its exact inputs (stacked as
    ``S.TRACE_SIGNALS``); None when the recomputed summary differs from the logged one."""
    from vinjector.log.trace_stage import recompute

    return recompute(params, shot.get("inputs") or {}, shot.get("result") or {}, interval_s)


_SHOT_RESULT = None


def _shot_result_type():
    global _SHOT_RESULT
    if _SHOT_RESULT is None:
        from vinjector.physics.result import ShotResult

        _SHOT_RESULT = ShotResult
    return _SHOT_RESULT


def compact_shot(
    t: int, injector: int, start_time_ns: int, result: Any, params: ParamsTracker,
    recompute_trace_s: float | None = None,
) -> tuple | None:
    """A ``ShotResult`` as the compact ``SHOT_COMPACT`` item: its summary fields as they are
    (the writer rebuilds the result and its ``to_dict()``), without the restart points;
    None for anything else (``shot_item`` then)."""
    if type(result) is not _shot_result_type():
        return None
    p = getattr(result, "params", None)
    pid, new_params = params.check(int(injector), p) if p is not None else (None, None)
    trace_obj = result.trace
    if trace_obj is not None:
        trace = np.stack([getattr(trace_obj, name) for name in S.TRACE_SIGNALS])
    elif recompute_trace_s:
        trace = RecomputeTrace(float(recompute_trace_s))
    else:
        trace = None
    fields = (result.quantity_mg, result.start_of_injection_s, result.end_of_injection_s,
              result.peak_rate_mg_per_ms, result.end_time_s, result.at_rest,
              result.final_state, result.inputs, result.solver)
    return (SHOT_COMPACT, t, int(injector), int(start_time_ns), fields, trace, pid, new_params)


def expand_shot(item: tuple) -> tuple:
    """A ``SHOT_COMPACT`` item as the ``SHOT`` item ``shot_item`` makes of the same result."""
    _, t, injector, start_time_ns, fields, trace, pid, new_params = item
    result = _shot_result_type()(*fields)
    shot = _shot_dict(injector, start_time_ns, result, pid,
                      trace is not None)
    return (SHOT, t, injector, start_time_ns, shot, trace, new_params)


def _shot_dict(injector: int, start_time_ns: int, result: Any, pid: int | None,
               has_trace: bool) -> dict[str, Any]:
    # raw values (plain Python from to_dict()); the sink makes them JSON-able
    return {
        "injector": injector,
        "start_time_ns": start_time_ns,
        "result": result.to_dict(),
        "inputs": getattr(result, "inputs", None) or {},
        "parameters_id": pid,
        "quantity_mg": _scaled(getattr(result, "quantity_mg", None), 1.0),
        "hydraulic_delay_us": _scaled(getattr(result, "hydraulic_delay_s", None), 1e6),
        "injection_duration_us": _scaled(getattr(result, "injection_duration_s", None), 1e6),
        "energizing_time_us": None,  # filled in by the sink from the inputs
        "rail_pressure_bar": None,
        "injected": _bool_or_none(getattr(result, "injected", None)),
        "has_trace": has_trace,
    }


def shot_item(
    t: int, injector: int, start_time_ns: int, result: Any, params: ParamsTracker,
    recompute_trace_s: float | None = None,
) -> tuple:
    """A ``ShotResult`` as a plain ``SHOT`` item. A result without a trace, with
    ``recompute_trace_s``, asks the sink to recompute the trace at that interval."""
    injector = int(injector)
    start_time_ns = int(start_time_ns)
    pid, new_params = params.check(injector, getattr(result, "params", None))
    trace_obj = getattr(result, "trace", None)
    shot = _shot_dict(injector, start_time_ns, result, pid,
                      trace_obj is not None or bool(recompute_trace_s))
    trace = None
    if trace_obj is not None:
        trace = {name: getattr(trace_obj, name, None) for name in S.TRACE_SIGNALS}
        arrays = list(trace.values())
        if all(a is not None for a in arrays) and len({len(a) for a in arrays}) == 1:
            trace = np.stack([np.asarray(a, dtype=float) for a in arrays])  # one pickle buffer
    elif recompute_trace_s:
        trace = RecomputeTrace(float(recompute_trace_s))
    return (SHOT, t, injector, start_time_ns, shot, trace, new_params)


def _identity(file: Any) -> tuple[int, int] | None:
    try:
        st = os.fstat(file.fileno())
    except (OSError, AttributeError, ValueError):
        return None
    return st.st_dev, st.st_ino


def _identity_at(path: str) -> tuple[int, int] | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino


def _describe(exc: BaseException) -> str:
    """An OSError as one line: ``[Errno 28] No space left on device``."""
    if isinstance(exc, OSError) and exc.strerror and not isinstance(exc, FileNotFoundError):
        return f"[Errno {exc.errno}] {exc.strerror}"
    return str(exc) or type(exc).__name__


def record_time(rec: dict[str, Any], t: int) -> int:
    """The device's own wall-clock time of the event (``time_ns``) where it gives one."""
    own = rec.get("time_ns")
    if isinstance(own, int) and not isinstance(own, bool) and abs(own - t) < 60 * 10**9:
        return own
    return t


def make_picklable(item: tuple) -> tuple:
    """``item`` with its payload made JSON-able (when pickling it raw failed)."""
    kind = item[0]
    if kind == COMMAND or kind == RESULT or kind == STATUS:
        return (kind, item[1], S.plain(item[2]))
    if kind == SHOT_COMPACT:
        return make_picklable(expand_shot(item))
    if kind == SHOT:
        return item[:4] + (S.plain(item[4]),) + item[5:]
    return item


def record_topic(rec: dict[str, Any], kind: str) -> str:
    for key in ("cylinder", "injector", "Cylinder"):
        value = rec.get(key)
        if isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= 64:
            return S.injector_topic(value, kind)
    return S.TOPIC_COMMAND_UNASSIGNED if kind == COMMAND else S.TOPIC_RESULT_UNASSIGNED


def _scaled(value: Any, factor: float) -> float | None:
    if value is None or isinstance(value, bool):
        return None
    try:
        v = float(value) * factor
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _bool_or_none(value: Any) -> bool | None:
    return None if value is None else bool(value)


def metadata_value(value: Any) -> str:
    """A metadata value as the log writes it: a string as it is, anything else as the
    JSON of its ``plain`` form (``vinjector.device.records.metadata_text``)."""
    return value if isinstance(value, str) else metadata_text(S.plain(value))


def copy_log(
    path: str | os.PathLike,
    sink: McapSink,
    *,
    skip_metadata: set[str] = frozenset(),
    metadata: Any = None,
) -> None:
    """Copy the messages, metadata and attachments of the MCAP file ``path`` into ``sink``.

    ``metadata(name, data) -> data | None`` may change or drop (None) metadata records on
    the way (used to make altered copies of a log).
    """
    from vinjector.log.reader import LogFile

    log = LogFile(path)
    scan = log.scan()
    schema_of_topic = {}
    for ch in scan.channels.values():
        sch = scan.schemas.get(ch.schema_id)
        schema_of_topic[ch.topic] = json.loads(sch.data) if sch is not None and sch.data else {}
    for name, data in scan.metadata:
        if name in skip_metadata:
            continue
        if metadata is not None:
            data = metadata(name, data)
            if data is None:
                continue
        sink.add_metadata(name, data)
    for a in scan.attachments:
        sink.add_attachment(a.log_time_ns, a.name, a.data, a.media_type)
    for m in log.messages(decode=False):
        sink.add_raw(m.topic, schema_of_topic[m.topic], m.log_time_ns, m.data)
