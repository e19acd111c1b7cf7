"""The typed form of a scenario file: the device it talks to, its defaults, its steps.

The steps' dataclasses live with their kinds (``vinjector.scenario.steps``), the
expectation types in ``steps/base.py``; they are importable from here too. Values are in
the DBC's engineering units (bar, rpm, us, mg) once parsed; durations of the scenario
itself (waits, deadlines, dwell) are in seconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vinjector.scenario.steps import KINDS
from vinjector.scenario.steps.base import (
    Expectation,
    Matcher,
    Ref,
    ReplyExpect,
    Step,
    StepKind,
)
from vinjector.scenario.steps.count_frames import CountFramesStep
from vinjector.scenario.steps.engine_cycle import EngineCycleStep, Pulse
from vinjector.scenario.steps.engine_state import EngineStateStep
from vinjector.scenario.steps.expect_message import ExpectMessageStep
from vinjector.scenario.steps.fault import FaultStep
from vinjector.scenario.steps.inject import InjectStep
from vinjector.scenario.steps.raw import RawStep
from vinjector.scenario.steps.stream import StreamStep
from vinjector.scenario.steps.sweep import SweepStep
from vinjector.scenario.steps.wait import WaitStep


@dataclass
class DeviceSpec:
    mode: str = "in-process"  # or "external"
    injectors: int = 4
    injector: str | None = None  # a preset name; None: the device's default (passenger-car)
    timing: str | None = None  # None: the device's default (realtime)
    params: Path | None = None
    tolerance: float | None = None
    seed: int | None = None
    clock: str | None = None  # "virtual"/"wall"; None: the runner's default (virtual in-process)
    service_time_s: float | None = None  # virtual time: None is the device's default
    shot_memo: int | None = None  # shots from rest kept per injector; None: the device's


@dataclass
class Defaults:
    deadline_s: float = 1.0  # a reply later than this is lost
    settle_s: float = 0.05


@dataclass
class Scenario:
    name: str
    description: str
    path: Path | None
    device: DeviceSpec
    defaults: Defaults
    steps: list[Step]

    def planned_commands(self) -> int:
        """How many frames that each expect a reply the scenario will send (progress)."""
        return sum(KINDS[s.kind].commands(s) for s in self.steps)


__all__ = [
    "CountFramesStep", "Defaults", "DeviceSpec", "EngineCycleStep", "EngineStateStep",
    "ExpectMessageStep", "Expectation", "FaultStep", "InjectStep", "Matcher", "Pulse",
    "RawStep", "Ref", "ReplyExpect", "Scenario", "Step", "StepKind", "StreamStep",
    "SweepStep", "WaitStep",
]
