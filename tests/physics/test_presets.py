"""Named injector presets: the registry, files that start from a preset, the CLI."""

import json

import pytest

from vinjector.cli import main
from vinjector.physics import InjectorParameters, default_parameters
from vinjector.physics.presets import preset_info, preset_names, preset_sources


def test_paper_preset_is_the_physics_default():
    assert "paper" in preset_names()
    assert preset_names()[0] == "paper"
    assert InjectorParameters.preset("paper") == default_parameters()


def test_every_preset_is_complete_and_sourced():
    for name in preset_names():
        params = InjectorParameters.preset(name)
        params.validate()
        info = preset_info(name)
        assert info.name == name
        low, high = info.rail_pressure_range_bar
        assert 10 <= low < high <= 2000
        sources = preset_sources(name)
        assert all(sources[k].strip() for k in params.to_dict())


def test_unknown_preset_names_the_presets():
    with pytest.raises(ValueError, match=r"unknown injector preset 'nope'.*paper"):
        InjectorParameters.preset("nope")


def test_a_file_may_start_from_a_preset(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text('preset = "paper"\n[parameters]\nnozzle_hole_count = 7\n')
    params = InjectorParameters.from_toml(path, base=InjectorParameters())
    assert params == InjectorParameters.preset("paper").replace(nozzle_hole_count=7.0)


@pytest.mark.parametrize("text, words", [
    ('preset = "nope"\n', "unknown injector preset 'nope'"),
    ("preset = 5\n", "preset = 5 is not a preset name"),
    ("parameters = 5\n", "parameters = 5 is not a table"),
    ("sources = 5\n", "sources = 5 is not a table"),
])
def test_bad_preset_lines_are_refused(tmp_path, text, words):
    path = tmp_path / "p.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=words):
        InjectorParameters.from_toml(path)


def test_injectors_command(capsys):
    assert main(["injectors", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [p["name"] for p in listed] == preset_names()
    assert main(["injectors"]) == 0
    assert "paper" in capsys.readouterr().out


def test_unknown_injector_option_is_one_line(capsys):
    assert main(["shot", "--et", "1ms", "--rail", "800bar", "--injector", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the presets are: paper" in err
