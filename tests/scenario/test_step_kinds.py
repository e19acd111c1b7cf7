"""Step kinds as units: one table (``vinjector.scenario.steps.KINDS``) that the parser, the
runner and the file's limits dispatch through, so that a new kind is one module.

The ``quiet`` kind below is such a module in miniature, defined here and registered from
the test: parse, model, runner and plugin are not touched, yet a file using it is checked
(with lines and hints), counted against the limits and run, with outcomes in the report.
"""

from __future__ import annotations

import importlib
import re
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

from vinjector.scenario import load_database, parse_text, run_scenario
from vinjector.scenario.parse import MAX_DURATION_S, STEP_KINDS, least_duration_s
from vinjector.scenario.pytest_plugin import _planned_seconds
from vinjector.scenario.steps import KINDS, register
from vinjector.scenario.steps.base import Step, StepKind, fmt_ms
from vinjector.scenario.steps.checks import COMMON_STEP_KEYS, MAX_WINDOW_S

REPO = Path(__file__).resolve().parents[2]


# -- a new kind, in one place ----------------------------------------------------------------

@dataclass
class QuietStep(Step):
    """Sends nothing for ``during`` and expects no frame of ``message`` meanwhile."""

    message: str = "VINJ_InjectionResult"
    frame_id: int = 0
    during_s: float = 0.0
    kind = "quiet"


def parse_quiet(chk, i, line, label, raw, path) -> QuietStep:
    chk.check_keys(raw, path, COMMON_STEP_KEYS + ("message", "during"), "a quiet step")
    step = QuietStep(i, line, label)
    step.message = chk.get(raw, path, "message", str, step.message)
    step.frame_id = chk.message(step.message, path + ("message",)).frame_id
    step.during_s = chk.duration(raw, path, "during", required=True, maximum=MAX_WINDOW_S,
                                 limit="the longest window")
    return step


def run_quiet(runner, step: QuietStep) -> None:
    t = runner.clock.now_s()
    runner.clock.sleep(step.during_s)
    # After the step began: the last reply of the step before may share its instant.
    frames = [f for f in runner.link.frames_since(t, step.frame_id)
              if t < f[0] <= t + step.during_s]
    runner.add(step, f"no {step.message} in {fmt_ms(step.during_s)}", "none",
               f"{len(frames)} frames" if frames else "none", not frames)


QUIET = StepKind(QuietStep, parse_quiet, run_quiet,
                 least_duration_s=lambda step, scenario: step.during_s,
                 window_s=lambda step: step.during_s)


@pytest.fixture
def quiet():
    kind = register(QUIET)
    try:
        yield kind
    finally:
        del KINDS[kind.name]


@pytest.fixture(scope="module")
def db():
    return load_database()


def parse(text: str, db):
    return parse_text(textwrap.dedent(text), "t.toml", db)


QUIET_FILE = """\
    [scenario]
    name = "quiet"

    [device]
    injectors = 2
    timing = "immediate"

    [[steps]]
    kind = "engine_state"
    RailPressure = "500bar"

    [[steps]]
    kind = "inject"
    Cylinder = 1
    PulseType = "MAIN"
    EnergizingTime = "1ms"
    expect = { Status = "OK" }

    [[steps]]
    kind = "quiet"
    during = "300ms"

    [[steps]]
    kind = "quiet"
    label = "status goes on"
    message = "VINJ_Status"
    during = "300ms"
"""


def test_a_registered_kind_parses_and_runs_through_the_table(quiet, db):
    scenario, mistakes = parse(QUIET_FILE, db)
    assert mistakes == []
    third, fourth = scenario.steps[2:]
    assert type(third) is QuietStep and third.line == 19 and third.label == "quiet"
    assert third.during_s == pytest.approx(0.3)
    assert fourth.message == "VINJ_Status"
    assert fourth.frame_id == db.get_message_by_name("VINJ_Status").frame_id
    # The file's totals take the kind's own figures.
    assert least_duration_s(third, scenario) == pytest.approx(0.3)
    assert scenario.planned_commands() == 1

    report = run_scenario(scenario, db=db)
    assert report.error is None, report.error
    rows = {(o.step, o.expectation): o for o in report.outcomes}
    injection = rows[("3 quiet", "no VINJ_InjectionResult in 300 ms")]
    assert injection.passed and injection.got == "none" and injection.line == 19
    # VINJ_Status is cyclic, so the same check on it fails: the kind's run decides.
    status = rows[("4 status goes on", "no VINJ_Status in 300 ms")]
    assert not status.passed and re.fullmatch(r"\d+ frames", status.got), status.got
    assert [o.step for o in report.outcomes if not o.passed] == ["4 status goes on"]


