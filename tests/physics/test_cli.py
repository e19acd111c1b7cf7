"""The physics commands: JSON for machines, one-line errors with exit status 2."""

import json
import subprocess
import sys

import pytest

from vinjector.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_shot_json(capsys):
    code, out, _ = run(capsys, "shot", "--et", "5ms", "--rail", "500bar", "--json")
    data = json.loads(out)
    assert code == 0
    assert 130 < data["quantity_mg"] < 160
    assert data["inputs"]["energizing_time_s"] == 0.005


def test_shot_units_are_equivalent(capsys):
    a = json.loads(run(capsys, "shot", "--et", "5000us", "--rail", "50MPa", "--json")[1])
    b = json.loads(run(capsys, "shot", "--et", "5ms", "--rail", "500bar", "--json")[1])
    assert a["quantity_mg"] == b["quantity_mg"]


def test_shot_table_plot_and_csv(capsys, tmp_path):
    png, csv = tmp_path / "s.png", tmp_path / "s.csv"
    code, out, _ = run(capsys, "shot", "--et", "5ms", "--rail", "500bar", "--plot", str(png),
                       "--csv", str(csv))
    assert code == 0 and "quantity" in out and "mg" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    header = csv.read_text().splitlines()[0]
    assert header.split(",") == ["time_s", "voltage_v", "current_a", "armature_lift_m",
                                 "chamber_pressure_pa", "needle_lift_m",
                                 "injection_rate_kg_per_s", "quantity_kg"]


@pytest.mark.parametrize("argv,message", [
    (["shot", "--et=-5ms", "--rail", "500bar"], "energizing_time_s = -0.005"),
    (["shot", "--et", "5ms", "--rail", "5000bar"], "rail_pressure_pa = 5e+08"),
    (["shot", "--et", "5", "--rail", "500bar"], "has no unit"),
    (["shot", "--et", "5ms", "--rail", "500psi"], "unknown unit 'psi'"),
])
def test_bad_input_is_one_line_and_exit_2(argv, message):
    proc = subprocess.run([sys.executable, "-m", "vinjector", *argv], capture_output=True,
                          text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr


def test_bad_params_file(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[parameters]\nfoo_m = 1.0\n")
    proc = subprocess.run([sys.executable, "-m", "vinjector", "shot", "--et", "1ms", "--rail",
                           "500bar", "--params", str(f)], capture_output=True, text=True)
    assert proc.returncode == 2 and "unknown parameter name 'foo_m'" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_validate_passes_with_the_shipped_set(capsys):
    code, out, _ = run(capsys, "validate", "--json")
    data = json.loads(out)
    assert code == 0 and data["ok"]
    assert all(abs(row["error_pct"]) <= 1.5 for row in data["table1"])
    assert all(abs(row["error_pct"]) <= 3.0 for row in data["leave_one_out"])


def test_the_paper_preset_keeps_its_table_1_errors(capsys):
    """Issue 10: the model's extensions leave the paper's preset where it was, Table 1
    within 0.62 % (the README's figure), not only within the 1.5 % tolerance."""
    code, out, _ = run(capsys, "validate", "--json", "--no-loo")
    assert code == 0
    assert max(abs(row["error_pct"]) for row in json.loads(out)["table1"]) < 0.625


def test_validate_fails_with_a_bad_set(capsys, tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[parameters]\nnozzle_hole_diameter_m = 0.00015\n")
    code, out, _ = run(capsys, "validate", "--no-loo", "--params", str(f))
    assert code == 1 and "FAIL" in out


def test_calibrate_writes_a_loadable_set(capsys, tmp_path):
    from vinjector import InjectorParameters

    out_file = tmp_path / "cal.toml"
    code, out, _ = run(capsys, "calibrate", "--from-defaults", "--out", str(out_file), "--json")
    data = json.loads(out)
    assert code == 0
    assert all(abs(r) <= 1.5 for r in data["residuals_pct"])
    p = InjectorParameters.from_toml(out_file)
    assert p.nozzle_hole_diameter_m == data["values"]["nozzle_hole_diameter_m"]
    assert "calibrated" in out_file.read_text()


def test_sensitivity_json(capsys):
    code, out, _ = run(capsys, "sensitivity", "--json")
    data = json.loads(out)
    assert code == 0
    assert set(data["ours"]) == {"injection_delay", "injection_duration", "injection_quantity"}
    # signs the physics fixes: hotter coil -> later opening, less fuel
    assert data["ours"]["injection_delay"]["Ts"] > 0
    assert data["ours"]["injection_quantity"]["Ts"] < 0


def test_map_csv_and_plot(capsys, tmp_path):
    csv, png = tmp_path / "m.csv", tmp_path / "m.png"
    code, _, _ = run(capsys, "map", "--et", "1ms:3ms:1ms", "--rail", "500bar:1000bar:500bar",
                     "--out", str(csv), "--plot", str(png), "--workers", "2")
    rows = csv.read_text().splitlines()
    assert code == 0 and len(rows) == 1 + 3 * 2
    assert png.exists()
    q = [float(r.split(",")[2]) for r in rows[1:]]
    assert q[:3] == sorted(q[:3]) and q[3] > q[0]


def test_map_bad_range(capsys):
    code, _, err = run(capsys, "map", "--et", "1ms:2ms", "--out", "/dev/null")
    assert code == 2 and "START:STOP:STEP" in err


def test_shot_and_map_log_to_mcap_and_replay_verifies(capsys, tmp_path):
    from vinjector.log import LogFile

    shot_log, map_log = tmp_path / "shot.mcap", tmp_path / "map.mcap"
    assert run(capsys, "shot", "--et", "2ms", "--rail", "800bar", "--log", str(shot_log))[0] == 0
    assert run(capsys, "map", "--et", "1ms:2ms:1ms", "--rail", "500bar", "--out",
               str(tmp_path / "m.csv"), "--log", str(map_log))[0] == 0
    shots = [m.data for m in LogFile(shot_log).messages(["/injector/1/shot"])]
    assert len(shots) == 1 and shots[0]["inputs"]["rail_pressure_pa"] == 800e5
    assert len(list(LogFile(map_log).messages(["/injector/1/shot"]))) == 2
    for path in (shot_log, map_log):
        assert run(capsys, "replay", str(path), "--verify")[0] == 0
