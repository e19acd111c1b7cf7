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
from typing import Any

import numpy as np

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
    """One SI trace array -> its stored integer list (non-finite -> None)."""
    field_, scale = TRACE_FIELDS[name]
    a = np.asarray(values, dtype=float) * scale
    finite = np.isfinite(a)
    ints = np.rint(np.where(finite, a, 0.0)).astype(np.int64)
    if finite.all():
        return ints.tolist()
    return [v if ok else None for v, ok in zip(ints.tolist(), finite.tolist())]


def trace_from_stored(message: dict) -> dict[str, np.ndarray]:
    """A ``/injector/N/trace`` message -> SI arrays keyed by ``TRACE_SIGNALS`` names."""
    out = {}
    for name in TRACE_SIGNALS:
        field_, scale = TRACE_FIELDS[name]
        values = message.get(field_) or []
        out[name] = np.array([np.nan if v is None else v for v in values], dtype=float) / scale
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
# JSON encoding


def jsonable(value: Any) -> Any:
    """Turn what the device hands us into plain JSON types.

    numpy scalars and arrays, enums, cantools' ``NamedSignalValue`` (-> its name), bytes
    (-> list of ints), tuples, sets; non-finite floats become ``None`` (JSON has no NaN and
    Foxglove's JSON parser rejects it).
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return array_list(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return jsonable(float(value))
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
        return jsonable(to_dict())
    return str(value)


def array_list(array: Any) -> list:
    """A numeric array as a JSON-able list (non-finite -> None)."""
    a = np.asarray(array)
    if a.dtype.kind == "f":
        if not np.isfinite(a).all():
            return [v if math.isfinite(v) else None for v in a.tolist()]
        return a.tolist()
    return jsonable(a.tolist())


def dumps(obj: Any) -> bytes:
    """Compact JSON (the message payload); ``obj`` must already be JSON-able."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


# --------------------------------------------------------------------------------------
# Schemas

_NUM = {"type": "number"}
_NUM_OR_NULL = {"type": ["number", "null"]}
_INT = {"type": "integer"}
_BOOL = {"type": "boolean"}

FRAME_SCHEMA: dict[str, Any] = {
    "title": "vinjector.CanFrame",
    "description": "A raw CAN frame as seen on the bus.",
    "type": "object",
    "properties": {
        "timestamp": {"type": "number", "description": "bus timestamp, s (python-can)"},
        "arbitration_id": {"type": "integer", "minimum": 0, "maximum": 0x1FFFFFFF},
        "id_hex": {"type": "string"},
        "is_extended_id": _BOOL,
        "is_remote_frame": _BOOL,
        "is_error_frame": _BOOL,
        "is_fd": _BOOL,
        "bitrate_switch": _BOOL,
        "error_state_indicator": _BOOL,
        "is_rx": _BOOL,
        "dlc": {"type": "integer", "minimum": 0, "maximum": 64},
        "data": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255}},
        "channel": {"type": ["string", "integer", "null"]},
    },
    "required": ["timestamp", "arbitration_id", "is_extended_id", "dlc", "data"],
    "additionalProperties": False,
}

TRACE_SCHEMA: dict[str, Any] = {
    "title": "vinjector.ShotTrace",
    "description": "The full trace of one shot; all arrays have the same length. Plot "
    "against time_ns[:] (Plot panel, x-axis 'Message path', data range 'latest'). "
    "Integers in the units named: 1 ns, 1 mV, 1 mA, 1 nm, 1 kPa, 1 mg/s, 1 ug.",
    "type": "object",
    "properties": {
        "injector": _INT,
        "start_time_ns": _INT,
        "sample_count": _INT,
        **{
            name: {"type": "array", "items": {"type": ["integer", "null"]}}
            for name in TRACE_STORED
        },
    },
    "required": ["injector", "start_time_ns", "sample_count", *TRACE_STORED],
    "additionalProperties": False,
}

TRACE_SAMPLE_SCHEMA: dict[str, Any] = {
    "title": "vinjector.ShotTraceSample",
    "description": "One sample of a shot's trace; log time = start of energizing + time_ns.",
    "type": "object",
    "properties": {
        "injector": _INT,
        "start_time_ns": _INT,
        **{name: {"type": ["integer", "null"]} for name in TRACE_STORED},
    },
    "required": ["injector", "start_time_ns", *TRACE_STORED],
    "additionalProperties": False,
}

