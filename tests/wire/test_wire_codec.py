"""The DBC contract and the codec on top of cantools."""

import os

import cantools
import pytest

from vinjector.wire import (
    DEVICE_RX_MESSAGES,
    DEVICE_TX_MESSAGES,
    ENGINE_STATE,
    FAULT_CONTROL,
    INJECTION_CMD,
    RESULT,
    Codec,
    DeviceState,
    FaultType,
    FrameError,
    PulseType,
    SignalError,
    Status,
    TimingMode,
    default_dbc_path,
    load_database,
)
from vinjector.wire.e2e import e2e_crc

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def codec():
    return Codec()


def test_packaged_dbc_is_the_repository_dbc():
    packaged = os.path.join(ROOT, "vinjector", "wire", "vinjector.dbc")
    assert os.path.islink(packaged)
    assert os.path.realpath(packaged) == os.path.realpath(os.path.join(ROOT, "dbc", "vinjector.dbc"))
    db = load_database()
    assert {m.name for m in db.messages} == set(DEVICE_RX_MESSAGES + DEVICE_TX_MESSAGES)
    assert load_database(os.path.join(ROOT, "dbc", "vinjector.dbc")).messages


def test_dbc_contract_shape():
    db = cantools.database.load_file(os.path.join(ROOT, "dbc", "vinjector.dbc"))
    ids = set()
    for m in db.messages:
        assert m.length == 8 and not m.is_extended_frame and not m.is_fd
        assert m.frame_id <= 0x7FF
        ids.add(m.frame_id)
        assert m.comment, m.name
        for s in m.signals:
            assert s.comment, f"{m.name}.{s.name} has no comment"
        crc, counter = m.get_signal_by_name("CRC"), m.get_signal_by_name("Counter")
        assert (crc.start, crc.length) == (0, 8)
        assert (counter.start, counter.length, counter.maximum) == (8, 4, 14)
    assert len(ids) == len(db.messages)
    assert db.get_message_by_name(ENGINE_STATE).cycle_time == 10
    assert db.get_message_by_name("VINJ_Status").cycle_time == 100
    assert db.get_message_by_name("VINJ_Status2").cycle_time == 100
    # The signal names are all there.
    need = {
        INJECTION_CMD: {"Cylinder", "PulseType", "EnergizingTime", "StartDelay"},
        ENGINE_STATE: {"RailPressure", "EngineSpeed", "FuelTemperature", "SupplyVoltage"},
        RESULT: {"Cylinder", "PulseType", "CmdCounter", "Status", "Quantity", "HydraulicDelay"},
        "VINJ_InjectionResult2": {"InjectionDuration"},
    }
    for name, signals in need.items():
        assert signals <= {s.name for s in db.get_message_by_name(name).signals}
    cmd = db.get_message_by_name(INJECTION_CMD)
    assert cmd.get_signal_by_name("EnergizingTime").unit == "us"
    assert cmd.get_signal_by_name("EnergizingTime").maximum == 20000
    assert db.get_message_by_name(ENGINE_STATE).get_signal_by_name("RailPressure").maximum == 3000
    assert db.get_message_by_name(RESULT).get_signal_by_name("Quantity").scale == 0.01


def test_e2e_rule_is_written_in_the_dbc():
    text = open(os.path.join(ROOT, "dbc", "vinjector.dbc")).read()
    for words in ("CRC-8 SAE J1850", "0x1D", "0xFF", "14 -> 0", "data ID", "BAD_COUNTER"):
        assert words in text


@pytest.mark.parametrize("enum_type, message, signal", [
    (Status, RESULT, "Status"), (PulseType, INJECTION_CMD, "PulseType"),
    (FaultType, FAULT_CONTROL, "FaultType"), (DeviceState, "VINJ_Status", "DeviceState"),
    (TimingMode, "VINJ_Status2", "TimingMode"),
])
def test_enums_match_dbc_choices(enum_type, message, signal):
    sig = load_database().get_message_by_name(message).get_signal_by_name(signal)
    assert {int(k): str(v) for k, v in sig.choices.items()} == {e.value: e.name for e in enum_type}


def test_round_trip_with_e2e(codec):
    data = codec.encode(INJECTION_CMD, {"Cylinder": 3, "PulseType": "MAIN",
                                        "EnergizingTime": 1234, "StartDelay": 500}, counter=9)
    assert len(data) == 8
    assert data[1] & 0x0F == 9
    assert data[0] == e2e_crc(0x100, data)
    values = codec.decode(INJECTION_CMD, data)
    assert values == {"CRC": data[0], "Counter": 9, "Cylinder": 3, "PulseType": "MAIN",
                      "EnergizingTime": 1234, "StartDelay": 500}


