"""``count_frames``: counts the frames of a message (or an ID) for a while, the count
checked against a number or a range."""

from __future__ import annotations

from dataclasses import dataclass

from vinjector.scenario.steps.base import Matcher, Step, StepKind, fmt_ms
from vinjector.scenario.steps.checks import COMMON_STEP_KEYS, MAX_WINDOW_S, Skip


@dataclass
class CountFramesStep(Step):
    message: str | None = None
    frame_id: int | None = None
    during_s: float = 1.0
    count: Matcher | None = None
    kind = "count_frames"


def parse(chk, i, line, label, raw, path) -> CountFramesStep:
    chk.check_keys(raw, path, COMMON_STEP_KEYS + ("message", "id", "during", "count"),
                   "a count_frames step")
    step = CountFramesStep(i, line, label)
    if ("message" in raw) == ("id" in raw):
        chk.mistake(path, "count_frames needs exactly one of `message` and `id`",
                    '`message = "VINJ_Status"`')
        raise Skip
    if "message" in raw:
        step.message = chk.get(raw, path, "message", str)
        step.frame_id = chk.message(step.message, path + ("message",)).frame_id
    else:
        step.frame_id = chk.get(raw, path, "id", int, required=True)
        if not 0 <= step.frame_id <= 0x1FFFFFFF:
            chk.mistake(path + ("id",), f"id {step.frame_id} is not a CAN ID",
                        "0 to 0x1fffffff")
    step.during_s = chk.duration(raw, path, "during", required=True,
                                 maximum=MAX_WINDOW_S, limit="the longest window")
    spec = chk.get(raw, path, "count", (int, dict), required=True)

    class _Count:  # a unitless integer "signal" for the matcher parser
        name, unit, choices, minimum, maximum = "count", "", None, None, None

    m = chk.matcher(_Count, spec, path + ("count",))
    if m is None:
        raise Skip
    step.count = m
    return step


def run(runner, step: CountFramesStep) -> None:
    t = runner.clock.now_s()
    runner.clock.sleep(step.during_s)
    frames = runner.link.frames_since(t, step.frame_id)
    frames = [f for f in frames if f[0] <= t + step.during_s]
    what = step.message or f"ID {step.frame_id:#x}"
    runner.add(step, f"{what} frames in {fmt_ms(step.during_s)}", step.count.describe(),
               str(len(frames)), step.count.check(len(frames)))


KIND = StepKind(CountFramesStep, parse, run,
                least_duration_s=lambda step, scenario: step.during_s,
                window_s=lambda step: step.during_s)
