"""vinjector report: statistics and the self-contained HTML page."""

from __future__ import annotations

import json
import re

from vinjector.cli import main
from vinjector.log.report import analyse


def test_report_text_and_json(device_log, capsys):
    assert main(["report", str(device_log)]) == 0
    out = capsys.readouterr().out
    assert "rejected commands by reason" in out and "OUT_OF_RANGE" in out
    assert "latency (us): p50" in out
    rows = [line.split() for line in out.splitlines() if re.match(r"\s+[1-4]\s+4\s", line)]
    assert [r[0] for r in rows] == ["1", "2", "3", "4"]  # 4 shots per injector

    assert main(["report", str(device_log), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["complete"] is True
    assert {k: v["shots"] for k, v in data["injectors"].items()} == {"1": 4, "2": 4, "3": 4, "4": 4}
    assert data["injectors"]["1"]["commands"] == {"ACCEPTED": 4, "OUT_OF_RANGE": 1}
    assert data["rejected"][0]["status"] == "OUT_OF_RANGE" and data["rejected"][0]["count"] == 1
    assert data["latency_us"]["count"] == 17
    assert data["injectors"]["1"]["quantity_mg"]["max"] > data["injectors"]["1"]["quantity_mg"]["min"] > 0


def test_report_html_is_self_contained(device_log, tmp_path, capsys):
    page = tmp_path / "r.html"
    assert main(["report", str(device_log), "--html", str(page)]) == 0
    text = page.read_text()
    assert text.startswith("<!DOCTYPE html>")
    images = re.findall(r"src='data:image/png;base64,([A-Za-z0-9+/=]+)'", text)
    assert len(images) == 4 + 3  # trace overlays per injector, quantity/time, quantity/ET, latency
    assert "http://" not in text and "https://" not in text and "<script" not in text
    for title in ("Injector 1: traces", "Quantity over time", "Latency histogram"):
        assert title in text


def test_report_on_truncated_file(device_log, tmp_path):
    cut = tmp_path / "cut.mcap"
    data = device_log.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.9)])
    rep = analyse(cut)
    assert not rep.complete
    assert rep.messages > 0


def test_report_progress_bar(device_log, tmp_path, capsys):
    assert main(["report", str(device_log), "--progress"]) == 0
    err = capsys.readouterr().err
    assert "report" in err  # tqdm's bar on stderr


def test_report_validate(device_log, tmp_path, capsys):
    assert main(["report", str(device_log), "--validate"]) == 0
    assert "OK" in capsys.readouterr().out
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(device_log.read_bytes()[:-100])
    assert main(["report", str(cut), "--validate"]) == 1
    assert "summary present: False" in capsys.readouterr().out


def _record_answers(path, answers):
    """A log holding, per answer, the device's command record and (unless ``None``) its
    result record, as ``Device`` writes them (docs/device.md's record formats)."""
    from vinjector.log.mcap_recorder import McapRecorder

    with McapRecorder(path, writer="thread") as rec:
        for k, (command_status, result_status) in enumerate(answers):
            rx_ns = 1_700_000_000_000_000_000 + k * 1_000_000
            rec.command({"time_ns": rx_ns, "frame_id": 0x100, "data": "00" * 8, "cylinder": 1,
                         "pulse_type": "MAIN", "counter": k % 15, "energizing_time_us": 1000.0,
                         "start_delay_us": 0.0, "status": command_status,
                         "reason": "" if command_status == "ACCEPTED" else "decode said so"})
            if result_status is not None:
                rec.result({"time_ns": rx_ns + 500_000, "rx_time_ns": rx_ns, "cylinder": 1,
                            "pulse_type": "MAIN", "cmd_counter": k % 15,
                            "status": result_status, "quantity_mg": 0.0,
                            "hydraulic_delay_us": None, "injection_duration_us": None,
                            "latency_us": 500.0,
                            "reason": "" if result_status == "OK" else "simulation said so",
                            "shot": None})


def test_report_counts_rejections_decided_at_simulation_time(tmp_path, capsys):
    # Accepted at decoding, answered OUT_OF_RANGE by the simulation (inputs beyond the
    # model): the device counts it in CommandsRejected, and so must the report. A command
    # rejected at decoding (command and result both rejected) counts once; so does a
    # rejected command whose result the log lost (cut short).
    path = tmp_path / "sim-rejected.mcap"
    _record_answers(path, [("ACCEPTED", "OK"), ("ACCEPTED", "OUT_OF_RANGE"),
                           ("ACCEPTED", "OUT_OF_RANGE"), ("OUT_OF_RANGE", "OUT_OF_RANGE"),
                           ("OVERLOAD", None), ("ACCEPTED", "INJECTOR_FAULT")])
    rep = analyse(path)
    assert rep.rejected == {("OUT_OF_RANGE", "simulation said so"): 3,
                            ("OVERLOAD", "decode said so"): 1}
    assert rep.injectors[1].rejected == 4
    assert main(["report", str(path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert sum(r["count"] for r in data["rejected"]) == 4
    assert data["injectors"]["1"]["rejected"] == 4
    assert main(["report", str(path)]) == 0
    out = capsys.readouterr().out
    assert re.search(r"OUT_OF_RANGE\s+3\s", out) and re.search(r"OVERLOAD\s+1\s", out)


def test_a_chunk_larger_than_the_reader_takes_is_refused(device_log, monkeypatch):
    # A chunk index claiming more than MAX_CHUNK_BYTES would make the reader decompress
    # that much; the limit is lowered here so that the real log's chunks exceed it.
    import pytest

    from vinjector.errors import UsageError
    from vinjector.log import reader

    monkeypatch.setattr(reader, "MAX_CHUNK_BYTES", 1000)
    with pytest.raises(UsageError, match="larger than the 1000 bytes read"):
        analyse(device_log)
