"""Topic names, JSON schemas and JSON encoding of vinjector's MCAP logs.

Every channel uses ``message_encoding="json"`` with a ``jsonschema`` schema, which Foxglove
reads directly. Topics (``N`` is the injector/cylinder number, 1-based):

=============================  ===========================================================
``/can/rx``, ``/can/tx``        every raw frame received / sent by the device (or, in a
                                python-can log, every frame with ``is_rx`` true / false)
``/injector/N/command``         every decoded ``ECU_InjectionCmd``, accepted or rejected
``/injector/N/result``          every ``VINJ_InjectionResult`` sent
``/injector/N/shot``            one per simulated shot: scalars (quantity, delays...) and
                                the exact ``simulate_shot`` inputs; log time = start of
                                energizing
``/injector/N/trace``           one per shot: the full trace as arrays (``time_ns`` and one
                                integer array per signal, see ``TRACE_FIELDS``), for
                                Foxglove's Plot panel in "Message path" mode
                                (x = ``time_ns[:]``, data range "latest")
``/injector/N/trace_sample``    optional (``trace_samples=True``): one message per trace
                                sample with its own log time, for time-series plots
``/injector/N/parameters``      the injector's full parameter set, whenever it is first
                                seen or changes
``/command/unassigned``         commands/results that name no valid injector
``/result/unassigned``
``/device/status``              every ``VINJ_Status`` sent
``/log/stats``                  the recorder's own counters (written at close)
=============================  ===========================================================
"""

from __future__ import annotations

import enum
import json
import math
import types
import typing
from typing import Any

import numpy as np
import orjson

from vinjector.device import records as R

TOPIC_RX = "/can/rx"
TOPIC_TX = "/can/tx"
TOPIC_STATUS = "/device/status"
TOPIC_COMMAND_UNASSIGNED = "/command/unassigned"
TOPIC_RESULT_UNASSIGNED = "/result/unassigned"
TOPIC_LOG_STATS = "/log/stats"

#: The trace signals of ``vinjector.ShotTrace`` (SI) and how ``/injector/N/trace`` stores
#: them: integers in fine engineering units (JSON integers are ~5x faster to write than
#: floats, and plot with readable magnitudes). Resolution is one unit: 1 ns, 1 mV, 1 mA,
#: 1 nm, 1 kPa (0.01 bar), 1 mg/s (0.001 mg/ms) and 1 ug (0.001 mg).
TRACE_SIGNALS = (
    "time_s",
    "voltage_v",
    "current_a",
    "armature_lift_m",
    "chamber_pressure_pa",
    "needle_lift_m",
    "injection_rate_kg_per_s",
    "quantity_kg",
)
TRACE_FIELDS = {  # SI signal -> (stored field, scale from SI)
    "time_s": ("time_ns", 1e9),
    "voltage_v": ("voltage_mv", 1e3),
    "current_a": ("current_ma", 1e3),
    "armature_lift_m": ("armature_lift_nm", 1e9),
    "chamber_pressure_pa": ("chamber_pressure_kpa", 1e-3),
    "needle_lift_m": ("needle_lift_nm", 1e9),
    "injection_rate_kg_per_s": ("injection_rate_mg_per_s", 1e6),
    "quantity_kg": ("quantity_ug", 1e9),
}
TRACE_STORED = tuple(TRACE_FIELDS[name][0] for name in TRACE_SIGNALS)


def trace_to_stored(name: str, values) -> list:
    """One SI trace array -> its stored integer list (non-finite values -> 0)."""
    field_, scale = TRACE_FIELDS[name]
    a = np.asarray(values, dtype=float) * scale
    return np.rint(np.where(np.isfinite(a), a, 0.0)).astype(np.int64).tolist()


def trace_from_stored(message: dict) -> dict[str, np.ndarray]:
    """A ``/injector/N/trace`` message -> SI arrays keyed by ``TRACE_SIGNALS`` names."""
    out = {}
    for name in TRACE_SIGNALS:
        field_, scale = TRACE_FIELDS[name]
        values = message.get(field_) or []
        out[name] = np.asarray(values, dtype=float) / scale
    return out


