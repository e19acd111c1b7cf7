"""pytest collection of scenario files: ``pytest scenarios/`` runs each file as one item.

A ``.toml`` file is collected when it lies in a directory called ``scenarios`` or is named
on the command line, and has a ``[scenario]`` table or ``[[steps]]``. A failing item shows
the scenario's summary table (a long one cut to its failed rows); a file with mistakes
shows each with its line. Scenarios that take longer than 10 s (``soak.toml``) get the
``slow`` marker, so ``-m "not slow"`` leaves them out.

Options: ``--scenario-interface`` / ``--scenario-channel`` put the runner (and in-process
devices) on a given python-can bus; ``--scenario-dbc`` checks against another DBC;
``--scenario-clock virtual|wall`` overrides the clock (default: in-process devices run in
virtual time, so a scenario's verdict does not depend on the CI machine's load).
Registered as the ``pytest11`` entry point ``vinjector-scenarios``.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

_SCENARIO_MARK = re.compile(r"^\s*(\[scenario\]|\[\[steps\]\])", re.M)


def pytest_addoption(parser) -> None:
    group = parser.getgroup("vinjector scenarios")
    group.addoption("--scenario-interface", default=None,
                    help="python-can interface for scenario files (default: a private "
                    "virtual bus per in-process device)")
    group.addoption("--scenario-channel", default=None, help="python-can channel, e.g. vcan0")
    group.addoption("--scenario-dbc", default=None, help="DBC for scenario files")
    group.addoption("--scenario-clock", default=None, choices=("virtual", "wall"),
                    help="clock of scenario runs (default: the file's [device] clock, else "
                    "virtual time for in-process devices, the wall clock otherwise)")


def _named_on_command_line(config, path: Path) -> bool:
    for arg in config.args:
        candidate = Path(str(arg).split("::")[0])
        if not candidate.is_absolute():
            candidate = Path(config.invocation_params.dir) / candidate
        try:
            if candidate.resolve() == path.resolve():
                return True
        except OSError:  # pragma: no cover
            continue
    return False


def pytest_collect_file(file_path: Path, parent):
    if file_path.suffix != ".toml":
        return None
    if file_path.parent.name != "scenarios" and not _named_on_command_line(parent.config,
                                                                           file_path):
        return None
    from vinjector.scenario.parse import MAX_FILE_BYTES

    try:
        # No more than a scenario may have: a larger file is collected and then refused.
        with file_path.open(encoding="utf-8", errors="replace") as fh:
            head = fh.read(MAX_FILE_BYTES + 1)
    except OSError:
        return None
    if not _SCENARIO_MARK.search(head):
        return None
    return ScenarioFile.from_parent(parent, path=file_path)


class ScenarioFailed(Exception):
    def __init__(self, report):
        super().__init__(report.name)
        self.report = report


class ScenarioFile(pytest.File):
    def collect(self):
        item = ScenarioItem.from_parent(self, name=self.path.stem)
        try:
            from vinjector.scenario import load_database, load_scenario

            scenario = load_scenario(self.path, db=load_database(
                self.config.getoption("scenario_dbc")))
        except Exception:  # noqa: BLE001 - reported when the item runs
            scenario = None
        if scenario is not None and _planned_seconds(scenario) > 10:
            item.add_marker(pytest.mark.slow)
        yield item


def _headline(report) -> str:
    """The first line (pytest's short summary): what failed first."""
    if report.error:
        return f"error: {report.error}"
    failed = [o for o in report.outcomes if not o.passed]
    first = failed[0]
    return (f"{len(failed)} of {len(report.outcomes)} expectations failed; first: step "
            f"{first.step}: {first.expectation}: expected {first.expected}, got {first.got}")


def _planned_seconds(scenario) -> float:
    from vinjector.scenario.parse import least_duration_s

    return sum(least_duration_s(step, scenario) for step in scenario.steps)


class ScenarioItem(pytest.Item):
    def runtest(self) -> None:
        from vinjector.scenario import load_database, load_scenario, run_scenario

        config = self.config
        db = load_database(config.getoption("scenario_dbc"))
        scenario = load_scenario(self.path, db=db)  # ScenarioError: mistakes, nothing sent
        report = run_scenario(scenario, db=db,
                              interface=config.getoption("scenario_interface"),
                              channel=config.getoption("scenario_channel"),
                              clock=config.getoption("scenario_clock"))
        self.user_properties.append(("expectations", len(report.outcomes)))
        self.user_properties.append(("failures", report.failures))
        if not report.passed:
            raise ScenarioFailed(report)

    def repr_failure(self, excinfo, style=None):
        from vinjector.scenario import ScenarioError, format_table

        if isinstance(excinfo.value, ScenarioFailed):
            report = excinfo.value.report
            return _headline(report) + "\n" + format_table(
                report, only_failures=len(report.outcomes) > 40)
        if isinstance(excinfo.value, ScenarioError):
            return "scenario file has mistakes (nothing was sent):\n" + str(excinfo.value)
        return super().repr_failure(excinfo)

    def reportinfo(self):
        return self.path, 0, f"scenario {self.name}"
