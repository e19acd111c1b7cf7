"""The pytest plugin: fixtures, marker and options, as a user's test suite sees them."""

from __future__ import annotations

import pytest

from vinjector.device import Device
from vinjector.wire import Status

pytest_plugins = ["pytester"]


def test_plugin_is_registered(pytestconfig):
    assert pytestconfig.pluginmanager.has_plugin("vinjector")


def test_fixtures_talk_to_each_other(vinjector_device, ecu):
    assert vinjector_device.timing == "immediate"
    assert vinjector_device.bus_config["interface"] == "virtual"
    ecu.send_engine_state(500)
    assert ecu.inject(1, "MAIN", 900).status == Status.OK


@pytest.mark.vinjector(injectors=2, timing="realtime", tolerance=0.01, seed=3)
def test_marker_configures_the_device(vinjector_device, ecu):
    assert vinjector_device.injector_count == 2
    assert vinjector_device.timing == "realtime"
    assert vinjector_device.parameters[0] != vinjector_device.parameters[1]
    ecu.send_engine_state(500)
    assert ecu.inject(3, "MAIN", 900).status == Status.OUT_OF_RANGE


USER_TESTS = """
import pytest
from vinjector.wire import Status

def test_user(vinjector_device, ecu):
    assert vinjector_device.bus_config["channel"] == "user-channel"
    ecu.send_engine_state(800)
    assert ecu.inject(2, "MAIN", 1000).status == Status.OK

@pytest.fixture
def vinjector_device_options():
    return {"timing": "immediate", "injectors": 6}

def test_options_override(vinjector_device):
    assert vinjector_device.injector_count == 6
"""


def test_options_put_the_fixtures_on_a_given_bus(pytester):
    pytester.makepyfile(USER_TESTS)
    result = pytester.runpytest("--vinjector-interface", "virtual",
                                "--vinjector-channel", "user-channel", "-p", "no:cacheprovider")
    result.assert_outcomes(passed=2)


EXTERNAL_TESTS = """
from vinjector.wire import Status

def test_external(vinjector_device, ecu):
    assert vinjector_device is None
    ecu.send_engine_state(800)
    result = ecu.inject(1, "MAIN", 1000)
    assert result.status == Status.OK and result.quantity_mg > 0
"""


def test_external_device(pytester):
    pytester.makepyfile(EXTERNAL_TESTS)
    with Device(interface="virtual", channel="external-dev", timing="immediate") as dev:
        result = pytester.runpytest("--vinjector-external", "--vinjector-interface", "virtual",
                                    "--vinjector-channel", "external-dev",
                                    "-p", "no:cacheprovider")
        assert dev.stats().shots_simulated == 1
    result.assert_outcomes(passed=1)


def test_the_device_runs_the_passenger_car_by_default(vinjector_device):
    from vinjector import InjectorParameters

    assert vinjector_device.injector == "passenger-car"
    assert vinjector_device.parameters[0] == InjectorParameters.preset("passenger-car")


@pytest.mark.vinjector(injector="heavy-duty", injectors=2)
def test_the_marker_chooses_the_injector(vinjector_device, ecu):
    import vinjector
    from vinjector import InjectorParameters

    assert vinjector_device.injector == "heavy-duty"
    ecu.send_engine_state(1200)
    result = ecu.inject(1, "MAIN", 1500)
    ref = vinjector.simulate_shot(1500e-6, 1200e5, InjectorParameters.preset("heavy-duty"))
    assert result.quantity_mg == pytest.approx(round(ref.quantity_mg, 2), abs=0.006)


INJECTOR_TESTS = """
import pytest

def test_default(vinjector_device):
    assert vinjector_device.injector == "paper"

@pytest.mark.vinjector(injector="heavy-duty")
def test_marker_wins(vinjector_device):
    assert vinjector_device.injector == "heavy-duty"
"""


def test_the_injector_option_sets_the_default(pytester):
    pytester.makepyfile(INJECTOR_TESTS)
    result = pytester.runpytest("--vinjector-injector", "paper", "-p", "no:cacheprovider")
    result.assert_outcomes(passed=2)
    result = pytester.runpytest("--vinjector-injector", "diesel", "-p", "no:cacheprovider")
    assert result.ret != 0
    result.stderr.fnmatch_lines(["*--vinjector-injector diesel: unknown injector preset; "
                                 "the presets are: paper, heavy-duty, passenger-car*"])


CLOCK_TESTS = """
import pytest
from vinjector.wire import Status

def test_default_is_virtual_time(vinjector_device, ecu, vinjector_clock):
    assert vinjector_clock == "virtual" and vinjector_device.clock is ecu.clock
    ecu.send_engine_state(800)
    t0 = ecu.clock.now_s()
    ecu.sleep(60.0)                               # a minute of simulated time, at once
    assert ecu.clock.now_s() - t0 == pytest.approx(60.0, abs=1e-9)
    assert ecu.inject(1, "MAIN", 700).status == Status.OK
    status = ecu.await_status(timeout=0.2)
    assert status.shots_simulated == 1

@pytest.mark.vinjector(clock="wall")
def test_marker_asks_for_the_wall_clock(vinjector_device, ecu, vinjector_clock):
    assert vinjector_clock == "wall" and not vinjector_device.virtual and not ecu.virtual
    ecu.send_engine_state(800)
    assert ecu.inject(1, "MAIN", 700).status == Status.OK
"""


def test_fixtures_run_in_virtual_time_unless_asked(pytester):
    pytester.makepyfile(CLOCK_TESTS)
    result = pytester.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(passed=2)


def test_the_clock_option_sets_the_default(pytester):
    pytester.makepyfile("""
def test_wall(vinjector_device, ecu, vinjector_clock):
    assert vinjector_clock == "wall" and not vinjector_device.virtual
""")
    result = pytester.runpytest("--vinjector-clock", "wall", "-p", "no:cacheprovider")
    result.assert_outcomes(passed=1)


def test_virtual_time_on_a_real_bus_is_a_usage_error(pytester):
    pytester.makepyfile("def test_x(ecu):\n    pass\n")
    result = pytester.runpytest("--vinjector-clock", "virtual", "--vinjector-interface",
                                "socketcan", "--vinjector-channel", "vcan0",
                                "-p", "no:cacheprovider")
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    result.stderr.fnmatch_lines(["*--vinjector-clock virtual works only with the in-process "
                                 "device*interface 'socketcan' runs on the wall clock*"])
