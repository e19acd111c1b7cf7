"""Calibration to a map: the inverted characteristic against the forward model, fit
recovery, determinism, the default free parameters, and the two commands."""

import json

import numpy as np
import pytest

from vinjector import InjectorParameters, simulate_shot
from vinjector.cli import main
from vinjector.physics import map_fit
from vinjector.physics.map_fit import (MapRow, default_free_parameters, fit_map, map_report,
                                       model_ecu_table, model_map, read_map_csv,
                                       write_map_csv)
from vinjector.physics.presets import preset_info

# The presets the fit-recovery test starts from, each with an ECU table of its pilots to
# its mains; switching or adding one is all the test needs.
RECOVERY_CASES = {
    "passenger-car": (1.0, 3.0, 10.0, 30.0, 60.0),
    "heavy-duty": (2.0, 5.0, 20.0, 60.0, 150.0),
}
RECOVERY_MOVES = (1.15, 0.85, 1.12, 0.88)      # four free parameters moved by 12-15 %


def recovery_rails_bar(name):
    low, high = preset_info(name).rail_pressure_range_bar
    return list(np.linspace(max(low, 400.0), min(high, 1600.0), 4))


def moved(params, names, factors):
    return params.replace(**{n: getattr(params, n) * f for n, f in zip(names, factors)})


@pytest.fixture(scope="module", params=sorted(RECOVERY_CASES))
def recovery(request):
    """A map from the preset with four of its default free parameters moved, fitted back
    from the unmoved preset with all its default free parameters."""
    name = request.param
    start = InjectorParameters.preset(name)
    free = default_free_parameters(start)
    truth = moved(start, free[:4], RECOVERY_MOVES)
    rows = model_ecu_table(truth, recovery_rails_bar(name), RECOVERY_CASES[name], workers=2)
    fit = fit_map(rows, start, workers=2)
    return start, truth, free, rows, fit


def test_fit_recovers_moved_parameters(recovery):
    start, truth, free, rows, fit = recovery
    assert len(rows) == 20        # the table is there: the model reaches its quantities
    assert fit.free == free and len(free) > 4
    assert fit.rms_quantity_error_pct <= 1.0
    assert fit.report.summary()["rms_quantity_error_pct"] <= 1.0
    for name in free[:4]:
        assert getattr(start, name) != pytest.approx(getattr(truth, name), rel=0.09)
    for name in free:
        assert fit.values[name] == pytest.approx(getattr(truth, name), rel=0.02), name
    assert not fit.at_bound
    # a table with pilots below 2 mg is also fitted from a fit to its body
    assert fit.stages == (2 if min(r.quantity_mg for r in rows) < map_fit.ONSET_QUANTITY_MG
                          else 1)


@pytest.mark.slow
def test_bench_map_with_its_onset_is_fitted_back():
    """A bench map (16 x 20, as benchmarks/bench_map_fit.py) whose rows start just before
    the first 0.1 mg: fitted directly, the onset traps the fit (3.9 % RMS, measured); the
    second start, from a fit to the rows of 2 mg or more, recovers the moved parameters."""
    start = InjectorParameters.preset("passenger-car")
    free = default_free_parameters(start)
    truth = moved(start, free[:4], RECOVERY_MOVES)
    rails = np.linspace(300.0, 1800.0, 16)
    first_us = min(r.energizing_time_us for r in model_ecu_table(truth, [rails[-1]], [0.1]))
    rows = model_map(truth, rails, np.geomspace(0.95 * first_us, 3000.0, 20), workers=2)
    fit = fit_map(rows, start, workers=2, report=False)
    assert fit.stages == 2
    assert fit.rms_quantity_error_pct <= 1.0
    for name in free:
        assert fit.values[name] == pytest.approx(getattr(truth, name), rel=0.02), name


def test_fitted_report_judges_the_map_as_an_ecu_does(recovery):
    _, _, _, rows, fit = recovery
    summary = fit.report.summary()
    assert summary["rows_with_energizing_time"] == len(rows)
    assert summary["median_abs_energizing_time_error_pct"] <= 1.0
    # and the unmoved start is visibly worse on the same map
    before = map_report(rows, fit.start, workers=2).summary()
    assert before["rms_quantity_error_pct"] > 10 * summary["rms_quantity_error_pct"]


