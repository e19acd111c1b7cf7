"""Shared fixtures for the log tests: a real device log, recorded once per session."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def device_log(tmp_path_factory):
    """A log of the built-in ECU demo (device + ECU on the virtual bus, immediate timing,
    traces at 10 us): 16 shots on 4 injectors and one OUT_OF_RANGE command."""
    from vinjector.testing.demo import run_demo
    from vinjector.log.mcap_recorder import McapRecorder

    path = tmp_path_factory.mktemp("devlog") / "demo.mcap"
    rec = McapRecorder(path)
    report = run_demo(recorder=rec, timing="immediate")
    rec.close()
    assert report["ok"], report
    assert rec.stats()["dropped_total"] == 0
    return path


# Python runs ``sitecustomize`` at start-up, before the module it was asked for: in the
# trace stage (and only there) this one holds the start-up until the gate file exists, as
# a stage still importing and compiling the model on a busy machine would.
_HOLD_STAGE = '''
import os, time
gate = os.environ.get("VINJECTOR_TEST_TRACE_STAGE_GATE")
try:
    with open("/proc/self/cmdline", "rb") as f:
        argv = f.read().split(b"\\0")
except OSError:
    argv = []
if gate and any(b"vinjector.log.trace_stage" in arg for arg in argv):
    deadline = time.monotonic() + 120.0   # never left behind for good
    while not os.path.exists(gate) and time.monotonic() < deadline:
        time.sleep(0.01)
'''


class StageGate:
    """``release()``: the held trace stage goes on starting up."""

    def __init__(self, path) -> None:
        self.path = path

    def release(self) -> None:
        self.path.touch()


@pytest.fixture
def held_trace_stage(tmp_path, monkeypatch):
    """Recorders made in the test get a trace stage whose start-up is held until
    ``release()`` (at the latest when the test ends)."""
    import os
    import sys

    if not sys.platform.startswith("linux"):
        pytest.skip("the stage is told apart by /proc/self/cmdline")
    site = tmp_path / "hold_stage"
    site.mkdir()
    (site / "sitecustomize.py").write_text(_HOLD_STAGE)
    gate = StageGate(tmp_path / "stage_gate")
    old = os.environ.get("PYTHONPATH")
    monkeypatch.setenv("PYTHONPATH", str(site) + (os.pathsep + old if old else ""))
    monkeypatch.setenv("VINJECTOR_TEST_TRACE_STAGE_GATE", str(gate.path))
    yield gate
    gate.release()
