"""Named injector presets: the registry, files that start from a preset, the CLI."""

import json

import pytest

from vinjector.cli import main
from vinjector.physics import InjectorParameters, default_parameters
from vinjector.physics.parameters import preset_sources
from vinjector.physics.presets import preset_info, preset_names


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
    out = capsys.readouterr().out
    assert "paper" in out
    # the table says what validates each preset, as the README's table does
    rows = {line.split()[0]: line for line in out.splitlines()[2:]}
    assert "measured" in rows["paper"]
    assert "plausible, not validated" in rows["passenger-car"]


def test_unknown_injector_option_is_one_line(capsys):
    assert main(["shot", "--et", "1ms", "--rail", "800bar", "--injector", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the presets are: paper" in err


def test_every_preset_value_says_what_kind_of_source_it_has():
    kinds = {"paper", "source", "literature", "prototype", "calibrated", "numerics", "typical",
             "fitted"}
    for name in preset_names():
        for parameter, source in preset_sources(name).items():
            assert source.split(":")[0] in kinds, (name, parameter, source)


def test_modern_presets_are_of_their_class():
    """issue 10: CRI2 class (peak-and-hold, 0.03-0.06 mm stroke, 6-8 holes, to 2000 bar) and
    CRIN3 class (larger nozzle and control valve)."""
    car, truck = InjectorParameters.preset("passenger-car"), InjectorParameters.preset("heavy-duty")
    for p in (car, truck):
        assert p.drive_peak_current_a > 0
        assert 0.03e-3 <= p.armature_stroke_m <= 0.06e-3
        assert p.valve_curtain_flow_coefficient > 0
    assert 6 <= car.nozzle_hole_count <= 8
    assert preset_info("passenger-car").rail_pressure_range_bar[1] == 2000
    assert truck.nozzle_hole_count * truck.nozzle_hole_diameter_m ** 2 > \
        1.5 * car.nozzle_hole_count * car.nozzle_hole_diameter_m ** 2
    assert truck.outlet_orifice_diameter_m > car.outlet_orifice_diameter_m
    assert truck.valve_seat_diameter_m > car.valve_seat_diameter_m


@pytest.mark.parametrize("name", ["passenger-car", "heavy-duty"])
def test_hold_current_keeps_a_fleet_injector_open(name):
    # A production fleet scatters preload and force constant by a few sigma; the hold phase
    # must keep such an injector's armature up (a drop ends injection mid-pulse).
    from vinjector import simulate_shot

    nominal = InjectorParameters.preset(name)
    weak = nominal.replace(
        armature_spring_preload_n=nominal.armature_spring_preload_n * 1.10,
        force_constant_n_per_a=nominal.force_constant_n_per_a * 0.95)
    full = simulate_shot(2e-3, 1500e5, nominal).quantity_mg
    assert simulate_shot(2e-3, 1500e5, weak).quantity_mg > 0.95 * full


def test_the_drive_each_preset_describes_is_its_parameters():
    """What `vinjector injectors`, docs/parameters.md and the preset map plots say of a
    preset's drive is what it runs (a hold current raised in the parameters and not in the
    description had them say 12 A where 13 A was held)."""
    import re

    for name in preset_names():
        p, drive = InjectorParameters.preset(name), preset_info(name).drive
        if p.drive_peak_current_a == 0:
            assert drive == f"square {p.supply_voltage_v:g} V", (name, drive)
            continue
        m = re.fullmatch(r"peak-and-hold: (\S+) V boost to (\S+) A, peak until (\S+) ms, "
                         r"(\S+) A hold, (\S+) V clamp", drive)
        assert m, (name, drive)
        assert [float(v) for v in m.groups()] == pytest.approx(
            [p.drive_boost_voltage_v, p.drive_peak_current_a, p.drive_peak_time_s * 1e3,
             p.drive_hold_current_a, p.drive_clamp_voltage_v]), (name, drive)