def test_a_registered_kind_words_its_mistakes_as_the_others(quiet, db):
    _, mistakes = parse("""\
        [[steps]]
        kind = "quiet"
        durin = "1s"

        [[steps]]
        kind = "quiet"
        message = "VINJ_Statsu"
        during = "1s"
    """, db)
    assert [(m.line, m.message, m.hint) for m in mistakes] == [
        (1, "missing 'during'", 'add `during = "10ms"`'),
        (3, "unknown key 'durin' in a quiet step", "did you mean 'during'?"),
        (7, "unknown message 'VINJ_Statsu' (not in the DBC)", "did you mean 'VINJ_Status'?"),
    ]
    _, mistakes = parse("""\
        [[steps]]
        kind = "quiet"
        during = "700s"
    """, db)
    assert [str(m) for m in mistakes] == [
        "t.toml:3: during = '700s' is longer than the longest window allowed, 600 s"
        " (hint: see Limits in docs/scenarios.md)"]


def test_a_registered_kind_counts_towards_the_limits(quiet, db):
    n = int(MAX_DURATION_S // 600) + 1
    text = "".join(f'[[steps]]\nkind = "quiet"\nduring = "600s"\n\n' for _ in range(n))
    _, mistakes = parse_text(text, "t.toml", db)
    assert len(mistakes) == 1
    assert mistakes[0].message.startswith("the file takes at least 8.7e+04 s (step 1 quiet: "
                                          "600 s), longer than the 24 h allowed")
    scenario, _ = parse('[[steps]]\nkind = "quiet"\nduring = "11s"\n', db)
    assert _planned_seconds(scenario) == pytest.approx(11.0)   # a `slow` scenario in pytest


def test_a_kind_not_registered_is_an_unknown_kind(db):
    assert "quiet" not in KINDS
    _, mistakes = parse('[[steps]]\nkind = "quiet"\nduring = "1s"\n', db)
    assert [(m.line, m.message) for m in mistakes] == [(2, "unknown step kind 'quiet'")]
    _, mistakes = parse('[[steps]]\nlabel = "x"\n', db)
    assert mistakes[0].hint == "expected one of: " + ", ".join(STEP_KINDS)


def test_while_registered_the_kind_is_offered_in_hints(quiet, db):
    _, mistakes = parse('[[steps]]\nlabel = "x"\n', db)
    assert mistakes[0].hint == "expected one of: " + ", ".join(STEP_KINDS + ("quiet",))
    _, mistakes = parse('[[steps]]\nkind = "quite"\n', db)
    assert mistakes[0].hint == "did you mean 'quiet'?"


def test_register_refuses_a_name_taken_or_a_class_that_is_no_step(quiet):
    with pytest.raises(ValueError, match=r"step kind 'quiet' is registered already "
                                         r"\(QuietStep\)"):
        register(QUIET)
    with pytest.raises(ValueError, match="step kind 'inject' is registered already"):
        register(StepKind(type("Inject2", (Step,), {"kind": "inject"}), parse_quiet,
                          run_quiet))

    @dataclass
    class Nameless(Step):
        pass

    with pytest.raises(ValueError, match=r"step kind name 'step'.*on Nameless"):
        register(StepKind(Nameless, parse_quiet, run_quiet))
    with pytest.raises(ValueError, match="its dataclass must be a Step"):
        register(StepKind(dict, parse_quiet, run_quiet))
    assert set(KINDS) == set(STEP_KINDS) | {"quiet"}


# -- the shipped kinds -----------------------------------------------------------------------

def test_each_shipped_kind_is_one_module_registered_under_its_name():
    assert tuple(KINDS)[:len(STEP_KINDS)] == STEP_KINDS
    for name in STEP_KINDS:
        module = importlib.import_module(f"vinjector.scenario.steps.{name}")
        assert module.KIND is KINDS[name]
        assert module.KIND.step.kind == name and issubclass(module.KIND.step, Step)


def _documented_kinds() -> list[str]:
    """The kinds in the table of docs/scenarios.md's "Steps" section."""
    text = (REPO / "docs" / "scenarios.md").read_text(encoding="utf-8")
    section = text.split("\n## Steps\n", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"^\| `(\w+)` \|", section, re.M)


def test_the_docs_list_every_shipped_kind_and_no_other():
    documented = _documented_kinds()
    assert len(documented) == len(set(documented)), documented
    assert sorted(documented) == sorted(STEP_KINDS)
