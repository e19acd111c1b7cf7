"""Sobol indices: the wiring against an analytic answer, and a real study where one
tolerance dominates."""

from __future__ import annotations

import random

import numpy as np
import pytest

from vinjector.sweep import make_study, run, sobol_indices
from vinjector.sweep.engine import Plan, columns_of, parameter_values, plan_batches, sobol_sample
from vinjector.sweep.results import ParquetSink


def test_indices_of_an_analytic_function_through_the_parquet_path(tmp_path):
    """Y = 2 x1 + x2 + x1 x2 with x uniform on [-1, 1]: V1 = 4/3, V2 = 1/3, V12 = 1/9, so
    S1 = (0.75, 0.1875), ST = (0.8125, 0.25). Rows go through the sample, the inverse-CDF
    mapping, the Parquet files (batches written out of order) and back."""
    study = make_study(method="sobol", injectors=2048, seed=5, energizing_time_s=["1ms"],
                       rail_pressure_pa=["500bar", "800bar"], scatter={
                           "nozzle_hole_diameter_m": {"distribution": "uniform",
                                                      "within": "2%"},
                           "armature_spring_preload_n": {"distribution": "uniform",
                                                         "within": 1.0}})
    plan = Plan.of(study)
    units = sobol_sample(study)
    assert units.shape == (2048 * 4, 2)
    batches = plan_batches(study, workers=2, batch_shots=500)
    random.Random(1).shuffle(batches)
    sink = ParquetSink(tmp_path / "a.parquet", study)
    a, b = study.scatter
    for batch in batches:
        values = parameter_values(plan, batch.set_start, batch.set_stop,
                                  units[batch.set_start:batch.set_stop])
        x1 = (values[:, 0] - a.nominal) / a.width
        x2 = (values[:, 1] - b.nominal) / b.width
        n = len(x1)
        cols = {name: np.zeros(n, dtype=object if t == "str" else t)
                for name, t in columns_of(plan)}
        cols["injector"] = np.arange(batch.set_start, batch.set_stop)
        cols["op"][:] = batch.rail_index
        scale = 1.0 + batch.rail_index            # the second operating point: twice Y
        cols["quantity_mg"] = scale * (2 * x1 + x2 + x1 * x2)
        cols[a.name], cols[b.name] = values[:, 0], values[:, 1]
        sink.write(batch, cols)
    result = sobol_indices(tmp_path / "a.parquet", study)
    assert len(result) == 2
    for entry in result:
        ix = entry["indices"]
        assert ix[a.name]["S1"] == pytest.approx(0.75, abs=0.04)
        assert ix[b.name]["S1"] == pytest.approx(0.1875, abs=0.04)
        assert ix[a.name]["ST"] == pytest.approx(0.8125, abs=0.04)
        assert ix[b.name]["ST"] == pytest.approx(0.25, abs=0.04)
    # scaling Y does not change an index (the same sample at both operating points)
    for name in (a.name, b.name):
        for key in ("S1", "ST"):
            assert result[0]["indices"][name][key] == pytest.approx(
                result[1]["indices"][name][key], abs=1e-9)


def test_a_real_study_where_the_nozzle_dominates(tmp_path):
    """At a long pulse the quantity follows the spray-hole area: a 3 % hole tolerance
    outweighs a 1 % coil resistance tolerance by far."""
    study = make_study(method="sobol", injectors=64, seed=11, energizing_time_s=["4ms"],
                       rail_pressure_pa=["500bar"], scatter={
                           "nozzle_hole_diameter_m": {"distribution": "uniform",
                                                      "within": "3%"},
                           "coil_resistance_20c_ohm": {"distribution": "uniform",
                                                       "within": "1%"}})
    result = run(study, tmp_path / "s.parquet", workers=1)
    assert result.shots == 64 * 4
    (entry,) = result.sobol
    nozzle = entry["indices"]["nozzle_hole_diameter_m"]
    coil = entry["indices"]["coil_resistance_20c_ohm"]
    assert nozzle["ST"] > 0.9 and nozzle["S1"] > 0.85
    assert coil["ST"] < 0.05
    # quantity ~ hole area: +-3 % on the diameter spreads +-6 % in quantity
    q = result.summary[0]["quantity_mg"]
    assert 0.06 < (q["p99"] - q["p1"]) / q["p50"] < 0.14
