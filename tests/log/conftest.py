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
