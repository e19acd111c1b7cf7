"""``stream``: commands at a rate for a duration (or a count), cylinders in turn; each
reply is tallied as it comes and then forgotten, so a stream of hours runs in bounded
memory. Also checks the rate the runner achieved."""

from __future__ import annotations

import collections
from dataclasses import dataclass, field

from vinjector.scenario import dbc as names
from vinjector.scenario.link import Pending
from vinjector.scenario.steps.base import ReplyExpect, Step, StepKind, fmt_value
from vinjector.scenario.steps.checks import COMMON_STEP_KEYS, MAX_COMMANDS, Skip


@dataclass
class StreamStep(Step):
    rate_hz: float = 1000.0
    count: int = 0
    cylinders: list[int] = field(default_factory=list)
    signals: dict[str, float] = field(default_factory=dict)
    expect: ReplyExpect = field(default_factory=ReplyExpect)
    kind = "stream"


def parse(chk, i, line, label, raw, path) -> StreamStep:
    own = COMMON_STEP_KEYS + ("rate", "duration", "count", "cylinders", "expect")
    msg = chk.message(names.COMMAND, path)
    step = StreamStep(i, line, label)
    step.signals = chk.signals(raw, path, msg, own)
    if "Cylinder" in step.signals:
        chk.mistake(path + ("Cylinder",), "a stream takes cylinders from `cylinders`",
                    "`cylinders = [1, 2, 3, 4]`")
    step.rate_hz = float(chk.get(raw, path, "rate", float, required=True))
    if not 0 < step.rate_hz <= 20000:
        chk.mistake(path + ("rate",), f"rate {step.rate_hz:g} commands/s", "0 < rate <= 20000")
        raise Skip
    if ("count" in raw) == ("duration" in raw):
        chk.mistake(path, "a stream needs exactly one of `count` and `duration`",
                    '`duration = "60s"` or `count = 1000`')
        raise Skip
    if "count" in raw:
        step.count = chk.get(raw, path, "count", int, required=True)
    else:
        step.count = int(round(chk.duration(raw, path, "duration", required=True)
                               * step.rate_hz))
    if step.count < 1:
        chk.mistake(path, "the stream sends no command", "")
    elif step.count > MAX_COMMANDS:
        chk.mistake(path + ("count" if "count" in raw else "duration",),
                    f"the stream sends {step.count} commands, more than the "
                    f"{MAX_COMMANDS} a file may send", "see Limits in docs/scenarios.md")
    cyl = chk.get(raw, path, "cylinders", list, [1])
    csig = {s.name: s for s in msg.signals}.get("Cylinder")
    for k, c in enumerate(cyl):
        if csig is not None:
            chk.signal_value(csig, c, path + ("cylinders", k))
    if not cyl:
        chk.mistake(path + ("cylinders",), "no cylinders", "`cylinders = [1, 2, 3, 4]`")
    step.cylinders = [int(c) for c in cyl if isinstance(c, int)]
    step.expect = chk.reply_expect(raw.get("expect", {}), path + ("expect",))
    return step


def run(runner, step: StreamStep) -> None:
    t0 = runner.clock.now_s()
    tallies = [runner.tally(step.expect)]
    inflight: collections.deque[Pending] = collections.deque()
    first_sent = last_sent = 0.0
    period = 1.0 / step.rate_hz
    cyls = step.cylinders
    late_sends = 0
    for k in range(step.count):
        target = t0 + k * period
        now = runner.clock.now_s()
        if now < target:
            runner.sleep_until(target)
        elif now - target > 0.005:
            late_sends += 1
        sig = {**step.signals, "Cylinder": cyls[k % len(cyls)]}
        p = runner.command(sig, f"#{k + 1} cyl {sig['Cylinder']}")
        last_sent = p.t_sent
        if k == 0:
            first_sent = last_sent
        inflight.append(p)
        runner.settle(inflight, tallies)
    runner.settle(inflight, tallies, everything=True)
    span = last_sent - first_sent if step.count > 1 else 0.0
    achieved = (step.count - 1) / span if span > 0 else step.rate_hz
    runner.report_tally(step, tallies[0], t_step=t0)
    ok = achieved >= 0.95 * step.rate_hz
    runner.add(step, "rate sent", f">= {fmt_value(0.95 * step.rate_hz)}/s",
               f"{achieved:.0f}/s", ok, None,
               "" if ok else f"the runner could not keep up ({late_sends} sends >5 ms late)")


KIND = StepKind(StreamStep, parse, run, commands=lambda step: step.count,
                least_duration_s=lambda step, scenario: step.count / step.rate_hz)
