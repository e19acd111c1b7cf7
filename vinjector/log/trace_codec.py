"""JSON text of integer arrays, compiled: a trace's ~1,300 integers cost ~80 us through
``json.dumps`` (one Python ``int`` -> ``str`` each) and a few here.

``int_list_json(a)`` (``int_lists_json`` for each row of a 2-D array) is byte for byte what ``json.dumps(a.tolist(), separators=(",", ":"))``
writes (tested), so a trace message reads back the same either way.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from vinjector.log import schema as S

# 20 digits and a sign hold any int64; one more for the comma
_MAX_CHARS = 21


@njit(cache=True, nogil=True)
def _format_rows(rows, out, ends):
    pos = 0
    digits = np.empty(20, dtype=np.uint8)
    for r in range(rows.shape[0]):
        pos = _format(rows[r], out, pos, digits)
        ends[r] = pos
    return pos


_INT64_MIN_DIGITS = np.frombuffer(b"9223372036854775808", dtype=np.uint8)


@njit(cache=True, nogil=True, inline="always")
def _format(values, out, pos, digits):
    out[pos] = 91  # [
    pos += 1
    for i in range(values.shape[0]):
        if i:
            out[pos] = 44  # ,
            pos += 1
        v = values[i]
        if v < 0:
            out[pos] = 45  # -
            pos += 1
            if v == -9223372036854775807 - 1:  # its magnitude is no int64
                for ch in _INT64_MIN_DIGITS:
                    out[pos] = ch
                    pos += 1
                continue
            v = -v
        k = 0
        while True:
            q = v // 10
            digits[k] = 48 + (v - q * 10)
            v = q
            k += 1
            if v == 0:
                break
        for j in range(k - 1, -1, -1):
            out[pos] = digits[j]
            pos += 1
    out[pos] = 93  # ]
    return pos + 1


def int_lists_json(rows: np.ndarray) -> list[bytes]:
    """Each row of a 2-D integer array as a compact JSON array."""
    a = np.ascontiguousarray(rows, dtype=np.int64)
    if a.ndim != 2:
        raise ValueError(f"rows must be 2-D, got shape {a.shape}")
    out = np.empty(a.shape[0] * (a.shape[1] * _MAX_CHARS + 2), dtype=np.uint8)
    ends = np.empty(a.shape[0], dtype=np.int64)
    _format_rows(a, out, ends)
    text = out[: ends[-1] if len(ends) else 0].tobytes()
    starts = [0, *ends[:-1].tolist()]
    return [text[i:j] for i, j in zip(starts, ends.tolist())]


def warm_up() -> None:
    """Load the compiled encoder now (from numba's cache, or compile it) rather than at
    the first trace."""
    int_lists_json(np.zeros((1, 1), dtype=np.int64))


def int_list_json(values: np.ndarray) -> bytes:
    """A 1-D integer array as a compact JSON array."""
    return int_lists_json(np.asarray(values).reshape(1, -1))[0]


# --- trace messages: SI arrays -> stored integers -> the /injector/N/trace JSON

_SCALES = np.array([S.TRACE_FIELDS[name][1] for name in S.TRACE_SIGNALS])[:, None]


def stored_trace(trace: Any) -> tuple[np.ndarray, int]:
    """SI trace (stacked array as ``S.TRACE_SIGNALS`` or dict of arrays) -> (stored
    integers, one row per signal; number of non-finite values, stored as 0). The same
    arithmetic as ``S.trace_to_stored``, for all signals in one pass."""
    if isinstance(trace, dict):
        t = trace.get("time_s")
        n = len(t) if t is not None else 0
        rows = []
        for name in S.TRACE_SIGNALS:
            values = trace.get(name)
            ok = values is not None and len(values) == n
            rows.append(np.asarray(values, dtype=float) if ok else np.full(n, np.nan))
        trace = np.stack(rows) if rows else np.empty((len(S.TRACE_SIGNALS), 0))
    a = np.asarray(trace, dtype=float) * _SCALES
    finite = np.isfinite(a)
    bad = int(a.size - np.count_nonzero(finite))
    if bad:
        a = np.where(finite, a, 0.0)
    return np.rint(a).astype(np.int64), bad


def trace_messages(injector: int, log_time: int, start_time_ns: int, trace: Any,
                   samples: bool = False) -> list[tuple[str, int, bytes]]:
    """The ``/injector/N/trace`` message of a trace (and with ``samples`` its
    ``trace_sample`` messages) as ``(kind, log_time, JSON payload)``."""
    ints, nonfinite = stored_trace(trace)
    n = ints.shape[1]
    head = f'{{"injector":{int(injector)},"start_time_ns":{int(start_time_ns)},"sample_count":{n}'
    if nonfinite:
        head += f',"nonfinite_samples":{nonfinite}'
    parts = [head.encode()]
    for name, text in zip(S.TRACE_STORED, int_lists_json(ints)):
        parts.append(b',"' + name.encode() + b'":' + text)
    parts.append(b"}")
    out = [("trace", log_time, b"".join(parts))]
    if samples and n:
        rows = ints.T.tolist()
        for row in rows:
            sample = {"injector": int(injector), "start_time_ns": int(start_time_ns)}
            sample.update(zip(S.TRACE_STORED, row))
            out.append(("trace_sample", log_time + row[0], S.dumps(sample)))
    return out
