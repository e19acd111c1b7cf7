"""Play the ECU's part of a scenario on the bus and check what comes back.

``run_scenario(scenario)`` starts the device the scenario names (in-process, on a private
python-can ``virtual`` channel unless an interface is given) or uses one already on the bus
(``external``), runs the steps in order and returns a ``ScenarioReport`` with one outcome
per expectation. Commands within a step may overlap (engine cycles, streams); a step's
replies are all in (or lost) before the next step starts. Every run also checks that each
command was answered exactly once and that no result came that nobody asked for.
"""

from __future__ import annotations

import collections
import contextlib
import itertools
import os
import time
from typing import Any, Callable

import can

from vinjector.clock import CLOCKS, VirtualClock
from vinjector.virtual_bus import VirtualTimeBus

from vinjector.scenario import dbc as names
from vinjector.scenario.link import Link, Pending, Wire
from vinjector.scenario.model import (
    CountFramesStep,
    EngineCycleStep,
    EngineStateStep,
    ExpectMessageStep,
    FaultStep,
    InjectStep,
    Matcher,
    RawStep,
    Ref,
    ReplyExpect,
    Scenario,
    Step,
    StreamStep,
    SweepStep,
    WaitStep,
    _fmt,
)
from vinjector.scenario.parse import physical_choices
from vinjector.scenario.report import Outcome, ScenarioReport

_channel_ids = itertools.count()
# In-process runs default to virtual time: what CI needs is the same verdict on every run,
# whatever else the runner's machine is doing (docs/virtual-time.md); `--clock wall` or
# `[device] clock = "wall"` gives the host's clock.
DEFAULT_CLOCK = "virtual"


