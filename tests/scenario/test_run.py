"""Running scenarios against the real device: exit codes, the summary table, JUnit XML."""

from __future__ import annotations

import textwrap
import xml.etree.ElementTree as ET

import pytest

from vinjector.cli import main
from vinjector.scenario import format_table, load_scenario, parse_text, run_scenario, write_junit
from vinjector.scenario.report import Outcome, ScenarioReport

PASSING = """\
    [scenario]
    name = "passing"

    [device]
    injectors = 2
    injector = "paper"          # the numbers below are the paper's Table 1
    timing = "immediate"

    [[steps]]
    kind = "inject"
    label = "no rail"
    Cylinder = 1
    PulseType = "MAIN"
    EnergizingTime = "1ms"
    expect = { Status = "NO_RAIL_PRESSURE" }

    [[steps]]
    kind = "engine_state"
    RailPressure = "500bar"

    [[steps]]
    kind = "inject"
    label = "4 ms"
    Cylinder = 1
    PulseType = "MAIN"
    EnergizingTime = "4ms"
    expect = { Status = "OK", Quantity = { approx = 114, rel = "2%" }, deadline = "500ms" }

    [[steps]]
    kind = "sweep"
    label = "ET sweep"
    signal = "EnergizingTime"
    values = ["1ms", "2ms", "3ms"]
    command = { Cylinder = 2, PulseType = "MAIN" }
    trend = { Quantity = "increasing" }

    [[steps]]
    kind = "raw"
    label = "bad crc"
    message = "ECU_InjectionCmd"
    Cylinder = 2
    PulseType = "MAIN"
    EnergizingTime = 1000
    crc = "bad"
    expect = { Status = "BAD_CRC" }

    [[steps]]
    kind = "wait"            # immediate timing: let injector 2 come to rest first
    duration = "20ms"

    [[steps]]
    kind = "inject"
    label = "after"
    Cylinder = 2
    PulseType = "MAIN"
    EnergizingTime = "4ms"
    expect = { Status = "OK", Quantity = { approx = "@4 ms", abs = 0.05 } }

    [[steps]]
    kind = "engine_cycle"
    firing_order = [1, 2]
    speed = 3000
    cycles = 2
    pattern = [{ PulseType = "PILOT1", EnergizingTime = "700us" }, { PulseType = "MAIN", EnergizingTime = "1ms", dwell = "1ms" }]
    expect = { Status = "OK" }

    [[steps]]
    kind = "raw"
    label = "unknown id"
    id = 0x555
    data = "00"

    [[steps]]
    kind = "count_frames"
    message = "VINJ_Status"
    during = "250ms"
    count = { min = 1, max = 4 }
"""

FAILING = """\
    [scenario]
    name = "failing"

    [device]
    injectors = 1
    timing = "immediate"

    [[steps]]
    kind = "engine_state"
    RailPressure = "500bar"

    [[steps]]
    kind = "inject"
    label = "4 ms"
    Cylinder = 1
    PulseType = "MAIN"
    EnergizingTime = "4ms"
    expect = { Status = "OK", Quantity = { approx = 50, rel = "2%" } }

    [[steps]]
    kind = "inject"
    label = "cylinder 2"
    Cylinder = 2
    PulseType = "MAIN"
    EnergizingTime = "1ms"
    expect = { Status = "OK" }
"""


def write(tmp_path, name, text):
    path = tmp_path / f"{name}.toml"
    path.write_text(textwrap.dedent(text))
    return path


