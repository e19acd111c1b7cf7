"""Replay a log: re-run its shots through the model (``verify``) or play its ECU frames onto
a bus (``to_bus``)."""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import can

from vinjector.tomlcheck import nesting_depth
from vinjector.errors import UsageError
from vinjector.log import schema as S
from vinjector.log.reader import LogFile, LogRecordError, bad_record, require_dict

#: Records of a shot (its inputs and result) nest a few levels; deeper is not vinjector's.
MAX_RECORD_DEPTH = 16



# ----------------------------------------------------------------------------- verify


@dataclass
class Mismatch:
    injector: int
    log_time_ns: int
    index: int  # shot number in the file (0-based, log-time order)
    what: str  # "quantity_mg", "trace.needle_lift_nm[12]", "error", ...
    logged: Any
    replayed: Any

    def describe(self) -> str:
        if self.what == "error":
            return f"shot #{self.index} injector {self.injector} @{self.log_time_ns}: {self.replayed}"
        return (f"shot #{self.index} injector {self.injector} @{self.log_time_ns}: {self.what}: "
                f"logged {self.logged!r}, re-run {self.replayed!r}")


@dataclass
class VerifyReport:
    path: str
    shots: int = 0
    shots_with_trace: int = 0
    mismatching_shots: int = 0
    mismatches: list[Mismatch] = field(default_factory=list)
    per_injector: dict[int, int] = field(default_factory=dict)
    parameters_source: dict[int, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.shots > 0 and self.mismatching_shots == 0


def parameter_values(data: dict[str, str]) -> dict[str, Any]:
    """The values of a parameter metadata record (``injector.N.parameters``): JSON text
    each (``vinjector.device.records.parameters_metadata``); a log written before vinjector
    wrote JSON has ``repr`` text, read by ``legacy_repr_value``. ValueError names the
    first value that is neither."""
    values = {}
    for k, v in data.items():
        try:
            values[k] = json.loads(v)
        except ValueError:
            try:
                values[k] = legacy_repr_value(v)
            except ValueError:
                raise ValueError(f"{k} = {v[:40]!r} is not a number (or JSON)") from None
        except RecursionError:
            raise ValueError(f"{k} = {v[:40]!r} is not a number (or JSON)") from None
    return values


def legacy_repr_value(text: str) -> float:
    """A parameter value as logs written before JSON metadata have it: ``repr(float)``
    (the device's ``injector.N.parameters`` until 2026-12). On finite numbers that is the
    same text as JSON; what JSON cannot read is ``nan``, ``inf`` and ``-inf``."""
    return float(text)


def logged_parameters(log: LogFile) -> dict[int, tuple[dict[str, Any], str]]:
    """Injector -> (parameter values, where they came from), from the metadata records
    ``injector.N.parameters`` (the last of that name) or ``/injector/N/parameters``."""
    found: dict[int, tuple[dict[str, Any], str]] = {}
    for name, data in log.metadata_records:
        parts = name.split(".")
        if len(parts) == 3 and parts[0] == "injector" and parts[2] == "parameters" and parts[1].isdigit():
            try:
                values = parameter_values(data)
            except ValueError as exc:
                raise UsageError(f"{log.path}: metadata {name}: {exc}") from None
            found[int(parts[1])] = (values, f"metadata {name}")
    return found


def _compare(logged: Any, replayed: Any, path: str, rtol: float, out: list[tuple[str, Any, Any]]) -> None:
    if isinstance(logged, dict) and isinstance(replayed, dict):
        for key in sorted(set(logged) | set(replayed)):
            if key not in logged or key not in replayed:
                out.append((f"{path}{key}", logged.get(key, "<absent>"), replayed.get(key, "<absent>")))
            else:
                _compare(logged[key], replayed[key], f"{path}{key}.", rtol, out)
        return
    if isinstance(logged, list) and isinstance(replayed, list) and len(logged) == len(replayed):
        for i, (a, b) in enumerate(zip(logged, replayed)):
            _compare(a, b, f"{path[:-1]}[{i}].", rtol, out)
        return
    if (isinstance(logged, (int, float)) and isinstance(replayed, (int, float))
            and not isinstance(logged, bool) and not isinstance(replayed, bool)):
        if logged == replayed or (rtol > 0 and math.isclose(logged, replayed, rel_tol=rtol, abs_tol=0.0)):
            return
    elif logged == replayed:
        return
    out.append((path[:-1], logged, replayed))


def verify(
    path: str | os.PathLike,
    *,
    rtol: float = 0.0,
    traces: bool = True,
    progress: Callable[[int], None] | None = None,
    max_mismatches: int = 1000,
) -> VerifyReport:
    """Re-run every logged shot with its logged parameters and exact inputs; compare.

    The shot summary (``ShotResult.to_dict()``) must match exactly (``rtol=0``, the
    default: same inputs, same outputs) or within ``rtol``; the trace, where logged, must
    match to its stored resolution.
    """
    from vinjector import InjectorParameters, simulate_shot

    log = LogFile(path)
    report = VerifyReport(os.fspath(path))
    params_logged = logged_parameters(log)
    params: dict[int, Any] = {}
    for injector, (values, source) in params_logged.items():
        try:
            params[injector] = InjectorParameters.from_dict(values)
            report.parameters_source[injector] = source
        except (ValueError, TypeError) as exc:  # TypeError: a value of the wrong JSON type
            report.notes.append(f"injector {injector}: logged parameters unusable: {exc}")

    pending_traces: dict[tuple[int, int], dict[str, Any]] = {}
    shot_runs: dict[tuple[int, int], Any] = {}

    def fail(m: Mismatch) -> None:
        if len(report.mismatches) < max_mismatches:
            report.mismatches.append(m)

    def check_trace(key: tuple[int, int], stored: dict[str, Any], rerun: Any, index: int) -> None:
        report.shots_with_trace += 1
        if rerun is None:  # the re-run itself failed: already reported
            return True
        if rerun.trace is None:
            fail(Mismatch(key[0], key[1], index, "trace", "present", "no trace in re-run"))
            return False
        bad = False
        for name in S.TRACE_SIGNALS:
            field_ = S.TRACE_FIELDS[name][0]
            replayed = S.trace_to_stored(name, getattr(rerun.trace, name))
            logged = stored.get(field_)
            if logged == replayed:
                continue
            if logged is not None and len(logged) == len(replayed) and rtol > 0 and all(
                a is not None and b is not None and abs(a - b) <= 1 + rtol * abs(a)
                for a, b in zip(logged, replayed)
            ):
                continue
            bad = True
            if logged is None or len(logged) != len(replayed):
                fail(Mismatch(key[0], key[1], index, f"trace.{field_} length",
                              None if logged is None else len(logged), len(replayed)))
            else:
                i = next(k for k, (a, b) in enumerate(zip(logged, replayed)) if a != b)
                fail(Mismatch(key[0], key[1], index, f"trace.{field_}[{i}]", logged[i], replayed[i]))
        return bad

    shot_index = 0
    bad_keys: set[tuple[int, int]] = set()
    for m in log.messages(topic_filter=lambda t: t.endswith("/shot") or (traces and t.endswith("/trace")),
                          progress=progress):
        parsed = S.parse_injector_topic(m.topic)
        if parsed is None:
            continue
        injector, kind = parsed
        data = _shot_or_trace(log.path, m, kind, traces)
        key = (injector, data["start_time_ns"])
        if kind == "trace":
            if key in shot_runs:
                index, rerun = shot_runs.pop(key)
                if check_trace(key, m.data, rerun, index):
                    bad_keys.add(key)
            else:
                pending_traces[key] = m.data
            continue
        index = shot_index
        shot_index += 1
        report.shots += 1
        report.per_injector[injector] = report.per_injector.get(injector, 0) + 1
        inputs = m.data["inputs"]
        rerun = None
        if injector not in params:
            fail(Mismatch(injector, m.log_time_ns, index, "error", None,
                          f"no usable parameters logged for injector {injector}"))
            bad_keys.add(key)
        else:
            _check_trace_size(log.path, m, inputs)
            try:
                rerun = simulate_shot(**inputs, params=params[injector])
            except Exception as exc:  # noqa: BLE001 - reported as a mismatch
                fail(Mismatch(injector, m.log_time_ns, index, "error", None,
                              f"re-run failed: {type(exc).__name__}: {exc}"))
                bad_keys.add(key)
        if rerun is not None:
            diffs: list[tuple[str, Any, Any]] = []
            _compare(S.plain(m.data["result"]), S.plain(rerun.to_dict()), "",
                     rtol, diffs)
            for what, a, b in diffs:
                fail(Mismatch(injector, m.log_time_ns, index, what, a, b))
            if diffs:
                bad_keys.add(key)
        if traces and m.data.get("has_trace"):
            stored = pending_traces.pop(key, None)
            if stored is not None:
                if check_trace(key, stored, rerun, index):
                    bad_keys.add(key)
            else:
                shot_runs[key] = (index, rerun)
    for key, (index, _) in shot_runs.items():
        report.notes.append(f"shot #{index} injector {key[0]}: trace not in the file (cut short?)")
    report.mismatching_shots = len(bad_keys)
    if not log.complete:
        report.notes.append("the file has no summary (writer killed?): verified what was readable")
    return report


#: The longest trace re-run: the device samples at 10 us for some 30 ms (3,000 samples).
MAX_TRACE_SAMPLES = 1_000_000


def _check_trace_size(path: str, m, inputs: dict[str, Any]) -> None:
    """Refuse inputs that would re-run a trace of more than ``MAX_TRACE_SAMPLES`` samples
    (the model allows 1 s at 0.1 us: 10 million, some 3 GB)."""
    from vinjector.physics.shot import SETTLE_WINDOW_S

    dt, span = inputs.get("sample_interval_s"), inputs.get("duration_s")
    if span is None:
        span = inputs.get("energizing_time_s", 0.0)
        if isinstance(span, (int, float)) and not isinstance(span, bool):
            span += SETTLE_WINDOW_S
    numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (dt, span))
    if numbers and dt > 0 and span / dt > MAX_TRACE_SAMPLES:
        raise bad_record(path, m, f"its trace would have {span / dt:.3g} samples, more than "
                         f"the {MAX_TRACE_SAMPLES} re-run")


