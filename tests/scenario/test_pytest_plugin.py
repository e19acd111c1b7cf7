"""``pytest scenarios/``: one item per scenario file, failures shown as the summary table."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from importlib.metadata import entry_points

from vinjector.scenario.pytest_plugin import _planned_seconds
from vinjector.scenario import parse_text

GOOD = """\
    [scenario]
    name = "good"
    [device]
    injectors = 1
    injector = "paper"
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
    expect = { Status = "OK", Quantity = { approx = QTY, rel = "2%" } }
"""


def test_scenario_files_are_collected_and_run_as_items(tmp_path):
    folder = tmp_path / "scenarios"
    folder.mkdir()
    (folder / "good.toml").write_text(textwrap.dedent(GOOD.replace("QTY", "114")))
    (folder / "wrong.toml").write_text(textwrap.dedent(
        GOOD.replace("QTY", "60").replace('name = "good"', 'name = "wrong"')))
    (folder / "typo.toml").write_text("[[steps]]\nkind = 'injct'\n")
    (folder / "pyproject.toml").write_text("[tool.x]\na = 1\n")  # not a scenario: skipped
    (tmp_path / "other.toml").write_text("[[steps]]\nkind = 'wait'\n")  # not in scenarios/
    # Registered through the pytest11 entry point; loaded by hand where it is not.
    registered = any(ep.value == "vinjector.scenario.pytest_plugin"
                     for ep in entry_points(group="pytest11"))
    load = [] if registered else ["-p", "vinjector.scenario.pytest_plugin"]
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", *load,
         "-p", "no:cacheprovider", "-p", "no:randomly", "scenarios", "-rA", "-q",
         "--junitxml", str(tmp_path / "j.xml")],
        cwd=tmp_path, capture_output=True, text=True, timeout=120)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    assert "2 failed, 1 passed" in out, out
    assert "PASSED scenarios/good.toml::good" in out
    # The failure is the summary table, led by a one-line headline.
    assert "FAILED scenarios/wrong.toml::wrong - 1 of 5 expectations failed" in out
    assert ("1 of 5 expectations failed; first: step 2 4 ms: Quantity: expected 60 mg ± 2 %, "
            "got 114.26") in out
    assert "expectation" in out and "wrong: FAILED" in out
    # A file with mistakes is refused with the line, nothing sent.
    assert "typo.toml:2: unknown step kind 'injct'" in out
    assert "pyproject" not in out and "other.toml" not in out


def test_long_scenarios_are_marked_slow():
    text = """\
        [[steps]]
        kind = "stream"
        rate = 1000
        duration = "60s"
        PulseType = "MAIN"
        EnergizingTime = 500
        """
    scenario, mistakes = parse_text(textwrap.dedent(text), "soak.toml")
    assert mistakes == []
    assert _planned_seconds(scenario) == 60.0
