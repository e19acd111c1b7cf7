"""Reading and checking scenario files: typed steps, and every kind of mistake with its line."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from vinjector.scenario import ScenarioError, check_file, load_database, load_scenario, parse_text
from vinjector.scenario.lines import LineMap
from vinjector.scenario.model import (
    CountFramesStep,
    EngineCycleStep,
    EngineStateStep,
    ExpectMessageStep,
    FaultStep,
    InjectStep,
    RawStep,
    Ref,
    StreamStep,
    SweepStep,
    WaitStep,
)

REPO = Path(__file__).resolve().parents[2]
SHIPPED = sorted((REPO / "scenarios").glob("*.toml"))


@pytest.fixture(scope="module")
def db():
    return load_database()


def parse(text: str, db):
    return parse_text(textwrap.dedent(text), "t.toml", db)


GOOD = """\
    [scenario]
    name = "demo"
    description = "every step kind"

    [device]
    injectors = 4
    timing = "immediate"

    [defaults]
    deadline = "500ms"

    [[steps]]
    kind = "engine_state"
    RailPressure = "500bar"
    EngineSpeed = "800rpm"
    FuelTemperature = "NOT_AVAILABLE"

    [[steps]]
    kind = "inject"
    label = "base"
    Cylinder = 1
    PulseType = "MAIN"
    EnergizingTime = "4ms"
    [steps.expect]
    Status = "OK"
    Quantity = { approx = 114, rel = "2%" }
    deadline = "50ms"

    [[steps]]
    kind = "engine_cycle"
    firing_order = [1, 3, 4, 2]
    speed = 800
    cycles = 2
    pattern = [
      { PulseType = "PILOT1", EnergizingTime = "700us" },
      { PulseType = "MAIN", EnergizingTime = "1ms", dwell = "1ms", expect = { Quantity = { min = "@base*0.1" } } },
    ]
    expect = { Status = { one_of = ["OK", "OVERLOAD"] } }

    [[steps]]
    kind = "sweep"
    signal = "EnergizingTime"
    values = ["1ms", "2ms", 3000]
    command = { Cylinder = 2, PulseType = "MAIN" }
    trend = { Quantity = "increasing" }

    [[steps]]
    kind = "wait"
    duration = "10ms"

    [[steps]]
    kind = "fault"
    Cylinder = "ALL"
    FaultType = "NOZZLE_COKING"
    FlowLoss = 10

    [[steps]]
    kind = "raw"
    message = "ECU_InjectionCmd"
    Cylinder = 1
    PulseType = "MAIN"
    EnergizingTime = 30000
    crc = "bad"
    dlc = 6

    [[steps]]
    kind = "raw"
    id = 0x7FF
    data = "01 02"

    [[steps]]
    kind = "stream"
    rate = 500
    duration = "1s"
    cylinders = [1, 2]
    PulseType = "MAIN"
    EnergizingTime = "500us"
    expect = { Status = { equals = "OK", at_least = "99%" } }

    [[steps]]
    kind = "expect_message"
    message = "VINJ_Status"
    expect = { DeviceState = "READY" }

    [[steps]]
    kind = "count_frames"
    message = "VINJ_Status"
    during = "1s"
    count = { min = 9, max = 11 }