def _shot_or_trace(path: str, m, kind: str, traces: bool) -> dict[str, Any]:
    """The record of a shot or trace message, checked for what ``verify`` reads of it."""
    d = require_dict(path, m)
    start = d.get("start_time_ns")
    if isinstance(start, bool) or not isinstance(start, int):
        raise bad_record(path, m, f"start_time_ns must be an integer, got {json.dumps(start)[:40]}")
    if kind == "shot":
        for key in ("inputs", "result"):
            if not isinstance(d.get(key), dict):
                raise bad_record(path, m, f"{key} must be a JSON object, got "
                                 f"{json.dumps(d.get(key))[:40]}")
            if nesting_depth(d[key], MAX_RECORD_DEPTH) > MAX_RECORD_DEPTH:
                raise bad_record(path, m, f"{key} nests deeper than {MAX_RECORD_DEPTH} levels")
    elif traces:
        for field_ in S.TRACE_STORED:
            v = d.get(field_)
            if v is not None and not (isinstance(v, list) and all(
                    isinstance(x, int) and not isinstance(x, bool) for x in v)):
                raise bad_record(path, m, f"{field_} must be an array of integers")
    return d


# ----------------------------------------------------------------------------- to bus


@dataclass
class PlayedFrame:
    offset_s: float  # from the first frame, as recorded
    message: can.Message


