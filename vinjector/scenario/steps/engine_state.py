"""``engine_state``: the cyclic ``ECU_EngineState`` (speed, rail pressure, ...), with its
counter and CRC, at the DBC's cycle or its own; changes take effect at the next cycle."""

from __future__ import annotations

from dataclasses import dataclass, field

from vinjector.scenario import dbc as names
from vinjector.scenario.steps.base import Step, StepKind
from vinjector.scenario.steps.checks import seconds_text

CYCLE_RANGE_S = (1e-3, 10.0)      # an engine_state step's `cycle` (docs/scenarios.md, Limits)


@dataclass
class EngineStateStep(Step):
    signals: dict[str, float] = field(default_factory=dict)
    cycle_s: float | None = None  # None: the DBC's GenMsgCycleTime
    cyclic: bool = True
    settle_s: float = 0.05
    kind = "engine_state"


def parse(chk, i, line, label, raw, path) -> EngineStateStep:
    sigs = chk.step_signals(raw, path, names.ENGINE_STATE, ("cycle", "cyclic", "settle"))
    step = EngineStateStep(i, line, label, signals=sigs, settle_s=chk.defaults_.settle_s)
    step.cycle_s = chk.duration(raw, path, "cycle", None, maximum=CYCLE_RANGE_S[1],
                                limit="the longest cycle")
    if step.cycle_s is not None and step.cycle_s < CYCLE_RANGE_S[0]:
        chk.mistake(path + ("cycle",), f"cycle = {raw['cycle']!r} is shorter than the "
                    f"shortest cycle allowed, {seconds_text(CYCLE_RANGE_S[0])}",
                    "the DBC's cycle is 10 ms")
    step.cyclic = chk.get(raw, path, "cyclic", bool, True)
    step.settle_s = chk.duration(raw, path, "settle", step.settle_s)
    return step


def run(runner, step: EngineStateStep) -> None:
    runner.link.set_engine_state(step.signals, step.cycle_s, step.cyclic)
    runner.clock.sleep(step.settle_s)


KIND = StepKind(EngineStateStep, parse, run)