def test_inverse_against_the_forward_model():
    params = InjectorParameters.preset("paper")
    rails = [500.0, 1400.0]
    quantities = [0.5, 2.0, 15.0, 50.0]
    table = model_ecu_table(params, rails, quantities, workers=1)
    assert len(table) == len(rails) * len(quantities)
    for row in table:
        q = simulate_shot(row.energizing_time_us * 1e-6, row.rail_pressure_bar * 1e5,
                          params).quantity_mg
        assert q == pytest.approx(row.quantity_mg, abs=0.01), row
        # the first crossing: a microsecond earlier gives less
        earlier = simulate_shot((row.energizing_time_us - 1.0) * 1e-6,
                                row.rail_pressure_bar * 1e5, params).quantity_mg
        assert earlier < row.quantity_mg
    # the report inverts the same rows to the same energizing times, and gets the quantity
    report = map_report(table, params, workers=1)
    for r in report.rows:
        assert r.model_energizing_time_us == pytest.approx(r.row.energizing_time_us, abs=0.01)
        assert abs(r.quantity_error_pct) < 0.1
    for p in report.pressures:
        first = p.model_min_energizing_time_us
        q_first = simulate_shot(first * 1e-6, p.rail_pressure_bar * 1e5, params).quantity_mg
        assert q_first == pytest.approx(map_fit.MIN_QUANTITY_MG, abs=1e-3)
        assert simulate_shot((first - 2.0) * 1e-6, p.rail_pressure_bar * 1e5,
                             params).quantity_mg < map_fit.MIN_QUANTITY_MG


def test_report_rows_without_fuel_and_beyond_reach():
    params = InjectorParameters.preset("paper")
    rows = [MapRow(800.0, 100.0, 0.0, 2), MapRow(800.0, 1000.0, 35.0, 3),
            MapRow(800.0, 2000.0, 4000.0, 4)]
    report = map_report(rows, params, workers=1)
    none, main_row, huge = report.rows
    assert none.model_energizing_time_us is None and none.quantity_error_pct == 0.0
    assert main_row.model_energizing_time_us is not None
    assert huge.model_energizing_time_us is None        # more than 20 ms delivers
    assert report.summary()["unreached_rows"] == 1
    assert report.row_ok(none, 5.0) and not report.row_ok(huge, 5.0)
    (p,) = report.pressures
    assert p.map_min_method == "interpolated"
    assert 100.0 < p.map_min_energizing_time_us < 1000.0


def test_deterministic_across_workers():
    start = InjectorParameters.preset("paper")
    free = ("nozzle_hole_diameter_m", "armature_spring_preload_n")
    truth = moved(start, free, (1.1, 0.9))
    rows = model_map(truth, [700.0, 1300.0], [500.0, 700.0, 1500.0], workers=1)
    assert rows == model_map(truth, [700.0, 1300.0], [500.0, 700.0, 1500.0], workers=2)
    one = fit_map(rows, start, free, workers=1, report=False)
    two = fit_map(rows, start, free, workers=2, report=False)
    assert one.values == two.values and one.evaluations == two.evaluations


def test_default_free_parameters_follow_the_valve_and_the_stroke():
    paper = InjectorParameters.preset("paper")
    assert default_free_parameters(paper) == map_fit.BASE_FREE_PARAMETERS
    # no drive current, square pulse or peak-and-hold
    peak = paper.replace(drive_peak_current_a=19.0)
    assert default_free_parameters(peak) == map_fit.BASE_FREE_PARAMETERS
    # a curtain-limited ball valve: the seat instead of the orifice; a short stroke: the
    # control-chamber volume
    for name in ("passenger-car", "heavy-duty"):
        params = InjectorParameters.preset(name)
        assert map_fit.curtain_limited(params)
        free = default_free_parameters(params)
        assert "valve_seat_diameter_m" in free and "outlet_orifice_diameter_m" not in free
        assert "chamber_dead_volume_m3" in free
        assert not any(n.startswith("drive_") for n in free)
    # the same valve with an orifice well below the curtain: the orifice limits
    car = InjectorParameters.preset("passenger-car")
    narrow = car.replace(outlet_orifice_diameter_m=0.8 * car.outlet_orifice_diameter_m)
    assert not map_fit.curtain_limited(narrow)
    assert "outlet_orifice_diameter_m" in default_free_parameters(narrow)


def test_identifiability_sees_the_passage_that_limits():
    """On the heavy-duty valve the curtain limits over the whole stroke: a map does not see
    the outlet orifice at all; the default free set is told apart."""
    params = InjectorParameters.preset("heavy-duty")
    rows = model_ecu_table(params, recovery_rails_bar("heavy-duty"), RECOVERY_CASES["heavy-duty"],
                           workers=2)
    names = default_free_parameters(params) + ("outlet_orifice_diameter_m",)
    ident = map_fit.identifiability(rows, params, names, workers=2)
    sens = dict(zip(ident.names, ident.sensitivity))
    assert sens["outlet_orifice_diameter_m"] < 1e-3 * sens["valve_seat_diameter_m"]  # noise
    assert sens["valve_seat_diameter_m"] > 1.0
    default = map_fit.identifiability(rows, params, default_free_parameters(params), workers=2)
    assert default.singular_value_ratio > 5e-3                  # measured 0.0105
    assert default.max_abs_correlation() < 0.99                 # measured 0.979
    assert set(default.to_dict()) >= {"sensitivity", "correlation", "singular_value_ratio"}


