"""``vinjector sweep`` and ``vinjector map`` on the engine: output, and bad input refused
with one line and exit 2 before any work starts."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from vinjector.cli import main

ROOT = Path(__file__).resolve().parents[2]

STUDY = """\
[study]
name = "cli"
injectors = 6
seed = 1

[operating_points]
energizing_time = ["0.8ms", "1.2ms"]
rail_pressure = ["800bar"]

[scatter]
nozzle_hole_diameter_m = { distribution = "normal", sigma = "1%" }
"""


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def study(tmp_path) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(STUDY)
    return path


def test_sweep_json_plot_and_parquet(capsys, tmp_path, study):
    out_dir, png = tmp_path / "r.parquet", tmp_path / "fan.png"
    code, out, err = run(capsys, "sweep", study, "--out", out_dir, "--workers", "2",
                         "--plot", png, "--json", "--injectors", "8")
    assert code == 0, err
    data = json.loads(out)
    assert data["shots"] == 8 * 2 and data["workers"] == 2
    assert [row["energizing_time_us"] for row in data["summary"]] == [800, 1200]
    q = data["summary"][1]["quantity_mg"]
    assert q["p1"] <= q["p5"] <= q["p50"] <= q["p95"] <= q["p99"] and q["std"] > 0
    assert png.stat().st_size > 10_000
    import pyarrow.dataset as ds       # read back as a user would

    table = ds.dataset(str(out_dir), partitioning="hive").to_table()
    assert table.num_rows == 16 and set(table.column("rail_pressure_bar").to_pylist()) == {800}


def test_sweep_table(capsys, tmp_path, study):
    code, out, _ = run(capsys, "sweep", study, "--out", tmp_path / "r.parquet", "--workers",
                       "1")
    assert code == 0
    assert "quantity (mg)" in out and "hydraulic delay (us)" in out and "P99" in out


@pytest.mark.parametrize("edit, argv, words", [
    (("nozzle_hole_diameter_m", "nozzle_hole_dia_m"), (), ["s.toml:11", "unknown parameter",
                                                            "nozzle_hole_diameter_m"]),
    (('sigma = "1%"', 'sigma = "50%"'), (), ["s.toml:11", "leaving the parameter's range"]),
    (("injectors = 6", "injectors = -6"), (), ["s.toml:3", "-6"]),
    (None, ("--injectors", "-1"), ["--injectors -1", "positive whole number"]),
    (None, ("--workers", "0"), ["--workers 0"]),
    (None, ("--scheduler", "localhost"), ["tcp://HOST:PORT"]),
])
def test_bad_input_one_line_exit_2_nothing_started(capsys, tmp_path, study, edit, argv, words):
    if edit:
        study.write_text(STUDY.replace(*edit))
    out_dir = tmp_path / "r.parquet"
    code, out, err = run(capsys, "sweep", study, "--out", out_dir, *argv)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1, err
    for w in words:
        assert w in err, err
    assert not out_dir.exists()


def test_unreachable_scheduler(capsys, tmp_path, study, monkeypatch):
    import socket

    from vinjector.sweep import engine

    monkeypatch.setattr(engine, "SCHEDULER_TIMEOUT_S", 1)
    with socket.socket() as s:        # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out_dir = tmp_path / "r.parquet"
    code, _, err = run(capsys, "sweep", study, "--out", out_dir, "--scheduler",
                       f"tcp://127.0.0.1:{port}")
    assert code == 2 and "unreachable" in err and len(err.strip().splitlines()) == 1
    assert not out_dir.exists()


def test_out_that_is_not_a_result_is_kept(capsys, tmp_path, study):
    keep = tmp_path / "mine"
    keep.mkdir()
    (keep / "notes.txt").write_text("precious")
    code, _, err = run(capsys, "sweep", study, "--out", keep, "--workers", "1")
    assert code == 2 and "not a sweep result" in err
    assert (keep / "notes.txt").read_text() == "precious"


@pytest.mark.parametrize("name", sorted(p.name for p in (ROOT / "studies").glob("*.toml")))
def test_shipped_studies_are_valid(name):
    from vinjector.sweep import load_study

    study = load_study(ROOT / "studies" / name)
    assert study.shots > 0


def test_map_default_grid_follows_the_preset(capsys, tmp_path):
    from vinjector.cli.map import preset_grid
    from vinjector.physics.presets import preset_info
    from vinjector.units import parse_duration_s, parse_pressure_pa, parse_range

    et, rail = preset_grid("paper")
    ets, rails = parse_range(et, parse_duration_s), parse_range(rail, parse_pressure_pa)
    info = preset_info("paper")
    lo, hi = info.energizing_time_range_us
    assert ets[0] * 1e6 == pytest.approx(lo) and ets[-1] * 1e6 == pytest.approx(hi)
    assert 20 <= len(ets) <= 61 and 4 <= len(rails) <= 9
    assert rails[-1] / 1e5 == pytest.approx(info.rail_pressure_range_bar[1])
    assert rails[0] / 1e5 >= info.rail_pressure_range_bar[0]


def test_map_on_the_engine_matches_single_shots(capsys, tmp_path):
    import vinjector

    csv, png = tmp_path / "m.csv", tmp_path / "m.png"
    code, _, err = run(capsys, "map", "--et", "1ms:3ms:1ms", "--rail", "500bar,1500bar",
                       "--out", csv, "--plot", png, "--workers", "2")
    assert code == 0, err
    rows = [r.split(",") for r in csv.read_text().splitlines()[1:]]
    assert [(r[0], r[1]) for r in rows] == [("500", "1000"), ("500", "2000"), ("500", "3000"),
                                            ("1500", "1000"), ("1500", "2000"),
                                            ("1500", "3000")]
    for r in rows:
        shot = vinjector.simulate_shot(float(r[1]) * 1e-6, float(r[0]) * 1e5)
        assert float(r[2]) == pytest.approx(shot.quantity_mg, abs=1e-4)
    assert png.stat().st_size > 10_000


def test_the_shipped_pilot_main_study_shows_the_pilots_effect_on_the_main():
    """studies/pilot-main.toml is there to show how a pilot changes the main: its short
    dwells must fall where the injector has not come to rest (the main differs from the main
    alone), and its long one where it has (the main is a fresh shot, bit for bit)."""
    import numpy as np

    from vinjector.sweep import load_study
    from vinjector.sweep.engine import Batch, Plan, run_batch

    study = load_study(ROOT / "studies" / "pilot-main.toml").with_injectors(2)
    plan = Plan.of(study)
    names = [p.name for p in study.programs]
    alone = names.index("main only")
    for r in range(len(study.rails_pa)):
        cols = run_batch(plan, Batch(r, 0, 2, 0, len(study.programs)))
        main = cols["main_quantity_mg"].reshape(2, len(names))
        for k, program in enumerate(study.programs):
            if k == alone:
                continue
            dwell_s = program.pulses[-1].dwell_s
            if dwell_s >= 0.5e-3:
                np.testing.assert_array_equal(main[:, k], main[:, alone])
            else:
                assert np.all(main[:, k] > 1.001 * main[:, alone]), (program.name, main)
    assert any(p.pulses[-1].dwell_s >= 0.5e-3 for p in study.programs)
    assert sum(0 < p.pulses[-1].dwell_s < 0.5e-3 for p in study.programs) >= 2


def test_map_grid_follows_the_preset_a_parameter_file_starts_from(capsys, tmp_path):
    """`map --params my.toml` where my.toml says preset = "heavy-duty": the default grid
    is that preset's, as with --injector heavy-duty (it was the paper's)."""
    from vinjector.cli.map import preset_grid
    from vinjector.units import parse_pressure_pa, parse_range

    params = tmp_path / "my.toml"
    params.write_text('preset = "heavy-duty"\n[parameters]\nnozzle_hole_count = 7\n')
    csv = tmp_path / "m.csv"
    code, _, err = run(capsys, "map", "--params", params, "--et", "1ms:1ms:1ms", "--out", csv,
                       "--workers", "1")
    assert code == 0, err
    rails_bar = [float(r.split(",")[0]) for r in csv.read_text().splitlines()[1:]]
    expected = parse_range(preset_grid("heavy-duty")[1], parse_pressure_pa) / 1e5
    assert rails_bar == pytest.approx(list(expected))
    assert rails_bar != pytest.approx(list(parse_range("250bar:2000bar:250bar",
                                                       parse_pressure_pa) / 1e5))
