"""`vinjector map`'s default grid: the range of use of what it maps."""

from __future__ import annotations

import pytest

from vinjector.cli import main
from vinjector.cli.map import file_ranges, range_grid
from vinjector.physics import InjectorParameters
from vinjector.physics.parameters import read_parameter_file
from vinjector.units import parse_duration_s, parse_pressure_pa, parse_range


def _fitted(tmp_path, et_range_us, rail_range_bar):
    """A complete parameter set with its range of use, as `calibrate --map` writes one."""
    path = tmp_path / "fitted.toml"
    InjectorParameters.preset("passenger-car").to_toml(
        path, injector={"name": "fitted-x", "description": "fitted",
                        "energizing_time_range_us": list(et_range_us),
                        "rail_pressure_range_bar": list(rail_range_bar)})
    return path


def test_range_grid_covers_the_range():
    et, rail = range_grid((150.0, 2500.0), (300.0, 1800.0), measured=True)
    ets, rails = parse_range(et, parse_duration_s), parse_range(rail, parse_pressure_pa)
    assert ets[0] == pytest.approx(150e-6) and ets[-1] == pytest.approx(2500e-6)
    assert 20 <= len(ets) <= 61
    assert rails[0] == pytest.approx(300e5) and rails[-1] == pytest.approx(1800e5)
    assert 4 <= len(rails) <= 9


def test_map_of_a_fitted_file_runs_on_its_maps_range(tmp_path, capsys):
    """A file from `calibrate --map` has no preset line; its grid was the paper's 4-10 ms
    one, outside where the map it was fitted to lies."""
    path = _fitted(tmp_path, (200, 1200), (400, 1600))
    assert file_ranges(read_parameter_file(path)) == ((200.0, 1200.0), (400.0, 1600.0))
    out = tmp_path / "m.csv"
    code = main(["map", "--params", str(path), "--et", "500us:500us:1us", "--out", str(out),
                 "--workers", "1"])
    assert code == 0, capsys.readouterr().err
    rails_bar = [float(r.split(",")[0]) for r in out.read_text().splitlines()[1:]]
    expected = parse_range(range_grid((200, 1200), (400, 1600), measured=True)[1],
                           parse_pressure_pa) / 1e5
    assert rails_bar == pytest.approx(list(expected))
    assert rails_bar[-1] == pytest.approx(1600.0)


def test_no_range_in_the_file_is_none(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[parameters]\nnozzle_hole_count = 7\n")
    assert file_ranges(read_parameter_file(path)) is None


@pytest.mark.parametrize("value", ["[100]", "[500, 100]", '"wide"', "[0, 100]", "[true, 5]"])
def test_a_bad_range_is_refused_with_its_line(tmp_path, capsys, value):
    path = tmp_path / "p.toml"
    path.write_text('[injector]\nname = "x"\nrail_pressure_range_bar = [300, 1800]\n'
                    f"energizing_time_range_us = {value}\n")
    code = main(["map", "--params", str(path), "--out", str(tmp_path / "m.csv")])
    err = capsys.readouterr().err
    assert code == 2
    assert "p.toml:4: [injector] energizing_time_range_us" in err
    assert "expected [low, high]" in err


def test_a_measured_range_has_both_ends_on_the_grid():
    et, rail = range_grid((173.0, 2291.0), (333.0, 1777.0), measured=True)
    ets, rails = parse_range(et, parse_duration_s), parse_range(rail, parse_pressure_pa)
    assert (ets[0], ets[-1]) == pytest.approx((173e-6, 2291e-6))
    assert (rails[0], rails[-1]) == pytest.approx((333e5, 1777e5))
    assert len(ets) <= 61 and len(rails) <= 9
