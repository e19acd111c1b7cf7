"""``expect_message``: waits for the next frame of a message the device sends (e.g.
``VINJ_Status``) and checks its CRC and signals."""

from __future__ import annotations

from dataclasses import dataclass, field

from vinjector.scenario.steps.base import Expectation, Step, StepKind, fmt_ms
from vinjector.scenario.steps.checks import COMMON_STEP_KEYS, MAX_WINDOW_S


@dataclass
class ExpectMessageStep(Step):
    message: str = ""
    within_s: float = 1.0
    expectations: list[Expectation] = field(default_factory=list)
    kind = "expect_message"


def parse(chk, i, line, label, raw, path) -> ExpectMessageStep:
    chk.check_keys(raw, path, COMMON_STEP_KEYS + ("message", "within", "expect"),
                   "an expect_message step")
    name = chk.get(raw, path, "message", str, required=True)
    msg = chk.message(name, path + ("message",))
    step = ExpectMessageStep(i, line, label, message=name)
    step.within_s = chk.duration(raw, path, "within", 1.0, maximum=MAX_WINDOW_S,
                                 limit="the longest window")
    step.expectations = chk.message_expectations(msg, raw.get("expect", {}),
                                                 path + ("expect",))
    return step


def run(runner, step: ExpectMessageStep) -> None:
    frame_id = runner.wire.by_name[step.message].frame_id
    t = runner.clock.now_s()
    f = runner.link.next_frame(frame_id, t, step.within_s)
    if f is None:
        runner.add(step, f"{step.message} within {fmt_ms(step.within_s)}", "a frame", "none",
                   False, None, f"no {step.message} frame in {fmt_ms(step.within_s)}")
        return
    sigs = runner.wire.decode(frame_id, f[2])
    crc_ok = runner.wire.good_crc(step.message, f[2]) == f[2][
        runner.wire.codec.spec(step.message).crc_index] and len(f[2]) == 8
    runner.add(step, f"{step.message} E2E CRC", "valid", "valid" if crc_ok else "invalid",
               crc_ok)
    for e in step.expectations:
        v = sigs.get(e.signal)
        m = runner.resolve(step, e)
        if m is not None:
            runner.add(step, f"{step.message}.{e.signal}", e.matcher.describe(),
                       m.format(v), m.check(v), e.line)


KIND = StepKind(ExpectMessageStep, parse, run,
                least_duration_s=lambda step, scenario: step.within_s,
                window_s=lambda step: step.within_s)
