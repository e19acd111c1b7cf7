"""Play the ECU's part of a scenario on the bus and check what comes back.

``run_scenario(scenario)`` starts the device the scenario names (in-process, on a private
python-can ``virtual`` channel unless an interface is given) or uses one already on the bus
(``external``), runs the steps in order and returns a ``ScenarioReport`` with one outcome
per expectation. Commands within a step may overlap (engine cycles, streams); a step's
replies are all in (or lost) before the next step starts. Every run also checks that each
command was answered exactly once and that no result came that nobody asked for.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import time
from typing import Any, Callable

import can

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
def _in_process_device(scenario: Scenario, interface: str, channel: str, db, recorder):
    """Start a ``vinjector.device.Device`` as the scenario's ``[device]`` asks."""
    from vinjector.scenario.device import start_device

    device = start_device(scenario.device, interface, channel, recorder)
    try:
        yield device
    finally:
        device.stop()


def interface_name(bus: can.BusABC) -> str | None:
    """python-can's name of the interface a bus belongs to (``"virtual"``, ...)."""
    cls = type(bus)
    for name, (module, class_name) in can.interfaces.BACKENDS.items():
        if class_name == cls.__name__ and cls.__module__.startswith(module):
            return name
    return None


class Runner:
    def __init__(self, scenario: Scenario, link: Link, wire: Wire, progress: _Progress,
                 interface: str | None = None):
        self.s = scenario
        self.interface = interface
        self.link = link
        self.wire = wire
        self.progress = progress
        self.report = ScenarioReport(scenario.name, str(scenario.path or ""))
        self.all_pending: list[Pending] = []
        self.replies: dict[str, Pending] = {}  # label -> the single reply of that step
        self.result_sigs = names.result_signals(wire.db)

    # -- helpers ---------------------------------------------------------------------

    def lost_after(self, signals: dict[str, float]) -> float:
        return self.s.defaults.deadline_s + signals.get("StartDelay", 0.0) * 1e-6

    def command(self, signals, tag="", group=0) -> Pending:
        p = self.link.send_command(signals, tag, group, self.lost_after(signals))
        self.all_pending.append(p)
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

    def check_replies(self, step: Step, pendings: list[Pending], expect: ReplyExpect,
                      what: str = "", t_step: float = 0.0) -> None:
        """One outcome per expectation over all ``pendings`` (plus the reply itself)."""
        prefix = f"{what}: " if what else ""
        n = len(pendings)
        # A reply after the command was given up on (lost_after) counts as lost.
        answered = [p for p in pendings if p.answered and p.latency_s <= p.lost_after]
        elapsed = time.perf_counter() - t_step if t_step else 0.0
        lat = [p.latency_s for p in answered if p.latency_s is not None]
        got = f"{len(answered)}/{n}"
        if lat:
            got += f", max {max(lat) * 1e3:.1f} ms"
        detail = ""
        missing = [p for p in pendings if not (p.answered and p.latency_s <= p.lost_after)]
        if missing:
            first = missing[0]
            detail = (f"{len(missing)} of {n} not answered within "
                      f"{_ms(first.lost_after)} (first: {first.tag or 'command'})")
        if expect.deadline_s is not None:
            late = [p for p in answered if p.latency_s > expect.deadline_s]
            ok = not missing and not late
            if late:
                worst = max(late, key=lambda p: p.latency_s)
                detail += (f"{'; ' if detail else ''}{len(late)} late, worst "
                           f"{worst.latency_s * 1e3:.2f} ms ({worst.tag or 'command'})")
            self.add(step, prefix + f"reply within {_ms(expect.deadline_s)}",
                     f"{n}/{n} in {_ms(expect.deadline_s)}", got, ok, expect.line, detail,
                     elapsed)
        else:
            self.add(step, prefix + "answered", f"{n}/{n}", got, not missing, expect.line,
                     detail, elapsed)
        for e in expect.expectations:
            values = []
            bad = []
            m = self.resolve(step, e, prefix, elapsed)
            if m is None:
                continue
            for p in answered:
                v = p.signals.get(e.signal)
                values.append(v)
                if not m.check(v):
                    bad.append((p, v))
            share_ok = True
            if m.at_least is not None and answered:
                share_ok = (len(answered) - len(bad)) >= m.at_least * n - 1e-9
            if not answered:
                got, ok = "no reply", False
            elif len(answered) == 1:
                got, ok = m.format(values[0]), not bad
            elif bad and m.at_least is not None:
                got = (f"{len(answered) - len(bad)}/{n} "
                       f"({(len(answered) - len(bad)) / n * 100:.2f} %), first other "
                       f"{m.format(bad[0][1])}")
                ok = share_ok
            elif bad:
                got, ok = f"{len(bad)}/{len(answered)} differ, first {m.format(bad[0][1])}", False
            else:
                nums = [v for v in values if isinstance(v, (int, float))]
                if len(set(nums)) == 1:
                    got = f"{len(answered)}× {m.format(nums[0])}"
                else:
                    got = f"{len(answered)}× in {_fmt(min(nums))}..{_fmt(max(nums))}"
                ok = True
            if m.at_least is not None and answered:
                ok = share_ok  # lost commands count against the share too
            detail = ""
            if bad:
                detail = "; ".join(f"{p.tag or 'result'}: {e.signal} = {m.format(v)}"
                                   for p, v in bad[:5])
                if len(bad) > 5:
                    detail += f"; ... {len(bad) - 5} more"
            expected = m.describe()
            if e.matcher.has_refs:
                refs = sorted({str(v).split("×")[0] for v in (e.matcher.value,
                               e.matcher.minimum, e.matcher.maximum) if isinstance(v, Ref)})
                expected = f"{expected} ({', '.join(refs)})"
            self.add(step, prefix + e.signal, expected, got, ok, e.line, detail, elapsed)

    def resolve(self, step, e, prefix="", elapsed=0.0) -> Matcher | None:
        """``e``'s matcher with references to earlier replies filled in; None (and a failed
        outcome) when a referenced step has no reply."""
        if not e.matcher.has_refs:
            return e.matcher

        def lookup(label):
            p = self.replies.get(label)
            if p is None or e.signal not in p.signals:
                raise KeyError(label)
            return p.signals[e.signal]

        try:
            return e.matcher.resolve(lookup)
        except KeyError as exc:
            self.add(step, prefix + e.signal, e.matcher.describe(), "no reference value",
                     False, e.line, f"step {exc.args[0]!r} has no {e.signal} to compare with",
                     elapsed)
            return None

    def wait(self, pendings: list[Pending]) -> None:
        self.link.wait_answered(pendings)

    # -- steps -----------------------------------------------------------------------

    def run(self) -> ScenarioReport:
        t0 = time.perf_counter()
        try:
            for step in self.s.steps:
                self.progress.step(step)
                if step.only_on and self.interface not in step.only_on:
                    self.report.outcomes.append(Outcome(
                        step.title, "only on " + ", ".join(step.only_on), "-",
                        f"skipped on {self.interface or 'this bus'}", True, step.line,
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
            self.report.duration_s = time.perf_counter() - t0
            self.report.commands_sent = len(self.all_pending)
            self.report.results_received = self.link.results_count
        return self.report

    def final_checks(self) -> None:
        """Results that came for no outstanding command (duplicates, late ones, strays)."""
        time.sleep(0.05)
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
        time.sleep(step.settle_s)

    def do_inject(self, step: InjectStep) -> None:
        t = time.perf_counter()
        pend = []
        for k in range(step.repeat):
            if k and step.interval_s:
                _sleep_until(t + k * step.interval_s)
            tag = f"#{k + 1}" if step.repeat > 1 else ""
            pend.append(self.command(step.signals, tag))
        self.wait(pend)
        if step.repeat == 1:
            self.replies[step.label] = pend[0]
        self.check_replies(step, pend, step.expect, t_step=t)

    def do_engine_cycle(self, step: EngineCycleStep) -> None:
        if step.set_engine_speed and self.link.engine_running:
            self.link.set_engine_state({"EngineSpeed": step.speed_rpm}, None)
            time.sleep(self.s.defaults.settle_s)
        slot_s = 120.0 / step.speed_rpm / len(step.firing_order)
        t0 = time.perf_counter()
        pend: list[Pending] = []
        k = 0
        for cycle in range(step.cycles):
            for cyl in step.firing_order:
                _sleep_until(t0 + k * slot_s)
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
                    pend.append(self.command(sig, tag, group=j))
        self.wait(pend)
        for j, pulse in enumerate(step.pattern):
            group = [p for p in pend if p.group == j]
            expect = step.expect.merged(pulse.expect)
            self.check_replies(step, group, expect, self.pulse_name(pulse.signals), t0)

    def do_sweep(self, step: SweepStep) -> None:
        t0 = time.perf_counter()
        pend = []
        unit = {s.name: s for s in self.wire.by_name[step.message].signals}[step.signal].unit
        for k, value in enumerate(step.values):
            sig = dict(step.command)
            if step.message == names.ENGINE_STATE:
                if not self.link.engine_running:
                    raise RuntimeError("a sweep over an engine-state signal needs an "
                                       "engine_state step before it")
                self.link.set_engine_state({step.signal: value}, None)
                time.sleep(step.settle_s)
            else:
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
        time.sleep(step.duration_s)

    def do_fault(self, step: FaultStep) -> None:
        self.link.send_message(names.FAULT, step.signals)
        time.sleep(step.settle_s)

    def do_raw(self, step: RawStep) -> None:
        t = time.perf_counter()
        if step.expect.reply:
            p = self.link.send_spoilt(step, True, step.label, self.lost_after(step.signals))
            if p is None:
                raise RuntimeError(f"step {step.title}: the frame cannot be paired with a "
                                   "reply (only frames on the command ID can)")
            self.all_pending.append(p)
            self.progress.update()
            self.wait([p])
            self.replies[step.label] = p
            self.check_replies(step, [p], step.expect, t_step=t)
        else:
            before = self.link.results_count
            self.link.send_spoilt(step, False, step.label, 0.0)
            self.progress.update()
            window = step.expect.deadline_s if step.expect.deadline_s is not None else 0.1
            time.sleep(window)
            # Nothing else is outstanding between steps, so any result now is a reply.
            new = self.link.ecu.results[before:]
            detail = f"first: {_signals_text(new[0].signals)}" if new else ""
            self.add(step, f"no reply in {_ms(window)}", "none",
                     f"{len(new)} results" if new else "none", not new, step.expect.line,
                     detail)
            del self.link.unmatched[:]  # accounted for here

    def do_stream(self, step: StreamStep) -> None:
        t0 = time.perf_counter()
        pend = []
        period = 1.0 / step.rate_hz
        cyls = step.cylinders
        late_sends = 0
        for k in range(step.count):
            target = t0 + k * period
            now = time.perf_counter()
            if now < target:
                _sleep_until(target)
            elif now - target > 0.005:
                late_sends += 1
            sig = dict(step.signals)
            sig["Cylinder"] = cyls[k % len(cyls)]
            pend.append(self.command(sig, f"#{k + 1} cyl {sig['Cylinder']}"))
        self.wait(pend)
        span = pend[-1].t_sent - pend[0].t_sent if len(pend) > 1 else 0.0
        achieved = (len(pend) - 1) / span if span > 0 else step.rate_hz
        self.check_replies(step, pend, step.expect, t_step=t0)
        ok = achieved >= 0.95 * step.rate_hz
        self.add(step, "rate sent", f">= {_fmt(0.95 * step.rate_hz)}/s",
                 f"{achieved:.0f}/s", ok, None,
                 "" if ok else f"the runner could not keep up ({late_sends} sends >5 ms late)")

    def do_expect_message(self, step: ExpectMessageStep) -> None:
        frame_id = self.wire.by_name[step.message].frame_id
        t = time.perf_counter()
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
        t = time.perf_counter()
        time.sleep(step.during_s)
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


def _sleep_until(target: float) -> None:
    # Plain sleeps, no spinning: the device may share this process (and its GIL).
    while True:
        delay = target - time.perf_counter()
        if delay <= 0:
            return
        time.sleep(delay)


def run_scenario(scenario: Scenario, *, db=None, interface: str | None = None,
                 channel: str | None = None, recorder=None, progress: bool = False,
                 bus_factory: Callable[..., can.BusABC] | None = None) -> ScenarioReport:
    """Run ``scenario`` and return its report (never raises for a failed expectation).

    In-process devices go on a private ``virtual`` channel unless ``interface``/``channel``
    are given; an ``external`` device is reached through ``interface``/``channel`` or
    python-can's own configuration. ``recorder`` (a ``vinjector.log`` recorder) is handed
    to an in-process device, or gets the runner's frames for an external one.
    """
    if db is None:
        db = names.load_database()
    wire = Wire(db)
    external = scenario.device.mode == "external"
    kwargs: dict[str, Any] = {}
    if interface is not None:
        kwargs["interface"] = interface
    if channel is not None:
        kwargs["channel"] = channel
    if not external and interface is None:
        kwargs = {"interface": "virtual",
                  "channel": channel or f"vinjector-scenario-{os.getpid()}-{next(_channel_ids)}"}
    if bus_factory is None:
        from vinjector.device.bus import open_bus as bus_factory  # python-can's config
    report = ScenarioReport(scenario.name, str(scenario.path or ""))
    bar = _Progress(scenario, progress)
    with contextlib.ExitStack() as stack:
        try:
            if not external:
                stack.enter_context(_in_process_device(
                    scenario, kwargs.get("interface"), kwargs.get("channel"), db, recorder))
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
