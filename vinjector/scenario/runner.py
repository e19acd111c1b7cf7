"""Play the ECU's part of a scenario on the bus and check what comes back.

``run_scenario(scenario)`` starts the device the scenario names (in-process, on a private
python-can ``virtual`` channel unless an interface is given) or uses one already on the bus
(``external``), runs the steps in order and returns a ``ScenarioReport`` with one outcome
per expectation. Commands within a step may overlap (engine cycles, streams); a step's
replies are all in (or lost) before the next step starts. Every run also checks that each
command was answered exactly once and that no result came that nobody asked for. What each
kind of step does is in its module of ``vinjector.scenario.steps``.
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
from vinjector.scenario.model import Scenario
from vinjector.scenario.report import Outcome, ScenarioReport
from vinjector.scenario.steps import KINDS
from vinjector.scenario.steps.base import (
    Matcher,
    Ref,
    ReplyExpect,
    Step,
    fmt_ms,
    fmt_value,
    signals_text,
)
from vinjector.scenario.steps.checks import physical_choices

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
        # (signal, matcher, check) of each expectation with a matcher, for add
        self._checked = [(e.signal, m, c) for e, m, c in
                         zip(expect.expectations, matchers, self.checks) if m is not None]

    def add(self, p: Pending) -> None:
        self.n += 1
        latency = p.latency_s
        # A reply after the command was given up on (lost_after) counts as lost.
        if not (p.answered and latency <= p.lost_after):
            self.missing += 1
            if self.first_missing is None:
                self.first_missing = (p.tag, p.lost_after)
            return
        self.answered += 1
        if latency is not None and (self.latency_max is None or latency > self.latency_max):
            self.latency_max = latency
        deadline = self.expect.deadline_s
        if deadline is not None and latency > deadline:
            self.late += 1
            if self.worst_late is None or latency > self.worst_late[0]:
                self.worst_late = (latency, p.tag)
        signals = p.signals
        first = self.answered == 1
        for signal, m, c in self._checked:
            v = signals.get(signal)
            if first:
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
                    if v < c.num_min:       # (min() and max() as comparisons: per reply)
                        c.num_min = v
                    if v > c.num_max:
                        c.num_max = v
                c.nums += 1


class Runner:
    """One run of a scenario: the steps in order, each played by its kind's ``run``
    (``steps.KINDS``), which uses what this class offers it: ``link``, ``wire``, ``clock``,
    ``s`` (the scenario), ``command`` and ``wait`` (commands and their replies),
    ``check_replies``, ``tally``/``settle``/``report_tally`` (overlapping commands),
    ``resolve`` (references), ``replies`` (a step's single reply by its label) and ``add``
    (an outcome)."""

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
        pulse_sig = self.result_sigs.get("PulseType")
        self._pulse_choices = None if pulse_sig is None else physical_choices(pulse_sig)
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
        if self._pulse_choices is None or pt is None:
            return ""
        return fmt_value(pt, self._pulse_choices)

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
                      f"{fmt_ms(lost_after)} (first: {tag or 'command'})")
        if expect.deadline_s is not None:
            ok = not tally.missing and not tally.late
            if tally.late:
                latency, tag = tally.worst_late
                detail += (f"{'; ' if detail else ''}{tally.late} late, worst "
                           f"{latency * 1e3:.2f} ms ({tag or 'command'})")
            self.add(step, prefix + f"reply within {fmt_ms(expect.deadline_s)}",
                     f"{n}/{n} in {fmt_ms(expect.deadline_s)}", got, ok, expect.line, detail,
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
                    got = f"{answered}× in {fmt_value(c.num_min)}..{fmt_value(c.num_max)}"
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
        windows = [KINDS[st.kind].window_s(st) or 0.0 for st in self.s.steps]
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
                    KINDS[step.kind].run(self, step)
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
        detail = f"first: {signals_text(stray[0].signals)}" if stray else ""
        self.report.outcomes.append(Outcome("end", "no unrequested results", "none", got,
                                            not stray, None, detail))
        errors = list(self.link.e2e_errors)
        self.report.outcomes.append(Outcome(
            "end", "device frames pass E2E/range checks", "no errors",
            f"{len(errors)} errors" if errors else "no errors", not errors, None,
            "; ".join(errors[:5])))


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
