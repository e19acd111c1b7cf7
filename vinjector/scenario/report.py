"""What a scenario run found: one outcome per expectation, the summary table, JUnit XML."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Outcome:
    """One expectation checked: the row of the summary table, one JUnit testcase."""

    step: str  # "3 inject 4 ms"
    expectation: str  # "Quantity", "reply within 50 ms", "all answered"
    expected: str
    got: str
    passed: bool
    line: int | None = None
    detail: str = ""  # longer text for a failure (which result, which value)
    time_s: float = 0.0
    skipped: bool = False  # a step marked ``only_on`` other interfaces: not run here


@dataclass
class ScenarioReport:
    name: str
    path: str
    outcomes: list[Outcome] = field(default_factory=list)
    error: str | None = None  # the run could not finish (device did not start, ...)
    duration_s: float = 0.0
    wall_duration_s: float = 0.0
    clock: str = "wall"
    commands_sent: int = 0
    results_received: int = 0

    @property
    def passed(self) -> bool:
        return self.error is None and all(o.passed for o in self.outcomes)

    @property
    def failures(self) -> int:
        return sum(not o.passed for o in self.outcomes)


def _clip(text: str, width: int) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= width else text[: width - 1] + "…"


def format_table(report: ScenarioReport, only_failures: bool = False, width: int = 34) -> str:
    """The summary table: step, expectation, expected, got, pass/fail."""
    header = ("step", "expectation", "expected", "got", "result")
    rows = []
    for o in report.outcomes:
        if only_failures and o.passed:
            continue
        rows.append((
            _clip(o.step, 28),
            _clip(o.expectation, 36),
            _clip(o.expected, width),
            _clip(o.got, width),
            "skipped" if o.skipped else "pass" if o.passed else "FAIL",
        ))
    if only_failures and not rows:
        return _summary(report)
    widths = [max([len(h)] + [len(r[i]) for r in rows]) for i, h in enumerate(header)]
    line = "  ".join("-" * w for w in widths)
    out = [
        "  ".join(h.ljust(w) for h, w in zip(header, widths)),
        line,
    ]
    out += ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    return "\n".join(out) + "\n" + _summary(report)


def _summary(report: ScenarioReport) -> str:
    skipped = sum(o.skipped for o in report.outcomes)
    total = len(report.outcomes) - skipped
    verdict = "PASSED" if report.passed else "FAILED"
    summary = (f"{report.name}: {verdict} — {total - report.failures}/{total} expectations hold"
               + (f" ({skipped} step{'s' if skipped > 1 else ''} skipped on this bus or clock)"
                  if skipped else "")
               + f", {report.commands_sent} commands, {report.results_received} results, "
               f"{report.duration_s:.1f} s" + (
                   f" of virtual time in {report.wall_duration_s:.1f} s"
                   if report.clock == "virtual" else ""))
    if report.error:
        summary += f"\n{report.name}: ERROR: {report.error}"
    failed = [o for o in report.outcomes if not o.passed and o.detail]
    details = [f"  step {o.step} (line {o.line}): {o.expectation}: {o.detail}" for o in failed]
    return "\n".join([summary] + details[:20])


def write_junit(reports: list[ScenarioReport], path: str | Path) -> None:
    """JUnit XML: a testsuite per scenario, a testcase per expectation."""
    root = ET.Element("testsuites", name="vinjector scenarios")
    totals = {"tests": 0, "failures": 0, "errors": 0}
    total_time = 0.0
    for rep in reports:
        tests = len(rep.outcomes) + (1 if rep.error else 0)
        suite = ET.SubElement(root, "testsuite", name=rep.name, tests=str(tests),
                              failures=str(rep.failures), errors=str(1 if rep.error else 0),
                              skipped=str(sum(o.skipped for o in rep.outcomes)),
                              time=f"{rep.duration_s:.3f}", file=str(rep.path))
        totals["tests"] += tests
        totals["failures"] += rep.failures
        totals["errors"] += 1 if rep.error else 0
        total_time += rep.duration_s
        for o in rep.outcomes:
            attrs = {"classname": f"scenario.{rep.name}", "name": f"{o.step}: {o.expectation}",
                     "time": f"{o.time_s:.3f}", "file": str(rep.path)}
            if o.line:
                attrs["line"] = str(o.line)
            case = ET.SubElement(suite, "testcase", attrs)
            if o.skipped:
                ET.SubElement(case, "skipped", message=o.got)
            elif not o.passed:
                fail = ET.SubElement(case, "failure", type="ExpectationFailed",
                                     message=f"expected {o.expected}, got {o.got}")
                fail.text = o.detail or f"expected {o.expected}, got {o.got}"
            else:
                props = ET.SubElement(case, "properties")
                ET.SubElement(props, "property", name="expected", value=o.expected)
                ET.SubElement(props, "property", name="got", value=o.got)
        if rep.error:
            case = ET.SubElement(suite, "testcase", classname=f"scenario.{rep.name}",
                                 name="run", time="0", file=str(rep.path))
            err = ET.SubElement(case, "error", type="ScenarioError", message=rep.error)
            err.text = rep.error
    for k, v in totals.items():
        root.set(k, str(v))
    root.set("time", f"{total_time:.3f}")
    ET.indent(root)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(str(path), encoding="utf-8", xml_declaration=True)