def device_sent_ids(dbc: str | os.PathLike | None = None) -> set[int]:
    """Frame IDs the device sends (DBC messages with sender ``VINJ``)."""
    from vinjector.wire.codec import load_database

    db = load_database(dbc)
    return {m.frame_id for m in db.messages if "VINJ" in (m.senders or [])}


def recorded_frames(
    path: str | os.PathLike,
    *,
    dbc: str | os.PathLike | None = None,
    all_frames: bool = False,
    ids: Iterable[int] | None = None,
) -> list[PlayedFrame]:
    """The ECU->device frames of a recording, with their offsets from the first one.

    - a vinjector device log (``.mcap`` with ``vinjector.device`` metadata): ``/can/rx``;
    - any other ``.mcap`` and python-can's formats (``.log``, ``.asc``, ``.blf``, ...): all
      frames except those the device sends (by the DBC), error frames excluded;
    - ``all_frames``: every frame; ``ids``: only these IDs.
    """
    p = os.fspath(path)
    wanted = set(ids) if ids is not None else None
    frames: list[tuple[float, can.Message]] = []
    if p.lower().endswith(".mcap"):
        log = LogFile(p)
        device_log = "vinjector.device" in log.metadata
        topics = [S.TOPIC_RX] if device_log and not all_frames else [S.TOPIC_RX, S.TOPIC_TX]
        for m in log.messages(topics):
            try:
                msg = S.frame_message(_frame_fields(require_dict(p, m)))
                ts = msg.timestamp
                if (isinstance(ts, bool) or not isinstance(ts, (int, float))
                        or not math.isfinite(ts)):
                    raise TypeError(f"timestamp {ts!r} is not a finite number")
            except LogRecordError:
                raise
            except (KeyError, TypeError, ValueError, OverflowError) as exc:
                raise bad_record(p, m, f"not a CAN frame ({type(exc).__name__}: {exc})") from None
            t = msg.timestamp if msg.timestamp > 0 else m.log_time_ns / 1e9
            frames.append((t, msg))
        filter_by_dbc = not device_log
    else:
        frames = _python_can_frames(p)
        filter_by_dbc = True
    exclude = device_sent_ids(dbc) if filter_by_dbc and not all_frames else set()
    out = []
    for t, msg in sorted(frames, key=lambda f: f[0]):
        if msg.is_error_frame and not all_frames:
            continue
        if wanted is not None and msg.arbitration_id not in wanted:
            continue
        if msg.arbitration_id in exclude and not msg.is_error_frame:
            continue
        out.append((t, msg))
    if not out:
        return []
    t0 = out[0][0]
    return [PlayedFrame(t - t0, msg) for t, msg in out]


