"""Scenario runs in virtual time: one scenario, one seed, one sequence of events, on any
machine at any load; the wall clock still there when asked for; virtual time refused where
it cannot be."""

from __future__ import annotations

import multiprocessing
import os
import re
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from vinjector.cli import main
from vinjector.device.recorder import Recorder
from vinjector.scenario import load_database, parse_text, run_scenario

ROOT = Path(__file__).resolve().parents[2]
# What may differ between two virtual runs: the host's, not the run's (wall-clock start and
# stop, the process id, how deep the log writer's queue got).
HOST_FIELDS = {"start_time_ns", "start_time_utc", "stop_time_ns", "pid",
               "wall_clock_start_ns", "max_queue_depth"}


def _spin(stop_at: float) -> None:
    while time.monotonic() < stop_at:
        pass


def _log_contents(path: Path):
    with path.open("rb") as fh:
        reader = make_reader(fh)
        messages = sorted((channel.topic, message.log_time, message.publish_time,
                           bytes(message.data))
                          for _schema, channel, message in reader.iter_messages())
        metadata = {m.name: {k: v for k, v in m.metadata.items() if k not in HOST_FIELDS}
                    for m in reader.iter_metadata()}
    return messages, metadata


def _parse(text: str, **kwargs):
    scenario, mistakes = parse_text(textwrap.dedent(text), **kwargs)
    assert not mistakes, mistakes
    return scenario


def _run(directory: Path, scenario: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "vinjector", "scenario", "run", str(scenario), "--log",
         "run.mcap", "--junit", "run.xml", "--no-progress"],
        cwd=directory, capture_output=True, text=True, timeout=600)


def test_two_virtual_runs_are_identical_even_with_every_core_busy(tmp_path):
    scenario = ROOT / "scenarios" / "pilot-main.toml"
    first, second = tmp_path / "quiet", tmp_path / "busy"
    first.mkdir()
    second.mkdir()
    quiet = _run(first, scenario)
    assert quiet.returncode == 0, quiet.stdout + quiet.stderr
    ctx = multiprocessing.get_context("spawn")
    spinners = [ctx.Process(target=_spin, args=(time.monotonic() + 120,))
                for _ in range(os.cpu_count() or 2)]
    for p in spinners:
        p.start()
    try:
        busy = _run(second, scenario)
    finally:
        for p in spinners:
            p.terminate()
            p.join()
    assert busy.returncode == 0, busy.stdout + busy.stderr
    messages_a, meta_a = _log_contents(first / "run.mcap")
    messages_b, meta_b = _log_contents(second / "run.mcap")
    topics = {m[0] for m in messages_a}
    # commands, results, frames, shots and their recomputed traces all compared
    assert {"/can/rx", "/can/tx", "/device/status"} <= topics, topics
    assert any(t.endswith("/trace") for t in topics), topics
    assert len(messages_a) > 1000
    assert messages_a == messages_b
    assert meta_a == meta_b
    # log times are simulated time: the run starts at 0
    assert min(m[1] for m in messages_a) < 10**9
    junit = [re.sub(r' time="[^"]*"', "", (d / "run.xml").read_text()) for d in (first, second)]
    assert junit[0] == junit[1] and "testcase" in junit[0]
    # the summary line says what the run was
    assert "s of virtual time in" in quiet.stdout


WAITS = """\
    [scenario]
    name = "waits"

    [device]
    injectors = 1
    timing = "realtime"
    {clock}

    [[steps]]
    kind = "engine_state"
    RailPressure = "800bar"

    [[steps]]
    kind = "wait"
    duration = "60s"

    [[steps]]
    kind = "inject"
    label = "after a minute"
    Cylinder = 1
    PulseType = "MAIN"
    EnergizingTime = "700us"
    StartDelay = "2ms"
    expect = {{ deadline = "5ms", Status = "OK" }}

    [[steps]]
    kind = "expect_message"
    label = "exact in virtual time"
    clock = "virtual"
    message = "VINJ_Status2"
    within = "200ms"
    expect = {{ Overruns = 0 }}
"""


def test_a_minute_of_waiting_takes_no_minute_and_virtual_only_steps_run():
    scenario = _parse(WAITS.format(clock=""))
    t0 = time.perf_counter()
    report = run_scenario(scenario)
    wall = time.perf_counter() - t0
    assert report.passed, [o for o in report.outcomes if not o.passed]
    assert report.clock == "virtual"
    assert 60.0 <= report.duration_s < 61.0
    assert wall < 30.0            # the 60 s wait is simulated, not slept
    assert not any(o.skipped for o in report.outcomes)


