"""What the device sends, as bytes and records: plain functions of a result or of the
counters, no threads, no bus, no clock.

``ResultFrames.pack`` turns one command's answer (the echoed cylinder, pulse type and
counter, the status and the simulated shot, or None) into the bytes of
``VINJ_InjectionResult`` and ``VINJ_InjectionResult2``, with the DBC's raw scaling of the
result values (``wire.SignalSpec.raw_scale``: rounded, saturating, NOT_INJECTED for a time
that does not exist); ``ResultFrames.record`` is the same answer as the recorder's
``ResultRecord``. ``status_signals`` is the content of the status cycle (``VINJ_Status``,
``VINJ_Status2``, ``VINJ_Status3``) from the device's counters (``DeviceStats``), its state
and its timing, saturated to the signals' bits, and ``status_record`` its record. The device
(``device.py``) takes the counters and sends; ``tests/device/test_answers.py`` decodes what
these build.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from vinjector.device.records import ResultRecord, StatusRecord
from vinjector.wire import RESULT, RESULT2, Codec, DeviceState, Status, TimingMode


@dataclass
class DeviceStats:
    """Counters since start (the content of ``VINJ_Status``/``VINJ_Status2``, unsaturated)."""

    commands_received: int = 0
    shots_simulated: int = 0
    shots_from_memo: int = 0
    """Of ``shots_simulated``, those answered from an injector's memo of shots from rest
    (bit for bit the integration's; ``Device(shot_memo=...)``)."""
    shots_by_receiver: int = 0
    """Of ``shots_simulated``, those the receiving thread simulated itself (nothing else
    waiting, the worker idle, no OVERLOAD in the frames just read)."""
    commands_rejected: int = 0
    overruns: int = 0
    frames_ignored: int = 0
    results_sent: int = 0
    worst_latency_s: float = 0.0
    rejected_by_status: dict[str, int] = field(default_factory=dict)
    ignored_by_reason: dict[str, int] = field(default_factory=dict)
    send_errors: int = 0
    frames_lost: int = 0
    """Frames the device knows it lost: ``frames_dropped`` + ``frames_unprocessed``."""
    frames_dropped: int = 0
    """Frames the interface reports it dropped (socket receive queue full)."""
    frames_unprocessed: int = 0
    """Frames read but not acted upon (an internal error)."""
    rx_errors: int = 0
    """Undecodable datagrams/frames, failed reads and error frames."""
    rx_errors_by_kind: dict[str, int] = field(default_factory=dict)
    foreign_frames: int = 0
    """Frames on the device's own IDs that it did not send (a second device)."""
    second_device: bool = False
    """Whether a second device was seen since start."""
    worst_queue_wait_s: float = 0.0
    """Longest time from reception to the start of simulation of a command."""


#: Answers without a shot (every rejection) kept as bytes, at most this many pairs: a flood
#: is answered from a few dozen distinct ones (the two alive counters, the echoed cylinder,
#: pulse type and counter, the status), and packing a pair costs more than looking it up.
REJECTION_MEMO_SIZE = 4096


class ResultFrames:
    """The result pair of the contract in ``codec``: bytes to send, and the record."""

    def __init__(self, codec: Codec) -> None:
        self._rejections: dict[tuple, tuple[bytes, bytes]] = {}
        result, result2 = codec.spec(RESULT), codec.spec(RESULT2)
        self.quantity = result.signals["Quantity"].raw_scale(1.0, "NOT_INJECTED")      # mg
        self.hydraulic_delay = result.signals["HydraulicDelay"].raw_scale(
            1e6, "NOT_INJECTED")                                                      # s -> us
        self.duration = result2.signals["InjectionDuration"].raw_scale(1e6, "NOT_INJECTED")
        self._pack_result = result.packer(
            ("Cylinder", "PulseType", "CmdCounter", "Status", "Quantity", "HydraulicDelay"))
        self._pack_result2 = result2.packer(
            ("Cylinder", "PulseType", "CmdCounter", "Status", "InjectionDuration"))
        self._pulse_names = dict(result.signals["PulseType"].choices)

    def pack(self, counter: int, counter2: int, cylinder: int, pulse_raw: int,
             cmd_counter: int, status: Status, shot: Any = None) -> tuple[bytes, bytes]:
        """``(VINJ_InjectionResult, VINJ_InjectionResult2)`` with alive counters ``counter``
        and ``counter2``, the command's raw cylinder, pulse type and counter echoed (masked
        to their 4 bits), ``status``, and the values of ``shot`` (``quantity_mg``,
        ``hydraulic_delay_s``, ``injection_duration_s``; None: quantity 0, times
        NOT_INJECTED)."""
        cyl, pulse, echo, code = cylinder & 0xF, pulse_raw & 0xF, cmd_counter & 0xF, int(status)
        if shot is None:
            key = (counter, counter2, cyl, pulse, echo, code)
            pair = self._rejections.get(key)
            if pair is None:
                pair = (self._pack_result(counter, cyl, pulse, echo, code, 0,
                                          self.hydraulic_delay.missing),
                        self._pack_result2(counter2, cyl, pulse, echo, code,
                                           self.duration.missing))
                if len(self._rejections) >= REJECTION_MEMO_SIZE:
                    self._rejections.clear()
                self._rejections[key] = pair
            return pair
        quantity_raw = self.quantity.raw(shot.quantity_mg)
        hd = self.hydraulic_delay.raw(shot.hydraulic_delay_s)
        duration = self.duration.raw(shot.injection_duration_s)
        return (self._pack_result(counter, cyl, pulse, echo, code, quantity_raw, hd),
                self._pack_result2(counter2, cyl, pulse, echo, code, duration))

    def record(self, cylinder: int, pulse_raw: int, cmd_counter: int, status: Status,
               shot: Any, reason: str, time_ns: int, rx_time_ns: int,
               latency_s: float) -> ResultRecord:
        """The ``ResultRecord`` of the pair ``pack`` builds for the same answer (its values
        as sent: the raw values scaled back, None for NOT_INJECTED)."""
        q, hd_scale, dur_scale = self.quantity, self.hydraulic_delay, self.duration
        if shot is not None:
            quantity_raw = q.raw(shot.quantity_mg)
            hd = hd_scale.raw(shot.hydraulic_delay_s)
            duration = dur_scale.raw(shot.injection_duration_s)
        else:
            quantity_raw, hd, duration = 0, hd_scale.missing, dur_scale.missing
        return {
            "time_ns": time_ns,
            "rx_time_ns": rx_time_ns,
            "cylinder": cylinder, "pulse_type": self._pulse_names.get(pulse_raw, pulse_raw),
            "cmd_counter": cmd_counter,
            "status": status.name, "quantity_mg": round(quantity_raw / q.per, 6),
            "hydraulic_delay_us": None if hd == hd_scale.missing else hd / hd_scale.per * 1e6,
            "injection_duration_us": (None if duration == dur_scale.missing
                                      else duration / dur_scale.per * 1e6),
            "latency_us": max(0.0, latency_s) * 1e6, "reason": reason,
            "shot": shot.to_dict() if shot is not None else None,
        }


def _sat(value: float, bits: int) -> int:
    return min(int(value), (1 << bits) - 1)


def status_signals(stats: DeviceStats, state: DeviceState, timing: str
                   ) -> tuple[dict[str, int], dict[str, int], dict[str, int]]:
    """The signals of ``VINJ_Status``, ``VINJ_Status2`` and ``VINJ_Status3`` (raw values,
    counters saturated to their bits) from the device's ``stats``, its ``state`` and its
    ``timing`` (``"realtime"`` or ``"immediate"``)."""
    s1 = {"DeviceState": int(state), "ShotsSimulated": _sat(stats.shots_simulated, 24),
          "CommandsRejected": _sat(stats.commands_rejected, 24)}
    s2 = {"TimingMode": int(TimingMode.REALTIME if timing == "realtime"
                            else TimingMode.IMMEDIATE),
          "Overruns": _sat(stats.overruns, 16),
          "WorstLatency": _sat(round(max(0.0, stats.worst_latency_s) * 1e6), 16),
          "FramesIgnored": _sat(stats.frames_ignored, 16)}
    s3 = {"FramesLost": _sat(stats.frames_lost, 24), "RxErrors": _sat(stats.rx_errors, 16),
          "ForeignFrames": _sat(stats.foreign_frames, 8)}
    return s1, s2, s3


def status_record(time_ns: int, signals: tuple[dict[str, int], dict[str, int],
                                                dict[str, int]],
                  state: DeviceState, timing: str) -> StatusRecord:
    """The ``StatusRecord`` of a status cycle sent at ``time_ns`` with ``signals``
    (``status_signals``): every signal by name, DeviceState and TimingMode by their names."""
    s1, s2, s3 = signals
    return {"time_ns": time_ns, **s1, "DeviceState": state.name,
            **s2, "TimingMode": timing.upper(), **s3}