#: Metadata record names written by the recorder itself.
METADATA_RUN = "vinjector"
METADATA_STATS = "vinjector.log.stats"
METADATA_PARAMETERS_PREFIX = "injector."  # + "N.parameters"

DBC_MEDIA_TYPE = "text/x-dbc"


def injector_topic(injector: int, kind: str) -> str:
    """``injector_topic(1, "shot")`` -> ``"/injector/1/shot"``."""
    return f"/injector/{int(injector)}/{kind}"


def parameters_metadata_name(injector: int) -> str:
    return f"{METADATA_PARAMETERS_PREFIX}{int(injector)}.parameters"


def parse_injector_topic(topic: str) -> tuple[int, str] | None:
    """``"/injector/3/shot"`` -> ``(3, "shot")``; anything else -> None."""
    parts = topic.split("/")
    if len(parts) == 4 and parts[0] == "" and parts[1] == "injector" and parts[2].isdigit():
        return int(parts[2]), parts[3]
    return None


# --------------------------------------------------------------------------------------
# JSON encoding: ``plain`` is the one conversion of what the device hands in to JSON


def plain(value: Any, schema: dict[str, Any] | None = None) -> Any:
    """``value`` as plain JSON types, as the log writes it: numpy scalars and arrays,
    enums and cantools' ``NamedSignalValue`` (-> its name), bytes (-> list of ints),
    tuples and sets become JSON types; non-finite floats become None (JSON has no NaN and
    Foxglove's JSON parser rejects it), and dict entries whose value is None are left out
    (the log never writes JSON null, see below).

    With ``schema`` (a record's, ``value`` a dict): a field the schema declares a string
    that holds a number (e.g. a raw pulse type that has no choice name) becomes its text,
    in declared objects too. One pass, exact-type dispatch first: the writer does this to
    every record."""
    if schema is None or type(value) is not dict:
        if schema is not None and isinstance(value, dict):
            return plain(dict(value), schema)
        return _plain(value)
    strings, objects = _field_types(schema)
    out = {}
    for key, v in value.items():
        t = type(v)
        if t is str or t is bool:
            pass
        elif t is int:
            if key in strings:
                v = str(v)
        elif t is float:
            if v - v != 0.0:
                continue
            if key in strings:
                v = str(v)
        elif v is None:
            continue
        elif t is dict and key in objects:
            v = plain(v, objects[key])
        else:
            v = _plain(v)
            if v is None:
                continue
            if key in strings and isinstance(v, (int, float)) and not isinstance(v, bool):
                v = str(v)
        out[key if type(key) is str else str(key)] = v
    return out


def _plain(value: Any) -> Any:
    """``plain`` without a schema (recursive)."""
    t = type(value)
    if t is str or t is int or t is bool or value is None:
        return value
    if t is float:
        return value if value - value == 0.0 else None   # NaN and inf: None
    if t is dict:
        out = {}
        for k, v in value.items():
            v = _plain(v)
            if v is not None:
                out[k if type(k) is str else str(k)] = v
        return out
    if t is list or t is tuple:
        return [_plain(v) for v in value]
    return _plain_other(value)


