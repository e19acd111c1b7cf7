"""The records the device hands its recorder, declared once: field names (units in them),
types and descriptions.

Each is a ``TypedDict``: at run time a record is a plain ``dict`` (the device builds one per
command, at up to thousands per second, and a dict literal is the cheapest thing to build
and to pickle to the log's writer), while its fields are declared here and nowhere else:
``vinjector.log.schema`` derives the JSON schemas of the log's topics from these classes
(``json_schema``), and the tests check the device's real records against them.

How a field's annotation becomes its schema (``vinjector.log.schema.json_schema``): ``int``
-> integer, ``float`` -> number (an ``int`` value is a number too), ``str`` -> string,
``bool`` -> boolean, ``dict`` -> an object of free fields, another record -> a nested
object; ``X | None`` is ``X`` (the log leaves a None field out: absent means None), and a
union with ``str`` is a string (the writer writes a number there as its text, e.g. a raw
pulse type that has no name). ``Annotated[X, "text"]`` adds ``text`` as the field's
description. A record's docstring (its words joined by single spaces) is its schema's
description. Fields a record may carry
beyond these are allowed (and written as they are), except in ``ShotRecord``.

Metadata values (``Recorder.metadata``) are text: a string as it is, anything else as its
JSON (``metadata_text``); an injector's parameter set is ``parameters_metadata``.
"""

from __future__ import annotations

import json
from typing import Annotated, Any, TypedDict

# ---------------------------------------------------------------------- shot summary


class ShotInputs(TypedDict, total=False):
    """simulate_shot() keyword arguments (absent = None)"""

    energizing_time_s: float
    rail_pressure_pa: float
    supply_voltage_v: float | None
    fuel_temperature_c: float | None
    duration_s: float | None
    sample_interval_s: float | None
    solver: str
    fault: dict[str, Any] | None
    initial_state: dict[str, Any] | None


class ShotSummary(TypedDict, total=False):
    """ShotResult.to_dict() (absent = None)"""

    quantity_mg: float
    hydraulic_delay_s: float | None
    injection_duration_s: float | None
    start_of_injection_s: float | None
    end_of_injection_s: float | None
    peak_rate_mg_per_ms: float
    end_time_s: float
    at_rest: bool
    injected: bool
    solver: str
    inputs: ShotInputs
    final_state: dict[str, Any]


# ---------------------------------------------------------------------- the device's records


class CommandRecord(TypedDict, total=False):
    """A decoded ECU_InjectionCmd, accepted (status ACCEPTED) or rejected (status and
    reason)."""

    time_ns: Annotated[int, "wall-clock (or virtual) time the command was received, ns"]
    frame_id: int
    data: Annotated[str, "the frame's data bytes, hex"]
    cylinder: int
    pulse_type: str | int
    counter: int
    energizing_time_us: float
    start_delay_us: float
    rail_pressure_bar: float
    fuel_temperature_c: float | None
    supply_voltage_v: float | None
    fault: dict[str, Any] | None
    status: Annotated[str, "ACCEPTED, or the rejection status"]
    reason: str


class ResultRecord(TypedDict, total=False):
    """A VINJ_InjectionResult as sent, with the command-to-result latency and the shot
    summary."""

    time_ns: Annotated[int, "time the result was sent, ns"]
    rx_time_ns: Annotated[int, "time its command was received, ns"]
    cylinder: int
    pulse_type: str | int
    cmd_counter: int
    status: str
    quantity_mg: float
    hydraulic_delay_us: Annotated[float | None, "as sent (absent: NOT_INJECTED)"]
    injection_duration_us: Annotated[float | None, "as sent (absent: NOT_INJECTED)"]
    latency_us: float
    reason: str
    shot: ShotSummary | None


class StatusRecord(TypedDict, total=False):
    """A VINJ_Status / VINJ_Status2 / VINJ_Status3 set as sent, every signal by name."""

    time_ns: int
    # VINJ_Status
    DeviceState: str
    ShotsSimulated: float
    CommandsRejected: float
    # VINJ_Status2
    TimingMode: str
    Overruns: float
    WorstLatency: Annotated[float, "worst command-to-result latency, us"]
    FramesIgnored: float
    # VINJ_Status3 (in the record whether or not the DBC sends it)
    FramesLost: float
    RxErrors: float
    ForeignFrames: float


class _ShotRecordRequired(TypedDict):
    injector: int
    start_time_ns: int
    result: ShotSummary
    inputs: ShotInputs


class ShotRecord(_ShotRecordRequired, total=False):
    """Summary of one simulated shot (ShotResult.to_dict()) and the exact simulate_shot()
    keyword arguments that reproduce it; fields whose value is None are absent."""

    parameters_id: int
    quantity_mg: float
    hydraulic_delay_us: float | None
    injection_duration_us: float | None
    energizing_time_us: float | None
    rail_pressure_bar: float | None
    injected: bool
    has_trace: bool


# ---------------------------------------------------------------------- metadata


def metadata_text(value: Any) -> str:
    """A metadata value as text: a string as it is, anything else as its JSON
    (``repr(float)`` and ``json.dumps(float)`` agree on finite numbers; JSON is what every
    reader can parse)."""
    return value if isinstance(value, str) else json.dumps(value)


def parameters_metadata(values: dict[str, Any]) -> dict[str, str]:
    """An injector's parameter set (``InjectorParameters.to_dict()``) as the metadata
    record ``injector.N.parameters``: each value as its JSON text."""
    return {str(k): metadata_text(v) for k, v in values.items()}
