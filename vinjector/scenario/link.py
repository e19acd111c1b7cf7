"""The runner's end of the bus, built on ``vinjector.testing.EcuClient``.

``EcuClient`` fills in the E2E counter and CRC (through ``vinjector.wire.Codec``), keeps the
cyclic engine state going, pairs each ``VINJ_InjectionResult`` + ``VINJ_InjectionResult2``
with its command and checks the device's own E2E. This module adds what a scenario needs on
top: results as numbers (choice names mapped back to their values), a time-stamped log of
every frame received (frame counts, "the next VINJ_Status"), frames spoilt on purpose
(the encoded frame of a message cut short, sent as remote or FD, with a wrong CRC or
counter), and giving up on commands that are not answered in time.
"""

from __future__ import annotations

import collections
import threading
from dataclasses import dataclass, field
from typing import Any

import can

from vinjector.scenario import dbc as names
from vinjector.wire.e2e import COUNTER_MAX, next_counter, previous_counter

_DEFAULT_CHOICES = ("NOT_AVAILABLE", "DEFAULT", "NO_OVERRIDE", "NONE")


@dataclass(eq=False)
class Pending:
    """One command sent (a frame the device answers) and, once in, its result."""

    handle: Any  # vinjector.testing.PendingCommand
    tag: str = ""
    group: int = 0  # which expectation set applies (pulse of a pattern, sweep point)
    lost_after: float = 1.0  # seconds after sending
    signals: dict[str, float] = field(default_factory=dict)  # the result, as numbers

    @property
    def t_sent(self) -> float:
        return self.handle.sent_time

    @property
    def answered(self) -> bool:
        return self.handle.result is not None

    @property
    def latency_s(self) -> float | None:
        r = self.handle.result
        return None if r is None else r.latency_s


class Wire:
    """The DBC's messages through ``vinjector.wire.Codec``: whole-message defaults,
    encoding, and numbers for choice names."""

    def __init__(self, db):
        from vinjector.wire import Codec

        self.db = db
        self.codec = Codec(db)
        self.by_name = {m.name: m for m in db.messages}
        self.cmd_id = self.by_name[names.COMMAND].frame_id
        self._defaults = {m.name: self._make_defaults(m) for m in db.messages}
        self._choice_values: dict[str, dict[str, float]] = {}
        for m in db.messages:
            for s in m.signals:
                for raw, name in (s.choices or {}).items():
                    self._choice_values.setdefault(s.name, {})[str(name)] = (
                        float(raw) * s.scale + s.offset)

    @staticmethod
    def _make_defaults(msg) -> dict[str, float]:
        out = {}
        for sig in msg.signals:
            if sig.name in names.E2E_SIGNALS:
                continue
            value = 0.0
            for raw, choice in (sig.choices or {}).items():
                if str(choice) in _DEFAULT_CHOICES:
                    value = float(raw) * sig.scale + sig.offset
                    break
            else:
                if sig.minimum is not None and sig.minimum > 0:
                    value = sig.minimum
            out[sig.name] = value
        return out

    def complete(self, name: str, signals: dict[str, float]) -> dict[str, float]:
        """``signals`` with a value for every other signal (the codec encodes whole
        messages): the choice meaning "not available"/"default"/"none" where the DBC has
        one, else 0 or the minimum."""
        return {**self._defaults[name], **signals}

    def encode(self, name: str, signals: dict[str, float], counter: int, *,
               check: bool = True, crc: int | None = None) -> bytes:
        return self.codec.encode(name, self.complete(name, signals), counter, check=check,
                                 crc=crc)

    def good_crc(self, name: str, data: bytes) -> int:
        from vinjector.wire import e2e_crc

        spec = self.codec.spec(name)
        return e2e_crc(spec.frame_id, data, spec.crc_index)

    def numbers(self, values: dict[str, Any]) -> dict[str, float]:
        """Decoded values (choice names as str) -> numbers (a choice's physical value)."""
        out = {}
        for k, v in values.items():
            if isinstance(v, str):
                v = self._choice_values.get(k, {}).get(v)
                if v is None:
                    continue
            out[k] = float(v)
        return out

    def decode(self, frame_id: int, data: bytes) -> dict[str, float]:
        """Physical values, choices as numbers, without checks."""
        spec = self.codec.spec(frame_id)
        raw = self.codec.raw(frame_id, data)
        return {k: raw[k] * spec.signals[k].factor + spec.signals[k].offset for k in raw}