def test_scaled_and_special_values(codec):
    data = codec.encode(ENGINE_STATE, {"RailPressure": 1234.5, "EngineSpeed": 812.5,
                                       "FuelTemperature": "NOT_AVAILABLE",
                                       "SupplyVoltage": 14.2}, counter=0)
    values = codec.decode(ENGINE_STATE, data)
    assert values["RailPressure"] == pytest.approx(1234.5)
    assert values["EngineSpeed"] == 812.5
    assert values["FuelTemperature"] == "NOT_AVAILABLE"
    assert values["SupplyVoltage"] == pytest.approx(14.2)


def test_encode_error_names_signal_value_and_range(codec):
    with pytest.raises(SignalError) as info:
        codec.encode(INJECTION_CMD, {"Cylinder": 1, "PulseType": "MAIN",
                                     "EnergizingTime": 25000, "StartDelay": 0}, counter=0)
    err = info.value
    assert err.status == Status.OUT_OF_RANGE and err.signal == "EnergizingTime"
    assert "EnergizingTime = 25000 us" in str(err) and "0..20000 us" in str(err)
    with pytest.raises(SignalError, match="PulseType = 'MIAN' is not one of the allowed"):
        codec.encode(INJECTION_CMD, {"Cylinder": 1, "PulseType": "MIAN",
                                     "EnergizingTime": 1, "StartDelay": 0}, counter=0)
    with pytest.raises(ValueError, match="no value for signal"):
        codec.encode(INJECTION_CMD, {"Cylinder": 1}, counter=0)
    with pytest.raises(ValueError, match="has no signal 'Bogus'"):
        codec.encode(INJECTION_CMD, {"Cylinder": 1, "PulseType": 2, "EnergizingTime": 1,
                                     "StartDelay": 0, "Bogus": 1}, counter=0)
    with pytest.raises(ValueError, match="Counter = 15"):
        codec.encode(INJECTION_CMD, {"Cylinder": 1, "PulseType": 2, "EnergizingTime": 1,
                                     "StartDelay": 0}, counter=15)
    with pytest.raises(SignalError, match="RailPressure = nan"):
        codec.encode(ENGINE_STATE, {"RailPressure": float("nan"), "EngineSpeed": 0,
                                    "FuelTemperature": 40, "SupplyVoltage": 14}, counter=0)


def test_decode_checks_what_cantools_does_not(codec):
    good = {"Cylinder": 1, "PulseType": "MAIN", "EnergizingTime": 500, "StartDelay": 0}
    # cantools decodes an out-of-range value silently...
    bad = codec.encode(INJECTION_CMD, dict(good, EnergizingTime=30000), counter=1, check=False)
    db_value = load_database().decode_message(INJECTION_CMD, bad)["EnergizingTime"]
    assert db_value == 30000
    # ...the codec does not.
    with pytest.raises(SignalError) as info:
        codec.decode(INJECTION_CMD, bad)
    assert info.value.status == Status.OUT_OF_RANGE
    assert "EnergizingTime = 30000 us is outside the allowed range 0..20000 us" in str(info.value)
    unknown = codec.encode(INJECTION_CMD, dict(good, PulseType=7), counter=1, check=False)
    with pytest.raises(SignalError) as info:
        codec.decode(INJECTION_CMD, unknown)
    assert info.value.status == Status.UNKNOWN_VALUE and "PulseType = 7" in str(info.value)
    cyl0 = codec.encode(INJECTION_CMD, dict(good, Cylinder=0), counter=1, check=False)
    with pytest.raises(SignalError, match="Cylinder = 0 is outside the allowed range 1..8"):
        codec.decode(INJECTION_CMD, cyl0)


def test_decode_frame_errors(codec):
    data = codec.encode(INJECTION_CMD, {"Cylinder": 1, "PulseType": 2, "EnergizingTime": 500,
                                        "StartDelay": 0}, counter=1)
    with pytest.raises(FrameError, match="DLC 5; the allowed length is 8") as info:
        codec.decode(INJECTION_CMD, data[:5])
    assert info.value.status == Status.BAD_LENGTH
    spoiled = bytes([data[0] ^ 0x01]) + data[1:]
    with pytest.raises(FrameError, match="CRC") as info:
        codec.decode(INJECTION_CMD, spoiled)
    assert info.value.status == Status.BAD_CRC
    assert codec.decode(INJECTION_CMD, spoiled, check_crc=False)["EnergizingTime"] == 500
    wrong = (data[0] + 1) & 0xFF
    forced = codec.encode(INJECTION_CMD, {"Cylinder": 1, "PulseType": 2, "EnergizingTime": 500,
                                          "StartDelay": 0}, counter=1, crc=wrong)
    assert forced[0] == wrong and forced[1:] == data[1:]
    assert not codec.crc_ok(codec.spec(INJECTION_CMD), forced)


def test_raw_pads_short_frames(codec):
    raw = codec.raw(INJECTION_CMD, b"\x00\x35")
    assert raw["Counter"] == 5 and raw["Cylinder"] == 3 and raw["EnergizingTime"] == 0


