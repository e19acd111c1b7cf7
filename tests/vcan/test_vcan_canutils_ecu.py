"""b) An independent ECU: can-utils' ``cansend`` sends commands encoded from the DBC alone
(cantools + the project's E2E CRC), ``candump`` captures the device's answers, and the test
decodes and checks them (CRC, alive counters, values against ``simulate_shot``)."""

from __future__ import annotations

import pytest

from .vcan_support import (ANSWER_TIMEOUT_S, Candump, cansend, frame_text, need_tools,
                           require_vcan, wait_until)

require_vcan()      # skips this module unless a socketcan bus opens on vcan0

from pathlib import Path

import cantools

from vinjector.wire import e2e_crc

pytestmark = pytest.mark.vcan

DBC = Path(__file__).resolve().parents[2] / "dbc" / "vinjector.dbc"
RAIL_BAR = 800.0
SHOTS = [(1, "MAIN", 800), (2, "PILOT1", 300), (3, "MAIN", 1200), (4, "POST2", 250)]


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(DBC))


def encode(db, name: str, signals: dict, counter: int) -> tuple[int, bytes]:
    """A frame of ``name`` from the DBC: cantools encodes, then counter and CRC are set the
    way the DBC's comment says (CRC-8 SAE J1850 over the ID's two bytes and bytes 1..7)."""
    msg = db.get_message_by_name(name)
    data = bytearray(msg.encode({"CRC": 0, "Counter": counter, **signals}))
    data[0] = e2e_crc(msg.frame_id, data)
    return msg.frame_id, bytes(data)


def test_cansend_commands_candump_results(vinjector_device, db, tmp_path):
    need_tools("cansend", "candump")
    from vinjector import simulate_shot

    dump = Candump(tmp_path / "results.log", filters=("180:7FE",))   # 0x180 and 0x181
    fid, data = encode(db, "ECU_EngineState", {
        "RailPressure": RAIL_BAR, "EngineSpeed": 1500, "FuelTemperature": "NOT_AVAILABLE",
        "SupplyVoltage": "DEFAULT"}, counter=0)
    cansend(frame_text(fid, data))
    for counter, (cylinder, pulse, energizing_us) in enumerate(SHOTS):
        fid, data = encode(db, "ECU_InjectionCmd", {
            "Cylinder": cylinder, "PulseType": pulse, "EnergizingTime": energizing_us,
            "StartDelay": 0}, counter=counter)
        cansend(frame_text(fid, data))
    wait_until(lambda: len(dump.frames()) >= 2 * len(SHOTS), ANSWER_TIMEOUT_S)
    frames = dump.stop()
    assert len(frames) == 2 * len(SHOTS), frames

    last_counter: dict[int, int] = {}
    answers: dict[int, dict] = {}
    for f in frames:
        assert not f.is_fd and not f.is_extended_id and len(f.data) == 8
        assert f.data[0] == e2e_crc(f.arbitration_id, f.data), f"bad CRC in {f}"
        values = db.decode_message(f.arbitration_id, f.data, decode_choices=False)
        if f.arbitration_id in last_counter:   # the device's alive counter: +1 per frame
            assert values["Counter"] == (last_counter[f.arbitration_id] + 1) % 15
        last_counter[f.arbitration_id] = values["Counter"]
        answers.setdefault(values["CmdCounter"], {}).update(values)

    pulse_raw = {str(v): k for k, v in db.get_message_by_name("ECU_InjectionCmd")
                 .get_signal_by_name("PulseType").choices.items()}
    for counter, (cylinder, pulse, energizing_us) in enumerate(SHOTS):
        a = answers[counter]
        shot = simulate_shot(energizing_time_s=energizing_us * 1e-6,
                             rail_pressure_pa=RAIL_BAR * 1e5,
                             params=vinjector_device.parameters[cylinder - 1])
        assert a["Status"] == 0, a                                   # OK
        assert a["Cylinder"] == cylinder and a["PulseType"] == pulse_raw[pulse]
        assert a["Quantity"] == pytest.approx(round(shot.quantity_mg, 2), abs=1e-6)
        if shot.injected:
            assert a["HydraulicDelay"] == round(shot.hydraulic_delay_s * 1e6)
            assert a["InjectionDuration"] == round(shot.injection_duration_s * 1e6)
        else:
            assert a["HydraulicDelay"] == 65535 and a["InjectionDuration"] == 65535


def test_bad_crc_from_cansend_is_answered(vinjector_device, db, tmp_path):
    need_tools("cansend", "candump")
    dump = Candump(tmp_path / "results.log", filters=("180:7FF",))
    fid, data = encode(db, "ECU_InjectionCmd", {
        "Cylinder": 1, "PulseType": "MAIN", "EnergizingTime": 500, "StartDelay": 0}, counter=5)
    cansend(frame_text(fid, bytes([data[0] ^ 0xFF]) + data[1:]))
    wait_until(lambda: len(dump.frames()) >= 1, ANSWER_TIMEOUT_S)
    frames = dump.stop()
    assert len(frames) == 1
    values = db.decode_message(0x180, frames[0].data, decode_choices=True)
    assert str(values["Status"]) == "BAD_CRC" and values["CmdCounter"] == 5