def test_wall_clock_on_request_skips_the_virtual_only_steps():
    # the 5 ms deadline is for virtual time; on the wall clock of a loaded host it is noise
    scenario = _parse(WAITS.format(clock='clock = "wall"').replace('"60s"', '"10ms"')
                      .replace('deadline = "5ms"', 'deadline = "2s"'))
    report = run_scenario(scenario)
    assert report.passed and report.clock == "wall"
    skipped = [o for o in report.outcomes if o.skipped]
    assert len(skipped) == 1 and skipped[0].got == "skipped on the wall clock"


def test_virtual_time_with_an_external_device_or_a_real_bus_exits_2(capsys, tmp_path):
    external = tmp_path / "ext.toml"
    external.write_text('[scenario]\nname = "x"\n[device]\nmode = "external"\n'
                        '[[steps]]\nkind = "wait"\nduration = "1ms"\n')
    assert main(["scenario", "run", "--clock", "virtual", str(external)]) == 2
    assert "an external device runs on the wall clock" in capsys.readouterr().err
    inproc = ROOT / "scenarios" / "rail-sweep.toml"
    assert main(["scenario", "run", "--clock", "virtual", "--interface", "udp_multicast",
                 str(inproc)]) == 2
    assert "interface 'udp_multicast' runs on the wall clock" in capsys.readouterr().err


def test_clock_mistakes_are_named_with_their_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[scenario]\nname = "x"\n[device]\nclock = "virtaul"\n'
                   '[[steps]]\nkind = "wait"\nduration = "1ms"\nclock = "sometimes"\n')
    assert main(["scenario", "check", str(bad)]) != 0
    captured = capsys.readouterr()
    err = captured.err + captured.out
    assert "bad.toml:4: unknown clock 'virtaul'" in err and "virtual" in err
    assert "bad.toml:8: unknown clock 'sometimes'" in err


class _Metadata(Recorder):
    def __init__(self) -> None:
        self.metadata_records: dict[str, dict] = {}

    def metadata(self, name, data) -> None:
        self.metadata_records[name] = dict(data)


def test_the_in_process_device_checks_against_the_runner_s_dbc(tmp_path):
    """``scenario run --dbc my.dbc``: the device runs on my.dbc too (it used the packaged
    one while the ECU side used the user's)."""
    from vinjector.wire import default_dbc_path

    mine = tmp_path / "my.dbc"
    mine.write_bytes(Path(default_dbc_path()).read_bytes())
    db = load_database(mine)
    scenario = _parse(WAITS.format(clock="").replace('"60s"', '"1ms"'), db=db)
    recorder = _Metadata()
    report = run_scenario(scenario, db=db, recorder=recorder)
    assert report.passed
    assert recorder.metadata_records["vinjector.device"]["dbc"] == str(mine)


FLOOD = """\
    [scenario]
    name = "flood"

    [device]
    injectors = 4
    timing = "immediate"

    [[steps]]
    kind = "engine_state"
    RailPressure = "800bar"

    [[steps]]
    kind = "stream"
    label = "5000/s for 1 s"
    rate = 5000
    duration = "1s"
    cylinders = [1, 2, 3, 4]
    PulseType = "MAIN"
    EnergizingTime = "500us"
    expect = { Status = { one_of = ["OK", "OVERLOAD"] } }
"""


class _Results(Recorder):
    def __init__(self) -> None:
        self.results: list[tuple] = []

    def result(self, record) -> None:
        self.results.append((record["time_ns"], record["cylinder"], record["status"],
                             record["quantity_mg"], record["rx_time_ns"]))


def test_a_flood_gets_the_same_overload_answers_on_every_run():
    """5,000 commands/s against a device that serves one per 400 us (2,500/s): the queue
    grows by one command every 400 us until it holds its limit of 128 waiting (after
    128 x 0.4 ms = 51.2 ms), and from then on about every second command is answered
    OVERLOAD, at the same simulated instants on every run."""
    runs = []
    for _ in range(2):
        recorder = _Results()
        report = run_scenario(_parse(FLOOD), recorder=recorder)
        assert report.passed, [o for o in report.outcomes if not o.passed]
        runs.append(recorder.results)
    assert runs[0] == runs[1]
    statuses = [r[2] for r in runs[0]]
    assert len(statuses) == 5000
    overload = statuses.count("OVERLOAD")
    # served: 1 s of service at 2,500/s plus what the 100 ms queue still holds at the end
    assert 2500 - 50 <= statuses.count("OK") <= 2500 + 300 and overload > 2000
    start_ns = min(r[4] for r in runs[0])           # the stream's first command
    first_overload_ms = min(r[0] for r in runs[0] if r[2] == "OVERLOAD") / 1e6 - start_ns / 1e6
    assert 50.8 <= first_overload_ms <= 51.6, first_overload_ms