def test_passing_scenario_exits_0_with_table_and_junit(tmp_path, capsys):
    path = write(tmp_path, "passing", PASSING)
    junit = tmp_path / "report.xml"
    assert main(["scenario", "run", str(path), "--junit", str(junit), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "passing: PASSED" in out
    assert "FAIL" not in out
    for words in ("4 ms", "Quantity", "114 mg ± 2 %", "BAD_CRC", "Quantity increasing",
                  "no reply in 100 ms", "VINJ_Status frames in 250 ms"):
        assert words in out
    root = ET.parse(junit).getroot()
    suite = root.find("testsuite")
    assert suite.get("name") == "passing"
    cases = suite.findall("testcase")
    assert len(cases) == int(suite.get("tests")) > 15
    assert suite.get("failures") == "0" and suite.get("errors") == "0"
    assert any(c.get("name") == "3 4 ms: Quantity" for c in cases)
    assert all(c.find("failure") is None for c in cases)


def test_failing_scenario_exits_1_and_says_why(tmp_path, capsys):
    path = write(tmp_path, "failing", FAILING)
    junit = tmp_path / "report.xml"
    assert main(["scenario", "run", str(path), "--junit", str(junit), "--no-progress"]) == 1
    out = capsys.readouterr().out
    assert "failing: FAILED" in out
    rows = [line for line in out.splitlines() if line.rstrip().endswith("FAIL")]
    # 4 ms is ~76 mg on the passenger-car, not 50; cylinder 2 of a one-injector device is OUT_OF_RANGE.
    assert any("Quantity" in r and "50 mg ± 2 %" in r for r in rows)
    assert any("cylinder 2" in r and "Status" in r and "OUT_OF_RANGE" in r for r in rows)
    root = ET.parse(junit).getroot()
    suite = root.find("testsuite")
    assert suite.get("failures") == "2"
    failures = {c.get("name"): c.find("failure") for c in suite.findall("testcase")
                if c.find("failure") is not None}
    assert set(failures) == {"2 4 ms: Quantity", "3 cylinder 2: Status"}
    assert "expected 50 mg ± 2 %" in failures["2 4 ms: Quantity"].get("message")
    assert failures["2 4 ms: Quantity"].get("line") is None  # the line is on the testcase
    case = [c for c in suite.findall("testcase") if c.get("name") == "2 4 ms: Quantity"][0]
    assert case.get("line") == "18"


def test_file_with_a_mistake_is_refused_before_anything_is_sent(tmp_path, capsys,
                                                                 monkeypatch):
    good = write(tmp_path, "good", FAILING)
    bad = write(tmp_path, "bad", FAILING.replace('PulseType = "MAIN"\n    EnergizingTime = "1ms"',
                                                 'PulseType = "MAIN"\n    EnergizingTme = "1ms"'))

    def no_run(*args, **kwargs):
        raise AssertionError("a scenario was run although a file has mistakes")

    monkeypatch.setattr("vinjector.scenario.run_scenario", no_run)
    assert main(["scenario", "run", str(good), str(bad), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "bad.toml:25: unknown signal 'EnergizingTme'" in err
    assert "nothing was run" in err


def test_check_reports_mistakes_and_ok(tmp_path, capsys):
    good = write(tmp_path, "good", PASSING)
    bad = write(tmp_path, "bad", "[[steps]]\nkind = 'wiat'\n")
    assert main(["scenario", "check", str(good)]) == 0
    assert main(["scenario", "check", str(good), str(bad)]) == 1
    out = capsys.readouterr().out
    assert f"{good}: ok" in out
    assert f"{bad}:2: unknown step kind 'wiat' (hint: did you mean 'wait'?)" in out


def test_external_device_and_lost_replies(tmp_path):
    from vinjector.device.device import Device

    text = textwrap.dedent("""\
        [device]
        mode = "external"
        [defaults]
        deadline = "300ms"
        [[steps]]
        kind = "engine_state"
        RailPressure = "800bar"
        [[steps]]
        kind = "inject"
        Cylinder = 1
        PulseType = "MAIN"
        EnergizingTime = "1ms"
        expect = { Status = "OK" }
        """)
    scenario, mistakes = parse_text(text, "ext.toml")
    assert mistakes == []
    with Device(interface="virtual", channel="scenario-ext-test", timing="immediate",
                injectors=1):
        report = run_scenario(scenario, interface="virtual", channel="scenario-ext-test")
    assert report.passed, format_table(report)
    # Nobody on this channel: the command is lost, and the report says so.
    report = run_scenario(scenario, interface="virtual", channel="scenario-nobody")
    assert not report.passed
    answered = [o for o in report.outcomes if o.expectation == "answered"][0]
    assert (answered.got, answered.passed) == ("0/1", False)
    assert "not answered within 300 ms" in answered.detail


def test_table_and_junit_of_a_run_that_could_not_start(tmp_path):
    report = ScenarioReport("broken", "x.toml", error="could not start: OSError: no bus")
    report.outcomes.append(Outcome("1 a", "Status", "OK", "OK", True, 3))
    table = format_table(report)
    assert "broken: FAILED" in table and "ERROR: could not start" in table
    write_junit([report], tmp_path / "j.xml")
    root = ET.parse(tmp_path / "j.xml").getroot()
    assert root.get("errors") == "1" and root.get("tests") == "2"
    errors = root.findall("testsuite/testcase/error")
    assert len(errors) == 1 and "no bus" in errors[0].get("message")


@pytest.mark.parametrize("name", ["paper-table1", "bad-input"])
def test_shipped_scenario_passes(name):
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "scenarios" / f"{name}.toml"
    report = run_scenario(load_scenario(path))
    assert report.passed, format_table(report, only_failures=True)


def test_log_records_the_run_to_mcap(tmp_path, capsys):
    from vinjector.log.reader import LogFile
    from vinjector.log.validate import check_file

    path = write(tmp_path, "failing", FAILING)
    log = tmp_path / "run.mcap"
    assert main(["scenario", "run", str(path), "--log", str(log), "--no-progress"]) == 1
    check = check_file(log)
    assert check.errors == [] and check.schema_errors == []
    f = LogFile(log)
    assert f.metadata["vinjector.scenario"]["name"] == "failing"
    assert [a.name for a in f.attachments].count("failing.toml") == 1


def test_trend_share_counts_status_and_silence_expectations(tmp_path):
    text = textwrap.dedent("""\
        [device]
        injectors = 1
        timing = "immediate"
        [[steps]]
        kind = "engine_state"
        RailPressure = "500bar"
        [[steps]]
        kind = "sweep"
        signal = "EnergizingTime"
        values = ["3ms", "2ms", "1ms"]
        command = { Cylinder = 1, PulseType = "MAIN" }
        trend = { Quantity = "increasing" }
        [[steps]]
        kind = "stream"
        rate = 500
        count = 50
        PulseType = "MAIN"
        EnergizingTime = "500us"
        expect = { Status = [{ one_of = ["OK", "OVERLOAD"] }, { equals = "OK", at_least = "90%" }] }
        [[steps]]
        kind = "count_frames"
        message = "VINJ_Status"
        during = "300ms"
        count = 10
        [[steps]]
        kind = "expect_message"
        message = "VINJ_Status"
        expect = { DeviceState = "STOPPING" }
        [[steps]]
        kind = "raw"
        message = "ECU_InjectionCmd"
        Cylinder = 1
        PulseType = "MAIN"
        EnergizingTime = 1000
        expect = { reply = false }
        """)
    scenario, mistakes = parse_text(text, "kinds.toml")
    assert mistakes == []
    report = run_scenario(scenario)
    rows = {(o.step, o.expectation): o for o in report.outcomes}
    trend = rows[("2 sweep", "Quantity increasing")]
    assert not trend.passed and "EnergizingTime 3000, 2000, 1000" in trend.detail
    statuses = [o for o in report.outcomes if o.step == "3 stream" and o.expectation == "Status"]
    assert [(o.expected, o.got, o.passed) for o in statuses] == [
        ("one of OK, OVERLOAD", "50× OK", True), ("OK for ≥ 90 %", "50× OK", True)]
    assert rows[("3 stream", "answered")].got.startswith("50/50")
    count = rows[("4 count_frames", "VINJ_Status frames in 300 ms")]
    assert not count.passed and int(count.got) < 10
    state = rows[("5 expect_message", "VINJ_Status.DeviceState")]
    assert (state.expected, state.got, state.passed) == ("STOPPING", "READY", False)
    silence = rows[("6 raw", "no reply in 100 ms")]
    assert (silence.got, silence.passed) == ("1 results", False)
    assert rows[("end", "no unrequested results")].passed
    failed = sorted((o.step, o.expectation) for o in report.outcomes if not o.passed)
    assert failed == [("2 sweep", "Quantity increasing"),
                      ("4 count_frames", "VINJ_Status frames in 300 ms"),
                      ("5 expect_message", "VINJ_Status.DeviceState"),
                      ("6 raw", "no reply in 100 ms")], report.outcomes
    assert report.failures == 4


def test_the_documented_example_passes():
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "scenarios.md").read_text()
    example = re.findall(r"```toml\n(.*?)```", doc, re.S)[0]
    scenario, mistakes = parse_text(example, "docs/scenarios.md")
    assert mistakes == []
    report = run_scenario(scenario)
    assert report.passed, format_table(report, only_failures=True)


def test_only_on_runs_a_step_on_the_named_interfaces_and_skips_it_elsewhere(tmp_path):
    text = textwrap.dedent("""\
        [device]
        injectors = 1
        timing = "immediate"
        [[steps]]
        kind = "engine_state"
        RailPressure = "500bar"
        [[steps]]
        kind = "inject"
        label = "here"
        only_on = "virtual"
        Cylinder = 1
        PulseType = "MAIN"
        EnergizingTime = "1ms"
        expect = { Status = "OK" }
        [[steps]]
        kind = "inject"
        label = "not here"
        only_on = ["socketcan"]
        Cylinder = 1
        PulseType = "MAIN"
        EnergizingTime = "1ms"
        expect = { Status = "OUT_OF_RANGE" }     # would fail if it ran
        """)
    scenario, mistakes = parse_text(text, "only_on.toml")
    assert mistakes == []
    report = run_scenario(scenario)
    assert report.passed, format_table(report)
    skipped = [o for o in report.outcomes if o.skipped]
    assert [o.step for o in skipped] == ["3 not here"]
    assert "skipped on virtual" in skipped[0].got
    assert report.commands_sent == 1
    table = format_table(report)
    assert "skipped" in table and "1 step skipped on this bus or clock" in table
    junit = tmp_path / "j.xml"
    write_junit([report], junit)
    suite = ET.parse(junit).getroot().find("testsuite")
    assert suite.get("skipped") == "1"
    assert len(suite.findall("testcase/skipped")) == 1


def test_a_stream_forgets_its_commands_once_tallied(monkeypatch):
    """A long stream must not keep every command: each is tallied and dropped."""
    import gc
    import weakref

    from vinjector.scenario import link as link_module

    refs = []
    alive_midway = []
    original = link_module.Link.send_command

    def tracked(self, *args, **kwargs):
        p = original(self, *args, **kwargs)
        refs.append(weakref.ref(p))
        if len(refs) == 300:
            gc.collect()
            alive_midway.append(sum(r() is not None for r in refs))
        return p

    monkeypatch.setattr(link_module.Link, "send_command", tracked)
    text = textwrap.dedent("""\
        [device]
        injectors = 2
        timing = "immediate"
        [[steps]]
        kind = "engine_state"
        RailPressure = "500bar"
        [[steps]]
        kind = "stream"
        rate = 400
        count = 400
        cylinders = [1, 2]
        PulseType = "MAIN"
        EnergizingTime = "1ms"
        expect = { Status = "OK", Quantity = { min = 1 } }
        """)
    scenario, mistakes = parse_text(text, "forget.toml")
    assert mistakes == []
    report = run_scenario(scenario)
    assert report.passed, format_table(report)
    assert len(refs) == 400
    # 300 sent, answered within a millisecond or so: only those still in flight are kept
    assert alive_midway and alive_midway[0] < 50, alive_midway


def test_the_ecu_helper_keeps_the_last_results_and_counts_them_all():
    from vinjector.device import Device
    from vinjector.testing import EcuClient

    with Device(interface="virtual", channel="keep-results", timing="immediate"), \
            EcuClient(interface="virtual", channel="keep-results", keep_results=3) as ecu:
        ecu.send_engine_state(800)
        got = [ecu.inject(1 + i % 4, "MAIN", 500 + 100 * i) for i in range(5)]
        assert ecu.results_received == 5
        assert list(ecu.results) == got[-3:]
    with pytest.raises(ValueError, match="keep_results = 0"):
        EcuClient(interface="virtual", channel="keep-results", keep_results=0)


def test_the_device_runs_the_injector_the_file_names():
    import vinjector
    from vinjector import InjectorParameters

    q = {name: round(vinjector.simulate_shot(1e-3, 800e5, InjectorParameters.preset(name))
                     .quantity_mg, 2) for name in ("heavy-duty", "passenger-car")}
    for name, line in (("heavy-duty", 'injector = "heavy-duty"'), ("passenger-car", "")):
        text = textwrap.dedent(f"""\
            [device]
            injectors = 1
            timing = "immediate"
            {line}
            [[steps]]
            kind = "engine_state"
            RailPressure = "800bar"
            [[steps]]
            kind = "inject"
            Cylinder = 1
            PulseType = "MAIN"
            EnergizingTime = "1ms"
            expect = {{ Status = "OK", Quantity = {{ approx = {q[name]}, abs = 0.006 }} }}
            """)
        scenario, mistakes = parse_text(text, "inj.toml")
        assert mistakes == []
        report = run_scenario(scenario)
        assert report.passed, format_table(report, only_failures=True)
