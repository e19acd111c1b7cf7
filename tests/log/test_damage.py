"""Where a log stops being readable, and why: a file cut short is read up to its last whole
record and says so (``LogFile.damage``, and a note from ``report`` and ``replay``); a record
no killed writer leaves (a length or chunk size beyond any record's) is refused with its
offset."""

from __future__ import annotations

import io
import json

import pytest

from vinjector.cli import main
from vinjector.errors import UsageError
from vinjector.log.reader import MAX_CHUNK_BYTES, MAX_RECORD_BYTES, LogFile

CHUNK = 0x06
N = 200


def _log() -> bytes:
    """A complete MCAP file of ``N`` frames in several small chunks."""
    from mcap.writer import CompressionType, Writer

    buf = io.BytesIO()
    w = Writer(buf, chunk_size=2048, compression=CompressionType.NONE)
    w.start("", "vinjector-test")
    schema = w.register_schema("record", "jsonschema", b"{}")
    channel = w.register_channel("/can/rx", "json", schema)
    for k in range(N):
        body = {"timestamp": 1.0 + k, "arbitration_id": 0x100, "is_extended_id": False,
                "dlc": 1, "data": [k % 256]}
        w.add_message(channel, log_time=k, publish_time=k, data=json.dumps(body).encode())
    w.finish()
    return buf.getvalue()


def _records(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of each record after the magic."""
    out, pos = [], 8
    while pos + 9 <= len(data) - 8:
        length = int.from_bytes(data[pos + 1:pos + 9], "little")
        out.append((pos, data[pos], length))
        pos += 9 + length
    return out


@pytest.fixture(scope="module")
def good() -> bytes:
    return _log()


def _chunks(data):
    return [(pos, length) for pos, op, length in _records(data) if op == CHUNK]


def _write(tmp_path, data: bytes):
    path = tmp_path / "run.mcap"
    path.write_bytes(data)
    return path


def test_a_complete_file_has_no_damage(tmp_path, good):
    assert len(_chunks(good)) >= 4
    log = LogFile(_write(tmp_path, good))
    assert log.complete and log.damage is None
    assert len(list(log.messages())) == N


def test_a_file_cut_inside_a_chunk_says_at_which_byte(tmp_path, good):
    pos, length = _chunks(good)[2]
    log = LogFile(_write(tmp_path, good[:pos + 100]))
    assert not log.complete
    frames = list(log.messages())
    assert 0 < len(frames) < N           # the two whole chunks before it are read
    assert log.damage == (f"{log.path} is cut short: read up to byte {pos} of {pos + 100}; "
                          f"the file ends inside the Chunk record at byte {pos} ({length} "
                          f"bytes, 91 of them in the file); the 100 bytes from there are "
                          "not read")


def test_a_file_cut_between_records_says_the_footer_is_missing(tmp_path, good):
    pos, _ = _chunks(good)[2]
    log = LogFile(_write(tmp_path, good[:pos]))
    assert log.damage == (f"{log.path} is cut short: read up to byte {pos} of {pos}; the "
                          "writer did not finish (no footer)")


def test_a_file_cut_inside_a_record_header(tmp_path, good):
    pos, _ = _chunks(good)[1]
    log = LogFile(_write(tmp_path, good[:pos + 4]))
    assert f"ends inside the header of a record at byte {pos}" in log.damage


def test_a_chunk_failing_its_crc_ends_the_scan_there_and_says_so(tmp_path, good):
    pos, length = _chunks(good)[1]
    bad = bytearray(good)
    bad[pos + 9 + length - 5] ^= 0xFF        # a byte of the chunk's records
    cut = bytes(bad[:_chunks(good)[3][0]])   # no summary: read linearly
    log = LogFile(_write(tmp_path, cut))
    list(log.messages())
    assert f"read up to byte {pos} of {len(cut)}; the Chunk record at byte {pos} cannot be " \
           "read" in log.damage
    assert f"the {len(cut) - pos} bytes from there are not read" in log.damage


@pytest.mark.parametrize("claim", [MAX_RECORD_BYTES + 1, 2**62, 2**64 - 1])
def test_a_hostile_record_length_is_refused_with_its_offset(tmp_path, good, claim):
    pos, _ = _chunks(good)[2]
    bad = bytearray(good[:pos + 100])
    bad[pos + 1:pos + 9] = claim.to_bytes(8, "little")
    log = LogFile(_write(tmp_path, bytes(bad)))
    with pytest.raises(UsageError, match=f"damaged MCAP file: the Chunk record at byte {pos} "
                       f"claims {claim} bytes, more than the {MAX_RECORD_BYTES}"):
        list(log.messages())


def test_a_plausible_length_past_the_end_is_a_cut_not_a_refusal(tmp_path, good):
    pos, _ = _chunks(good)[2]
    bad = bytearray(good[:pos + 100])
    bad[pos + 1:pos + 9] = MAX_RECORD_BYTES.to_bytes(8, "little")
    log = LogFile(_write(tmp_path, bytes(bad)))
    list(log.messages())
    assert f"({MAX_RECORD_BYTES} bytes, 91 of them in the file)" in log.damage


def test_a_chunk_claiming_a_huge_uncompressed_size_is_refused(tmp_path, good):
    pos, _ = _chunks(good)[1]
    bad = bytearray(good[:_chunks(good)[3][0]])
    # The chunk's body: start time u64, end time u64, uncompressed size u64, ...
    bad[pos + 9 + 16:pos + 9 + 24] = (MAX_CHUNK_BYTES + 1).to_bytes(8, "little")
    log = LogFile(_write(tmp_path, bytes(bad)))
    with pytest.raises(UsageError, match=f"the Chunk record at byte {pos}: a chunk of "
                       f"{MAX_CHUNK_BYTES + 1} bytes"):
        list(log.messages())


def test_report_and_replay_say_where_a_cut_file_ends(tmp_path, good, capsys):
    pos, _ = _chunks(good)[2]
    path = _write(tmp_path, good[:pos + 100])
    note = f"note: {path} is cut short: read up to byte {pos} of {pos + 100}"
    assert main(["report", str(path)]) == 0
    assert note in capsys.readouterr().out
    assert main(["report", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["damage"].startswith(note[len("note: "):])
    assert main(["replay", str(path), "--verify"]) == 1     # no shots in it
    assert note in capsys.readouterr().out
    full = _write(tmp_path, good)
    assert main(["report", str(full), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["damage"] is None


def test_report_refuses_a_hostile_length_in_one_line(tmp_path, good, capsys):
    pos, _ = _chunks(good)[2]
    bad = bytearray(good[:pos + 100])
    bad[pos + 1:pos + 9] = (2**62).to_bytes(8, "little")
    path = _write(tmp_path, bytes(bad))
    for argv in (["report", str(path)], ["replay", str(path), "--verify"],
                 ["replay", str(path), "--to-bus", "--as-fast-as-possible"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"the Chunk record at byte {pos} claims" in err
