"""Parameters are data: every value has a unit in its name, a source and a range, is
documented, and round-trips through TOML."""

import re
from pathlib import Path

import pytest

from vinjector import InjectorParameters, default_parameters
from vinjector.physics.parameters import default_sources, parameter_info

UNIT_SUFFIXES = ("_v", "_ohm", "_per_k", "_c", "_h", "_n_per_a", "_kg", "_m", "_n_per_m",
                 "_n", "_n_s_per_m", "_m3", "_pa", "_deg", "_kg_per_m3", "_kg_per_m3_pa",
                 "_kg_per_m3_pa2", "_per_pa", "_coefficient", "_count", "_c1", "_c2", "_c3",
                 "_c4", "bulk_modulus_c1", "_a", "_s", "_fraction")
DOCS = Path(__file__).resolve().parents[2] / "docs" / "parameters.md"


def test_every_parameter_has_a_source_a_description_and_a_range():
    for name, info in parameter_info().items():
        assert info["source"].split(":")[0] in {"paper", "source", "literature", "prototype",
                                                 "numerics"}, name
        assert info["description"], name
        low, high = info["range"]
        assert low <= info["default"] <= high, name


def test_every_name_carries_its_unit():
    for name in parameter_info():
        assert name.endswith(UNIT_SUFFIXES), f"{name} has no unit suffix"


def test_every_parameter_is_documented():
    text = DOCS.read_text()
    documented = set(re.findall(r"^\| `([a-z0-9_]+)` \|", text, flags=re.M))
    assert documented == set(parameter_info()), (
        f"undocumented: {sorted(set(parameter_info()) - documented)}; "
        f"stale: {sorted(documented - set(parameter_info()))}")


def test_default_set_is_calibrated_and_says_so():
    sources = default_sources()
    calibrated = [n for n, s in sources.items() if s.startswith("calibrated")]
    assert set(calibrated) == {"nozzle_hole_diameter_m", "inlet_orifice_diameter_m",
                               "outlet_orifice_diameter_m", "armature_spring_preload_n"}
    assert default_parameters() != InjectorParameters()


def test_toml_round_trip(tmp_path):
    p = default_parameters().replace(coil_temperature_c=87.5)
    path = tmp_path / "p.toml"
    p.to_toml(path, sources={"coil_temperature_c": "test"})
    assert InjectorParameters.from_toml(path) == p


def test_partial_toml_keeps_the_rest(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[parameters]\ncoil_temperature_c = 90.0\n")
    p = InjectorParameters.from_toml(path, base=default_parameters())
    assert p.coil_temperature_c == 90.0
    assert p.nozzle_hole_diameter_m == default_parameters().nozzle_hole_diameter_m


def test_shipped_set_is_what_calibrate_finds():
    """The default set's calibrated values are reproduced by a fresh fit from the starting
    set (provenance: nobody edited the file by hand)."""
    from vinjector.physics.calibration import FREE_PARAMETERS, calibrate

    fit = calibrate(start=InjectorParameters())
    shipped = default_parameters()
    for name in FREE_PARAMETERS:
        assert fit.values[name] == pytest.approx(getattr(shipped, name), rel=1e-3)
    others = set(parameter_info()) - set(FREE_PARAMETERS)
    assert all(getattr(shipped, n) == getattr(InjectorParameters(), n) for n in others)


def test_parameters_doc_is_current():
    from vinjector.physics.parameters import parameters_markdown

    assert DOCS.read_text() == parameters_markdown(), (
        "docs/parameters.md is stale: regenerate it as its header says")


# --- the one parameter-file reader: each mistake with its line -------------------------


@pytest.mark.parametrize("text, words", [
    ('[parameters]\ncoil_temperature_c = 90.0\n[sources]\ncoil_temperature_c = 5\n',
     "p.toml:4: [sources] coil_temperature_c = 5 is not a string"),
    ('[sources]\ncoil_temperature_c = ["a"]\n',
     "p.toml:2: [sources] coil_temperature_c = ['a'] is not a string"),
    ('[meta]\nx = "y"\n\n[parameters]\ncoil_temperature_c = "hot"\n',
     "p.toml:5: parameter coil_temperature_c = 'hot' is not a number"),
    ('[parameters]\ncoil_temperature_c = 20.0\narmature_mass_kg = -1.0\n',
     "p.toml:3: parameter armature_mass_kg = -1 is outside the allowed range"),
    ('[parameters]\n\n\nnozzle_hole_diamter_m = 0.0002\n',
     "p.toml:4: [parameters] unknown parameter name 'nozzle_hole_diamter_m' (did you mean"),
    ('\npreset = "nope"\n', "p.toml:2: unknown injector preset 'nope'"),
])
def test_a_parameter_file_mistake_names_its_line(tmp_path, text, words):
    path = tmp_path / "p.toml"
    path.write_text(text)
    with pytest.raises(ValueError) as err:
        InjectorParameters.from_toml(path)
    assert words in str(err.value)


def test_a_rule_between_parameters_names_the_file(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[parameters]\nneedle_seat_diameter_m = 5e-3\nneedle_guide_diameter_m = 4e-3\n")
    with pytest.raises(ValueError, match=r"p\.toml: needle_seat_diameter_m = 0\.005 must be "
                       "smaller"):
        InjectorParameters.from_toml(path)


def test_string_sources_are_read(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text('[parameters]\ncoil_temperature_c = 90.0\n'
                    '[sources]\ncoil_temperature_c = "bench: hot coil"\n')
    assert InjectorParameters.from_toml(path).coil_temperature_c == 90.0


def test_one_loader_for_the_cli_and_the_device(tmp_path):
    """``--injector``/``--params`` of every command and the device's ``injector``/``params``
    are the same reader (``load_parameters``); only the default preset differs."""
    from vinjector.cli._common import load_params
    from vinjector.device import DEVICE_DEFAULT_INJECTOR
    from vinjector.device.injectors import base_parameters
    from vinjector.physics.parameters import load_parameters

    path = tmp_path / "p.toml"
    path.write_text("[parameters]\ncoil_temperature_c = 90.0\n")
    for injector in ("paper", "heavy-duty"):
        expected = InjectorParameters.preset(injector).replace(coil_temperature_c=90.0)
        assert load_parameters(path, injector) == expected
        assert load_params(str(path), injector) == expected
        assert base_parameters(str(path), injector) == expected
    assert load_params(None) == default_parameters() == load_parameters()
    assert base_parameters() == InjectorParameters.preset(DEVICE_DEFAULT_INJECTOR)
    assert DEVICE_DEFAULT_INJECTOR != "paper"
    path.write_text('preset = "heavy-duty"\n[parameters]\ncoil_temperature_c = 90.0\n')
    own = InjectorParameters.preset("heavy-duty").replace(coil_temperature_c=90.0)
    assert load_params(str(path)) == own == base_parameters(str(path))
    assert load_params(str(path), "heavy-duty") == own == base_parameters(str(path), "heavy-duty")
    # a file written over one preset, run as another: refused, not silently either one
    for load in (load_params, base_parameters):
        with pytest.raises(ValueError, match=r"p.toml:1: the file starts from preset = "
                           r"'heavy-duty', but the injector asked for is 'paper'"):
            load(str(path), "paper")
    path.write_text('[sources]\ncoil_temperature_c = 5\n')
    for load in (load_params, base_parameters):
        with pytest.raises(ValueError, match=r"p\.toml:2: \[sources\]"):
            load(str(path), None)
