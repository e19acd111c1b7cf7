"""The DBC a scenario is checked against and encoded with, and the names it relies on."""

from __future__ import annotations

# The names are the wire contract's (``vinjector.wire``), under the names scenarios use.
from vinjector.wire import ENGINE_STATE, FAULT_CONTROL, INJECTION_CMD, RESULT, STATUS
from vinjector.wire import dbc_path_of, load_database  # strict; names the file in one line if not a DBC
from vinjector.wire.codec import E2E_SIGNALS  # filled by the sender; a scenario never sets them

COMMAND = INJECTION_CMD
FAULT = FAULT_CONTROL

__all__ = ["COMMAND", "E2E_SIGNALS", "ENGINE_STATE", "FAULT", "RESULT", "STATUS",
           "dbc_path_of", "load_database", "result_messages", "result_signals"]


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