def _plain_other(value: Any) -> Any:
    """``_plain`` of what is not exactly a JSON type (subclasses, numpy, enums...)."""
    if isinstance(value, (bool, str)):
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return _plain(dict(value))
    if isinstance(value, (list, tuple, set, frozenset)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return _plain(float(value))
    if isinstance(value, (bytes, bytearray, memoryview)):
        return list(bytes(value))
    if isinstance(value, enum.Enum):
        return value.name
    # cantools NamedSignalValue has .name and .value
    name = getattr(value, "name", None)
    if isinstance(name, str) and hasattr(value, "value"):
        return name
    to_dict = getattr(value, "to_dict", None)
    if callable(to_dict):
        return _plain(to_dict())
    return str(value)


_FIELD_TYPES: dict[int, tuple[dict, frozenset, dict]] = {}


def _field_types(schema: dict[str, Any]) -> tuple[frozenset, dict]:
    """(fields declared string, {field declared object: its schema}) of a schema."""
    cached = _FIELD_TYPES.get(id(schema))
    if cached is not None and cached[0] is schema:
        return cached[1], cached[2]
    props = schema.get("properties") or {}
    strings = frozenset(k for k, sub in props.items() if sub.get("type") == "string")
    objects = {k: sub for k, sub in props.items() if sub.get("type") == "object"}
    _FIELD_TYPES[id(schema)] = (schema, strings, objects)
    return strings, objects


def dumps(obj: Any) -> bytes:
    """Compact JSON (the message payload); ``obj`` must already be plain (``plain``), so
    it holds no NaN or inf. orjson: 10-16x faster than the json module on the log's
    records, the same values (small floats are written in fixed notation, ``0.00001``
    where json writes ``1e-05``). What orjson refuses (an integer beyond 64 bits) goes
    through the json module."""
    try:
        return orjson.dumps(obj)
    except TypeError:           # (orjson.JSONEncodeError)
        return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


# --------------------------------------------------------------------------------------
# Schemas
#
# Foxglove (and Lichtblick) turn a channel's JSON schema into field definitions with
# ``parseJsonSchema`` (mcap-support): the root and every nested object must be
# ``"type": "object"`` with ``"properties"``, every property has ONE type of boolean,
# string, number, integer, object or array, and array items one type too -- a type list
# such as ``["number", "null"]`` makes the whole topic unreadable. So the schemas below use
# single types only, and the writer never writes JSON null: a field whose value is None is
# left out (``plain``). ``vinjector.log.validate.foxglove_schema_errors`` checks this.

_NUM = {"type": "number"}
_INT = {"type": "integer"}
_BOOL = {"type": "boolean"}
_STRING = {"type": "string"}
_FREE = {"type": "object", "properties": {}}  # any object (Foxglove lists no fields)


def _obj(properties: dict[str, Any], title: str | None = None, description: str | None = None,
         *, required: tuple[str, ...] = (), closed: bool = False) -> dict[str, Any]:
    schema: dict[str, Any] = {}
    if title:
        schema["title"] = title
    if description:
        schema["description"] = description
    schema["type"] = "object"
    schema["properties"] = properties
    if required:
        schema["required"] = list(required)
    if closed:
        schema["additionalProperties"] = False
    return schema


FRAME_SCHEMA: dict[str, Any] = _obj(
    {
        "timestamp": {"type": "number", "description": "bus timestamp, s (python-can)"},
        "arbitration_id": {"type": "integer", "minimum": 0, "maximum": 0x1FFFFFFF},
        "id_hex": _STRING,
        "is_extended_id": _BOOL,
        "is_remote_frame": _BOOL,
        "is_error_frame": _BOOL,
        "is_fd": _BOOL,
        "bitrate_switch": _BOOL,
        "error_state_indicator": _BOOL,
        "is_rx": _BOOL,
        "dlc": {"type": "integer", "minimum": 0, "maximum": 64},
        "data": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255}},
        "channel": {"type": "string", "description": "python-can channel (absent: None)"},
        "channel_is_int": {"type": "boolean", "description": "the channel was an int"},
    },
    "vinjector.CanFrame",
    "A raw CAN frame as seen on the bus.",
    required=("timestamp", "arbitration_id", "is_extended_id", "dlc", "data"),
    closed=True,
)

TRACE_SCHEMA: dict[str, Any] = _obj(
    {
        "injector": _INT,
        "start_time_ns": _INT,
        "sample_count": _INT,
        "nonfinite_samples": {"type": "integer", "description": "values that were NaN/inf (stored as 0)"},
        **{name: {"type": "array", "items": _INT} for name in TRACE_STORED},
    },
    "vinjector.ShotTrace",
    "The full trace of one shot; all arrays have the same length. Plot against "
    "time_ns[:] (Plot panel, x-axis 'Message path', data range 'latest'). Integers in the "
    "units named: 1 ns, 1 mV, 1 mA, 1 nm, 1 kPa, 1 mg/s, 1 ug.",
    required=("injector", "start_time_ns", "sample_count", *TRACE_STORED),
    closed=True,
)

