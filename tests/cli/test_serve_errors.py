"""``vinjector serve`` refusing a bus in one line, in a process of its own.

The corpus (test_broken_inputs.py) runs ``serve`` in-process, where pytest's log capture
hides what python-can logs; and its 500 MB address-space cap is below what numba and scipy
reserve. Here ``serve`` runs as users run it, so a warning python-can logs on its way out
(its half-made bus "was not properly shut down") would show as a second line.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

CASES = {
    "option-of-the-wrong-type": (["--interface", "udp_multicast", "--channel", "239.74.163.2",
                                  "--bus-option", "hop_limit=x"],
                                 "cannot open CAN interface 'udp_multicast' channel "
                                 "'239.74.163.2': "),
    "unknown-host": (["--interface", "udp_multicast", "--channel", "no-such-host.invalid"],
                     "cannot open CAN interface 'udp_multicast' channel "
                     "'no-such-host.invalid': "),
    "port-out-of-range": (["--interface", "udp_multicast", "--channel", "239.74.163.2",
                           "--bus-option", "port=99999"],
                          "cannot open CAN interface 'udp_multicast' channel "
                          "'239.74.163.2': Port config must be inside 0-65535"),
}


@pytest.mark.parametrize("argv, words", CASES.values(), ids=list(CASES))
def test_a_bus_that_will_not_open_is_one_line_and_exit_2(tmp_path, argv, words):
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env["VINJECTOR_TRACEBACK"] = "1"  # a bug shows its traceback (and fails the test)
    proc = subprocess.run([sys.executable, "-m", "vinjector", "serve", *argv, "--duration",
                           "1s"], cwd=tmp_path, capture_output=True, text=True, env=env,
                          timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("vinjector serve: error: ") and words in lines[0], lines[0]
