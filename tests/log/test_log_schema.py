"""The writer's one-pass record conversion equals the three passes it replaces."""

import enum
import math

import numpy as np

from vinjector.log import schema as S
from vinjector.physics import InjectorFault, Injector


class _Kind(enum.Enum):
    A = 1


def _three_passes(value, schema):
    return S.conform(S.drop_none(S.jsonable(value)), schema)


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
        assert S.record(value, schema) == _three_passes(value, schema)
    assert S.record([1.0, math.inf, {"a": None}], None) == [1.0, None, {}]


def test_trace_signals_are_the_physics_trace_columns():
    # The schema keeps its own tuple so that reading a log does not load the physics
    # (numba); this keeps the two from drifting apart.
    from vinjector.log.schema import TRACE_SIGNALS
    from vinjector.physics.result import TRACE_COLUMNS

    assert tuple(TRACE_SIGNALS) == tuple(TRACE_COLUMNS)