"""


def test_good_file_parses_into_typed_steps(db):
    scenario, mistakes = parse(GOOD, db)
    assert mistakes == []
    assert scenario.name == "demo"
    assert scenario.device.injectors == 4 and scenario.device.timing == "immediate"
    assert scenario.defaults.deadline_s == pytest.approx(0.5)
    kinds = [type(s) for s in scenario.steps]
    assert kinds == [EngineStateStep, InjectStep, EngineCycleStep, SweepStep, WaitStep,
                     FaultStep, RawStep, RawStep, StreamStep, ExpectMessageStep,
                     CountFramesStep]
    state, inject, cycle, sweep, wait, fault, raw, unknown, stream, _, count = scenario.steps
    assert state.signals["RailPressure"] == 500.0
    assert state.signals["EngineSpeed"] == 800.0
    assert state.signals["FuelTemperature"] == 215.0  # NOT_AVAILABLE, raw 255
    assert state.line == 12
    assert inject.signals == {"Cylinder": 1.0, "PulseType": 2, "EnergizingTime": 4000.0}
    assert inject.expect.deadline_s == pytest.approx(0.05)
    quantity = inject.expect.expectations[1]
    assert (quantity.signal, quantity.matcher.kind, quantity.matcher.rel) == ("Quantity",
                                                                             "approx", 0.02)
    assert quantity.line == 26
    assert quantity.matcher.check(116) and not quantity.matcher.check(117)
    assert cycle.firing_order == [1, 3, 4, 2] and cycle.cycles == 2
    assert cycle.pattern[1].dwell_us == pytest.approx(1000)
    assert cycle.pattern[1].expect.expectations[0].matcher.minimum == Ref("base", 0.1)
    assert sweep.message == "ECU_InjectionCmd" and sweep.values == [1000, 2000, 3000]
    assert wait.duration_s == pytest.approx(0.01)
    assert fault.signals == {"Cylinder": 0.0, "FaultType": 5.0, "FlowLoss": 10.0}
    assert raw.crc == "bad" and raw.dlc == 6 and raw.signals["EnergizingTime"] == 30000
    assert raw.expect.reply is True  # a command frame gets a reply by default
    assert unknown.frame_id == 0x7FF and unknown.data == b"\x01\x02"
    assert unknown.expect.reply is False
    assert stream.count == 500 and stream.cylinders == [1, 2]
    assert stream.expect.expectations[0].matcher.at_least == pytest.approx(0.99)
    assert count.count.check(10) and not count.count.check(12)
    assert scenario.planned_commands() == 1 + 16 + 3 + 2 + 500


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_scenarios_check_clean(path, db):
    assert check_file(path, db=db) == []


# Each case: a file with one mistake, the line it is on, and words of the message/hint.
MISTAKES = {
    "signal name typo": ("""\
        [[steps]]
        kind = "inject"
        Cylinder = 1
        PulseType = "MAIN"
        EnergisingTime = 4000
        """, 5, ["unknown signal 'EnergisingTime'", "did you mean 'EnergizingTime'"]),
    "wrong type": ("""\
        [device]
        injectors = "four"
        [[steps]]
        kind = "wait"
        duration = "1ms"
        """, 2, ["'injectors' must be an integer", "string"]),
    "unknown step kind": ("""\
        [[steps]]
        kind = "wait"
        duration = "1ms"

        [[steps]]
        kind = "injct"
        """, 6, ["unknown step kind 'injct'", "did you mean 'inject'"]),
    "unknown key": ("""\
        [scenario]
        nmae = "x"
        [[steps]]
        kind = "wait"
        duration = "1ms"
        """, 2, ["unknown key 'nmae'", "did you mean 'name'"]),
    "unknown message": ("""\
        [[steps]]
        kind = "expect_message"
        message = "VINJ_State"
        """, 3, ["unknown message 'VINJ_State'", "VINJ_Status"]),
    "unknown choice": ("""\
        [[steps]]
        kind = "inject"
        Cylinder = 1
        PulseType = "MIAN"
        EnergizingTime = 4000
        """, 4, ["'MIAN' is not a choice of PulseType", "did you mean 'MAIN'"]),
    "unknown result signal": ("""\
        [[steps]]
        kind = "inject"
        Cylinder = 1
        PulseType = "MAIN"
        EnergizingTime = 4000
        [steps.expect]
        Status = "OK"
        Quantitiy = 3
        """, 8, ["unknown result signal 'Quantitiy'", "did you mean 'Quantity'"]),
    "duration without unit": ("""\
        [[steps]]
        kind = "wait"
        duration = 100
        """, 3, ["must be a duration with a unit", '"100ms"']),
    "value outside DBC range": ("""\
        [[steps]]
        kind = "inject"
        Cylinder = 1
        PulseType = "MAIN"
        EnergizingTime = "25ms"
        """, 5, ["outside the DBC range", "raw"]),
    "E2E signal set": ("""\
        [[steps]]
        kind = "engine_state"
        RailPressure = 500
        CRC = 3
        """, 4, ["filled by the sender", "raw"]),
    "approx without tolerance": ("""\
        [[steps]]
        kind = "inject"
        Cylinder = 1
        PulseType = "MAIN"
        EnergizingTime = 4000
        expect = { Quantity = { approx = 114 } }
        """, 6, ["needs `rel` and/or `abs`"]),
    "unknown reference": ("""\
        [[steps]]
        kind = "inject"
        Cylinder = 1
        PulseType = "MAIN"
        EnergizingTime = 4000
        expect = { Quantity = { max = "@baseline" } }
        """, 6, ["unknown step label 'baseline'"]),
    "missing required key": ("""\
        [[steps]]
        kind = "engine_cycle"
        speed = 800
        cycles = 1
        pattern = [{ PulseType = "MAIN", EnergizingTime = 1000 }]
        """, 1, ["missing 'firing_order'"]),
    "pattern too long for the speed": ("""\
        [[steps]]
        kind = "engine_cycle"
        firing_order = [1, 2, 3, 4]
        speed = 6000
        cycles = 1
        pattern = [{ PulseType = "MAIN", EnergizingTime = 6000 }]
        """, 6, ["each firing has only 5000 us"]),
    "sweep of an unknown signal": ("""\
        [[steps]]
        kind = "sweep"
        signal = "RailPresure"
        values = [1]
        command = { Cylinder = 1, PulseType = "MAIN", EnergizingTime = 1000 }
        """, 3, ["cannot sweep 'RailPresure'", "did you mean 'RailPressure'"]),
    "bad raw counter": ("""\
        [[steps]]
        kind = "raw"
        message = "ECU_InjectionCmd"
        Cylinder = 1
        PulseType = "MAIN"
        EnergizingTime = 1000
        counter = "jumps"
        """, 7, ["unknown counter 'jumps'", "did you mean 'jump'"]),
    "unknown interface in only_on": ("""\
        [[steps]]
        kind = "wait"
        duration = "1ms"
        only_on = ["virtual", "socketkan"]
        """, 4, ["unknown python-can interface 'socketkan'", "did you mean 'socketcan'"]),
    "only_on not a name": ("""\
        [[steps]]
        kind = "wait"
        duration = "1ms"
        only_on = 3
        """, 4, ["`only_on` must be an interface name"]),
    "no steps": ("""\
        [scenario]
        name = "empty"
        """, None, ["no steps"]),
    "unknown injector preset": ("""\
        [device]
        injectors = 2
        injector = "pasenger-car"
        [[steps]]
        kind = "wait"
        duration = "1ms"
        """, 3, ["unknown injector preset 'pasenger-car'; the presets are: paper, heavy-duty, "
                 "passenger-car", "did you mean 'passenger-car'?"]),
    "injector of an external device": ("""\
        [device]
        mode = "external"
        injector = "paper"
        [[steps]]
        kind = "wait"
        duration = "1ms"
        """, 3, ["`injector` has no effect on an external device"]),
    "invalid TOML": ("""\
        [[steps]]
        kind = "wait
        """, 2, ["not valid TOML"]),
    # Found by mutating the shipped scenarios: these raised TypeError instead.
    "raw expect not a table": ("""\
        [[steps]]
        kind = "raw"
        id = 0x7FF
        expect = 3
        """, 4, ["`expect` must be a table, got an integer"]),
    "sweep values not an array": ("""\
        [[steps]]
        kind = "sweep"
        signal = "EnergizingTime"
        values = 3
        command = { Cylinder = 1, PulseType = "MAIN" }
        """, 4, ["'values' must be an array, got an integer 3"]),
    "sweep range not a table": ("""\
        [[steps]]
        kind = "sweep"
        signal = "EnergizingTime"
        range = "1ms..2ms"
        command = { Cylinder = 1, PulseType = "MAIN" }
        """, 4, ["'range' must be a table, got a string '1ms..2ms'"]),
}


@pytest.mark.parametrize("case", list(MISTAKES))
def test_each_mistake_is_refused_with_its_line(case, db, tmp_path):
    text, line, words = MISTAKES[case]
    path = tmp_path / "bad.toml"
    path.write_text(textwrap.dedent(text))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, db=db)
    mistakes = info.value.mistakes
    assert len(mistakes) >= 1
    m = mistakes[0]
    assert m.line == line, str(m)
    text = str(m)
    for word in words:
        assert word in text
    if line is not None:
        assert f"bad.toml:{line}:" in text


def test_all_mistakes_of_a_file_are_reported(db):
    _, mistakes = parse("""\
        [scenario]
        nam = "x"

        [[steps]]
        kind = "inject"
        Cylinder = 1
        PulseType = "MIAN"
        EnergisingTime = 4000
        expect = { Status = "OKK", deadline = 50 }

        [[steps]]
        kind = "bogus"
        """, db)
    assert [(m.line, m.message.split(" ")[0]) for m in mistakes] == [
        (2, "unknown"), (7, "'MIAN'"), (8, "unknown"), (9, "'OKK'"), (9, "'deadline'"),
        (12, "unknown")]


def test_line_map_follows_tables_arrays_and_inline_tables():
    text = textwrap.dedent("""\
        # comment with [[steps]] in it
        [scenario]
        name = "a # not a comment"
        description = \"\"\"two
        [[steps]] lines\"\"\"

        [[steps]]
        kind = "x"
        expect = { A = 1, B = { min = 2 } }

        [[steps]]
        pattern = [
          { P = 1 },
          { P = 2, 'q' = "}" },
        ]
        [steps.expect]
        "Q" = 3
        a.b = 4
        """)
    m = LineMap(text)
    assert m.line_of(("scenario", "name")) == 3
    assert m.line_of(("steps", 0)) == 7
    assert m.line_of(("steps", 0, "expect", "B", "min")) == 9
    assert m.line_of(("steps", 1)) == 11
    assert m.line_of(("steps", 1, "pattern", 1, "q")) == 14
    assert m.line_of(("steps", 1, "expect", "Q")) == 17
    assert m.line_of(("steps", 1, "expect", "a", "b")) == 18
    assert m.line_of(("steps", 1, "expect", "nothing")) == 16  # nearest ancestor


def test_line_map_gives_up_quietly_on_broken_text():
    for text in ("a = {", "a = [1,", "[[x", "= 3", 'a = """abc'):
        LineMap(text)  # must not hang or raise


