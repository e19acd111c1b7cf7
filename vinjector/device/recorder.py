"""The device's reporting interface to a log.

The device calls these methods on its command-to-result path, so an implementation must do
no more than hand the data to a background writer. A record (a dict whose fields
``vinjector.device.records`` declares) handed in belongs to the recorder from then on: the
caller makes a new one per event and does not change it after the call (``McapRecorder``
does not copy it). Metadata values are text (``records.metadata_text``). `Recorder` itself records nothing: it
is what the device uses when no log is asked for. ``SafeRecorder`` is how the device calls one:
a recorder that fails is logged, never raised into the command's answer.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    import can

    from vinjector.device.records import CommandRecord, ResultRecord, StatusRecord
    from vinjector.physics.result import ShotResult


class Recorder:
    """Base class: every method is a no-op."""

    def frame(self, direction: str, msg: "can.Message") -> None:
        """A raw frame received (``"rx"``) or sent (``"tx"``)."""

    def command(self, record: "CommandRecord") -> None:
        """A decoded command (accepted or rejected, with the reason)."""

    def result(self, record: "ResultRecord") -> None:
        """A decoded ``VINJ_InjectionResult`` as sent."""

    def shot(self, injector: int, start_time_ns: int, result: "ShotResult") -> None:
        """The full result, with traces, of one simulated shot."""

    def status(self, record: "StatusRecord") -> None:
        """A decoded ``VINJ_Status`` as sent."""

    def event(self, record: dict[str, Any]) -> None:
        """Something the device noticed about the bus (``kind``: ``second_device``,
        ``rx_errors``, ``frames_lost``; ``text``; ``time_ns``; counts)."""

    def metadata(self, name: str, data: dict[str, str]) -> None:
        """A named metadata record (version, parameters, command line...)."""

    def attachment(self, name: str, data: bytes, media_type: str) -> None:
        """A file kept with the log (the DBC)."""

    def use_clock(self, clock: Any) -> None:
        """The clock the device runs on (``vinjector.clock``), given when it starts: the
        times a recorder stamps on what it records come from it (simulated time in a
        virtual run)."""
        self.clock = clock

    def close(self) -> Any:
        """Flush and finish the log. -> what could not be recorded (``McapRecorder``:
        a ``LogFailures``), or None."""

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SafeRecorder:
    """Calls a recorder and logs (once per method) instead of raising: a broken log must
    not cost a command its answer."""

    def __init__(self, recorder: Recorder) -> None:
        self.wrapped = recorder
        self._failed: set[str] = set()

    def __getattr__(self, name: str):
        method = getattr(self.wrapped, name, None)
        if method is None:
            # A recorder written before a record kind existed (``event``) records nothing.
            def ignore(*args: Any, **kwargs: Any) -> None:
                return None

            setattr(self, name, ignore)
            return ignore
        if not callable(method):
            return method

        def call(*args: Any, **kwargs: Any) -> None:
            try:
                method(*args, **kwargs)
            except Exception:  # noqa: BLE001
                if name not in self._failed:
                    self._failed.add(name)
                    logging.getLogger("vinjector.device").exception(
                        "recorder.%s failed (further failures not logged)", name)

        setattr(self, name, call)
        return call
