"""``engine_cycle``: a pattern of pulses for each cylinder of a firing order, at a speed,
for a number of engine cycles; commands of one cycle overlap (each is tallied as it is
answered), and each pulse of the pattern has its own row of outcomes."""

from __future__ import annotations

import collections
import math
import re
from dataclasses import dataclass, field

from vinjector.scenario import dbc as names
from vinjector.scenario.link import Pending
from vinjector.scenario.steps.base import ReplyExpect, Step, StepKind
from vinjector.scenario.steps.checks import COMMON_STEP_KEYS, Skip


@dataclass
class Pulse:
    """One pulse of the pattern each firing sends (its cylinder is the firing's)."""

    signals: dict[str, float]
    dwell_us: float  # gap from the previous pulse's end of energizing
    expect: ReplyExpect | None = None


@dataclass
class EngineCycleStep(Step):
    firing_order: list[int] = field(default_factory=list)
    speed_rpm: float = 0.0
    cycles: int = 1
    start_delay_us: float = 0.0
    pattern: list[Pulse] = field(default_factory=list)
    expect: ReplyExpect = field(default_factory=ReplyExpect)
    set_engine_speed: bool = True
    kind = "engine_cycle"


def parse(chk, i, line, label, raw, path) -> EngineCycleStep:
    own = COMMON_STEP_KEYS + ("firing_order", "speed", "cycles", "start_delay",
                              "pattern", "expect", "set_engine_speed")
    chk.check_keys(raw, path, own, "an engine_cycle step")
    msg = chk.message(names.COMMAND, path)
    step = EngineCycleStep(i, line, label)
    order = chk.get(raw, path, "firing_order", list, required=True)
    if not order or not all(isinstance(c, int) and not isinstance(c, bool) for c in order):
        chk.mistake(path + ("firing_order",), "firing_order must be a non-empty array of "
                    "cylinder numbers", "`firing_order = [1, 3, 4, 2]`")
    elif len(set(order)) != len(order):
        chk.mistake(path + ("firing_order",), "a cylinder appears twice in firing_order", "")
    else:
        cyl = {s.name: s for s in msg.signals}.get("Cylinder")
        for k, c in enumerate(order):
            if cyl is not None:
                chk.signal_value(cyl, c, path + ("firing_order", k))
        step.firing_order = list(order)
    speed = chk.get(raw, path, "speed", (float, str), required=True)
    if isinstance(speed, str):
        m = re.match(r"^\s*(\d+(?:\.\d*)?)\s*rpm\s*$", speed, re.I)
        if not m:
            chk.mistake(path + ("speed",), f"speed {speed!r} is not in rpm",
                        '`speed = 800` or `speed = "800rpm"`')
            raise Skip
        speed = float(m.group(1))
    if not (math.isfinite(speed) and speed > 0):
        chk.mistake(path + ("speed",), f"speed = {speed!r} must be a number > 0 rpm", "")
        raise Skip
    speed_sig = {s.name: s for s in chk.message(names.ENGINE_STATE, path).signals
                 }.get("EngineSpeed")
    if speed_sig is not None and speed_sig.maximum is not None and speed > speed_sig.maximum:
        chk.mistake(path + ("speed",), f"speed = {speed:g} rpm is above the DBC's "
                    f"EngineSpeed range [{speed_sig.minimum:g}, {speed_sig.maximum:g}]", "")
        raise Skip
    step.speed_rpm = float(speed)
    step.cycles = chk.get(raw, path, "cycles", int, required=True)
    if step.cycles < 1:
        chk.mistake(path + ("cycles",), "cycles must be >= 1", "")
    step.start_delay_us = (chk.duration(raw, path, "start_delay", 0.0) or 0.0) / 1e-6
    step.set_engine_speed = chk.get(raw, path, "set_engine_speed", bool, True)
    pattern = chk.get(raw, path, "pattern", list, required=True)
    if not pattern:
        chk.mistake(path + ("pattern",), "empty pattern",
                    '`pattern = [{ PulseType = "MAIN", EnergizingTime = "800us" }]`')
    for k, p in enumerate(pattern):
        pp = path + ("pattern", k)
        if not isinstance(p, dict):
            chk.mistake(pp, "a pulse must be an inline table",
                        '`{ PulseType = "MAIN", EnergizingTime = "800us", dwell = "1ms" }`')
            continue
        try:
            sigs = chk.signals(p, pp, msg, ("dwell", "expect"),
                               required=("PulseType", "EnergizingTime"))
            if "Cylinder" in sigs:
                chk.mistake(pp + ("Cylinder",), "a pulse takes its cylinder from the "
                            "firing order", "remove `Cylinder`")
            dwell = chk.duration(p, pp, "dwell", 0.0) / 1e-6
            exp = chk.reply_expect(p["expect"], pp + ("expect",)) if "expect" in p else None
            step.pattern.append(Pulse(sigs, dwell, exp))
        except Skip:
            continue
    step.expect = chk.reply_expect(raw.get("expect", {}), path + ("expect",))
    if step.speed_rpm and step.firing_order and step.pattern:
        # A firing's pulses must fit its share of the cycle.
        slot_us = 120.0 / step.speed_rpm / len(step.firing_order) * 1e6
        span = step.start_delay_us
        for p in step.pattern:
            span += p.dwell_us + p.signals.get("EnergizingTime", 0.0)
        if span > slot_us:
            chk.mistake(path + ("pattern",), f"the pattern lasts {span:.0f} us but each "
                        f"firing has only {slot_us:.0f} us at {step.speed_rpm:g} rpm",
                        "shorten pulses/dwell or lower the speed")
    delay_sig = {s.name: s for s in msg.signals}.get("StartDelay")
    if step.pattern and delay_sig is not None and delay_sig.maximum is not None:
        # Each pulse goes out at the firing with its start as StartDelay (as the runner
        # sends it): the last one must still be within the signal's range.
        start = step.start_delay_us
        for p in step.pattern:
            start += p.dwell_us
            if start > delay_sig.maximum:
                chk.mistake(path + ("pattern",), f"a pulse starts {start:.0f} us after "
                            f"its firing, beyond StartDelay's maximum "
                            f"{delay_sig.maximum:g} us", "shorten dwell or start_delay")
                break
            start += p.signals.get("EnergizingTime", 0.0)
    return step


