"""``sweep``: one command per value of a signal (of the command, or of the engine state,
which then changes before each command), each reply checked against ``expect``, and the
results' ``trend`` over the values (increasing, decreasing, ...)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from vinjector.scenario import dbc as names
from vinjector.scenario.steps.base import ReplyExpect, Step, StepKind, fmt_value
from vinjector.scenario.steps.checks import COMMON_STEP_KEYS, Skip
from vinjector.tomlcheck import suggest as _suggest

MAX_SWEEP_VALUES = 10_000
TRENDS = ("increasing", "decreasing", "non-decreasing", "non-increasing")


@dataclass
class SweepStep(Step):
    signal: str = ""
    message: str = ""  # ECU_EngineState or ECU_InjectionCmd
    values: list[float] = field(default_factory=list)
    command: dict[str, float] = field(default_factory=dict)
    expect: ReplyExpect = field(default_factory=ReplyExpect)
    trend: dict[str, str] = field(default_factory=dict)  # signal -> increasing|decreasing|...
    trend_lines: dict[str, int | None] = field(default_factory=dict)
    settle_s: float = 0.05
    kind = "sweep"


def parse(chk, i, line, label, raw, path) -> SweepStep:
    own = COMMON_STEP_KEYS + ("signal", "values", "range", "command", "expect", "trend",
                              "settle")
    chk.check_keys(raw, path, own, "a sweep step")
    state = chk.message(names.ENGINE_STATE, path)
    cmd = chk.message(names.COMMAND, path)
    step = SweepStep(i, line, label, settle_s=chk.defaults_.settle_s)
    signal = chk.get(raw, path, "signal", str, required=True)
    state_sigs = {s.name: s for s in state.signals if s.name not in names.E2E_SIGNALS}
    cmd_sigs = {s.name: s for s in cmd.signals if s.name not in names.E2E_SIGNALS}
    if signal in cmd_sigs:
        step.message, sig = names.COMMAND, cmd_sigs[signal]
    elif signal in state_sigs:
        step.message, sig = names.ENGINE_STATE, state_sigs[signal]
    else:
        chk.mistake(path + ("signal",), f"cannot sweep {signal!r}: not a signal of "
                    f"{names.ENGINE_STATE} or {names.COMMAND}",
                    _suggest(signal, list(cmd_sigs) + list(state_sigs)))
        raise Skip
    step.signal = signal
    if ("values" in raw) == ("range" in raw):
        chk.mistake(path, "a sweep needs exactly one of `values` and `range`",
                    '`values = ["300bar", "500bar"]` or `range = { from = 300, to = 1500, '
                    'step = 200 }`')
        raise Skip
    if "values" in raw:
        vals = chk.get(raw, path, "values", list)
        if vals is None:  # not an array: said already
            raise Skip
        if len(vals) > MAX_SWEEP_VALUES:
            chk.mistake(path + ("values",), f"{len(vals)} values; at most "
                        f"{MAX_SWEEP_VALUES} are allowed", "")
            raise Skip
        for k, v in enumerate(vals):
            x = chk.signal_value(sig, v, path + ("values", k))
            if x is not None:
                step.values.append(x)
        if not vals:
            chk.mistake(path + ("values",), "no values", "")
    else:
        rng = chk.get(raw, path, "range", dict)
        if rng is None:  # not a table: said already
            raise Skip
        rp = path + ("range",)
        chk.check_keys(rng, rp, ("from", "to", "step"), "a sweep range")
        if not {"from", "to", "step"} <= set(rng):
            chk.mistake(rp, "range needs `from`, `to` and `step`",
                        "`range = { from = 300, to = 1500, step = 200 }`")
            raise Skip
        lo = chk.signal_value(sig, rng["from"], rp + ("from",))
        hi = chk.signal_value(sig, rng["to"], rp + ("to",))
        st = chk.signal_value(sig, rng["step"], rp + ("step",), check_range=False)
        if None in (lo, hi, st):
            raise Skip
        if st <= 0 or hi < lo:
            chk.mistake(rp, "range needs step > 0 and to >= from", "")
            raise Skip
        spans = (hi - lo) / st
        if not spans < MAX_SWEEP_VALUES:
            chk.mistake(rp, f"range has {spans + 1:.3g} points",
                        f"at most {MAX_SWEEP_VALUES}")
            raise Skip
        n = int(math.floor(spans + 1e-9)) + 1
        step.values = [lo + k * st for k in range(n)]
    command = chk.get(raw, path, "command", dict, {})
    cp = path + ("command",)
    step.command = chk.signals(command, cp, cmd, ())
    if signal in step.command:
        chk.mistake(cp + (signal,), f"{signal} is the swept signal", "remove it here")
    for need in ("Cylinder", "PulseType", "EnergizingTime"):
        if need not in command and need != signal and need in cmd_sigs:
            chk.mistake(cp, f"the sweep's command lacks {need}", f"add {need} to `command`")
    step.expect = chk.reply_expect(raw.get("expect", {}), path + ("expect",))
    trend = chk.get(raw, path, "trend", dict, {})
    rsigs = names.result_signals(chk.db)
    for key, direction in trend.items():
        tp = path + ("trend", key)
        if key not in rsigs:
            chk.mistake(tp, f"unknown result signal {key!r}", _suggest(key, rsigs))
        elif direction not in TRENDS:
            chk.mistake(tp, f"unknown trend {direction!r}", _suggest(direction, TRENDS))
        else:
            step.trend[key] = direction
            step.trend_lines[key] = chk.line(tp)
    step.settle_s = chk.duration(raw, path, "settle", step.settle_s)
    return step


def run(runner, step: SweepStep) -> None:
    t0 = runner.clock.now_s()
    pend = []
    unit = {s.name: s for s in runner.wire.by_name[step.message].signals}[step.signal].unit
    for k, value in enumerate(step.values):
        sig = dict(step.command)
        if step.message == names.ENGINE_STATE:
            if not runner.link.engine_running:
                raise RuntimeError("a sweep over an engine-state signal needs an "
                                   "engine_state step before it")
            runner.link.set_engine_state({step.signal: value}, None)
            runner.clock.sleep(step.settle_s)
        else:
            if k:
                # each point from an injector at rest (back to back, the next pulse
                # would start while the needle of the last one still settles)
                runner.clock.sleep(step.settle_s)
            sig[step.signal] = value
        p = runner.command(sig, f"{step.signal} = {fmt_value(value)} {unit or ''}".strip(), k)
        runner.wait([p])
        pend.append(p)
    runner.check_replies(step, pend, step.expect, t_step=t0)
    for name, direction in step.trend.items():
        vals = [p.signals.get(name) if p.answered else None for p in pend]
        ok = None not in vals and _trend_ok(vals, direction)
        got = ", ".join("—" if v is None else fmt_value(v) for v in vals)
        detail = "" if ok else (f"{name} over {step.signal} "
                                f"{', '.join(fmt_value(v) for v in step.values)}: {got}")
        runner.add(step, f"{name} {direction}", direction, got, ok,
                   step.trend_lines.get(name), detail)


def _trend_ok(vals: list[float], direction: str) -> bool:
    pairs = list(zip(vals, vals[1:]))
    return {
        "increasing": all(b > a for a, b in pairs),
        "decreasing": all(b < a for a, b in pairs),
        "non-decreasing": all(b >= a for a, b in pairs),
        "non-increasing": all(b <= a for a, b in pairs),
    }[direction]


def _least_duration_s(step: SweepStep, scenario) -> float:
    # a settle before each engine-state point; between command points (each from rest)
    settle = step.settle_s or 0.0
    return settle * (len(step.values) if step.message == names.ENGINE_STATE
                     else max(0, len(step.values) - 1))


KIND = StepKind(SweepStep, parse, run, commands=lambda step: len(step.values),
                least_duration_s=_least_duration_s)
