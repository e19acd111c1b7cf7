"""The DBC a scenario is checked against and encoded with, and the names it relies on."""

from __future__ import annotations

from pathlib import Path

import cantools

ENGINE_STATE = "ECU_EngineState"
COMMAND = "ECU_InjectionCmd"
FAULT = "TEST_FaultControl"
STATUS = "VINJ_Status"
RESULT = "VINJ_InjectionResult"
# Signals the sender fills (AUTOSAR E2E profile-1 style); a scenario never sets them.
E2E_SIGNALS = ("Counter", "CRC")

_REPO_DBC = Path(__file__).resolve().parents[2] / "dbc" / "vinjector.dbc"


def load_database(path: str | Path | None = None) -> cantools.database.can.Database:
    """The project's DBC (``vinjector.wire.load_database()``), or the file at ``path``."""
    try:
        from vinjector.wire import load_database as wire_load
    except ImportError:
        wire_load = None
    if wire_load is not None:
        return wire_load(path)  # names the file in one line when it is not a DBC
    if path is not None:
        return cantools.database.load_file(str(path))
    return cantools.database.load_file(str(_REPO_DBC))


def result_messages(db) -> list:
    """The message(s) that carry one command's result: ``VINJ_InjectionResult`` and, when
    the DBC splits the result over two frames, its companion(s) (names starting with
    ``VINJ_InjectionResult`` or ``VINJ_Injection`` and echoing ``CmdCounter``)."""
    out = []
    for msg in db.messages:
        names = {s.name for s in msg.signals}
        if msg.name == RESULT or (
            msg.name.startswith("VINJ_Injection") and "CmdCounter" in names
        ):
            out.append(msg)
    out.sort(key=lambda m: (m.name != RESULT, m.frame_id))
    return out


def result_signals(db) -> dict:
    """Signal name -> cantools Signal, over all result messages (first one wins)."""
    out = {}
    for msg in result_messages(db):
        for sig in msg.signals:
            if sig.name not in E2E_SIGNALS:
                out.setdefault(sig.name, sig)
    return out