def test_bounds_come_from_the_range_and_the_start():
    p = InjectorParameters.preset("paper")
    low, high = map_fit.parameter_bounds(p, "nozzle_hole_diameter_m")
    assert (low, high) == pytest.approx((0.5 * p.nozzle_hole_diameter_m,
                                         2.0 * p.nozzle_hole_diameter_m))
    # a start of 0 keeps the parameter's whole range
    assert map_fit.parameter_bounds(p, "drive_peak_current_a") == (0.0, 100.0)
    # the range wins over the factor
    q = p.replace(inlet_flow_coefficient=0.8)
    assert map_fit.parameter_bounds(q, "inlet_flow_coefficient")[1] == 1.0


def test_write_and_read_back(tmp_path):
    rows = model_map(InjectorParameters.preset("paper"), [900.0], [600.0, 900.0], workers=1)
    path = tmp_path / "m.csv"
    write_map_csv(path, rows)
    back = read_map_csv(path)
    assert [(r.rail_pressure_bar, r.energizing_time_us) for r in back] == [(900, 600),
                                                                          (900, 900)]
    assert [r.quantity_mg for r in back] == pytest.approx([r.quantity_mg for r in rows],
                                                          abs=1e-4)


# --- the commands ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def small_map(tmp_path_factory):
    start = InjectorParameters.preset("paper")
    truth = moved(start, ("nozzle_hole_diameter_m", "armature_spring_preload_n"), (1.1, 0.9))
    rows = model_ecu_table(truth, [600.0, 1200.0], [2.0, 10.0, 40.0], workers=2)
    path = tmp_path_factory.mktemp("map") / "bench-map.csv"
    write_map_csv(path, rows)
    return path, truth


def test_calibrate_map_writes_a_complete_loadable_set(small_map, tmp_path, capsys):
    path, truth = small_map
    out, png = tmp_path / "fitted.toml", tmp_path / "fit.png"
    code = main(["calibrate", "--map", str(path), "--free",
                 "nozzle_hole_diameter_m,armature_spring_preload_n", "--out", str(out),
                 "--plot", str(png), "--workers", "2", "--json"])
    data = json.loads(capsys.readouterr().out)
    assert code == 0
    assert set(data["free"]) == {"nozzle_hole_diameter_m", "armature_spring_preload_n"}
    assert data["report"]["summary"]["rms_quantity_error_pct"] < 1.0
    assert len(data["report"]["rows"]) == 6 and data["report"]["pressures"]
    fitted = InjectorParameters.from_toml(out)            # loads as it is, no base needed
    assert fitted.nozzle_hole_diameter_m == data["free"]["nozzle_hole_diameter_m"]["fitted"]
    assert fitted.nozzle_hole_diameter_m == pytest.approx(truth.nozzle_hole_diameter_m,
                                                          rel=0.02)
    text = out.read_text()
    assert "[injector]" in text and "[meta]" in text
    assert f'"fitted: vinjector calibrate --map {path.name} ' in text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # --params takes it as it is: validate --map passes with the fitted set
    assert main(["validate", "--map", str(path), "--params", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["ok"]


def test_calibrate_map_table(small_map, tmp_path, capsys):
    path, _ = small_map
    code = main(["calibrate", "--map", str(path), "--free", "nozzle_hole_diameter_m",
                 "--out", str(tmp_path / "f.toml"), "--workers", "1"])
    out = capsys.readouterr().out
    assert code == 0
    for words in ("nozzle_hole_diameter_m", "model et us", "minimum energizing time",
                  "quantity: RMS", "written to"):
        assert words in out


def test_validate_map_exits_1_above_tolerance(small_map, capsys):
    path, _ = small_map
    code = main(["validate", "--map", str(path), "--tolerance", "1%", "--json"])
    data = json.loads(capsys.readouterr().out)
    assert code == 1 and not data["ok"]
    assert any(not row["ok"] for row in data["rows"])
    assert all(row["energizing_time_error_pct"] is not None for row in data["rows"])
    code = main(["validate", "--map", str(path), "--tolerance", "50"])
    out = capsys.readouterr().out
    assert code == 0 and "all rows within 50 %" in out


@pytest.mark.slow
def test_the_example_ecu_map_is_met_as_issue_10_asks():
    # examples/maps/example-map.csv: an ECU-style table (1-80 mg at 300-1500 bar) of an
    # injector the default free parameters cannot describe fully. Issue 10's bar for ECU maps:
    # the fitted model's energizing time within 5 % (median) and 10 % (P90) of the map's.
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "examples" / "maps" / "example-map.csv"
    rows = map_fit.read_map_csv(path)
    start = InjectorParameters.preset("passenger-car")
    before = map_report(rows, start, workers=2).summary()
    fit = fit_map(rows, start, workers=2)
    after = fit.report.summary()
    assert after["rows_with_energizing_time"] == len(rows) == 50
    assert after["median_abs_energizing_time_error_pct"] <= 5.0
    assert after["p90_abs_energizing_time_error_pct"] <= 10.0
    assert before["median_abs_energizing_time_error_pct"] > 10.0    # the fit did it
