"""The frames that set the device's state (``vinjector.device.inputs``), frame by frame:
``ECU_EngineState`` and ``TEST_FaultControl``, good and bad, with no thread, bus or clock."""

from __future__ import annotations

import pytest

from vinjector.bus import FD, REMOTE
from vinjector.device.inputs import EngineState, EngineStateReader, FaultControlReader
from vinjector.wire import ENGINE_STATE, FAULT_CONTROL, Codec, FaultType, Status

CODEC = Codec()
ENGINE_ID = CODEC.frame_id(ENGINE_STATE)
FAULT_ID = CODEC.frame_id(FAULT_CONTROL)


def engine_frame(counter, rail_bar=800, rpm=900, fuel="NOT_AVAILABLE", volts="DEFAULT",
                 flags=0, **kw) -> tuple:
    data = CODEC.encode(ENGINE_STATE, {"RailPressure": rail_bar, "EngineSpeed": rpm,
                                       "FuelTemperature": fuel, "SupplyVoltage": volts},
                        counter, **kw)
    return (ENGINE_ID, data, flags, 0.0, None)


def fault_frame(counter, cylinder=1, fault="NONE", flow_loss=0.0, coil="NO_OVERRIDE",
                **kw) -> tuple:
    data = CODEC.encode(FAULT_CONTROL, {"Cylinder": cylinder, "FaultType": fault,
                                        "FlowLoss": flow_loss, "CoilTemperature": coil},
                        counter, **kw)
    return (FAULT_ID, data, 0, 0.0, None)


@pytest.fixture
def engine() -> EngineStateReader:
    return EngineStateReader(CODEC)


def test_a_good_engine_state_becomes_the_state_in_si(engine):
    assert engine.state is None
    assert engine.read(engine_frame(0, 1234.5, 1500, 85, 13.8), 2.5) is None
    assert engine.state == EngineState(rail_pressure_pa=1234.5e5, engine_speed_rpm=1500.0,
                                       fuel_temperature_c=85.0, supply_voltage_v=13.8,
                                       time_s=2.5)


def test_not_available_and_default_are_none(engine):
    engine.read(engine_frame(0), 0.0)
    assert engine.state.fuel_temperature_c is None and engine.state.supply_voltage_v is None


def test_the_same_values_again_are_a_new_state_at_the_new_time(engine):
    engine.read(engine_frame(0, 500), 1.0)
    first = engine.state
    engine.read(engine_frame(1, 500), 1.01)
    assert engine.state is not first and engine.state.time_s == 1.01
    assert engine.state.rail_pressure_pa == first.rail_pressure_pa
    engine.read(engine_frame(2, 600), 1.02)             # changed values are decoded anew
    assert engine.state.rail_pressure_pa == 600e5


@pytest.mark.parametrize("make, status, words", [
    (lambda: engine_frame(0, flags=REMOTE), Status.BAD_FRAME, "remote frame"),
    (lambda: engine_frame(0, flags=FD), Status.BAD_FRAME, "CAN FD"),
    (lambda: (ENGINE_ID, engine_frame(0)[1][:6], 0, 0.0, None), Status.BAD_LENGTH, "DLC 6"),
    (lambda: (ENGINE_ID, bytes([engine_frame(0)[1][0] ^ 1]) + engine_frame(0)[1][1:], 0,
              0.0, None), Status.BAD_CRC, "CRC"),
    (lambda: engine_frame(1, rpm=20000, check=False), Status.OUT_OF_RANGE, "EngineSpeed"),
])
def test_a_bad_engine_state_is_a_problem_and_keeps_the_last_state(engine, make, status,
                                                                    words):
    engine.read(engine_frame(0, 700), 1.0)
    kept = engine.state
    problem = engine.read(make(), 2.0)
    assert problem is not None and problem[0] == status, problem
    assert words in problem[1]
    assert engine.state is kept


def test_a_repeated_counter_is_bad_counter(engine):
    assert engine.read(engine_frame(3), 0.0) is None
    problem = engine.read(engine_frame(3, 900), 0.01)
    assert problem[0] == Status.BAD_COUNTER and "Counter = 3 after 3" in problem[1]
    assert engine.state.rail_pressure_pa == 800e5


@pytest.fixture
def faults() -> FaultControlReader:
    return FaultControlReader(CODEC, injector_count=4)


def test_a_fault_on_one_cylinder(faults):
    problem, change = faults.read(fault_frame(0, 3, "NEEDLE_STUCK_OPEN"))
    assert problem is None
    assert list(change.targets) == [2] and change.cylinder == 3
    assert change.kind is FaultType.NEEDLE_STUCK_OPEN
    assert change.fault is not None and change.fault.needle_stuck == "open"


def test_all_cylinders_and_the_coking_loss_and_coil_override(faults):
    problem, change = faults.read(fault_frame(0, "ALL", "NOZZLE_COKING", 12.5, 90))
    assert problem is None and change.cylinder == "ALL"
    assert list(change.targets) == [0, 1, 2, 3]
    assert change.fault.nozzle_flow_loss_pct == 12.5
    assert change.fault.coil_temperature_c == 90.0


def test_none_clears(faults):
    problem, change = faults.read(fault_frame(0, 2, "NONE"))
    assert problem is None and change.fault is None and change.kind is FaultType.NONE


def test_a_cylinder_the_device_does_not_have(faults):
    problem, change = faults.read(fault_frame(0, 6, "COIL_OPEN"))
    assert change is None and problem[0] == Status.OUT_OF_RANGE
    assert "TEST_FaultControl.Cylinder = 6" in problem[1] and "0..4" in problem[1]


def test_fault_control_has_the_e2e_checks(faults):
    assert faults.read(fault_frame(0))[0] is None
    problem, change = faults.read(fault_frame(0))
    assert change is None and problem[0] == Status.BAD_COUNTER
    data = bytearray(fault_frame(1)[1])
    data[0] ^= 0xFF
    assert faults.read((FAULT_ID, bytes(data), 0, 0.0, None))[0][0] == Status.BAD_CRC
    problem, _ = faults.read(fault_frame(1, fault=9, check=False))
    assert problem[0] == Status.UNKNOWN_VALUE and "FaultType" in problem[1]
