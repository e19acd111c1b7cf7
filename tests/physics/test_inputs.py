"""Bad input gets a clear error naming the value and the allowed range."""

import math

import pytest

from vinjector import InjectorParameters, simulate_shot


@pytest.mark.parametrize("et", [-1e-3, math.nan, math.inf, 25e-3])
def test_bad_energizing_time(et):
    with pytest.raises(ValueError, match=r"energizing_time_s = .* outside the model's range \[0, 0.02\] s"):
        simulate_shot(et, 500e5)


@pytest.mark.parametrize("rail", [0.0, 5e5, 2500e5, math.nan])
def test_rail_pressure_outside_the_model(rail):
    with pytest.raises(ValueError, match=r"rail_pressure_pa = .* \[1e\+06, 2e\+08\] Pa"):
        simulate_shot(1e-3, rail)


def test_non_number():
    with pytest.raises(ValueError, match="energizing_time_s = 'five' is not a number"):
        simulate_shot("five", 500e5)


def test_unknown_solver():
    with pytest.raises(ValueError, match="solver = 'rk4' is not one of fast, reference"):
        simulate_shot(1e-3, 500e5, solver="rk4")


def test_unknown_parameter_in_toml(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[parameters]\nnozzle_hole_diamter_m = 0.0002\n")
    with pytest.raises(ValueError, match="unknown parameter name 'nozzle_hole_diamter_m' "
                       r"\(did you mean 'nozzle_hole_diameter_m'\?\)"):
        InjectorParameters.from_toml(f)


def test_parameter_out_of_range_in_toml(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[parameters]\narmature_mass_kg = -1.0\n")
    with pytest.raises(ValueError, match=r"armature_mass_kg = -1 is outside the allowed range"):
        InjectorParameters.from_toml(f)


def test_unknown_table_and_bad_toml(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[params]\nx = 1\n")
    with pytest.raises(ValueError, match=r"unknown table\(s\) params"):
        InjectorParameters.from_toml(f)
    f.write_text("[parameters\n")
    with pytest.raises(ValueError, match="not valid TOML"):
        InjectorParameters.from_toml(f)


def test_sample_interval_checked():
    with pytest.raises(ValueError, match="sample_interval_s"):
        simulate_shot(1e-3, 500e5, sample_interval_s=0.0)