TRACE_SAMPLE_SCHEMA: dict[str, Any] = _obj(
    {"injector": _INT, "start_time_ns": _INT, **{name: _INT for name in TRACE_STORED}},
    "vinjector.ShotTraceSample",
    "One sample of a shot's trace; log time = start of energizing + time_ns.",
    required=("injector", "start_time_ns", *TRACE_STORED),
    closed=True,
)

def json_schema(record_type: type, title: str | None = None, *,
                closed: bool = False) -> dict[str, Any]:
    """The JSON schema of one of the device's records (``vinjector.device.records``),
    derived from its declaration: its fields in their order, each with the one type its
    annotation names (see that module), nested records as nested objects; description =
    the record's docstring; required = the fields the record requires (``TypedDict``)."""
    hints = typing.get_type_hints(record_type, include_extras=True)
    properties = {name: _field_schema(hints[name], f"{record_type.__name__}.{name}")
                  for name in record_type.__annotations__}
    required = tuple(n for n in record_type.__annotations__
                     if n in record_type.__required_keys__)
    return _obj(properties, title, " ".join((record_type.__doc__ or "").split()) or None,
                required=required, closed=closed)


def _field_schema(annotation: Any, where: str) -> dict[str, Any]:
    description = None
    if typing.get_origin(annotation) is typing.Annotated:
        annotation, description = annotation.__origin__, annotation.__metadata__[0]
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(annotation) if a is not type(None)]
        annotation = str if str in options else options[0]
        if len(options) > 1 and annotation is not str:
            raise TypeError(f"{where}: {options} is more than one JSON type (a union may "
                            "only add None, or be a string)")
    if typing.is_typeddict(annotation):
        schema = json_schema(annotation)
    else:
        base = typing.get_origin(annotation) or annotation
        kind = _JSON_TYPES.get(base)
        if kind is None:
            raise TypeError(f"{where}: {annotation!r} has no JSON type (expected one of "
                            "int, float, str, bool, dict or a record)")
        schema = _FREE if kind == "object" else {"type": kind}
    return dict(schema, description=description) if description else schema


_JSON_TYPES = {bool: "boolean", int: "integer", float: "number", str: "string", dict: "object"}

_INPUTS = json_schema(R.ShotInputs)
_RESULT = json_schema(R.ShotSummary)
SHOT_SCHEMA: dict[str, Any] = json_schema(R.ShotRecord, "vinjector.Shot", closed=True)

PARAMETERS_SCHEMA: dict[str, Any] = _obj(
    {"injector": _INT, "parameters_id": _INT, "parameters": _FREE},
    "vinjector.InjectorParameters",
    "An injector's full parameter set (InjectorParameters.to_dict()).",
    required=("injector", "parameters_id", "parameters"),
    closed=True,
)

LOG_STATS_SCHEMA: dict[str, Any] = _obj(
    {
        "written": _FREE,
        "dropped": _FREE,
        "dropped_total": _INT,
        "max_queue_depth": _INT,
        "queue_size": _INT,
        "traces": _obj({name: _INT for name in ("requested", "written", "not_recomputed",
                                                 "skipped", "missing")},
                       description="traces the writer recomputed: requested (the shot says "
                       "has_trace), written, not recomputed (re-run failed or disagreed), "
                       "skipped (backlog full: has_trace false), missing (never came back)"),
    },
    "vinjector.LogStats",
    "The recorder's counters: items written and dropped, by kind.",
    required=("written", "dropped", "dropped_total"),
    closed=True,
)


# The device's decoded records (command/result/status): the schema names the declared
# fields (so Foxglove offers them in message paths), requires none, and allows others.
COMMAND_SCHEMA: dict[str, Any] = json_schema(R.CommandRecord, "vinjector.Command")
RESULT_SCHEMA: dict[str, Any] = json_schema(R.ResultRecord, "vinjector.InjectionResult")
STATUS_SCHEMA: dict[str, Any] = json_schema(R.StatusRecord, "vinjector.Status")