def _frame_fields(d: dict[str, Any]) -> dict[str, Any]:
    """``d`` if its ID and length are integers a CAN frame can have (``can.Message`` with
    ``check=False``, as a replay must use for spoilt frames, takes anything)."""
    for key, high in (("arbitration_id", 0x1FFFFFFF), ("dlc", 64)):
        v = d.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= high:
            raise ValueError(f"{key} = {json.dumps(v)[:40]} is not an integer 0..{high:#x}")
    if not isinstance(d.get("data"), list) or len(d["data"]) > 64:
        raise ValueError("data is not an array of at most 64 bytes")
    return d


def _python_can_frames(path: str) -> list[tuple[float, can.Message]]:
    """The frames of a python-can log (.log, .asc, .blf, .csv, .trc, ...)."""
    frames = []
    try:
        with can.LogReader(path) as reader:
            for msg in reader:
                frames.append((msg.timestamp, msg))
    except OSError:
        raise
    except Exception as exc:  # noqa: BLE001 - python-can's readers raise anything at all
        # (ValueError, IndexError, struct.error, BLFParseError, ...) on a damaged file.
        raise UsageError(f"{path}: not a readable python-can log: {type(exc).__name__}: "
                         f"{' '.join(str(exc).split())[:200]}") from None
    for t, msg in frames:
        if not (isinstance(t, (int, float)) and math.isfinite(t)):
            raise UsageError(f"{path}: a frame with timestamp {t!r} (not a finite number)")
    return frames


@dataclass
class PlayReport:
    frames: int
    duration_s: float
    max_late_s: float
    mean_late_s: float


def _fresh(msg: can.Message) -> can.Message:
    return can.Message(
        arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame, is_fd=msg.is_fd,
        bitrate_switch=msg.bitrate_switch, error_state_indicator=msg.error_state_indicator,
        dlc=msg.dlc, data=msg.data, check=False,
    )


@contextlib.contextmanager
def realtime_priority(enabled: bool = True) -> Iterator[str]:
    """Run the calling thread under SCHED_FIFO (or at least a lower niceness) where the OS
    allows it; yields what was obtained ("SCHED_FIFO", "nice -10" or "normal")."""
    if not enabled or not hasattr(os, "sched_setscheduler"):
        yield "normal"
        return
    try:
        old_policy, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    except (OSError, PermissionError):
        try:
            old_nice = os.getpriority(os.PRIO_PROCESS, 0)
            os.setpriority(os.PRIO_PROCESS, 0, old_nice - 10)
        except (OSError, PermissionError):
            yield "normal"
            return
        try:
            yield "nice -10"
        finally:
            try:
                os.setpriority(os.PRIO_PROCESS, 0, old_nice)
            except OSError:
                pass
        return
    try:
        yield "SCHED_FIFO"
    finally:
        os.sched_setscheduler(0, old_policy, old_param)


def play(
    frames: list[PlayedFrame],
    bus: can.BusABC,
    *,
    speed: float = 1.0,
    as_fast_as_possible: bool = False,
    spin_s: float = 0.0005,
    priority: bool = False,
    on_sent: Callable[[int, float], None] | None = None,
) -> PlayReport:
    """Send ``frames`` with their recorded spacing divided by ``speed``.

    Sleeps until ``spin_s`` before each frame's due time, then spins on
    ``time.perf_counter`` (sub-millisecond accuracy without a real-time kernel, on a
    machine that is not overloaded). ``priority``: play under ``realtime_priority()``,
    which keeps the accuracy on a busy machine where the OS allows it.
    """
    if not (speed > 0 and math.isfinite(speed)):
        raise ValueError(f"speed = {speed!r} must be a positive number")
    with realtime_priority(priority):
        return _play(frames, bus, speed, as_fast_as_possible, spin_s, on_sent)


def _play(frames, bus, speed, as_fast_as_possible, spin_s, on_sent) -> PlayReport:
    late_max = late_sum = 0.0
    start = time.perf_counter()
    for i, f in enumerate(frames):
        if not as_fast_as_possible:
            due = start + f.offset_s / speed
            while True:
                remaining = due - time.perf_counter()
                if remaining <= 0:
                    break
                if remaining > spin_s:
                    time.sleep(remaining - spin_s)
            late = time.perf_counter() - due
            late_max = max(late_max, late)
            late_sum += late
        bus.send(_fresh(f.message))
        if on_sent is not None:
            on_sent(i, time.perf_counter() - start)
    n = len(frames)
    return PlayReport(n, time.perf_counter() - start, late_max, late_sum / n if n else 0.0)