ENGINE_STEP = '[[steps]]\nkind = "engine_state"\nRailPressure = "500bar"\n'


@pytest.mark.parametrize("step", [
    # At the limits, not beyond: what a real test may ask for is still accepted.
    'kind = "stream"\nPulseType = "MAIN"\nEnergizingTime = "1ms"\nrate = 1000\n'
    'duration = "86000s"',                                    # a 24 h soak at 1,000/s
    'kind = "inject"\nCylinder = 1\nPulseType = "MAIN"\nEnergizingTime = "1ms"\n'
    'repeat = 10000',
    'kind = "engine_cycle"\nfiring_order = [1, 3, 4, 2]\nspeed = 800\ncycles = 500000\n'
    'pattern = [{ PulseType = "MAIN", EnergizingTime = "800us" }]',   # 20.8 h
    'kind = "wait"\nduration = "86000s"',
    'kind = "count_frames"\nmessage = "VINJ_Status"\nduring = "600s"\ncount = { min = 1 }',
    'kind = "raw"\nid = 0x1FFFFFFF\nextended = true\ndata = "00"',
    'kind = "raw"\nid = 256\nfd = true\ndata = "' + "00" * 64 + '"',
])
def test_limits_leave_real_use_alone(step, db):
    _, mistakes = parse(ENGINE_STEP + "[[steps]]\n" + step + "\n", db)
    assert mistakes == []