def run(runner, step: EngineCycleStep) -> None:
    if step.set_engine_speed and runner.link.engine_running:
        runner.link.set_engine_state({"EngineSpeed": step.speed_rpm}, None)
        runner.clock.sleep(runner.s.defaults.settle_s)
    slot_s = 120.0 / step.speed_rpm / len(step.firing_order)
    t0 = runner.clock.now_s()
    tallies = [runner.tally(step.expect.merged(pulse.expect)) for pulse in step.pattern]
    inflight: collections.deque[Pending] = collections.deque()
    k = 0
    for cycle in range(step.cycles):
        for cyl in step.firing_order:
            runner.sleep_until(t0 + k * slot_s)
            k += 1
            start = step.start_delay_us
            prev_end = None
            for j, pulse in enumerate(step.pattern):
                if prev_end is not None:
                    start = prev_end + pulse.dwell_us
                else:
                    start += pulse.dwell_us
                sig = dict(pulse.signals)
                sig["Cylinder"] = cyl
                sig["StartDelay"] = round(start)
                prev_end = start + sig.get("EnergizingTime", 0.0)
                tag = f"cycle {cycle + 1} cyl {cyl} {runner.pulse_name(sig)}"
                inflight.append(runner.command(sig, tag, group=j))
            runner.settle(inflight, tallies)
    runner.settle(inflight, tallies, everything=True)
    for pulse, tally in zip(step.pattern, tallies):
        runner.report_tally(step, tally, runner.pulse_name(pulse.signals), t0)


def _commands(step: EngineCycleStep) -> int:
    return step.cycles * len(step.firing_order) * len(step.pattern)


def _least_duration_s(step: EngineCycleStep, scenario) -> float:
    firings = step.cycles * len(step.firing_order)
    return 120.0 / step.speed_rpm / max(1, len(step.firing_order)) * firings + (
        scenario.defaults.settle_s if step.set_engine_speed else 0.0)


KIND = StepKind(EngineCycleStep, parse, run, commands=_commands,
                least_duration_s=_least_duration_s)
