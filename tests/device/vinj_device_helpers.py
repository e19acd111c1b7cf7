"""Helpers for the device tests (a recorder that keeps what it is given)."""

from __future__ import annotations

import threading

from vinjector.log.recorder import Recorder


class ListRecorder(Recorder):
    """Keeps every call, for assertions."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.frames: list[tuple[str, object]] = []
        self.commands: list[dict] = []
        self.results: list[dict] = []
        self.shots: list[tuple[int, int, object]] = []
        self.statuses: list[dict] = []
        self.events: list[dict] = []
        self.metadatas: dict[str, dict] = {}
        self.attachments: list[tuple[str, bytes, str]] = []
        self.closed = False

    def frame(self, direction, msg):
        with self.lock:
            self.frames.append((direction, msg))

    def command(self, record):
        with self.lock:
            self.commands.append(record)

    def result(self, record):
        with self.lock:
            self.results.append(record)

    def shot(self, injector, start_time_ns, result):
        with self.lock:
            self.shots.append((injector, start_time_ns, result))

    def status(self, record):
        with self.lock:
            self.statuses.append(record)

    def event(self, record):
        with self.lock:
            self.events.append(record)

    def metadata(self, name, data):
        self.metadatas[name] = data

    def attachment(self, name, data, media_type):
        self.attachments.append((name, data, media_type))

    def close(self):
        self.closed = True