class Link:
    """An ``EcuClient`` on ``bus`` plus the frame log and the spoilt frames."""

    def __init__(self, bus: can.BusABC, wire: Wire, recorder=None):
        from vinjector.testing import EcuClient

        self.wire = wire
        self.recorder = recorder
        self.ecu = EcuClient(bus=bus, codec=wire.codec, keep_results=10_000)
        self.clock = self.ecu.clock     # the bus's: virtual time on a VirtualTimeBus
        # Every frame received in the last frames_keep_s (the runner widens it to its longest
        # window): a long run keeps a bounded log.
        self.frames: collections.deque[tuple[float, int, bytes]] = collections.deque()
        self.frames_keep_s = 120.0
        self._frames_cv = threading.Condition()
        if recorder is not None:
            self.ecu.on_frame = lambda msg: recorder.frame("rx", msg)
        # On the wall clock the client's receiver thread fills the log while the runner
        # reads it and waits on it; in virtual time both are the one thread.
        self.ecu.on_frame_data = self._log_frame if self.clock.virtual else self._on_frame
        self.engine_signals: dict[str, float] | None = None
        self.ecu.start()

    # -- receiving -------------------------------------------------------------------

    def _on_frame(self, t: float, frame_id: int, data: bytes) -> None:
        with self._frames_cv:
            self._log_frame(t, frame_id, data)
            self._frames_cv.notify_all()

    def _log_frame(self, t: float, frame_id: int, data: bytes) -> None:
        frames = self.frames
        frames.append((t, frame_id, data))
        while frames[0][0] < t - self.frames_keep_s:
            frames.popleft()

    @property
    def results_count(self) -> int:
        return self.ecu.results_received

    def results_since(self, count: int) -> list:
        """The results received after ``results_count`` was ``count``."""
        with self.ecu._lock:
            new = self.ecu.results_received - count
            return list(self.ecu.results)[-new:] if new > 0 else []

    @property
    def unmatched(self) -> list:
        return self.ecu.unmatched

    @property
    def e2e_errors(self) -> list[str]:
        return self.ecu.e2e_errors

    def frames_since(self, t0: float, frame_id: int | None = None):
        with self._frames_cv:
            out = []
            for f in reversed(self.frames):
                if f[0] < t0:
                    break
                if frame_id is None or f[1] == frame_id:
                    out.append(f)
            return out[::-1]

    def next_frame(self, frame_id: int, after: float, timeout: float):
        """The first frame with ``frame_id`` received after ``after`` (waiting up to
        ``timeout``), or None."""
        found: list = []

        def arrived() -> bool:
            found[:] = self.frames_since(after, frame_id)[:1]
            return bool(found)

        with self._frames_cv:
            self.clock.wait_for(arrived, timeout, cv=self._frames_cv)
            return found[0] if found else None

    def wait_answered(self, pendings: list[Pending]) -> None:
        """Until each of ``pendings`` is answered or past its ``lost_after`` (then the client
        stops waiting for it); fills in each answered one's ``signals``."""
        for p in pendings:
            result = p.handle.result        # (p.answered, read once: per command)
            if result is None:
                left = p.t_sent + p.lost_after - self.clock.now_s()
                try:
                    self.ecu.await_result(p.handle, timeout=max(0.0, left))
                except TimeoutError:
                    pass
                result = p.handle.result
            if result is not None and not p.signals:
                p.signals = self.wire.numbers(result.signals)

    # -- sending ---------------------------------------------------------------------

    def _record_tx(self, frame_id: int, data: bytes, **flags) -> None:
        if self.recorder is not None:
            self.recorder.frame("tx", can.Message(arbitration_id=frame_id, data=data,
                                                  is_extended_id=False, **flags))

    def send_command(self, signals: dict[str, float], tag: str = "", group: int = 0,
                     lost_after: float = 1.0) -> Pending:
        s = self.wire.complete(names.COMMAND, signals)
        handle = self.ecu.send_command(s["Cylinder"], s["PulseType"], s["EnergizingTime"],
                                       s["StartDelay"])
        if self.recorder is not None:
            self._record_tx(self.wire.cmd_id, handle.data)
        return Pending(handle, tag, group, lost_after)

    def send_message(self, name: str, signals: dict[str, float]) -> None:
        data = self.ecu.send_signals(name, self.wire.complete(name, signals))
        self._record_tx(self.wire.by_name[name].frame_id, data)

    def set_engine_state(self, signals: dict[str, float], period_s: float | None,
                         cyclic: bool = True) -> None:
        """Send ``ECU_EngineState`` with these signals changed, cyclically from now on
        (or once, stopping the cyclic sending, when not ``cyclic``)."""
        merged = dict(self.engine_signals or self.wire.complete(names.ENGINE_STATE, {}))
        merged.update(signals)
        self.engine_signals = merged
        args = (merged["RailPressure"], merged["EngineSpeed"], merged["FuelTemperature"],
                merged["SupplyVoltage"])
        if not cyclic:
            self.ecu.stop_engine_state()
            self.ecu.send_engine_state(*args)
        else:
            if period_s is not None:
                self.ecu.stop_engine_state()
            elif not self.engine_running:
                # The DBC's GenMsgCycleTime (10 ms for the project's DBC).
                cycle_ms = self.wire.by_name[names.ENGINE_STATE].cycle_time
                period_s = cycle_ms / 1000.0 if cycle_ms else None
            self.ecu.start_engine_state(*args, **({"period_s": period_s} if period_s else {}))

    @property
    def engine_running(self) -> bool:
        return self.ecu.engine_state_running

    def send_spoilt(self, step, reply: bool, tag: str, lost_after: float) -> Pending | None:
        """Send a ``raw`` step's frame; a Pending when a reply is expected."""
        spec = self.wire.codec.spec(step.message) if step.message else None
        if spec is None:
            data = step.data or b""
            if step.dlc is not None:
                data = (data + bytes(64))[: step.dlc]
            return self._send_raw(step.frame_id, data, step, reply, tag, lost_after)
        name = step.message
        length = step.dlc if step.dlc is not None else spec.length
        spoilt = (step.crc != "good" or length != spec.length or step.remote or step.fd
                  or step.error_frame or step.extended)
        # Spoilt frames use the client's next counter without consuming it.
        nxt = self.ecu.next_counter(name)
        if step.counter == "next":
            counter = nxt
        elif step.counter == "repeat":
            counter = previous_counter(nxt)
        elif step.counter == "jump":
            counter = next_counter(nxt)
        else:
            counter = int(step.counter)
        if not spoilt and 0 <= counter <= COUNTER_MAX:
            # A well-formed frame: the client's sequence continues from its counter.
            if name == names.COMMAND and reply:
                s = self.wire.complete(name, step.signals)
                handle = self.ecu.send_command(s["Cylinder"], s["PulseType"],
                                               s["EnergizingTime"], s["StartDelay"],
                                               counter=counter, check=False)
                self._record_tx(spec.frame_id, handle.data)
                return Pending(handle, tag, 0, lost_after)
            data = self.ecu.send_signals(name, self.wire.complete(name, step.signals),
                                         counter=counter, check=False)
            self._record_tx(spec.frame_id, data)
            return None
        # Spoilt (or counter 15): encoded here and sent as it is; the counter is not used up.
        crc = None
        if isinstance(step.crc, int) and not isinstance(step.crc, bool):
            crc = step.crc
        data = self.wire.encode(name, step.signals, counter, check=False, crc=crc)
        if step.crc == "bad":
            buf = bytearray(data)
            buf[spec.crc_index] ^= 0xFF
            data = bytes(buf)
        if length != spec.length:
            data = (data + bytes(64))[:length]
        return self._send_raw(spec.frame_id, data, step, reply, tag, lost_after)

    def _send_raw(self, frame_id, data, step, reply, tag, lost_after) -> Pending | None:
        if step.remote:
            payload, dlc = b"", len(data)
        else:
            payload, dlc = data, None
        handle = self.ecu.send_raw(frame_id, payload, is_extended_id=step.extended,
                                   is_remote_frame=step.remote, is_fd=step.fd,
                                   is_error_frame=step.error_frame, dlc=dlc,
                                   expect_result=reply)
        if self.recorder is not None:
            self.recorder.frame("tx", can.Message(
                arbitration_id=frame_id, data=payload, is_extended_id=step.extended,
                is_remote_frame=step.remote, is_fd=step.fd, is_error_frame=step.error_frame,
                dlc=dlc))
        return None if handle is None else Pending(handle, tag, 0, lost_after)

    def close(self) -> None:
        self.ecu.close()
