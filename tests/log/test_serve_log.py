"""End to end: ``vinjector serve --demo --log run.mcap`` -> verify, report, validity."""

from __future__ import annotations

import json

from vinjector.cli import main
from vinjector.log import schema as S
from vinjector.log.reader import LogFile
from vinjector.log.validate import check_file


def test_serve_demo_log_round_trip(tmp_path, capsys):
    path = tmp_path / "serve.mcap"
    assert main(["serve", "--demo", "--timing", "immediate", "--log", str(path)]) == 0
    capsys.readouterr()
    log = LogFile(path)
    assert log.complete
    meta = log.metadata
    assert meta["vinjector.device"]["interface"] == "virtual"
    assert meta["vinjector.device"]["timing"] == "immediate"
    assert "serve" in meta["vinjector"]["command_line"] or meta["vinjector"]["argv"]
    for n in range(1, 5):
        params = meta[f"injector.{n}.parameters"]
        assert float(params["nozzle_hole_count"]) > 0
    assert [a.name for a in log.attachments] == ["vinjector.dbc"]
    assert b"ECU_InjectionCmd" in log.attachments[0].data

    topics = log.topics()
    results = sum(c for t, c in topics.items() if t.endswith("/result"))
    commands = sum(c for t, c in topics.items() if t.endswith("/command"))
    shots = sum(c for t, c in topics.items() if t.endswith("/shot"))
    traces = sum(c for t, c in topics.items() if t.endswith("/trace"))
    assert commands == results == 17 and shots == traces == 16
    assert topics[S.TOPIC_RX] >= 17 and topics[S.TOPIC_TX] >= 2 * 17
    rejected = [m.data for m in log.messages("/injector/1/command") if m.data["status"] != "ACCEPTED"]
    assert rejected and rejected[0]["status"] == "OUT_OF_RANGE" and rejected[0]["reason"]

    check = check_file(path)
    assert check.ok, check.describe()
    assert main(["replay", str(path), "--verify"]) == 0
    capsys.readouterr()
    assert main(["report", str(path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert sum(v["shots"] for v in data["injectors"].values()) == 16


def test_verify_on_log_cut_short(device_log, tmp_path):
    """A log whose writer died: what was written still re-runs cleanly."""
    from vinjector.log.replay import verify

    data = device_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    report = verify(cut)
    log = LogFile(cut)
    assert not log.complete
    assert report.mismatching_shots == 0
    assert any("no summary" in n for n in report.notes)


def test_python_can_reader_on_cut_file(tmp_path):
    import can

    path = tmp_path / "x.mcap"
    with can.Logger(path, chunk_size=256) as w:  # many small chunks
        for i in range(200):
            w(can.Message(timestamp=1.7e9 + i, arbitration_id=i, data=bytes(8)))
    data = path.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    back = list(can.LogReader(tmp_path / "cut.mcap"))
    assert 10 < len(back) < 200
    assert [m.arbitration_id for m in back] == list(range(len(back)))
