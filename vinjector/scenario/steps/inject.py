"""``inject``: one ``ECU_InjectionCmd`` (or ``repeat`` of them, ``interval`` apart), each
reply checked against ``expect``. The reply to a single command can be referred to by later
steps through the step's label (``"@label"``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from vinjector.scenario import dbc as names
from vinjector.scenario.steps.base import ReplyExpect, Step, StepKind

MAX_REPEAT = 10_000               # an inject step keeps every reply (a stream does not)


@dataclass
class InjectStep(Step):
    signals: dict[str, float] = field(default_factory=dict)
    expect: ReplyExpect = field(default_factory=ReplyExpect)
    repeat: int = 1
    interval_s: float = 0.0
    kind = "inject"


def parse(chk, i, line, label, raw, path) -> InjectStep:
    sigs = chk.step_signals(raw, path, names.COMMAND, ("expect", "repeat", "interval"))
    step = InjectStep(i, line, label, signals=sigs)
    step.repeat = chk.get(raw, path, "repeat", int, 1)
    if step.repeat < 1:
        chk.mistake(path + ("repeat",), "repeat must be >= 1", "")
    elif step.repeat > MAX_REPEAT:
        chk.mistake(path + ("repeat",), f"repeat = {step.repeat} is more than the "
                    f"{MAX_REPEAT} allowed (an inject step keeps every reply)",
                    "use a `stream` step for long runs")
    step.interval_s = chk.duration(raw, path, "interval", 0.0)
    step.expect = chk.reply_expect(raw.get("expect", {}), path + ("expect",))
    return step


def run(runner, step: InjectStep) -> None:
    t = runner.clock.now_s()
    pend = []
    for k in range(step.repeat):
        if k and step.interval_s:
            runner.sleep_until(t + k * step.interval_s)
        tag = f"#{k + 1}" if step.repeat > 1 else ""
        pend.append(runner.command(step.signals, tag))
    runner.wait(pend)
    if step.repeat == 1:
        runner.replies[step.label] = pend[0]
    runner.check_replies(step, pend, step.expect, t_step=t)


KIND = StepKind(
    InjectStep, parse, run,
    commands=lambda step: step.repeat,
    least_duration_s=lambda step, scenario: step.interval_s * (step.repeat - 1),
    single_reply=lambda raw: raw.get("repeat", 1) == 1,
)
