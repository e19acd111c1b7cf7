"""SIGKILL in the middle of a run: what is older than ~1 s must be readable."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vinjector.log.reader import LogFile
from vinjector.log.validate import check_file

HERE = Path(__file__).parent


def _run_and_kill(path: Path, writer: str, *, whole_group: bool) -> int:
    env = dict(os.environ, PYTHONPATH=str(HERE) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, str(HERE / "crash_writer.py"), str(path), writer],
        stdout=subprocess.PIPE, env=env, start_new_session=True,
    )
    try:
        assert proc.stdout.readline().strip() == b"ready"
        time.sleep(2.0)
        killed_at = time.time_ns()
        if whole_group:
            os.killpg(proc.pid, signal.SIGKILL)  # the writer process dies too
        else:
            proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    return killed_at


def _check_recovered(path: Path, killed_at: int) -> LogFile:
    log = LogFile(path)
    commands = [m.data for m in log.messages("/injector/1/command")]
    assert commands, "nothing recovered"
    ns = [c["n"] for c in commands]
    assert ns == list(range(len(ns))), "recovered commands are not a gap-free prefix"
    newest = commands[-1]["t_ns"]
    assert killed_at - newest < 1.0e9, f"lost {(killed_at - newest) / 1e9:.2f} s before the kill"
    shots = list(log.messages("/injector/1/shot"))
    traces = list(log.messages("/injector/1/trace"))
    assert shots and len(traces) >= len(shots) - 1
    assert log.metadata["run"] == {"test": "crash"}
    return log


@pytest.mark.parametrize("writer", ["thread", "process"])
def test_sigkill_everything_leaves_readable_file(tmp_path, writer):
    path = tmp_path / "killed.mcap"
    killed_at = _run_and_kill(path, writer, whole_group=True)
    log = _check_recovered(path, killed_at)
    assert not log.complete and log.truncated
    assert not check_file(path).summary_present


def test_sigkill_device_process_writer_finishes_file(tmp_path):
    """Only the recording process dies: the writer process finishes the file properly."""
    path = tmp_path / "killed.mcap"
    killed_at = _run_and_kill(path, "process", whole_group=False)
    deadline = time.time() + 10
    while time.time() < deadline and not LogFile(path).complete:
        time.sleep(0.05)
    log = _check_recovered(path, killed_at)
    assert log.complete
    check = check_file(path)
    assert check.ok, check.describe()
    assert log.metadata["vinjector.log.stats"]["parent_lost"] == "true"
