"""g) Shipped scenarios on vcan0: the device and the runner on python-can's socketcan
interface. ``bad-input.toml`` is the one that differs by bus (the kernel keeps unknown IDs
and FD frames from the device's classic socket): its ``only_on`` steps are skipped here and
the rest must hold.
Deadlines are stretched for the lane's emulated CPU; nothing here asserts latency."""

from __future__ import annotations

import pathlib

import pytest

from .vcan_support import CHANNEL, require_vcan

require_vcan()

from vinjector.scenario import format_table, load_scenario, run_scenario
from vinjector.scenario.model import ExpectMessageStep

pytestmark = pytest.mark.vcan

SCENARIOS = pathlib.Path(__file__).resolve().parents[2] / "scenarios"
STRETCH = 20.0      # the lane's emulated CPU is tens of times slower than a desk


def stretched(path: pathlib.Path):
    scenario = load_scenario(path)
    scenario.defaults.deadline_s *= STRETCH
    for step in scenario.steps:
        expect = getattr(step, "expect", None)
        if expect is not None and expect.deadline_s is not None:
            expect.deadline_s *= STRETCH
        if isinstance(step, ExpectMessageStep):
            step.within_s *= STRETCH
    return scenario


def test_bad_input_scenario_holds_on_socketcan():
    report = run_scenario(stretched(SCENARIOS / "bad-input.toml"), interface="socketcan",
                          channel=CHANNEL)
    table = format_table(report)
    assert report.passed, table
    skipped = [o for o in report.outcomes if o.skipped]
    assert [o.step.split(" ", 1)[1] for o in skipped] == [
        "FD frame", "rejections counted", "unknown ID and error frame counted too"], table
    assert all(o.got == "skipped on socketcan" for o in skipped)
