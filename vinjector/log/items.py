"""The log's items: tuples tagged by their first element, one vocabulary from the
recorder's queue through the writer process's input to ``McapSink.handle``.

Data items, as ``McapSink.handle`` takes them (plain data: they cross a process boundary by
pickle):

- ``(FRAME, t_ns, direction, frame)``: ``frame`` a frame dict or ``schema.frame_tuple``
- ``(COMMAND | RESULT | STATUS, t_ns, record)``: a record of ``vinjector.device.records``
- ``(SHOT, t_ns, injector, start_time_ns, shot_dict, trace, params)``: ``trace`` the stacked
  arrays, a ``RecomputeTrace`` or None; ``params`` None or ``(parameters_id, values)``
  when new
- ``(SHOT_COMPACT, t_ns, injector, start_time_ns, fields, trace, parameters_id, params)``:
  a ``ShotResult``'s summary fields as they are (``sink.compact_shot``; the writer expands it)
- ``(METADATA, t_ns, name, {str: str})``
- ``(ATTACHMENT, t_ns, name, bytes, media_type)``

On the recorder's queue the data items carry what the device handed in (a ``SHOT`` item:
``(SHOT, t_ns, injector, start_time_ns, ShotResult)``; a frame: the ``can.Message``), which
its feeder makes into the items above. Control items: ``(FLUSH, event_or_token)``,
``(STOP,)`` (the recorder's queue), ``(FINISH, stats)`` (to the writer process),
``(LOSSLESS,)`` (a virtual run: never drop, never skip a trace), ``(TRACES, results)``
(the trace stage's results, inside the writer process).
"""

from __future__ import annotations

from typing import NamedTuple

FRAME = "frame"
COMMAND = "command"
RESULT = "result"
SHOT = "shot"
SHOT_COMPACT = "shotc"
STATUS = "status"
METADATA = "metadata"
ATTACHMENT = "attachment"

FLUSH = "flush"
STOP = "stop"
FINISH = "finish"
LOSSLESS = "lossless"
TRACES = "traces"

CONTROL = frozenset((FLUSH, STOP, FINISH, LOSSLESS, TRACES))


class RecomputeTrace(NamedTuple):
    """In a shot item's trace place: the writer recomputes the trace at this sample
    interval from the shot's exact inputs (or, from the trace stage, it is on its way)."""

    interval_s: float
