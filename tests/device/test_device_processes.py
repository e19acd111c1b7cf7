"""Device and ECU in separate processes, and signal handling of ``vinjector serve``."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time

import pytest

import vinjector
from vinjector.testing import EcuClient
from vinjector.wire import Status

HERE = os.path.dirname(os.path.abspath(__file__))
GROUP = "239.74.163.2"


def _env():
    env = dict(os.environ)
    env.pop("CAN_INTERFACE", None)
    env.pop("CAN_CHANNEL", None)
    env.pop("CAN_CONFIG", None)
    return env


def _wait_for_line(stream, needle: str, timeout: float) -> list[str]:
    seen = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = stream.readline()
        if not line:
            break
        seen.append(line)
        if needle in line:
            return seen
    raise AssertionError(f"{needle!r} not seen within {timeout} s; got {seen!r}")


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_answers_pending_commands_then_exits_cleanly(signum):
    channel = f"sig-{random.randrange(1 << 30)}"
    child = subprocess.Popen([sys.executable, os.path.join(HERE, "vinj_sigterm_child.py"), channel],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
    try:
        _wait_for_line(child.stdout, "READY", 60)
        t0 = time.monotonic()
        child.send_signal(signum)
        out, err = child.communicate(timeout=20)
    finally:
        if child.poll() is None:
            child.kill()
    assert time.monotonic() - t0 < 5
    assert child.returncode == 0, err
    report = json.loads(out.strip().splitlines()[-1])
    assert report["rc"] == 0
    # Every pending command answered (simulated ones at once, none lost), none twice.
    assert len(report["statuses"]) == 8
    assert set(report["statuses"]) <= {"OK", "OVERLOAD"}
    assert report["extra"] == 0
    assert f"stopped (signal {int(signum)})" in err


@pytest.fixture
def udp_device():
    pytest.importorskip("msgpack", reason="python-can's udp_multicast needs msgpack")
    port = random.randrange(40000, 60000)
    proc = subprocess.Popen(
        [sys.executable, "-m", "vinjector", "serve", "--interface", "udp_multicast",
         "--channel", GROUP, "--bus-option", f"port={port}", "--timing", "immediate",
         "--injectors", "3"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
    try:
        _wait_for_line(proc.stderr, "stop with Ctrl-C", 60)
        yield proc, port
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_device_and_ecu_in_two_processes_over_udp_multicast(udp_device):
    proc, port = udp_device
    with EcuClient(interface="udp_multicast", channel=GROUP, bus_kwargs={"port": port}) as ecu:
        status = ecu.await_status(timeout=2)
        assert status.device_state == "NO_ENGINE_STATE"
        ecu.start_engine_state(900)
        time.sleep(0.05)
        for cyl, et in ((1, 800), (2, 1500), (3, 3000)):
            result = ecu.inject(cyl, "MAIN", et, timeout=5)
            # serve without --injector: the passenger-car preset, not simulate_shot's paper
            ref = vinjector.simulate_shot(et * 1e-6, 900e5,
                                          vinjector.InjectorParameters.preset("passenger-car"))
            assert result.status == Status.OK
            assert result.quantity_mg == pytest.approx(round(ref.quantity_mg, 2), abs=0.006)
            assert result.hydraulic_delay_us == round(ref.hydraulic_delay_s * 1e6)
        assert ecu.inject(4, "MAIN", 800, timeout=5).status == Status.OUT_OF_RANGE
        report = ecu.await_status(timeout=2)
        assert report.shots_simulated == 3 and report.commands_rejected == 1
        assert ecu.e2e_errors == []
        ecu.stop_engine_state()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert "3 shots" in err


def test_serve_exclusive_over_udp_multicast_exits_2_on_a_second_device():
    port = random.randrange(20000, 60000)
    serve = subprocess.Popen(
        [sys.executable, "-m", "vinjector", "serve", "--interface", "udp_multicast",
         "--channel", GROUP, "--bus-option", f"port={port}", "--exclusive",
         "--duration", "60s"], stderr=subprocess.PIPE, text=True, env=_env())
    try:
        _wait_for_line(serve.stderr, "stop with Ctrl-C", 60)
        from vinjector.device import Device

        with EcuClient(interface="udp_multicast", channel=GROUP,
                       bus_kwargs={"port": port}) as ecu:
            # alone on the bus: its own frames come back to it and are not another device's
            status = ecu.await_status(timeout=2)
            assert status.device_state in ("NO_ENGINE_STATE", "READY")
            with Device(interface="udp_multicast", channel=GROUP,
                        bus_kwargs={"port": port}) as twin:
                t0 = time.monotonic()
                _out, err = serve.communicate(timeout=20)
                took = time.monotonic() - t0
                assert twin.second_device.is_set()
    finally:
        if serve.poll() is None:
            serve.kill()
    assert serve.returncode == 2, err
    assert took < 2.0
    assert "a second device is on the bus" in err              # the warning, on stderr
    assert "another device answers on this bus" in err and "Traceback" not in err
