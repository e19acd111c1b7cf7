"""The writer's one-pass record conversion (``schema.plain``) equals the three plain passes
it replaced; the log's record schemas are the device's record declarations."""

import enum
import math

import numpy as np

from vinjector.log import schema as S
from vinjector.physics import InjectorFault, Injector


class _Kind(enum.Enum):
    A = 1


# The three passes the writer once made over every record, kept here as the reference
# ``plain`` must agree with (written for clarity, not speed).

def _jsonable(value):
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return _jsonable(float(value))
    if isinstance(value, (bytes, bytearray, memoryview)):
        return list(bytes(value))
    if isinstance(value, enum.Enum):
        return value.name
    return str(value)


def _drop_none(value):
    if isinstance(value, dict):
        return {k: _drop_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_drop_none(v) for v in value]
    return value


def _conform(value, schema):
    if not isinstance(value, dict):
        return value
    props = schema.get("properties") or {}
    out = {}
    for key, v in value.items():
        sub = props.get(key)
        if sub is not None:
            t = sub.get("type")
            if t == "string" and isinstance(v, (int, float)) and not isinstance(v, bool):
                v = str(v)
            elif t == "object" and isinstance(v, dict):
                v = _conform(v, sub)
        out[key] = v
    return out


def _three_passes(value, schema):
    return _conform(_drop_none(_jsonable(value)), schema)


def test_record_equals_jsonable_drop_none_conform():
    inj = Injector()
    inj.fire(0.0, 0.8e-3, 800e5)
    shot = inj.fire(1.2e-3, 0.5e-3, 800e5, fault=InjectorFault(nozzle_flow_loss_pct=10.0))
    samples = [
        ({"time_ns": 1, "cylinder": 3, "pulse_type": 7, "status": "OK", "quantity_mg": math.nan,
          "hydraulic_delay_us": None, "reason": "", "shot": shot.to_dict(),
          "extra": (np.int64(4), np.float32(2.5), b"\x01\x02", _Kind.A, {5: None, 6: [None, 1]})},
         S.RESULT_SCHEMA),
        ({"time_ns": 2, "cylinder": 1, "pulse_type": "MAIN", "fault": {"coil_open": False,
          "nozzle_flow_loss_pct": 10.0, "coil_temperature_c": None}, "data": "00ff",
          "rail_pressure_bar": np.float64(800.0), "status": "ACCEPTED"}, S.COMMAND_SCHEMA),
        ({"injector": 2, "start_time_ns": 3, "result": shot.to_dict(), "inputs": shot.inputs,
          "quantity_mg": shot.quantity_mg, "energizing_time_us": None, "has_trace": True},
         S.SHOT_SCHEMA),
        ({"DeviceState": 2, "ShotsSimulated": np.uint32(9), "TimingMode": 0}, S.STATUS_SCHEMA),
    ]
    for value, schema in samples:
        assert S.plain(value, schema) == _three_passes(value, schema)
    assert S.plain([1.0, math.inf, {"a": None}]) == [1.0, None, {}]
    assert S.plain({"a": np.array([1.0, math.nan]), "b": np.array([[1, 2]])}) == \
        {"a": [1.0, None], "b": [[1, 2]]}


def test_trace_signals_are_the_physics_trace_columns():
    # The schema keeps its own tuple so that reading a log does not load the physics
    # (numba); this keeps the two from drifting apart.
    from vinjector.log.schema import TRACE_SIGNALS
    from vinjector.physics.result import TRACE_COLUMNS

    assert tuple(TRACE_SIGNALS) == tuple(TRACE_COLUMNS)


def test_payloads_are_compact_json_of_the_same_values():
    """``dumps`` (orjson) writes what ``json.loads`` reads back as the same values, compact,
    and falls back to the json module for what orjson refuses."""
    import json

    from vinjector.log.schema import dumps

    rng = np.random.default_rng(11)
    floats = [float(x) for x in 10.0 ** rng.uniform(-12, 18, 500) * rng.choice([-1, 1], 500)]
    record = {"time_ns": 1_765_000_000_123_456_789, "cylinder": 3, "status": "OK",
              "reason": "", "floats": floats, "tiny": 1e-05, "flags": [True, False, None],
              "nested": {"a": [1, 2.5, "x"]}}
    payload = dumps(record)
    assert json.loads(payload) == record
    assert b" " not in payload
    big = {"n": 2**70}                     # beyond 64 bits: the json module's turn
    assert json.loads(dumps(big)) == big
