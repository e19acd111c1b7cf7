"""Exit statuses that are not about the input: the reader of our output going away."""

from __future__ import annotations

import subprocess
import sys


def _run_with_stdout_closed(*argv: str) -> subprocess.CompletedProcess:
    proc = subprocess.Popen([sys.executable, "-m", "vinjector", *argv],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # before the command has printed anything: it starts in ~1 s
    err = proc.stderr.read()
    proc.wait(60)
    return subprocess.CompletedProcess(proc.args, proc.returncode, b"", err)


def test_closed_stdout_is_141_and_silent():
    done = _run_with_stdout_closed("shot", "--et", "500us", "--rail", "1000bar")
    assert done.returncode == 141
    assert done.stderr == b""


def test_closed_stdout_does_not_hide_bad_input():
    done = _run_with_stdout_closed("shot", "--et", "-5us", "--rail", "1000bar")
    assert done.returncode == 2
    assert b"error" in done.stderr
