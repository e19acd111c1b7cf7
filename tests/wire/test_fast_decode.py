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


def _frames(spec, seed: str, count: int = 1500):
    """Random frames of every kind: random bytes of any length up to 10, values in range (a
    third a good frame) or a near miss, mostly with a good CRC so that the values are what
    the checks look at."""
    rng = random.Random(seed)
    for k in range(count):
        if k % 5 == 0:
            yield bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 10)))
            continue
        raw = {n: min(rng.randint(sig.raw_min, sig.raw_max + (k % 3 == 2)), (1 << sig.bits) - 1)
               for n, sig in spec.signals.items()}
        raw["Counter"] = rng.randint(0, 15)
        raw["CRC"] = 0
        data = spec.pack(raw)
        if k % 7:
            data[spec.crc_index] = e2e.e2e_crc(spec.frame_id, data, spec.crc_index)
        yield bytes(data)


def _outcome(decode, data):
    try:
        return "values", list(decode(data).items())
    except WireError as exc:
        return type(exc).__name__, exc.status, str(exc)


@pytest.mark.parametrize("name", [n for n in MESSAGE_NAMES if n in CODEC.specs])
def test_a_decoder_is_the_checked_decode_even_for_malformed_frames(name):
    """``Codec.decoder(name)`` (the ECU's receive path) gives what the checks alone give: the
    same values in the same order, or the same error with the same status and words; for a
    bytearray (a can.Message's data) as for bytes."""
    decoder = CODEC.decoder(name)
    outcomes = set()
    for data in _frames(CODEC.spec(name), name):
        ref = _outcome(lambda d: SLOW.decode(name, d), data)
        assert _outcome(decoder, data) == ref, data.hex()
        assert _outcome(decoder, bytearray(data)) == ref, data.hex()
        outcomes.add(ref[0])
    assert {"values", "FrameError"} <= outcomes, outcomes


def _big_endian(db):
    msg = db.get_message_by_name("VINJ_InjectionResult")
    sig = msg.get_signal_by_name("HydraulicDelay")
    sig.byte_order = "big_endian"
    sig.start = 55        # big-endian start bit of the same bytes 6..7
    msg.refresh()
    return msg.name


def _wide_choices(db):
    msg = db.get_message_by_name("ECU_InjectionCmd")
    et = msg.get_signal_by_name("EnergizingTime")      # 16 bits, every valid value named
    et.minimum, et.maximum = 0, 2
    et.choices = {0: "SHORT", 1: "MEDIUM", 2: "LONG"}
    sd = msg.get_signal_by_name("StartDelay")          # 24 bits, a name beyond the range
    sd.choices = {0xFFFFFF: "LATER"}
    msg.refresh()
    return msg.name


@pytest.mark.parametrize("change", [_big_endian, _wide_choices])
def test_the_fast_decoder_of_another_dbc_is_the_checked_decode(tmp_path, change):
    """A DBC the int layout does not cover (a big-endian signal: cantools packs it, through
    checked_unpacker and the conversion), and wide signals with choices (an enumerated one,
    a name outside the range) decode as the checks alone decode."""
    import os

    import cantools

    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    db = cantools.database.load_file(os.path.join(root, "dbc", "vinjector.dbc"))
    name = change(db)
    path = tmp_path / "changed.dbc"
    path.write_text(db.as_dbc_string())
    codec, slow = Codec(str(path)), Codec(str(path))
    slow._fast_decoders = {n: (lambda data: None) for n in MESSAGE_NAMES}
    spec = codec.spec(name)
    assert (spec.layout is None) == (change is _big_endian)
    decoder = codec.decoder(name)
    seen = set()
    for data in _frames(spec, change.__name__, 1500):
        ref = _outcome(lambda d: slow.decode(name, d), data)
        assert _outcome(decoder, data) == ref, data.hex()
        seen.add(ref[0])
    if change is _wide_choices:       # the names decode, and the values between them refuse
        good = codec.encode(name, {"Cylinder": 1, "PulseType": "MAIN",
                                   "EnergizingTime": "LONG", "StartDelay": "LATER"}, 3)
        assert decoder(good)["EnergizingTime"] == "LONG"
        assert decoder(good)["StartDelay"] == "LATER"
        spoilt = bytearray(good)
        spoilt[3] = 3                 # EnergizingTime 3: in its bits, not a name
        spoilt[0] = e2e.e2e_crc(spec.frame_id, spoilt)
        assert _outcome(decoder, bytes(spoilt)) == _outcome(
            lambda d: slow.decode(name, d), bytes(spoilt))
        assert _outcome(decoder, bytes(spoilt))[0] == "SignalError"
    assert {"values", "FrameError"} <= seen, seen


class _Float(float):
    """Not exactly a float: takes ``SignalSpec.to_raw``'s general path."""


def _to_raw(sig, value):
    try:
        return sig.to_raw("M", value, True)
    except WireError as exc:
        return type(exc).__name__, exc.status, str(exc)


def test_to_raw_of_a_float_is_the_general_paths():
    """A float on a signal without scaling (500.0 us from a scenario) takes a fast path:
    the same raw value or the same refusal as the general path, for every signal of the
    contract, values in range, out of it, at .5, negative zero, NaN and infinities."""
    rng = random.Random(11)
    tried = 0
    for spec in CODEC.specs.values():
        for sig in spec.signals.values():
            values = [-0.0, 0.5, 1.5, 2.5, -0.5, float("nan"), float("inf"), float("-inf"),
                      float(sig.raw_min), float(sig.raw_max), sig.raw_max + 0.5,
                      sig.raw_max + 1.0, sig.raw_min - 1.0, *map(float, sig.choices)]
            values += [rng.uniform(sig.raw_min - 3, sig.raw_max + 3) for _ in range(30)]
            values += [float(rng.randint(sig.raw_min, sig.raw_max)) for _ in range(30)]
            for v in values:
                assert _to_raw(sig, v) == _to_raw(sig, _Float(v)), (spec.name, sig.name, v)
                tried += 1
    assert tried > 2000