SHOT_SCHEMA: dict[str, Any] = {
    "title": "vinjector.Shot",
    "description": "Summary of one simulated shot (ShotResult.to_dict()) and the exact "
    "simulate_shot() keyword arguments that reproduce it.",
    "type": "object",
    "properties": {
        "injector": _INT,
        "start_time_ns": _INT,
        "result": {"type": "object"},
        "inputs": {"type": "object"},
        "parameters_id": {"type": ["integer", "null"]},
        "quantity_mg": _NUM_OR_NULL,
        "hydraulic_delay_us": _NUM_OR_NULL,
        "injection_duration_us": _NUM_OR_NULL,
        "energizing_time_us": _NUM_OR_NULL,
        "rail_pressure_bar": _NUM_OR_NULL,
        "injected": {"type": ["boolean", "null"]},
        "has_trace": _BOOL,
    },
    "required": ["injector", "start_time_ns", "result", "inputs"],
    "additionalProperties": False,
}

PARAMETERS_SCHEMA: dict[str, Any] = {
    "title": "vinjector.InjectorParameters",
    "description": "An injector's full parameter set (InjectorParameters.to_dict()).",
    "type": "object",
    "properties": {
        "injector": _INT,
        "parameters_id": _INT,
        "parameters": {"type": "object"},
    },
    "required": ["injector", "parameters_id", "parameters"],
    "additionalProperties": False,
}

LOG_STATS_SCHEMA: dict[str, Any] = {
    "title": "vinjector.LogStats",
    "description": "The recorder's counters: messages written and dropped, by kind.",
    "type": "object",
    "properties": {
        "written": {"type": "object", "additionalProperties": _INT},
        "dropped": {"type": "object", "additionalProperties": _INT},
        "dropped_total": _INT,
        "max_queue_depth": _INT,
        "queue_size": _INT,
    },
    "required": ["written", "dropped", "dropped_total"],
    "additionalProperties": False,
}


def record_schema(title: str, description: str, properties: dict[str, Any]) -> dict[str, Any]:
    """A schema for the device's decoded records (command/result/status).

    The device owns their fields: the schema names the documented ones (so Foxglove offers
    them in message paths) with permissive types, requires none, and allows others.
    """
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "additionalProperties": True,
    }


_ANY_ID = {"type": ["string", "integer", "null"]}
_STR = {"type": ["string", "null"]}
_OBJ = {"type": ["object", "null"]}

COMMAND_SCHEMA = record_schema(
    "vinjector.Command",
    "A decoded ECU_InjectionCmd, accepted (status ACCEPTED) or rejected (status and reason).",
    {
        "time_ns": {"type": "integer"},
        "frame_id": {"type": ["integer", "null"]},
        "data": {"type": ["string", "array", "null"]},
        "cylinder": {"type": ["integer", "null"]},
        "pulse_type": _ANY_ID,
        "counter": {"type": ["integer", "null"]},
        "energizing_time_us": _NUM_OR_NULL,
        "start_delay_us": _NUM_OR_NULL,
        "rail_pressure_bar": _NUM_OR_NULL,
        "fuel_temperature_c": _NUM_OR_NULL,
        "supply_voltage_v": _NUM_OR_NULL,
        "fault": _OBJ,
        "status": _STR,
        "reason": _STR,
    },
)
RESULT_SCHEMA = record_schema(
    "vinjector.InjectionResult",
    "A VINJ_InjectionResult as sent, with the command-to-result latency and the shot summary.",
    {
        "time_ns": {"type": "integer"},
        "rx_time_ns": {"type": ["integer", "null"]},
        "cylinder": {"type": ["integer", "null"]},
        "pulse_type": _ANY_ID,
        "cmd_counter": {"type": ["integer", "null"]},
        "status": _STR,
        "quantity_mg": _NUM_OR_NULL,
        "hydraulic_delay_us": _NUM_OR_NULL,
        "injection_duration_us": _NUM_OR_NULL,
        "latency_us": _NUM_OR_NULL,
        "reason": _STR,
        "shot": _OBJ,
    },
)
STATUS_SCHEMA = record_schema(
    "vinjector.Status",
    "A VINJ_Status / VINJ_Status2 pair as sent, every signal by name.",
    {
        "time_ns": {"type": "integer"},
        "DeviceState": _ANY_ID,
        "ShotsSimulated": _NUM_OR_NULL,
        "CommandsRejected": _NUM_OR_NULL,
        "TimingMode": _ANY_ID,
        "Overruns": _NUM_OR_NULL,
        "WorstLatency": _NUM_OR_NULL,
        "FramesIgnored": _NUM_OR_NULL,
    },
)


def frame_dict(msg: Any, is_rx: bool | None = None) -> dict[str, Any]:
    """A ``can.Message`` as a frame message (see ``FRAME_SCHEMA``)."""
    data = list(bytes(msg.data or b""))
    channel = msg.channel
    if channel is not None and not isinstance(channel, (str, int)):
        channel = str(channel)
    return {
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
        "data": data,
        "channel": channel,
    }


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
        channel=d.get("channel"),
        check=False,
    )
