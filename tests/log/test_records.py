"""The device's records (``vinjector.device.records``) are the one declaration of their fields:
the log's schemas are derived from them, and what the device really hands its recorder
(and what the log writes) carries exactly the declared fields, with the declared types."""

from __future__ import annotations

import types
import typing

import pytest

from vinjector.device import records as R
from vinjector.device.recorder import Recorder
from vinjector.log import schema as S
from vinjector.log.reader import LogFile

SCHEMAS = {
    R.CommandRecord: S.COMMAND_SCHEMA,
    R.ResultRecord: S.RESULT_SCHEMA,
    R.StatusRecord: S.STATUS_SCHEMA,
    R.ShotRecord: S.SHOT_SCHEMA,
    R.ShotSummary: S.RESULT_SCHEMA["properties"]["shot"],
    R.ShotInputs: S.SHOT_SCHEMA["properties"]["inputs"],
}


def _allowed(annotation) -> tuple[tuple[type, ...], type | None]:
    """(Python types a value of this field may have, the nested record type or None)."""
    if typing.get_origin(annotation) is typing.Annotated:
        annotation = annotation.__origin__
    options = (typing.get_args(annotation)
               if typing.get_origin(annotation) in (typing.Union, types.UnionType)
               else (annotation,))
    allowed: list[type] = []
    nested = None
    for a in options:
        if typing.is_typeddict(a):
            nested = a
            allowed.append(dict)
        elif a is float:
            allowed += [int, float]
        else:
            allowed.append(typing.get_origin(a) or a)
    return tuple(allowed), nested


def _check(record: dict, record_type: type, where: str, seen: dict[type, set]) -> None:
    hints = typing.get_type_hints(record_type, include_extras=True)
    undeclared = set(record) - set(hints)
    assert not undeclared, f"{where}: fields {sorted(undeclared)} not in {record_type.__name__}"
    missing = record_type.__required_keys__ - set(record)
    assert not missing, f"{where}: required {sorted(missing)} missing"
    seen.setdefault(record_type, set()).update(record)
    for name, value in record.items():
        allowed, nested = _allowed(hints[name])
        ok = isinstance(value, allowed) and not (isinstance(value, bool) and bool not in allowed)
        assert ok, f"{where}.{name} = {value!r}: expected {allowed}"
        if nested is not None and value is not None:
            _check(value, nested, f"{where}.{name}", seen)


@pytest.mark.parametrize("record_type", list(SCHEMAS), ids=lambda t: t.__name__)
def test_schema_properties_are_the_record_fields(record_type):
    schema = SCHEMAS[record_type]
    assert list(schema["properties"]) == list(record_type.__annotations__)
    assert set(schema.get("required", ())) == set(record_type.__required_keys__)


def test_json_schema_refuses_a_field_without_one_json_type():
    class Bad(typing.TypedDict):
        x: int | float

    with pytest.raises(TypeError, match=r"Bad\.x: .* more than one JSON type"):
        S.json_schema(Bad)

    class Unknown(typing.TypedDict):
        y: bytes

    with pytest.raises(TypeError, match=r"Unknown\.y: .* has no JSON type"):
        S.json_schema(Unknown)


class _Capture(Recorder):
    def __init__(self) -> None:
        self.records: list[tuple[str, dict]] = []

    def command(self, record):
        self.records.append(("command", record))

    def result(self, record):
        self.records.append(("result", record))

    def status(self, record):
        self.records.append(("status", record))


def test_the_devices_records_are_as_declared():
    """Every record the device hands over has only declared fields, of the declared type;
    and every declared field is in some record of the demo run (no declaration rots)."""
    from vinjector.testing.demo import run_demo

    rec = _Capture()
    report = run_demo(recorder=rec, timing="immediate")
    assert report["ok"], report
    kinds = {"command": R.CommandRecord, "result": R.ResultRecord, "status": R.StatusRecord}
    seen: dict[type, set] = {}
    for i, (kind, record) in enumerate(rec.records):
        _check(record, kinds[kind], f"{kind} #{i}", seen)
    assert {k for k, _ in rec.records} == set(kinds)
    for record_type in (R.CommandRecord, R.ResultRecord, R.StatusRecord, R.ShotSummary):
        never = set(record_type.__annotations__) - seen[record_type]
        assert not never, f"{record_type.__name__}: {sorted(never)} in no record of the demo"


def test_the_logs_shot_messages_are_shot_records(device_log):
    seen: dict[type, set] = {}
    shots = [m for m in LogFile(device_log).messages() if m.topic.endswith("/shot")]
    assert len(shots) == 16
    for m in shots:
        _check(m.data, R.ShotRecord, m.topic, seen)
    # (absent: None; a shot of the demo has all but the parameter set's id)
    assert set(R.ShotRecord.__annotations__) - seen[R.ShotRecord] == {"parameters_id"}