class _Progress:
    """A tqdm bar over the scenario's commands (and steps), or nothing."""

    def __init__(self, scenario: Scenario, enabled: bool):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            total = scenario.planned_commands() + len(scenario.steps)
            self.bar = tqdm(total=total, desc=scenario.name, unit="cmd", leave=False,
                            dynamic_ncols=True, mininterval=0.2)

    def update(self, n: int = 1) -> None:
        if self.bar is not None:
            self.bar.update(n)

    def step(self, step: Step) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(f"step {step.index + 1} {step.label}", refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


@contextlib.contextmanager
def _in_process_device(scenario: Scenario, interface: str, channel: str, db, recorder,
                       clock=None):
    """Start a ``vinjector.device.Device`` as the scenario's ``[device]`` asks, on the
    DBC the runner checks against."""
    from vinjector.scenario.device import start_device

    device = start_device(scenario.device, interface, channel, recorder,
                          dbc=names.dbc_path_of(db), clock=clock)
    try:
        yield device
    finally:
        device.stop()


def interface_name(bus: can.BusABC) -> str | None:
    """python-can's name of the interface a bus belongs to (``"virtual"``, ...); the
    in-process bus on virtual time is ``"virtual"`` too."""
    if isinstance(bus, VirtualTimeBus):
        return "virtual"
    cls = type(bus)
    for name, (module, class_name) in can.interfaces.BACKENDS.items():
        if class_name == cls.__name__ and cls.__module__.startswith(module):
            return name
    return None


class _Check:
    """One expectation's side of a tally."""

    __slots__ = ("bad", "bad_first", "first_value", "nums", "num_first", "num_min",
                 "num_max", "nums_differ")

    def __init__(self) -> None:
        self.bad = 0
        self.bad_first: list[tuple[str, Any]] = []     # (tag, value), the first five
        self.first_value: Any = None
        self.nums = 0
        self.num_first = self.num_min = self.num_max = None
        self.nums_differ = False


class _Tally:
    """What ``check_replies`` reports over a step's commands, gathered one command at a time
    in the order they were sent, so that a long step (a stream, many engine cycles) need not
    keep its commands once they are answered or lost."""

    def __init__(self, expect: ReplyExpect, matchers: list[Matcher | None]) -> None:
        self.expect = expect
        self.matchers = matchers
        self.checks = [_Check() for _ in matchers]
        self.n = 0
        self.answered = 0
        self.latency_max: float | None = None
        self.missing = 0
        self.first_missing: tuple[str, float] | None = None
        self.late = 0
        self.worst_late: tuple[float, str] | None = None

    def add(self, p: Pending) -> None:
        self.n += 1
        # A reply after the command was given up on (lost_after) counts as lost.
        if not (p.answered and p.latency_s <= p.lost_after):
            self.missing += 1
            if self.first_missing is None:
                self.first_missing = (p.tag, p.lost_after)
            return
        self.answered += 1
        latency = p.latency_s
        if latency is not None and (self.latency_max is None or latency > self.latency_max):
            self.latency_max = latency
        deadline = self.expect.deadline_s
        if deadline is not None and latency > deadline:
            self.late += 1
            if self.worst_late is None or latency > self.worst_late[0]:
                self.worst_late = (latency, p.tag)
        for e, m, c in zip(self.expect.expectations, self.matchers, self.checks):
            if m is None:
                continue
            v = p.signals.get(e.signal)
            if self.answered == 1:
                c.first_value = v
            if not m.check(v):
                c.bad += 1
                if len(c.bad_first) < 5:
                    c.bad_first.append((p.tag, v))
            if isinstance(v, (int, float)):
                if c.nums == 0:
                    c.num_first = c.num_min = c.num_max = v
                else:
                    c.nums_differ = c.nums_differ or v != c.num_first
                    c.num_min = min(c.num_min, v)
                    c.num_max = max(c.num_max, v)
                c.nums += 1


class Runner:
    def __init__(self, scenario: Scenario, link: Link, wire: Wire, progress: _Progress,
                 interface: str | None = None):
        self.s = scenario
        self.interface = interface
        self.link = link
        self.wire = wire
        self.progress = progress
        self.report = ScenarioReport(scenario.name, str(scenario.path or ""))
        self.commands_sent = 0
        self.replies: dict[str, Pending] = {}  # label -> the single reply of that step
        self.result_sigs = names.result_signals(wire.db)
        self.clock = link.ecu.clock       # every wait and time below is on it

    # -- helpers ---------------------------------------------------------------------

    def sleep_until(self, target: float) -> None:
        self.clock.sleep_until(target)

    def lost_after(self, signals: dict[str, float]) -> float:
        return self.s.defaults.deadline_s + signals.get("StartDelay", 0.0) * 1e-6

    def command(self, signals, tag="", group=0) -> Pending:
        p = self.link.send_command(signals, tag, group, self.lost_after(signals))
        self.commands_sent += 1
        self.progress.update()
        return p

    def add(self, step: Step, expectation: str, expected: str, got: str, passed: bool,
            line: int | None = None, detail: str = "", time_s: float = 0.0) -> None:
        self.report.outcomes.append(Outcome(step.title, expectation, expected, got, passed,
                                            line or step.line, detail, time_s))

    def pulse_name(self, signals) -> str:
        pt = signals.get("PulseType")
        sig = self.result_sigs.get("PulseType")
        return _fmt(pt, physical_choices(sig)) if sig is not None and pt is not None else ""

    def tally(self, expect: ReplyExpect) -> "_Tally":
        """A tally of replies against ``expect`` (its references resolved now)."""
        return _Tally(expect, [self.resolve_quietly(e)[0] for e in expect.expectations])

    def check_replies(self, step: Step, pendings: list[Pending], expect: ReplyExpect,
                      what: str = "", t_step: float = 0.0) -> None:
        """One outcome per expectation over all ``pendings`` (plus the reply itself)."""
        tally = self.tally(expect)
        for p in pendings:
            tally.add(p)
        self.report_tally(step, tally, what, t_step)

    def report_tally(self, step: Step, tally: "_Tally", what: str = "",
                     t_step: float = 0.0) -> None:
        expect = tally.expect
        prefix = f"{what}: " if what else ""
        n = tally.n
        elapsed = self.clock.now_s() - t_step if t_step else 0.0
        got = f"{tally.answered}/{n}"
        if tally.latency_max is not None:
            got += f", max {tally.latency_max * 1e3:.1f} ms"
        detail = ""
        if tally.missing:
            tag, lost_after = tally.first_missing
            detail = (f"{tally.missing} of {n} not answered within "
                      f"{_ms(lost_after)} (first: {tag or 'command'})")
        if expect.deadline_s is not None:
            ok = not tally.missing and not tally.late
            if tally.late:
                latency, tag = tally.worst_late
                detail += (f"{'; ' if detail else ''}{tally.late} late, worst "
                           f"{latency * 1e3:.2f} ms ({tag or 'command'})")
            self.add(step, prefix + f"reply within {_ms(expect.deadline_s)}",
                     f"{n}/{n} in {_ms(expect.deadline_s)}", got, ok, expect.line, detail,
                     elapsed)
        else:
            self.add(step, prefix + "answered", f"{n}/{n}", got, not tally.missing,
                     expect.line, detail, elapsed)
        answered = tally.answered
        for e, m, c in zip(expect.expectations, tally.matchers, tally.checks):
            if m is None:
                self.resolve(step, e, prefix, elapsed)      # adds the failed outcome
                continue
            share_ok = True
            if m.at_least is not None and answered:
                share_ok = (answered - c.bad) >= m.at_least * n - 1e-9
            if not answered:
                got, ok = "no reply", False
            elif answered == 1:
                got, ok = m.format(c.first_value), not c.bad
            elif c.bad and m.at_least is not None:
                got = (f"{answered - c.bad}/{n} "
                       f"({(answered - c.bad) / n * 100:.2f} %), first other "
                       f"{m.format(c.bad_first[0][1])}")
                ok = share_ok
            elif c.bad:
                got, ok = f"{c.bad}/{answered} differ, first {m.format(c.bad_first[0][1])}", False
            else:
                if c.nums and not c.nums_differ:
                    got = f"{answered}× {m.format(c.num_first)}"
                else:
                    got = f"{answered}× in {_fmt(c.num_min)}..{_fmt(c.num_max)}"
                ok = True
            if m.at_least is not None and answered:
                ok = share_ok  # lost commands count against the share too
            detail = ""
            if c.bad:
                detail = "; ".join(f"{tag or 'result'}: {e.signal} = {m.format(v)}"
                                   for tag, v in c.bad_first)
                if c.bad > 5:
                    detail += f"; ... {c.bad - 5} more"
            expected = m.describe()
            if e.matcher.has_refs:
                refs = sorted({str(v).split("×")[0] for v in (e.matcher.value,
                               e.matcher.minimum, e.matcher.maximum) if isinstance(v, Ref)})
                expected = f"{expected} ({', '.join(refs)})"
            self.add(step, prefix + e.signal, expected, got, ok, e.line, detail, elapsed)

    def resolve_quietly(self, e) -> tuple[Matcher | None, str | None]:
        """(``e``'s matcher with references to earlier replies filled in, None), or (None,
        the label of the referenced step that has no reply)."""
        if not e.matcher.has_refs:
            return e.matcher, None

        def lookup(label):
            p = self.replies.get(label)
            if p is None or e.signal not in p.signals:
                raise KeyError(label)
            return p.signals[e.signal]

        try:
            return e.matcher.resolve(lookup), None
        except KeyError as exc:
            return None, exc.args[0]

    def resolve(self, step, e, prefix="", elapsed=0.0) -> Matcher | None:
        """``e``'s matcher with references filled in; None (and a failed outcome) when a
        referenced step has no reply."""
        matcher, missing = self.resolve_quietly(e)
        if matcher is None:
            self.add(step, prefix + e.signal, e.matcher.describe(), "no reference value",
                     False, e.line, f"step {missing!r} has no {e.signal} to compare with",
                     elapsed)
        return matcher

    def wait(self, pendings: list[Pending]) -> None:
        self.link.wait_answered(pendings)

    def settle(self, inflight: "collections.deque[Pending]", tallies: list[_Tally],
               everything: bool = False) -> None:
        """Hand the oldest commands that are answered or given up on to their tally
        (``tallies[p.group]``) and forget them; with ``everything``, wait for the rest."""
        if everything:
            self.wait(list(inflight))
        now = self.clock.now_s()
        while inflight:
            p = inflight[0]
            if not everything and not p.answered and now <= p.t_sent + p.lost_after:
                break
            inflight.popleft()
            self.wait([p])          # its result as numbers, or the client stops waiting
            tallies[p.group].add(p)

    # -- steps -----------------------------------------------------------------------

    def run(self) -> ScenarioReport:
        t0 = self.clock.now_s()
        wall0 = time.perf_counter()
        # The frame log must reach back over the longest window a step looks at.
        windows = [getattr(st, name, 0.0) or 0.0 for st in self.s.steps
                   for name in ("during_s", "within_s")]
        self.link.frames_keep_s = max([120.0] + [w + 10.0 for w in windows])
        try:
            for step in self.s.steps:
                self.progress.step(step)
                if step.only_on and self.interface not in step.only_on:
                    self.report.outcomes.append(Outcome(
                        step.title, "only on " + ", ".join(step.only_on), "-",
                        f"skipped on {self.interface or 'this bus'}", True, step.line,
                        skipped=True))
                elif step.only_clock and step.only_clock != self.clock.name:
                    self.report.outcomes.append(Outcome(
                        step.title, f"only in {step.only_clock} time", "-",
                        f"skipped on the {self.clock.name} clock", True, step.line,
                        skipped=True))
                else:
                    getattr(self, "do_" + step.kind)(step)
                self.progress.update()
            self.final_checks()
        except (can.CanError, RuntimeError, OSError, ValueError) as exc:
            self.report.error = f"{type(exc).__name__}: {exc}"
        finally:
            with contextlib.suppress(Exception):
                self.link.ecu.stop_engine_state()
            self.report.duration_s = self.clock.now_s() - t0
            self.report.wall_duration_s = time.perf_counter() - wall0
            self.report.clock = self.clock.name
            self.report.commands_sent = self.commands_sent
            self.report.results_received = self.link.results_count
        return self.report

    def final_checks(self) -> None:
        """Results that came for no outstanding command (duplicates, late ones, strays)."""
        self.clock.sleep(0.05)
        stray = list(self.link.unmatched)
        got = f"{len(stray)} results" if stray else "none"
        detail = f"first: {_signals_text(stray[0].signals)}" if stray else ""
        self.report.outcomes.append(Outcome("end", "no unrequested results", "none", got,
                                            not stray, None, detail))
        errors = list(self.link.e2e_errors)
        self.report.outcomes.append(Outcome(
            "end", "device frames pass E2E/range checks", "no errors",
            f"{len(errors)} errors" if errors else "no errors", not errors, None,
            "; ".join(errors[:5])))

    def do_engine_state(self, step: EngineStateStep) -> None:
        self.link.set_engine_state(step.signals, step.cycle_s, step.cyclic)
        self.clock.sleep(step.settle_s)

    def do_inject(self, step: InjectStep) -> None:
        t = self.clock.now_s()
        pend = []
        for k in range(step.repeat):
            if k and step.interval_s:
                self.sleep_until(t + k * step.interval_s)
            tag = f"#{k + 1}" if step.repeat > 1 else ""
            pend.append(self.command(step.signals, tag))
        self.wait(pend)
        if step.repeat == 1:
            self.replies[step.label] = pend[0]
        self.check_replies(step, pend, step.expect, t_step=t)

    def do_engine_cycle(self, step: EngineCycleStep) -> None:
        if step.set_engine_speed and self.link.engine_running:
            self.link.set_engine_state({"EngineSpeed": step.speed_rpm}, None)
            self.clock.sleep(self.s.defaults.settle_s)
        slot_s = 120.0 / step.speed_rpm / len(step.firing_order)
        t0 = self.clock.now_s()
        tallies = [self.tally(step.expect.merged(pulse.expect)) for pulse in step.pattern]
        inflight: collections.deque[Pending] = collections.deque()
        k = 0
        for cycle in range(step.cycles):
            for cyl in step.firing_order:
                self.sleep_until(t0 + k * slot_s)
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
                    tag = f"cycle {cycle + 1} cyl {cyl} {self.pulse_name(sig)}"
                    inflight.append(self.command(sig, tag, group=j))
                self.settle(inflight, tallies)
        self.settle(inflight, tallies, everything=True)
        for pulse, tally in zip(step.pattern, tallies):
            self.report_tally(step, tally, self.pulse_name(pulse.signals), t0)

    def do_sweep(self, step: SweepStep) -> None:
        t0 = self.clock.now_s()
        pend = []
        unit = {s.name: s for s in self.wire.by_name[step.message].signals}[step.signal].unit
        for k, value in enumerate(step.values):
            sig = dict(step.command)
            if step.message == names.ENGINE_STATE:
                if not self.link.engine_running:
                    raise RuntimeError("a sweep over an engine-state signal needs an "
                                       "engine_state step before it")
                self.link.set_engine_state({step.signal: value}, None)
                self.clock.sleep(step.settle_s)
            else:
                if k:
                    # each point from an injector at rest (back to back, the next pulse
                    # would start while the needle of the last one still settles)
                    self.clock.sleep(step.settle_s)
                sig[step.signal] = value
            p = self.command(sig, f"{step.signal} = {_fmt(value)} {unit or ''}".strip(), k)
            self.wait([p])
            pend.append(p)
        self.check_replies(step, pend, step.expect, t_step=t0)
        for field, direction in step.trend.items():
            vals = [p.signals.get(field) if p.answered else None for p in pend]
            ok = None not in vals and _trend_ok(vals, direction)
            got = ", ".join("—" if v is None else _fmt(v) for v in vals)
            detail = "" if ok else (f"{field} over {step.signal} "
                                    f"{', '.join(_fmt(v) for v in step.values)}: {got}")
            self.add(step, f"{field} {direction}", direction, got, ok,
                     step.trend_lines.get(field), detail)

    def do_wait(self, step: WaitStep) -> None:
        self.clock.sleep(step.duration_s)

    def do_fault(self, step: FaultStep) -> None:
        self.link.send_message(names.FAULT, step.signals)
        self.clock.sleep(step.settle_s)

    def do_raw(self, step: RawStep) -> None:
        t = self.clock.now_s()
        if step.expect.reply:
            p = self.link.send_spoilt(step, True, step.label, self.lost_after(step.signals))
            if p is None:
                raise RuntimeError(f"step {step.title}: the frame cannot be paired with a "
                                   "reply (only frames on the command ID can)")
            self.commands_sent += 1
            self.progress.update()
            self.wait([p])
            self.replies[step.label] = p
            self.check_replies(step, [p], step.expect, t_step=t)
        else:
            before = self.link.results_count
            self.link.send_spoilt(step, False, step.label, 0.0)
            self.progress.update()
            window = step.expect.deadline_s if step.expect.deadline_s is not None else 0.1
            self.clock.sleep(window)
            # Nothing else is outstanding between steps, so any result now is a reply.
            new = self.link.results_since(before)
            detail = f"first: {_signals_text(new[0].signals)}" if new else ""
            self.add(step, f"no reply in {_ms(window)}", "none",
                     f"{len(new)} results" if new else "none", not new, step.expect.line,
                     detail)
            del self.link.unmatched[:]  # accounted for here

    def do_stream(self, step: StreamStep) -> None:
        t0 = self.clock.now_s()
        tallies = [self.tally(step.expect)]
        inflight: collections.deque[Pending] = collections.deque()
        first_sent = last_sent = 0.0
        period = 1.0 / step.rate_hz
        cyls = step.cylinders
        late_sends = 0
        for k in range(step.count):
            target = t0 + k * period
            now = self.clock.now_s()
            if now < target:
                self.sleep_until(target)
            elif now - target > 0.005:
                late_sends += 1
            sig = dict(step.signals)
            sig["Cylinder"] = cyls[k % len(cyls)]
            p = self.command(sig, f"#{k + 1} cyl {sig['Cylinder']}")
            first_sent = p.t_sent if k == 0 else first_sent
            last_sent = p.t_sent
            inflight.append(p)
            self.settle(inflight, tallies)
        self.settle(inflight, tallies, everything=True)
        span = last_sent - first_sent if step.count > 1 else 0.0
        achieved = (step.count - 1) / span if span > 0 else step.rate_hz
        self.report_tally(step, tallies[0], t_step=t0)
        ok = achieved >= 0.95 * step.rate_hz
        self.add(step, "rate sent", f">= {_fmt(0.95 * step.rate_hz)}/s",
                 f"{achieved:.0f}/s", ok, None,
                 "" if ok else f"the runner could not keep up ({late_sends} sends >5 ms late)")

    def do_expect_message(self, step: ExpectMessageStep) -> None:
        frame_id = self.wire.by_name[step.message].frame_id
        t = self.clock.now_s()
        f = self.link.next_frame(frame_id, t, step.within_s)
        if f is None:
            self.add(step, f"{step.message} within {_ms(step.within_s)}", "a frame", "none",
                     False, None, f"no {step.message} frame in {_ms(step.within_s)}")
            return
        sigs = self.wire.decode(frame_id, f[2])
        crc_ok = self.wire.good_crc(step.message, f[2]) == f[2][
            self.wire.codec.spec(step.message).crc_index] and len(f[2]) == 8
        self.add(step, f"{step.message} E2E CRC", "valid", "valid" if crc_ok else "invalid",
                 crc_ok)
        for e in step.expectations:
            v = sigs.get(e.signal)
            m = self.resolve(step, e)
            if m is not None:
                self.add(step, f"{step.message}.{e.signal}", e.matcher.describe(),
                         m.format(v), m.check(v), e.line)

    def do_count_frames(self, step: CountFramesStep) -> None:
        t = self.clock.now_s()
        self.clock.sleep(step.during_s)
        frames = self.link.frames_since(t, step.frame_id)
        frames = [f for f in frames if f[0] <= t + step.during_s]
        what = step.message or f"ID {step.frame_id:#x}"
        self.add(step, f"{what} frames in {_ms(step.during_s)}", step.count.describe(),
                 str(len(frames)), step.count.check(len(frames)))


def _signals_text(sigs: dict) -> str:
    return ", ".join(f"{k}={v if isinstance(v, str) else _fmt(v)}" for k, v in sigs.items()
                     if k not in names.E2E_SIGNALS)


def _ms(seconds: float) -> str:
    if seconds >= 1:
        return f"{seconds:g} s"
    return f"{seconds * 1e3:g} ms"


def _trend_ok(vals: list[float], direction: str) -> bool:
    pairs = list(zip(vals, vals[1:]))
    return {
        "increasing": all(b > a for a, b in pairs),
        "decreasing": all(b < a for a, b in pairs),
        "non-decreasing": all(b >= a for a, b in pairs),
        "non-increasing": all(b <= a for a, b in pairs),
    }[direction]


def scenario_clock(scenario: Scenario, clock: str | None = None,
                   interface: str | None = None) -> str:
    """The clock a run of ``scenario`` uses: ``clock`` (the command line's), else the
    file's ``[device] clock``, else virtual for an in-process device on the in-process bus
    and wall otherwise. Raises ``ValueError`` for virtual time where it cannot be."""
    external = scenario.device.mode == "external"
    on_real_bus = external or interface not in (None, "virtual")
    chosen = clock or scenario.device.clock
    if chosen is None:
        return "wall" if on_real_bus else DEFAULT_CLOCK
    if chosen not in CLOCKS:
        raise ValueError(f"clock {chosen!r} is not one of: {', '.join(CLOCKS)}")
    if chosen == "virtual" and on_real_bus:
        where = ("an external device" if external else f"interface {interface!r}")
        raise ValueError(f"clock 'virtual' works only with an in-process device on the "
                         f"in-process bus; {where} runs on the wall clock")
    return chosen


def run_scenario(scenario: Scenario, *, db=None, interface: str | None = None,
                 channel: str | None = None, recorder=None, progress: bool = False,
                 bus_factory: Callable[..., can.BusABC] | None = None,
                 clock: str | None = None) -> ScenarioReport:
    """Run ``scenario`` and return its report (never raises for a failed expectation).

    In-process devices go on a private ``virtual`` channel unless ``interface``/``channel``
    are given; an ``external`` device is reached through ``interface``/``channel`` or
    python-can's own configuration. ``recorder`` (a ``vinjector.log`` recorder) is handed
    to an in-process device, or gets the runner's frames for an external one. ``clock``:
    ``"virtual"`` or ``"wall"`` (None: ``scenario_clock``'s choice; virtual time for an
    in-process device, see docs/virtual-time.md); a ``ValueError`` for virtual time on a
    real bus or with an external device.
    """
    if db is None:
        db = names.load_database()
    wire = Wire(db)
    external = scenario.device.mode == "external"
    clock_name = scenario_clock(scenario, clock, interface)
    kwargs: dict[str, Any] = {}
    if interface is not None:
        kwargs["interface"] = interface
    if channel is not None:
        kwargs["channel"] = channel
    if not external and interface is None:
        # A private channel: on the wall clock one no other run in this process uses; in
        # virtual time the clock is the run's own, so the name can be the same every run
        # (it is in every logged frame).
        private = ("vinjector-scenario" if clock_name == "virtual"
                   else f"vinjector-scenario-{os.getpid()}-{next(_channel_ids)}")
        kwargs = {"interface": "virtual", "channel": channel or private}
    if bus_factory is None:
        from vinjector.bus import open_bus as bus_factory  # python-can's config
    report = ScenarioReport(scenario.name, str(scenario.path or ""))
    bar = _Progress(scenario, progress)
    with contextlib.ExitStack() as stack:
        try:
            virtual = VirtualClock() if clock_name == "virtual" else None
            if not external:
                stack.enter_context(_in_process_device(
                    scenario, kwargs.get("interface"), kwargs.get("channel"), db, recorder,
                    virtual))
            if virtual is not None:
                bus = VirtualTimeBus(kwargs["channel"], clock=virtual)
            else:
                bus = bus_factory(**kwargs)
            stack.callback(bus.shutdown)
        except Exception as exc:  # noqa: BLE001 - the report says why nothing ran
            report.error = f"could not start: {type(exc).__name__}: {exc}"
            bar.close()
            return report
        link = Link(bus, wire, recorder if external else None)
        stack.callback(link.close)
        if recorder is not None:
            try:
                recorder.metadata("vinjector.scenario", {
                    "name": scenario.name, "description": scenario.description,
                    "file": str(scenario.path or ""), "device": scenario.device.mode})
                if scenario.path is not None and scenario.path.is_file():
                    recorder.attachment(scenario.path.name, scenario.path.read_bytes(),
                                        "application/toml")
            except Exception:  # noqa: BLE001 - the log is secondary
                pass
        runner = Runner(scenario, link, wire, bar, interface_name(bus))
        try:
            report = runner.run()
        finally:
            bar.close()
    return report
