"""Scripted ECU scenarios: TOML files that say what the ECU sends and what must come back.

``load_scenario(path)`` reads and checks a file (``ScenarioError`` lists every mistake with
its line); ``check_file(path)`` returns the mistakes; ``run_scenario(scenario)`` plays it on
the bus and returns a ``ScenarioReport``; ``format_table`` and ``write_junit`` present it.
The format is described in ``docs/scenarios.md``.
"""

from __future__ import annotations

from vinjector.scenario.dbc import load_database
from vinjector.scenario.parse import Mistake, ScenarioError, check_file, load_scenario, parse_text
from vinjector.scenario.report import Outcome, ScenarioReport, format_table, write_junit


def run_scenario(scenario, **kwargs):
    """See ``vinjector.scenario.runner.run_scenario``."""
    from vinjector.scenario.runner import run_scenario as _run

    return _run(scenario, **kwargs)


__all__ = [
    "Mistake",
    "Outcome",
    "ScenarioError",
    "ScenarioReport",
    "check_file",
    "format_table",
    "load_database",
    "load_scenario",
    "parse_text",
    "run_scenario",
    "write_junit",
]