def frame_dict(msg: Any, is_rx: bool | None = None) -> dict[str, Any]:
    """A ``can.Message`` as a frame message (see ``FRAME_SCHEMA``)."""
    d = {
        "timestamp": float(msg.timestamp),
        "arbitration_id": int(msg.arbitration_id),
        "id_hex": f"0x{msg.arbitration_id:X}",
        "is_extended_id": bool(msg.is_extended_id),
        "is_remote_frame": bool(msg.is_remote_frame),
        "is_error_frame": bool(msg.is_error_frame),
        "is_fd": bool(msg.is_fd),
        "bitrate_switch": bool(msg.bitrate_switch),
        "error_state_indicator": bool(msg.error_state_indicator),
        "is_rx": bool(msg.is_rx if is_rx is None else is_rx),
        "dlc": int(msg.dlc),
        "data": list(bytes(msg.data or b"")),
    }
    channel = msg.channel
    if channel is not None:
        d["channel"] = str(channel)
        if isinstance(channel, int) and not isinstance(channel, bool):
            d["channel_is_int"] = True
    return d


_EXT, _RTR, _ERR, _FD, _BRS, _ESI, _RX = (1 << i for i in range(7))


def frame_tuple(msg: Any, is_rx: bool) -> tuple:
    """A ``can.Message`` as a small tuple (cheap to pickle on the device's side);
    ``frame_dict_from_tuple`` makes the frame message of it in the writer."""
    flags = ((_EXT if msg.is_extended_id else 0) | (_RTR if msg.is_remote_frame else 0)
             | (_ERR if msg.is_error_frame else 0) | (_FD if msg.is_fd else 0)
             | (_BRS if msg.bitrate_switch else 0) | (_ESI if msg.error_state_indicator else 0)
             | (_RX if is_rx else 0))
    channel = msg.channel
    if channel is not None and not isinstance(channel, (str, int)):
        channel = str(channel)
    return (float(msg.timestamp), int(msg.arbitration_id), flags, int(msg.dlc),
            bytes(msg.data or b""), channel)


def frame_dict_from_tuple(t: tuple) -> dict[str, Any]:
    ts, arbitration_id, flags, dlc, data, channel = t
    d = {
        "timestamp": ts,
        "arbitration_id": arbitration_id,
        "id_hex": f"0x{arbitration_id:X}",
        "is_extended_id": bool(flags & _EXT),
        "is_remote_frame": bool(flags & _RTR),
        "is_error_frame": bool(flags & _ERR),
        "is_fd": bool(flags & _FD),
        "bitrate_switch": bool(flags & _BRS),
        "error_state_indicator": bool(flags & _ESI),
        "is_rx": bool(flags & _RX),
        "dlc": dlc,
        "data": list(data),
    }
    if channel is not None:
        d["channel"] = str(channel)
        if isinstance(channel, int) and not isinstance(channel, bool):
            d["channel_is_int"] = True
    return d


def frame_message(d: dict[str, Any]) -> Any:
    """A frame message back as a ``can.Message``."""
    import can

    return can.Message(
        timestamp=d["timestamp"],
        arbitration_id=d["arbitration_id"],
        is_extended_id=d.get("is_extended_id", False),
        is_remote_frame=d.get("is_remote_frame", False),
        is_error_frame=d.get("is_error_frame", False),
        is_fd=d.get("is_fd", False),
        bitrate_switch=d.get("bitrate_switch", False),
        error_state_indicator=d.get("error_state_indicator", False),
        is_rx=d.get("is_rx", True),
        dlc=d["dlc"],
        data=bytes(d["data"]),
        channel=_channel(d),
        check=False,
    )


def _channel(d: dict[str, Any]) -> Any:
    channel = d.get("channel")
    if channel is not None and d.get("channel_is_int"):
        return int(channel)
    return channel
