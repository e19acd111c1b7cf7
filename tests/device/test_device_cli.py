"""``vinjector serve``: the demo, the options, the errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from vinjector.cli import main


def test_demo_prints_a_table_and_exits_0(capsys):
    assert main(["serve", "--demo"]) == 0
    out = capsys.readouterr().out
    assert "quantity mg" in out and "PILOT1" in out and "MAIN" in out
    assert "OUT_OF_RANGE" in out and "All answers as expected." in out
    assert out.count(" OK ") >= 16


def test_demo_json(capsys):
    assert main(["serve", "--demo", "--json", "--timing", "immediate", "--injectors", "4"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and report["timing"] == "immediate"
    assert len(report["rows"]) == 17
    mains = [r for r in report["rows"] if r["pulse"] == "MAIN" and r["status"] == "OK"]
    assert all(r["quantity_mg"] > 0 and r["hydraulic_delay_us"] > 0 for r in mains)
    assert report["status"]["ShotsSimulated"] == 16


def test_demo_with_mcap_log(tmp_path, capsys):
    pytest.importorskip("mcap")
    try:
        from vinjector.log.mcap_recorder import McapRecorder  # noqa: F401
    except ImportError:
        pytest.skip("MCAP recorder not available")
    path = tmp_path / "demo.mcap"
    assert main(["serve", "--demo", "--timing", "immediate", "--log", str(path)]) == 0
    assert path.stat().st_size > 1000


def test_usage_errors(capsys):
    assert main(["serve", "--json"]) == 2
    assert "--json goes with --demo" in capsys.readouterr().err
    assert main(["serve", "--interface", "nosuch", "--duration", "1s"]) == 2
    assert "CAN interface 'nosuch' is not one of" in capsys.readouterr().err
    assert main(["serve", "--injectors", "12", "--duration", "1s"]) == 2
    assert "injectors = 12 is outside the allowed range 1..8" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["serve", "--tolerance", "two"])
    with pytest.raises(SystemExit):
        main(["serve", "--bus-option", "port"])


def test_serve_for_a_duration_on_the_virtual_bus(capsys):
    assert main(["serve", "--interface", "virtual", "--channel", "cli-duration",
                 "--duration", "300ms", "--timing", "immediate"]) == 0
    err = capsys.readouterr().err
    assert "4 injectors on virtual channel 'cli-duration'" in err
    assert "stopped (done); 0 commands" in err


def test_python_can_configuration_is_the_default(tmp_path):
    env = dict(os.environ, CAN_INTERFACE="virtual", CAN_CHANNEL="from-env")
    proc = subprocess.run([sys.executable, "-m", "vinjector", "serve", "--duration", "200ms"],
                          capture_output=True, text=True, env=env, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "virtual channel 'from-env'" in proc.stderr
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env["HOME"] = str(tmp_path)          # no ~/.canrc
    proc = subprocess.run([sys.executable, "-m", "vinjector", "serve", "--duration", "200ms"],
                          capture_output=True, text=True, env=env, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "on virtual channel 'vinjector'" in proc.stderr


def test_serve_runs_the_passenger_car_unless_told_otherwise(tmp_path, capsys):
    assert main(["serve", "--interface", "virtual", "--channel", "cli-inj",
                 "--duration", "100ms"]) == 0
    assert "injector passenger-car;" in capsys.readouterr().err
    over = tmp_path / "over.toml"
    over.write_text("[parameters]\nnozzle_hole_count = 8\n")
    assert main(["serve", "--interface", "virtual", "--channel", "cli-inj",
                 "--duration", "100ms", "--params", str(over)]) == 0
    assert f"injector passenger-car + {over};" in capsys.readouterr().err
    assert main(["serve", "--interface", "virtual", "--channel", "cli-inj",
                 "--duration", "100ms", "--injector", "heavy-duty"]) == 0
    assert "injector heavy-duty;" in capsys.readouterr().err


def test_serve_refuses_an_unknown_preset_before_it_opens_a_log(tmp_path, capsys):
    log = tmp_path / "run.mcap"
    assert main(["serve", "--injector", "diesel", "--log", str(log), "--duration", "1s"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "unknown injector preset 'diesel'; the presets are: paper, heavy-duty" in err
    assert not log.exists()
    assert main(["serve", "--demo", "--injector", "diesel"]) == 2


def test_demo_pulses_are_pilot_main_and_post_of_ecu_size(capsys):
    assert main(["serve", "--demo", "--json", "--timing", "immediate"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["injector"] == "passenger-car"
    ok = [r for r in report["rows"] if r["status"] == "OK"]
    assert {r["pulse"] for r in ok} == {"PILOT1", "MAIN", "POST1"}
    for r in ok:
        low, high = (5.0, 80.0) if r["pulse"] == "MAIN" else (0.5, 3.0)
        assert low <= r["quantity_mg"] <= high, r
        assert 150 <= r["hydraulic_delay_us"] <= 450, r


def test_the_shot_memo_option_reaches_the_device_and_the_log(tmp_path):
    from vinjector.cli import build_parser
    from vinjector.cli.serve import _device_kwargs, _make_recorder

    args = build_parser().parse_args(["serve", "--shot-memo", "0", "--log",
                                      str(tmp_path / "m.mcap")])
    assert _device_kwargs(args, None)["shot_memo"] == 0
    recorder = _make_recorder(args)
    try:
        assert recorder.trace_memo == 0
    finally:
        recorder.close()
    args = build_parser().parse_args(["serve"])
    assert "shot_memo" not in _device_kwargs(args, None)      # the device's default
