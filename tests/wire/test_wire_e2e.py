"""E2E protection: CRC-8 SAE J1850 and the alive counter."""

import pytest

from vinjector.wire import e2e
from vinjector.wire.e2e import (
    AliveCounter,
    CounterChecker,
    CounterStatus,
    crc8_sae_j1850,
    e2e_crc,
    next_counter,
    protect,
)


def bitwise_crc8(data: bytes, poly=0x1D, init=0xFF, xorout=0xFF) -> int:
    """An independent, bit-at-a-time implementation (no table)."""
    crc = init
    for byte in data:
        for bit in range(7, -1, -1):
            top = (crc >> 7) & 1
            crc = (crc << 1) & 0xFF
            if top ^ ((byte >> bit) & 1):
                crc ^= poly
    return crc ^ xorout


def test_check_value_of_123456789_is_0x4b():
    # The catalogued check value of CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF).
    assert crc8_sae_j1850(b"123456789") == 0x4B
    assert bitwise_crc8(b"123456789") == 0x4B


@pytest.mark.parametrize("data, expected", [
    # AUTOSAR CRC library's example values for CRC8 SAE J1850.
    (bytes([0x00, 0x00, 0x00, 0x00]), 0x59),
    (bytes([0xF2, 0x01, 0x83]), 0x37),
    (bytes([0x0F, 0xAA, 0x00, 0x55]), 0x79),
    (bytes([0x00, 0xFF, 0x55, 0x11]), 0xB8),
    (bytes([0x33, 0x22, 0x55, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xFF]), 0xCB),
    (bytes([0x92, 0x6B, 0x55]), 0x8C),
    (bytes([0xFF, 0xFF, 0xFF, 0xFF]), 0x74),
])
def test_known_vectors(data, expected):
    assert bitwise_crc8(data) == expected
    assert crc8_sae_j1850(data) == expected


def test_table_matches_bitwise_on_many_inputs():
    import random

    rng = random.Random(1)
    for _ in range(500):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 12)))
        assert crc8_sae_j1850(data) == bitwise_crc8(data)


def test_e2e_crc_covers_data_id_low_high_then_payload_without_crc_byte():
    payload = bytes([0xAA, 0x13, 0x02, 0xF4, 0x01, 0x00, 0x00, 0x00])   # byte 0 = CRC slot
    expected = bitwise_crc8(bytes([0x00, 0x01]) + payload[1:])          # data ID 0x100
    assert e2e_crc(0x100, payload) == expected
    # the CRC byte itself does not matter
    assert e2e_crc(0x100, b"\x00" + payload[1:]) == expected
    # the data ID does
    assert e2e_crc(0x101, payload) != expected


def test_protect_fills_counter_nibble_and_crc():
    data = protect(0x180, bytes([0, 0xF0, 1, 2, 3, 4, 5, 6]), counter=7)
    assert data[1] == 0xF7
    assert data[0] == bitwise_crc8(bytes([0x80, 0x01]) + data[1:])


def test_counter_wraps_14_to_0():
    c = AliveCounter()
    values = [c.next() for _ in range(32)]
    assert values[:16] == list(range(15)) + [0]
    assert max(values) == 14
    assert next_counter(14) == 0 and next_counter(3) == 4
    with pytest.raises(ValueError, match="outside the allowed range 0..14"):
        AliveCounter(15)


def test_counter_checker_repeat_and_jump_are_bad_then_resync():
    ch = CounterChecker()
    assert ch.check(5) is CounterStatus.OK          # first frame accepted
    assert ch.check(6) is CounterStatus.OK
    assert ch.check(6) is CounterStatus.BAD_COUNTER  # repeat
    assert ch.check(7) is CounterStatus.OK           # resynchronised
    assert ch.check(9) is CounterStatus.BAD_COUNTER  # jump of 2
    assert ch.check(10) is CounterStatus.OK          # resynchronised
    assert ch.check(15) is CounterStatus.BAD_COUNTER  # never valid
    assert ch.check(11) is CounterStatus.OK          # 15 did not become the reference


def test_counter_checker_wrap():
    ch = CounterChecker()
    for value in [13, 14, 0, 1]:
        assert ch.check(value) is CounterStatus.OK
    ch.reset()
    assert ch.check(3) is CounterStatus.OK


def test_bad_data_id():
    with pytest.raises(ValueError, match="data ID"):
        e2e.e2e_crc(0x10000, b"\0" * 8)
