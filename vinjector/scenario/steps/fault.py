"""``fault``: a ``TEST_FaultControl`` frame (not answered) that puts a fault on one
injector or all of them (nozzle coking, flow loss, coil temperature)."""

from __future__ import annotations

from dataclasses import dataclass, field

from vinjector.scenario import dbc as names
from vinjector.scenario.steps.base import Step, StepKind


@dataclass
class FaultStep(Step):
    signals: dict[str, float] = field(default_factory=dict)
    settle_s: float = 0.05
    kind = "fault"


def parse(chk, i, line, label, raw, path) -> FaultStep:
    sigs = chk.step_signals(raw, path, names.FAULT, ("settle",))
    step = FaultStep(i, line, label, signals=sigs, settle_s=chk.defaults_.settle_s)
    step.settle_s = chk.duration(raw, path, "settle", step.settle_s)
    return step


def run(runner, step: FaultStep) -> None:
    runner.link.send_message(names.FAULT, step.signals)
    runner.clock.sleep(step.settle_s)


KIND = StepKind(FaultStep, parse, run)
