"""``Recorder`` is the device's output interface and lives with it, in
``vinjector.device.recorder``; this name stays for the log's writers and existing code."""

from vinjector.device.recorder import Recorder

__all__ = ["Recorder"]