def test_custom_dbc_missing_message_is_refused(tmp_path):
    text = open(os.path.join(ROOT, "dbc", "vinjector.dbc")).read()
    broken = tmp_path / "broken.dbc"
    broken.write_text(text.replace("TEST_FaultControl", "TEST_Other"))
    with pytest.raises(ValueError, match="DBC has no message 'TEST_FaultControl'"):
        Codec(str(broken))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_database(tmp_path / "nope.dbc")


def test_fast_packing_matches_cantools_for_every_message():
    """The hot path packs frames with int arithmetic; cantools is the oracle."""
    import random

    codec = Codec()
    rng = random.Random(7)
    for spec in codec.specs.values():
        assert spec.layout is not None, spec.name       # the packaged DBC is all simple
        for _ in range(200):
            raw = {name: rng.randrange(mask + 1) for name, _, mask in spec.layout}
            expected = spec.message.encode(raw, scaling=False, strict=False)
            assert bytes(spec.pack(raw)) == expected, (spec.name, raw)
            assert spec.unpack(expected) == spec.message.decode(
                expected, decode_choices=False, scaling=False)
        data = bytes(rng.randrange(256) for _ in range(8))
        assert spec.unpack(data) == spec.message.decode(data, decode_choices=False,
                                                        scaling=False)


def test_a_dbc_with_big_endian_signals_falls_back_to_cantools(tmp_path):
    db = cantools.database.load_file(os.path.join(ROOT, "dbc", "vinjector.dbc"))
    msg = db.get_message_by_name("ECU_InjectionCmd")
    sig = msg.get_signal_by_name("StartDelay")
    sig.byte_order = "big_endian"
    sig.start = 47        # big-endian start bit of the same bytes 5..7
    msg.refresh()
    path = tmp_path / "be.dbc"
    path.write_text(db.as_dbc_string())
    codec = Codec(str(path))
    spec = codec.spec("ECU_InjectionCmd")
    assert spec.layout is None
    data = codec.encode("ECU_InjectionCmd", {"Cylinder": 2, "PulseType": "MAIN",
                                             "EnergizingTime": 800, "StartDelay": 70000}, 3)
    values = codec.decode("ECU_InjectionCmd", data)
    assert values["StartDelay"] == 70000 and values["EnergizingTime"] == 800


# ---- the device's fast paths agree with the checked codec ---------------------------
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_CMD_NAMES = ("Cylinder", "PulseType", "EnergizingTime", "StartDelay")


@settings(max_examples=400, deadline=None)
@given(data=st.binary(min_size=0, max_size=10), fix_crc=st.booleans())
def test_checked_unpacker_accepts_exactly_what_decode_accepts(data, fix_crc):
    from vinjector.wire import e2e_crc

    codec = Codec()
    spec = codec.spec("ECU_InjectionCmd")
    if fix_crc and len(data) >= 1:
        data = bytes([e2e_crc(spec.frame_id, data)]) + data[1:]
    fast = spec.checked_unpacker(_CMD_NAMES)(data)
    try:
        values = codec.decode("ECU_InjectionCmd", data)
    except Exception:  # noqa: BLE001 - any refusal
        assert fast is None
        return
    pulse_raw = spec.signals["PulseType"].raw_by_name[values["PulseType"]]
    assert fast == (values["Cylinder"], pulse_raw, values["EnergizingTime"],
                    values["StartDelay"], values["Counter"])


@settings(max_examples=200, deadline=None)
@given(cyl=st.integers(0, 15), pulse=st.integers(0, 15), echo=st.integers(0, 15),
       status=st.integers(0, 15), quantity=st.integers(0, 65535), hd=st.integers(0, 65535),
       counter=st.integers(0, 14))
def test_result_packer_matches_encode_raw(cyl, pulse, echo, status, quantity, hd, counter):
    codec = Codec()
    names = ("Cylinder", "PulseType", "CmdCounter", "Status", "Quantity", "HydraulicDelay")
    packed = codec.spec("VINJ_InjectionResult").packer(names)(
        counter, cyl, pulse, echo, status, quantity, hd)
    expected = codec.encode_raw("VINJ_InjectionResult",
                                dict(zip(names, (cyl, pulse, echo, status, quantity, hd))),
                                counter)
    assert packed == expected
    assert codec.decode("VINJ_InjectionResult", packed, check=False)["Counter"] == counter


def test_a_dbc_without_vinj_status3_still_loads(tmp_path):
    text = open(default_dbc_path()).read()
    start = text.index("BO_ 402 VINJ_Status3")
    end = text.index("BO_ 768")
    text = text[:start] + text[end:]
    text = "\n".join(line for line in text.splitlines() if " 402 " not in line)
    path = tmp_path / "old.dbc"
    path.write_text(text)
    codec = Codec(str(path))
    assert "VINJ_Status3" not in codec.specs and "VINJ_Status2" in codec.specs
