"""The log's child processes (the writer and its trace stage) run this same vinjector,
whatever directory the device was started from."""

from __future__ import annotations

from vinjector import default_parameters, simulate_shot
from vinjector.log import schema as S
from vinjector.log.child import PACKAGE_ROOT, module_command
from vinjector.log.mcap_recorder import McapRecorder
from vinjector.log.reader import LogFile


def _plant_other_vinjector(directory) -> None:
    """A checkout of some other vinjector, as a user's working directory may hold."""
    pkg = directory / "vinjector"
    (pkg / "log").mkdir(parents=True)
    (pkg / "__init__.py").write_text("raise ImportError('the other checkout was imported')\n")
    (pkg / "log" / "__init__.py").write_text("")


def test_a_recorder_started_beside_another_checkout_writes_with_this_one(tmp_path,
                                                                         monkeypatch):
    """``python -m`` put the working directory ahead of everything: the writer imported
    the other checkout, failed, and the log was lost."""
    here = tmp_path / "work"
    here.mkdir()
    _plant_other_vinjector(here)
    monkeypatch.chdir(here)
    path = tmp_path / "run.mcap"
    rec = McapRecorder(path)
    assert rec.computes_traces
    rec.injector_parameters(1, default_parameters())
    rec.command({"cylinder": 1, "counter": 1, "status": "ACCEPTED"})
    rec.shot(1, 1_000, simulate_shot(0.5e-3, 800e5))     # its trace: from the stage
    failures = rec.close()
    assert failures is None
    log = LogFile(path)
    topics = [m.topic for m in log.messages()]
    assert any(S.parse_injector_topic(t) and S.parse_injector_topic(t)[1] == "trace"
               for t in topics), topics


def test_the_child_command_puts_this_package_first():
    argv, env = module_command("vinjector.log.trace_stage")
    assert argv[1] == "-c" and repr(PACKAGE_ROOT) in argv[2]
    assert env["PYTHONPATH"].split(":")[0] == PACKAGE_ROOT
