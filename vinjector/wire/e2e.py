"""E2E protection of every vinjector frame (AUTOSAR E2E profile-1 manner).

The rule, pinned down so that an independent client can compute it from the DBC alone:

* ``CRC`` (byte 0): CRC-8 SAE J1850, polynomial 0x1D, start value 0xFF, no reflection,
  final XOR 0xFF, over the data ID's low byte, its high byte, then the payload bytes in
  order with the CRC byte left out. The data ID is the frame ID.
* ``Counter`` (low nibble of byte 1): alive counter 0..14, +1 per frame of that message,
  wrapping 14 -> 0. 15 is never valid.
* A receiver discards a frame whose CRC is wrong (it does not touch the counter check). A
  repeated counter or a jump of more than one against the last good frame is BAD_COUNTER,
  and that frame's counter becomes the new reference (the next frame resynchronises).
"""

from __future__ import annotations

import enum

COUNTER_MAX = 14
"""The largest alive-counter value; the counter wraps 14 -> 0."""

CRC8_SAE_J1850_POLY = 0x1D
CRC8_SAE_J1850_INIT = 0xFF
CRC8_SAE_J1850_XOROUT = 0xFF


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _make_table(CRC8_SAE_J1850_POLY)
CRC_TABLE = _TABLE
"""The CRC-8 SAE J1850 lookup table (for callers with their own tight loop)."""


def crc_start(data_id: int) -> int:
    """The CRC register after the data ID's two bytes (before the payload), for
    ``e2e_crc`` computed in a caller's own loop: then one table step per payload byte and
    the final XOR."""
    return _TABLE[_TABLE[CRC8_SAE_J1850_INIT ^ (data_id & 0xFF)] ^ (data_id >> 8)]


def crc8_sae_j1850(data: bytes | bytearray | memoryview, start: int = CRC8_SAE_J1850_INIT) -> int:
    """CRC-8 SAE J1850 of ``data`` (poly 0x1D, init 0xFF, xorout 0xFF; ``b"123456789"`` -> 0x4B).

    ``start`` is the register value before the first byte (0xFF for the standard CRC); the
    final XOR is always applied.
    """
    crc = start & 0xFF
    table = _TABLE
    for byte in bytes(data):
        crc = table[crc ^ byte]
    return crc ^ CRC8_SAE_J1850_XOROUT


def e2e_crc(data_id: int, payload: bytes | bytearray, crc_index: int = 0) -> int:
    """The E2E CRC of a frame: over ``data_id`` low byte, high byte, then ``payload``
    without the byte at ``crc_index``."""
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"data ID {data_id:#x} is outside the allowed range 0x0..0xffff")
    table = _TABLE
    crc = table[CRC8_SAE_J1850_INIT ^ (data_id & 0xFF)]
    crc = table[crc ^ (data_id >> 8)]
    for index, byte in enumerate(payload):
        if index != crc_index:
            crc = table[crc ^ byte]
    return crc ^ CRC8_SAE_J1850_XOROUT


def protect(data_id: int, payload: bytes | bytearray, counter: int, crc_index: int = 0,
            counter_index: int = 1) -> bytes:
    """``payload`` with ``counter`` written into the low nibble of byte ``counter_index``
    and the CRC into byte ``crc_index``."""
    check_counter(counter)
    buf = bytearray(payload)
    buf[counter_index] = (buf[counter_index] & 0xF0) | counter
    buf[crc_index] = e2e_crc(data_id, buf, crc_index)
    return bytes(buf)


def check_counter(counter: int) -> None:
    if not 0 <= counter <= COUNTER_MAX:
        raise ValueError(f"E2E counter {counter} is outside the allowed range 0..{COUNTER_MAX}")


def next_counter(counter: int) -> int:
    """The counter after ``counter``: +1, wrapping 14 -> 0."""
    return 0 if counter >= COUNTER_MAX else counter + 1


def previous_counter(counter: int) -> int:
    """The counter before ``counter``: -1, wrapping 0 -> 14."""
    return COUNTER_MAX if counter <= 0 else counter - 1


def counter_delta(previous: int, current: int) -> int:
    """Steps from ``previous`` to ``current`` on the 0..14 wheel (0 = repeated)."""
    return (current - previous) % (COUNTER_MAX + 1)


class CounterStatus(enum.Enum):
    OK = "OK"
    BAD_COUNTER = "BAD_COUNTER"


class AliveCounter:
    """The sender's side: ``counter.next()`` gives 0, 1, ..., 14, 0, ... (thread-unsafe;
    guard it with the send lock)."""

    def __init__(self, start: int = 0) -> None:
        check_counter(start)
        self._next = start

    def next(self) -> int:
        value = self._next
        self._next = 0 if value >= COUNTER_MAX else value + 1     # (next_counter, per frame)
        return value

    def peek(self) -> int:
        """The value ``next()`` will return, without consuming it."""
        return self._next


class CounterChecker:
    """The receiver's side for one message: ``check(counter)`` -> ``CounterStatus``.

    The first frame is accepted. After that a repeat (delta 0) or a jump of more than one is
    ``BAD_COUNTER``; the checked counter becomes the reference either way, so the next
    consecutive frame is OK again. A counter of 15 is ``BAD_COUNTER`` and does not become
    the reference. Frames that failed their CRC must not be passed in.
    """

    def __init__(self) -> None:
        self.last: int | None = None

    def reset(self) -> None:
        self.last = None

    def check(self, counter: int) -> CounterStatus:
        if not 0 <= counter <= COUNTER_MAX:
            return _BAD_COUNTER
        previous, self.last = self.last, counter
        # (counter_delta inline: per frame)
        if previous is None or (counter - previous) % (COUNTER_MAX + 1) == 1:
            return _OK
        return _BAD_COUNTER


# (an enum member read from its class costs a metaclass lookup, ~10x a global's)
_OK, _BAD_COUNTER = CounterStatus.OK, CounterStatus.BAD_COUNTER