def test_limits_add_up_over_the_file(db):
    # Each step alone is within its limits; the file is not.
    wait = '[[steps]]\nkind = "wait"\nduration = "50000s"\n'
    _, mistakes = parse(wait * 2, db)
    assert len(mistakes) == 1 and "longer than the 24 h allowed" in mistakes[0].message
    stream = ('[[steps]]\nkind = "stream"\nPulseType = "MAIN"\nEnergizingTime = "1ms"\n'
              'rate = 20000\ncount = 60000000\n')
    _, mistakes = parse(ENGINE_STEP + stream * 2, db)
    assert any("more than the 100000000 allowed" in m.message for m in mistakes)


def test_file_size_is_refused_before_reading(tmp_path, db):
    from vinjector.scenario.parse import MAX_FILE_BYTES

    path = tmp_path / "big.toml"
    with path.open("w") as fh:
        fh.truncate(MAX_FILE_BYTES + 1)  # sparse: nothing is written or read
    (mistake,) = check_file(path, db=db)
    assert f"more than the {MAX_FILE_BYTES} allowed" in mistake.message


def test_the_device_injector_reaches_the_device_keywords(db):
    from vinjector.scenario.device import device_kwargs

    scenario, mistakes = parse("""\
        [device]
        injector = "heavy-duty"
        [[steps]]
        kind = "wait"
        duration = "1ms"
        """, db)
    assert mistakes == []
    assert scenario.device.injector == "heavy-duty"
    assert device_kwargs(scenario.device)["injector"] == "heavy-duty"
    scenario, _ = parse("[[steps]]\nkind = 'wait'\nduration = '1ms'\n", db)
    assert "injector" not in device_kwargs(scenario.device)     # the device's default


def test_the_shot_memo_reaches_the_device_keywords(db):
    from vinjector.scenario.device import device_kwargs

    scenario, mistakes = parse("""\
        [device]
        shot_memo = 0
        [[steps]]
        kind = "wait"
        duration = "1ms"
        """, db)
    assert mistakes == []
    assert device_kwargs(scenario.device)["shot_memo"] == 0
    scenario, _ = parse("[[steps]]\nkind = 'wait'\nduration = '1ms'\n", db)
    assert "shot_memo" not in device_kwargs(scenario.device)     # the device's default
    _, mistakes = parse("""\
        [device]
        mode = "external"
        shot_memo = 5
        [[steps]]
        kind = "wait"
        duration = "1ms"
        """, db)
    assert [m.message for m in mistakes] == ["`shot_memo` has no effect on an external device"]
