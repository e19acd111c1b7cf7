"""The CLI's choice lists come from their owners, and building the parser imports none of
them (``vinjector --help`` and every command start without the physics or the device)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from vinjector.cli import build_parser, main
from vinjector.cli._common import (SIMULATION_CHOICES, SOLVER_CHOICES, TIMING_CHOICES,
                                   OwnerChoices)

OWNERS = [(SOLVER_CHOICES, "vinjector.physics.solvers", "SOLVERS"),
          (TIMING_CHOICES, "vinjector.device", "TIMINGS"),
          (SIMULATION_CHOICES, "vinjector.device.simulation", "BACKENDS")]


@pytest.mark.parametrize("choices, module, name", OWNERS)
def test_the_choices_are_the_owners(choices, module, name):
    import importlib

    assert tuple(choices) == tuple(getattr(importlib.import_module(module), name))
    assert len(choices) >= 2 and all(c in choices for c in choices)


def _option(command: str, flag: str):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    return next(a for a in sub._actions if flag in a.option_strings)


@pytest.mark.parametrize("command, flag, choices", [
    ("shot", "--solver", SOLVER_CHOICES), ("validate", "--solver", SOLVER_CHOICES),
    ("serve", "--timing", TIMING_CHOICES), ("serve", "--simulation", SIMULATION_CHOICES)])
def test_each_option_uses_its_owners_list_and_a_default_from_it(command, flag, choices):
    action = _option(command, flag)
    assert action.choices is choices
    assert action.default in choices


def test_a_value_outside_the_owners_list_is_refused_naming_it(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["shot", "--et", "1ms", "--rail", "500bar", "--solver", "rk4"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'rk4' (choose from 'fast', 'reference')" in err


def test_help_lists_the_choices_and_the_default_presets(capsys):
    from vinjector.device import DEVICE_DEFAULT_INJECTOR
    from vinjector.physics.parameters import DEFAULT_PRESET

    for argv, listed, preset in ((["shot", "--help"], SOLVER_CHOICES, DEFAULT_PRESET),
                                 (["serve", "--help"], TIMING_CHOICES,
                                  DEVICE_DEFAULT_INJECTOR)):
        with pytest.raises(SystemExit):
            main(argv)
        text = " ".join(capsys.readouterr().out.split())
        assert all(c in text for c in listed), text
        assert f"default: {preset}" in text


def test_building_the_parser_imports_no_owner():
    code = ("import sys; from vinjector.cli import build_parser; build_parser(); "
            "print(sorted(m for m in ('vinjector.physics', 'vinjector.device.device', "
            "'vinjector.device.simulation', 'numba', 'can') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"


def test_owner_choices_load_once():
    choices = OwnerChoices("vinjector.physics.solvers", "SOLVERS")
    assert choices._choices is None
    assert "fast" in choices and "rk4" not in choices
    first = choices.choices
    assert choices.choices is first and list(choices) == list(first) and choices[0] == first[0]
