"""Which injector the device runs: the preset keyword, its default, parameter files over it,
the log's metadata, and replay --verify on logs of every preset."""

from __future__ import annotations

import time

import pytest
from vinj_device_helpers import ListRecorder

import vinjector
from vinjector import InjectorParameters
from vinjector.device import DEVICE_DEFAULT_INJECTOR, Device
from vinjector.physics.presets import preset_names
from vinjector.testing import EcuClient
from vinjector.wire import Status


def test_the_default_is_the_passenger_car_and_simulate_shot_stays_on_paper():
    assert DEVICE_DEFAULT_INJECTOR == "passenger-car"
    dev = Device(interface="virtual", channel="inj-default", injectors=2)
    assert dev.injector == "passenger-car"
    assert dev.parameters == [InjectorParameters.preset("passenger-car")] * 2
    assert vinjector.default_parameters() == InjectorParameters.preset("paper")
    assert dev.parameter_origins[0] == {"preset": "passenger-car", "params_file": ""}


@pytest.mark.parametrize("name", ["paper", "heavy-duty"])
def test_a_named_preset_answers_as_simulate_shot_with_that_preset(name):
    channel = f"inj-{name}"
    with Device(interface="virtual", channel=channel, timing="immediate", injectors=1,
                injector=name) as dev, EcuClient(interface="virtual", channel=channel) as ecu:
        ecu.send_engine_state(1200)
        result = ecu.inject(1, "MAIN", 1500)
    ref = vinjector.simulate_shot(1500e-6, 1200e5, InjectorParameters.preset(name))
    assert dev.parameters[0] == InjectorParameters.preset(name)
    assert result.status == Status.OK
    assert result.quantity_mg == pytest.approx(round(ref.quantity_mg, 2), abs=0.006)


def test_a_parameter_file_is_read_over_the_chosen_preset_or_its_own(tmp_path):
    over = tmp_path / "over.toml"
    over.write_text("[parameters]\nnozzle_hole_count = 8\n")
    own = tmp_path / "own.toml"
    own.write_text('preset = "heavy-duty"\n[parameters]\nnozzle_hole_count = 6\n')
    car = InjectorParameters.preset("passenger-car")
    dev = Device(interface="virtual", channel="inj-file", params=str(over))
    assert dev.parameters[0] == car.replace(nozzle_hole_count=8)
    assert dev.parameter_origins[0] == {"preset": "passenger-car", "params_file": str(over)}
    dev = Device(interface="virtual", channel="inj-file", injector="paper", params=str(over))
    assert dev.parameters[0] == InjectorParameters.preset("paper").replace(nozzle_hole_count=8)
    dev = Device(interface="virtual", channel="inj-file", params=str(own))
    assert dev.parameters[0] == InjectorParameters.preset("heavy-duty").replace(
        nozzle_hole_count=6)
    assert dev.parameter_origins[0]["preset"] == "heavy-duty"
    assert "heavy-duty + " in dev.describe()


def test_an_injector_parameters_is_used_as_it_is():
    custom = InjectorParameters.preset("paper").replace(nozzle_hole_count=9)
    dev = Device(interface="virtual", channel="inj-obj", params=custom, injector="heavy-duty")
    assert dev.parameters[0] == custom
    assert dev.parameter_origins[0]["preset"] == ""            # equals no preset
    dev = Device(interface="virtual", channel="inj-obj",
                 params=InjectorParameters.preset("heavy-duty"))
    assert dev.parameter_origins[0]["preset"] == "heavy-duty"


def test_an_unknown_preset_names_the_presets():
    with pytest.raises(ValueError, match="unknown injector preset 'pasenger-car'; the presets "
                                         "are: paper, heavy-duty, passenger-car"):
        Device(interface="virtual", channel="inj-bad", injector="pasenger-car")


def test_the_log_metadata_names_each_injectors_preset_beside_its_parameters():
    rec = ListRecorder()
    with Device(interface="virtual", channel="inj-meta", injectors=2, injector="heavy-duty",
                tolerance=0.02, seed=4, recorder=rec):
        pass
    assert rec.metadatas["vinjector.device"]["injector"] == "heavy-duty (2 % scatter)"
    for n in (1, 2):
        assert rec.metadatas[f"injector.{n}.preset"] == {
            "preset": "heavy-duty", "params_file": "", "tolerance": "0.02", "seed": "4"}
        assert f"injector.{n}.parameters" in rec.metadatas


def test_a_main_after_a_pilot_depends_on_the_dwell():
    """Pilot and main stamped with the same reception time, so the injector sees exactly
    the dwell the ECU meant: close behind the pilot the main takes more, long after it the
    main is the main alone (the physics' answer for the same start times)."""
    channel = "inj-dwell"
    params = InjectorParameters.preset("passenger-car")
    alone = vinjector.simulate_shot(700e-6, 1600e5, params).quantity_mg
    got = {}
    with Device(interface="virtual", channel=channel, timing="immediate", injectors=1), \
            EcuClient(interface="virtual", channel=channel,
                      bus_kwargs={"preserve_timestamps": True}) as ecu:
        send = ecu._send_frame
        stamp = [0.0]

        def stamped(msg):
            msg.timestamp = stamp[0]
            send(msg)

        ecu._send_frame = stamped
        ecu.send_engine_state(1600)
        for dwell_us in (100, 200, 600):
            time.sleep(0.03)                       # the injector at rest again
            stamp[0] = time.time()
            pilot = ecu.send_command(1, "PILOT1", 220, 0)
            main = ecu.send_command(1, "MAIN", 700, 220 + dwell_us)
            assert ecu.await_result(pilot).status == Status.OK
            got[dwell_us] = ecu.await_result(main).quantity_mg
    for dwell_us, q in got.items():
        injector = vinjector.Injector(params)
        injector.fire(0.0, 220e-6, 1600e5)
        ref = injector.fire((220 + dwell_us) * 1e-6, 700e-6, 1600e5).quantity_mg
        assert q == pytest.approx(ref, rel=0.03), dwell_us
    assert got[100] > alone * 1.05                # the pilot's influence
    assert got[200] == pytest.approx(alone, rel=0.02)
    assert got[600] == pytest.approx(round(alone, 2), abs=0.006)


@pytest.mark.parametrize("name", preset_names())
def test_replay_verify_is_clean_on_a_log_of_every_preset(name, tmp_path, capsys):
    pytest.importorskip("mcap")
    from vinjector.cli import main
    from vinjector.log.mcap_recorder import McapRecorder
    from vinjector.log.reader import LogFile

    path = tmp_path / f"{name}.mcap"
    rec = McapRecorder(path)
    channel = f"inj-log-{name}"
    with Device(interface="virtual", channel=channel, timing="immediate", injectors=2,
                injector=name, recorder=rec), \
            EcuClient(interface="virtual", channel=channel) as ecu:
        ecu.send_engine_state(1000)
        for cyl in (1, 2):
            handles = [ecu.send_command(cyl, "PILOT1", 250, 0),
                       ecu.send_command(cyl, "MAIN", 900, 600),
                       ecu.send_command(cyl, "POST1", 250, 2500)]
            assert all(ecu.await_result(h).status == Status.OK for h in handles)
    rec.close()
    meta = LogFile(path).metadata
    assert meta["injector.1.preset"]["preset"] == name
    assert meta["vinjector.device"]["injector"] == name
    assert main(["replay", str(path), "--verify"]) == 0
    out = capsys.readouterr().out
    assert "6 shots re-run" in out and "0 mismatching" in out
