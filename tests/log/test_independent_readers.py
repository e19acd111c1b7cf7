"""Files pass independent MCAP readers: the Python mcap library (CRCs on) with every
message checked against its channel's schema, and Foxglove's TypeScript @mcap/core."""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from pathlib import Path

import can
import pytest
from log_fakes import FakeResult, fake_trace

from vinjector.log.mcap_recorder import McapRecorder
from vinjector.log.validate import check_file

NODE_DIR = Path(__file__).parent / "node"


@pytest.fixture(scope="module")
def node_checker():
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip("node/npm not installed")
    if not (NODE_DIR / "node_modules" / "@mcap" / "core").is_dir():
        proc = subprocess.run([npm, "install", "--no-audit", "--no-fund"], cwd=NODE_DIR,
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, f"npm install failed:\n{proc.stdout}\n{proc.stderr}"

    def check(path: Path) -> dict:
        proc = subprocess.run([node, str(NODE_DIR / "check_mcap.mjs"), str(path)],
                              capture_output=True, text=True, timeout=120)
        assert proc.stdout, proc.stderr
        result = json.loads(proc.stdout)
        assert proc.returncode == 0 and result["ok"], result["problems"]
        return result

    return check


@pytest.fixture(scope="module")
def files(tmp_path_factory, device_log):
    d = tmp_path_factory.mktemp("indep")
    samples = d / "samples.mcap"
    with McapRecorder(samples, writer="thread", trace_samples=True) as rec:
        rec.attachment("x.dbc", b"VERSION", "text/x-dbc")
        for i in range(30):
            rec.command({"cylinder": 1 + i % 8, "status": "OK"})
            rec.shot(1 + i % 8, time.time_ns(), FakeResult(trace=fake_trace(40, seed=i)))
    pycan = d / "pycan.mcap"
    with can.Logger(pycan) as w:
        for i in range(50):
            w(can.Message(timestamp=1.7e9 + i * 1e-3, arbitration_id=i, data=bytes([i % 256] * (i % 9)),
                          is_rx=bool(i % 2)))
    return {"device": device_log, "samples": samples, "pycan": pycan}


@pytest.mark.parametrize("name", ["device", "samples", "pycan"])
def test_python_mcap_reader_with_crcs_and_schemas(files, name):
    check = check_file(files[name])
    assert check.ok, check.describe()


@pytest.mark.parametrize("name", ["device", "samples", "pycan"])
def test_typescript_mcap_core_reader(files, name, node_checker):
    result = node_checker(files[name])
    assert result["summary"] and result["indexedMessages"] == result["linearMessages"] > 0
    assert result["logTimeOrdered"]
    if name == "device":
        assert result["attachments"] == 1 and result["metadata"] >= 6
        assert result["topics"]["/injector/1/trace"] == 4
