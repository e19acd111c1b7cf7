"""``Codec.decode``'s fast path (a frame that passes every check decoded without a raw
dict) gives exactly what the checked path gives, and refuses exactly what it refuses."""

from __future__ import annotations

import random

import pytest

from vinjector.wire import MESSAGE_NAMES, Codec, WireError, e2e
from vinjector.wire.codec import _fast_decoder

CODEC = Codec()
SLOW = Codec()
SLOW._fast_decoders = {n: (lambda data: None) for n in MESSAGE_NAMES}   # the checks only


def _checked_slow(spec, data: bytes):
    try:
        return SLOW.decode(spec.name, data)
    except WireError:
        return None


@pytest.mark.parametrize("name", [n for n in MESSAGE_NAMES if n in CODEC.specs])
def test_fast_decode_is_the_checked_decode(name):
    spec = CODEC.spec(name)
    fast = _fast_decoder(spec)
    rng = random.Random(name)
    decoded = 0
    for k in range(2000):
        if k % 3 == 0:     # random bytes
            data = bytearray(rng.getrandbits(8) for _ in range(spec.length))
        else:              # every value in range (a third of them a good frame), or a near miss
            raw = {n: rng.randint(sig.raw_min, sig.raw_max + (k % 3 == 2))
                   for n, sig in spec.signals.items()}
            raw["Counter"] = rng.randint(0, 15)
            raw["CRC"] = 0
            data = spec.pack(raw)
        if k % 3 or k % 2:   # mostly a good CRC, so that the values are what is checked
            data[spec.crc_index] = e2e.e2e_crc(spec.frame_id, data, spec.crc_index)
        data = bytes(data)
        ref = _checked_slow(spec, data)
        got = fast(data)
        assert (got is None) == (ref is None), data.hex()
        if got is not None:
            assert list(got.items()) == list(ref.items())     # same keys, same order
            decoded += 1
    assert decoded > 300
