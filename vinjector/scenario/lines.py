"""Moved to ``vinjector.tomlcheck`` (shared with the study files of ``vinjector.sweep``)."""

from vinjector.tomlcheck import LineMap, Path

__all__ = ["LineMap", "Path"]
