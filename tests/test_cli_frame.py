"""The command-line frame: every subcommand registered, usage errors in one line."""

import subprocess
import sys

from vinjector.cli import SUBCOMMANDS, build_parser


def test_every_subcommand_is_registered():
    choices = build_parser()._subparsers._group_actions[0].choices
    assert set(SUBCOMMANDS) <= set(choices)


def test_a_type_function_s_own_words_reach_the_user():
    proc = subprocess.run([sys.executable, "-m", "vinjector", "serve", "--tolerance", "abc"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "vinjector serve: error: argument --tolerance: fraction 'abc' is not a number or a "
        "percentage like '2%' (see vinjector serve --help)"]
