"""The runner's end of the bus: frames out with E2E, results in and paired with commands.

Frames are encoded by ``vinjector.wire.Codec`` (counter and CRC filled in as the DBC
describes; spoiled on purpose only by ``raw`` steps).
A receive thread timestamps every frame, and pairs each result half
(``VINJ_InjectionResult`` / ``VINJ_InjectionResult2``) with the earliest outstanding command
that has the same echo (``CmdCounter``, ``Cylinder``, ``PulseType``).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import can

from vinjector.scenario import dbc as names

_DEFAULT_CHOICES = ("NOT_AVAILABLE", "DEFAULT", "NO_OVERRIDE", "NONE")


def _e2e():
    from vinjector.wire import e2e

    return e2e


@dataclass
class Pending:
    """One frame sent that expects (or must not get) a result."""

    key: tuple[int, int, int]  # (Counter, Cylinder, PulseType) raw, as the device echoes
    t_sent: float
    tag: str = ""
    group: int = 0  # which expectation set applies (pulse of a pattern, sweep point)
    halves: dict[str, dict[str, float]] = field(default_factory=dict)
    t_halves: dict[str, float] = field(default_factory=dict)
    lost_after: float = 1.0  # seconds after t_sent

    def complete(self, n_halves: int) -> bool:
        return len(self.halves) >= n_halves

    @property
    def signals(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for name in sorted(self.halves, key=lambda n: (n != names.RESULT, n)):
            for k, v in self.halves[name].items():
                out.setdefault(k, v)
        return out

    @property
    def t_reply(self) -> float | None:
        return max(self.t_halves.values()) if self.t_halves else None

    @property
    def latency_s(self) -> float | None:
        t = self.t_reply
        return None if t is None else t - self.t_sent


class Wire:
    """Encoding and decoding of the DBC's messages through ``vinjector.wire.Codec``
    (physical values; choices as their numbers)."""

    def __init__(self, db):
        from vinjector.wire import Codec

        self.db = db
        self.codec = Codec(db)
        self.by_name = {m.name: m for m in db.messages}
        self.by_id = {m.frame_id: m for m in db.messages}
        self.result_msgs = names.result_messages(db)
        self.result_ids = {m.frame_id: m.name for m in self.result_msgs}
        self.cmd = self.by_name[names.COMMAND]
        self._defaults = {m.name: self._make_defaults(m) for m in db.messages}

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

    def defaults(self, name: str) -> dict[str, float]:
        """A value for every signal (the codec encodes whole messages only): the choice
        meaning "not available"/"default"/"none" where the DBC has one, else 0 or the
        minimum."""
        return dict(self._defaults[name])

    def encode(self, name: str, signals: dict[str, float], counter: int, *,
               check: bool = True, crc: int | None = None) -> bytes:
        values = self.defaults(name)
        values.update(signals)
        return self.codec.encode(name, values, counter, check=check, crc=crc)

    def good_crc(self, name: str, data: bytes) -> int:
        spec = self.codec.spec(name)
        return _e2e().e2e_crc(spec.frame_id, data, spec.crc_index)

    def decode(self, frame_id: int, data: bytes) -> dict[str, float]:
        """Physical values, choices as numbers, no checks."""
        spec = self.codec.spec(frame_id)
        raw = self.codec.raw(frame_id, data)
        return {k: raw[k] * spec.signals[k].factor + spec.signals[k].offset for k in raw}

    def command_key(self, data: bytes) -> tuple[int, int, int]:
        """The echo the device sends for a command frame with these bytes (zero-padded)."""
        raw = self.codec.raw(names.COMMAND, bytes(data))
        return int(raw["Counter"]), int(raw["Cylinder"]), int(raw["PulseType"])


class Link:
    """Send frames, receive and pair results; thread-safe sending."""

    def __init__(self, bus: can.BusABC, wire: Wire, recorder=None):
        self.bus = bus
        self.wire = wire
        self.recorder = recorder
        self.counters: dict[str, Any] = {}
        self.last_counter: dict[str, int] = {}
        self._send_lock = threading.Lock()
        self.cond = threading.Condition()
        self.pending: deque[Pending] = deque()
        self.unmatched: list[tuple[float, str, dict]] = []
        self.frames: list[tuple[float, int, bytes]] = []  # every frame received
        self.sent = 0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._rx, name="scenario-rx", daemon=True)
        self._thread.start()

    # -- sending ---------------------------------------------------------------------

    def counter_for(self, name: str):
        if name not in self.counters:
            self.counters[name] = _e2e().AliveCounter()
        return self.counters[name]

    def send_raw(self, msg: can.Message) -> float:
        with self._send_lock:
            t = time.perf_counter()
            self.bus.send(msg)
            self.sent += 1
        if self.recorder is not None:
            self.recorder.frame("tx", msg)
        return t

    def frame(self, name: str, signals: dict[str, float]) -> can.Message:
        """A good, E2E-protected frame of message ``name`` (consumes the next counter)."""
        with self._send_lock:
            counter = self.counter_for(name).next()
        self.last_counter[name] = counter
        data = self.wire.encode(name, signals, counter)
        return can.Message(arbitration_id=self.wire.by_name[name].frame_id, data=data,
                           is_extended_id=False)

    def send_message(self, name: str, signals: dict[str, float]) -> float:
        return self.send_raw(self.frame(name, signals))

    def send_command(self, signals: dict[str, float], tag: str = "", group: int = 0,
                     lost_after: float = 1.0) -> Pending:
        msg = self.frame(names.COMMAND, signals)
        return self.send_expecting(msg, tag, group, lost_after)

    def send_expecting(self, msg: can.Message, tag: str = "", group: int = 0,
                       lost_after: float = 1.0) -> Pending:
        """Send ``msg``, a frame the device answers; the result will be paired with it."""
        p = Pending(self.wire.command_key(msg.data if not msg.is_remote_frame else b""), 0.0,
                    tag, group, lost_after=lost_after)
        with self.cond:
            self.pending.append(p)
        try:
            p.t_sent = self.send_raw(msg)
        except BaseException:
            with self.cond:
                self.pending.remove(p)
            raise
        return p

    # -- receiving -------------------------------------------------------------------

    def _rx(self) -> None:
        n_halves = len(self.wire.result_msgs)
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=0.05)
            except Exception as exc:  # noqa: BLE001 - reported by the runner
                self.error = exc
                return
            if msg is None:
                continue
            t = time.perf_counter()
            if self.recorder is not None:
                self.recorder.frame("rx", msg)
            data = bytes(msg.data)
            with self.cond:
                self.frames.append((t, msg.arbitration_id, data))
                name = self.wire.result_ids.get(msg.arbitration_id)
                if name is not None and not msg.is_remote_frame and len(data) >= 8:
                    try:
                        sigs = self.wire.decode(msg.arbitration_id, data)
                    except Exception:  # noqa: BLE001 - a malformed result is stray
                        self.unmatched.append((t, name, {"raw": data.hex()}))
                    else:
                        self._pair(t, name, sigs, n_halves)
                self.cond.notify_all()

    def _pair(self, t: float, name: str, sigs: dict[str, float], n_halves: int) -> None:
        key = (int(sigs.get("CmdCounter", -1)), int(sigs.get("Cylinder", -1)),
               int(sigs.get("PulseType", -1)))
        target = None
        for p in self.pending:
            if name not in p.halves and p.key == key:
                target = p
                break
        if target is None:
            for p in self.pending:
                if name not in p.halves and p.key[0] == key[0]:
                    target = p
                    break
        if target is None:
            self.unmatched.append((t, name, sigs))
            return
        target.halves[name] = sigs
        target.t_halves[name] = t
        if target.complete(n_halves):
            self.pending.remove(target)

    def wait_answered(self, pendings: list[Pending], extra_s: float = 0.0) -> None:
        """Until every one of ``pendings`` is complete or past its ``lost_after``."""
        n_halves = len(self.wire.result_msgs)
        with self.cond:
            while True:
                now = time.perf_counter()
                waiting = [p for p in pendings if not p.complete(n_halves)
                           and now < p.t_sent + p.lost_after + extra_s]
                if not waiting:
                    break
                limit = min(p.t_sent + p.lost_after + extra_s for p in waiting)
                self.cond.wait(timeout=max(0.001, min(0.1, limit - now)))
            # What is still outstanding is lost: stop pairing results with it.
            for p in pendings:
                if not p.complete(n_halves) and p in self.pending:
                    self.pending.remove(p)

    def frames_since(self, t0: float, frame_id: int | None = None) -> list[tuple[float, int, bytes]]:
        with self.cond:
            return [f for f in self.frames if f[0] >= t0 and (frame_id is None or f[1] == frame_id)]

    def next_frame(self, frame_id: int, after: float, timeout: float):
        """The first frame with ``frame_id`` received after ``after``, waiting up to
        ``timeout`` from now; None if none came."""
        end = time.perf_counter() + timeout
        with self.cond:
            start = 0
            while True:
                for i in range(start, len(self.frames)):
                    f = self.frames[i]
                    if f[1] == frame_id and f[0] >= after:
                        return f
                start = len(self.frames)
                now = time.perf_counter()
                if now >= end:
                    return None
                self.cond.wait(timeout=min(0.05, end - now))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


class CyclicSender:
    """Sends one message cyclically (the engine state), its signals changeable at any time."""

    def __init__(self, link: Link, name: str, period_s: float):
        self.link = link
        self.name = name
        self.period_s = period_s
        self.signals: dict[str, float] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def update(self, signals: dict[str, float], period_s: float | None = None) -> None:
        with self._lock:
            self.signals.update(signals)
            if period_s:
                self.period_s = period_s
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="scenario-cyclic",
                                            daemon=True)
            self._thread.start()

    def send_once(self) -> None:
        with self._lock:
            signals = dict(self.signals)
        self.link.send_message(self.name, signals)

    def _run(self) -> None:
        next_t = time.perf_counter()
        while not self._stop.is_set():
            try:
                self.send_once()
            except Exception as exc:  # noqa: BLE001 - reported by the runner
                self.error = exc
                return
            next_t += self.period_s
            delay = next_t - time.perf_counter()
            if delay < -self.period_s:  # fell behind (a stalled host): do not burst
                next_t = time.perf_counter()
                delay = 0
            self._stop.wait(max(0.0, delay))

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None
