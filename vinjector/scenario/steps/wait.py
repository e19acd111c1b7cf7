"""``wait``: nothing is sent for ``duration``."""

from __future__ import annotations

from dataclasses import dataclass

from vinjector.scenario.steps.base import Step, StepKind
from vinjector.scenario.steps.checks import COMMON_STEP_KEYS


@dataclass
class WaitStep(Step):
    duration_s: float = 0.0
    kind = "wait"


def parse(chk, i, line, label, raw, path) -> WaitStep:
    chk.check_keys(raw, path, COMMON_STEP_KEYS + ("duration",), "a wait step")
    return WaitStep(i, line, label, duration_s=chk.duration(raw, path, "duration",
                                                             required=True))


def run(runner, step: WaitStep) -> None:
    runner.clock.sleep(step.duration_s)


KIND = StepKind(WaitStep, parse, run, least_duration_s=lambda step, scenario: step.duration_s)
