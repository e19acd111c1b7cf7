"""vinjector's logs: MCAP recording, reading, replay, report and the python-can plugin.

``McapRecorder`` (the device's log writer), ``LogFile`` (reader for complete and cut-short
files) and ``Recorder`` (the no-op base the device uses without a log). See docs/log.md.
"""

from __future__ import annotations

from vinjector.device.recorder import Recorder

__all__ = ["Recorder", "McapRecorder", "LogFile"]


def __getattr__(name: str):
    if name == "McapRecorder":
        from vinjector.log.mcap_recorder import McapRecorder

        return McapRecorder
    if name == "LogFile":
        from vinjector.log.reader import LogFile

        return LogFile
    raise AttributeError(f"module 'vinjector.log' has no attribute {name!r}")
