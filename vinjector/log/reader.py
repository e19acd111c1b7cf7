"""Read vinjector's MCAP logs, complete or cut short.

A cleanly closed file has a summary with chunk and message indexes, which ``LogFile`` uses
for time-ordered reading. A file whose writer was killed has none (and may end in a partial
record); then ``LogFile`` scans the data section linearly and stops at the first record that
is incomplete or fails its CRC, so everything that reached the disk before the crash is read;
``LogFile.damage`` says where the readable part ends and why. A record no writer leaves (one
claiming more bytes than any record may have, past the end of the file) is refused with its
offset: the file is damaged or hostile, not cut short.

>>> log = LogFile("run.mcap")
>>> log.complete                    # summary present?
>>> for m in log.messages(["/injector/1/shot"]):
...     m.topic, m.log_time_ns, m.data   # data: the decoded JSON message
>>> log.metadata["vinjector"]        # {name: {key: value}}
>>> log.attachments                  # [(name, media_type, bytes)]
"""

from __future__ import annotations

import io
import json
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import MAGIC_SIZE, breakup_chunk, read_magic

from vinjector.errors import UsageError

#: The largest chunk (uncompressed) read: vinjector writes 256 KiB chunks; a chunk claiming
#: more than this is damaged or hostile (decompressing it would take that much memory).
MAX_CHUNK_BYTES = 64 * 1024 * 1024
#: The longest record a cut-short file may end inside: a chunk of ``MAX_CHUNK_BYTES`` and
#: its header. A record claiming more, past the end of the file, was not left by a writer
#: that was killed: the length itself is damaged.
MAX_RECORD_BYTES = MAX_CHUNK_BYTES + 1024 * 1024


class LogRecordError(UsageError):
    """A record of a log is not what its topic says it is (wrong type, missing field,
    not JSON): the file is damaged or was not written by vinjector."""


def bad_record(path: str, m: "LogMessage", what: str) -> LogRecordError:
    """The error for message ``m`` of ``path`` that is not a valid record: names the topic,
    the log time and what is wrong."""
    return LogRecordError(f"{path}: the {m.topic} message at log time {m.log_time_ns} ns is "
                          f"not a valid record: {what}")


def require_dict(path: str, m: "LogMessage") -> dict:
    """``m.data`` if it is a JSON object, else ``LogRecordError``."""
    if not isinstance(m.data, dict):
        text = json.dumps(m.data) if not isinstance(m.data, bytes) else repr(m.data[:40])
        raise bad_record(path, m, f"expected a JSON object, got {text[:60]}")
    return m.data


class LogMessage(NamedTuple):
    topic: str
    log_time_ns: int
    data: Any  # decoded JSON (or the raw bytes when decode=False)
    sequence: int
    publish_time_ns: int


@dataclass
class LogAttachment:
    name: str
    media_type: str
    data: bytes
    log_time_ns: int


@dataclass
class _Scan:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    attachments: list[LogAttachment] = field(default_factory=list)
    header: Header | None = None
    footer: Footer | None = None
    data_end: bool = False
    truncated_at: int | None = None  # byte offset where the readable data ends
    error: str | None = None         # why it ends there (None: at a record boundary)
    size: int = 0                    # of the file


class LogFile:
    """A vinjector (or any JSON-encoded) MCAP file.

    :param validate_crcs: check chunk CRCs (a chunk failing it ends a truncated file's
        scan; in a complete file it raises).
    """

    def __init__(self, path: str | os.PathLike, *, validate_crcs: bool = True) -> None:
        self.path = os.fspath(path)
        self.validate_crcs = validate_crcs
        self._scan: _Scan | None = None
        self._summary = None
        self._summary_read = False

    # ------------------------------------------------------------------ structure

    def _summary_or_none(self):
        if not self._summary_read:
            self._summary_read = True
            from mcap.reader import SeekingReader

            try:
                with open(self.path, "rb") as f:
                    summary = SeekingReader(f).get_summary()
                if summary is not None and summary.chunk_indexes:
                    self._summary = summary
            except Exception:  # noqa: BLE001 - any unreadable summary: the linear scan
                # reads the file instead and names what is wrong with it.
                self._summary = None
            if self._summary is not None:
                big = max(ci.uncompressed_size for ci in self._summary.chunk_indexes)
                if big > MAX_CHUNK_BYTES:
                    raise UsageError(f"{self.path}: a chunk of {big} bytes (uncompressed) is "
                                     f"larger than the {MAX_CHUNK_BYTES} bytes read; the file "
                                     "is damaged or not a vinjector log")
        return self._summary

    @property
    def complete(self) -> bool:
        """True when the file has a summary with chunk indexes (cleanly closed)."""
        return self._summary_or_none() is not None

    def scan(self) -> _Scan:
        """One linear pass over the non-message records (schemas, channels, metadata...)."""
        if self._scan is None:
            scan = _Scan()
            for _ in self._linear(scan, want_messages=False):
                pass
            self._scan = scan
        return self._scan

    @property
    def truncated(self) -> bool:
        """True when the file ends before its footer (the writer did not finish)."""
        return self.scan().footer is None

    @property
    def damage(self) -> str | None:
        """Where the readable part of a file without its footer ends, and why, in one line
        (None: the file is complete, or was read to its footer)."""
        if self._summary_or_none() is not None:
            return None
        scan = self.scan()
        if scan.truncated_at is None:
            return None
        unread = scan.size - scan.truncated_at
        what = scan.error or "the writer did not finish (no footer)"
        return (f"{self.path} is cut short: read up to byte {scan.truncated_at} of "
                f"{scan.size}; {what}" + (f"; the {unread} bytes from there are not read"
                                          if unread else ""))

    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (a later record of the same name wins)."""
        return {name: data for name, data in self.scan().metadata}

    @property
    def metadata_records(self) -> list[tuple[str, dict[str, str]]]:
        return list(self.scan().metadata)

    @property
    def attachments(self) -> list[LogAttachment]:
        return list(self.scan().attachments)

    @property
    def library(self) -> str | None:
        header = self.scan().header
        return header.library if header else None

    def topics(self) -> dict[str, int]:
        """Topic -> message count."""
        counts: dict[str, int] = {}
        summary = self._summary_or_none()
        if summary is not None and summary.statistics is not None:
            for cid, n in summary.statistics.channel_message_counts.items():
                counts[summary.channels[cid].topic] = counts.get(summary.channels[cid].topic, 0) + n
            return counts
        for m in self.messages(decode=False):
            counts[m.topic] = counts.get(m.topic, 0) + 1
        return counts

    def message_count(self) -> int:
        summary = self._summary_or_none()
        if summary is not None and summary.statistics is not None:
            return summary.statistics.message_count
        return sum(self.topics().values())

    def schema_for(self, topic: str) -> dict[str, Any] | None:
        scan = self.scan()
        for ch in scan.channels.values():
            if ch.topic == topic:
                sch = scan.schemas.get(ch.schema_id)
                return json.loads(sch.data) if sch and sch.encoding == "jsonschema" else None
        return None

    # ------------------------------------------------------------------ messages

    def messages(
        self,
        topics: Iterable[str] | str | None = None,
        *,
        decode: bool = True,
        topic_filter: Callable[[str], bool] | None = None,
        progress: Callable[[int], None] | None = None,
    ) -> Iterator[LogMessage]:
        """Messages in log-time order (complete file) or file order (truncated file).

        :param topics: only these topics (exact names).
        :param topic_filter: only topics for which this returns True.
        :param progress: called with the number of bytes read so far.
        """
        if isinstance(topics, str):
            topics = [topics]
        wanted = set(topics) if topics is not None else None

        def keep(topic: str) -> bool:
            if wanted is not None and topic not in wanted:
                return False
            return topic_filter is None or topic_filter(topic)

        summary = self._summary_or_none()
        if summary is not None:
            yield from self._indexed(summary, keep, decode, progress)
            return
        scan = _Scan()
        for m in self._linear(scan, want_messages=True, keep=keep, progress=progress):
            yield self._decoded(m) if decode else m
        if self._scan is None:
            self._scan = scan

    def _indexed(self, summary, keep, decode, progress) -> Iterator[LogMessage]:
        from mcap.reader import SeekingReader

        channel_topics = {cid: ch.topic for cid, ch in summary.channels.items()}
        wanted = [t for t in set(channel_topics.values()) if keep(t)]
        if not wanted:
            return
        with open(self.path, "rb") as f:
            reader = SeekingReader(f, validate_crcs=self.validate_crcs)
            reader._summary = summary  # noqa: SLF001 - reuse the summary already read
            last_report = 0
            messages = reader.iter_messages(topics=wanted, log_time_order=True)
            while True:
                try:
                    _schema, channel, msg = next(messages)
                except StopIteration:
                    return
                except (McapError, struct.error, EOFError, ValueError, KeyError) as exc:
                    # The summary promised records the file does not hold (a chunk that
                    # fails its CRC, an index past the end): the file is damaged.
                    raise UsageError(f"{self.path}: damaged MCAP file: "
                                     f"{type(exc).__name__}: {exc}") from None
                m = LogMessage(channel.topic, msg.log_time, msg.data, msg.sequence, msg.publish_time)
                if progress is not None:
                    pos = f.tell()
                    if pos != last_report:
                        progress(pos)
                        last_report = pos
                yield self._decoded(m) if decode else m

    def _linear(
        self,
        scan: _Scan,
        *,
        want_messages: bool,
        keep: Callable[[str], bool] = lambda t: True,
        progress: Callable[[int], None] | None = None,
    ) -> Iterator[LogMessage]:
        """Walk the records; stop at the first incomplete or corrupt one (``scan`` says
        where and why), or refuse a record length no writer leaves."""
        size = os.path.getsize(self.path)
        scan.size = size
        with open(self.path, "rb") as f:
            stream = ReadDataStream(f)
            if size < MAGIC_SIZE:
                raise UsageError(f"{self.path} is not an MCAP file: {size} bytes, shorter "
                                 f"than the {MAGIC_SIZE}-byte MCAP magic")
            try:
                read_magic(stream)
            except McapError as exc:
                raise UsageError(f"{self.path} is not an MCAP file: {exc}") from None
            pos = MAGIC_SIZE
            while True:
                head = f.read(9)
                if len(head) < 9:
                    if scan.footer is None:
                        scan.truncated_at = pos
                        if head:
                            scan.error = (f"the file ends inside the header of a record at "
                                          f"byte {pos}")
                    return
                opcode = head[0]
                length = int.from_bytes(head[1:], "little")
                kind = _record_kind(opcode)
                left = size - pos - 9
                if length > left:
                    if length > MAX_RECORD_BYTES:
                        raise UsageError(
                            f"{self.path}: damaged MCAP file: the {kind} record at byte {pos} "
                            f"claims {length} bytes, more than the {MAX_RECORD_BYTES} a "
                            f"record may have (and the {left} left in the file)")
                    scan.truncated_at = pos
                    scan.error = (f"the file ends inside the {kind} record at byte {pos} "
                                  f"({length} bytes, {left} of them in the file)")
                    return
                body = f.read(length)
                if len(body) < length:    # the file shrank while being read
                    scan.truncated_at = pos
                    scan.error = f"the file ends inside the {kind} record at byte {pos}"
                    return
                try:
                    records = self._records(opcode, body, length)
                except _Refused as exc:
                    raise UsageError(f"{self.path}: damaged MCAP file: the {kind} record at "
                                     f"byte {pos}: {exc}") from None
                except Exception as exc:  # noqa: BLE001 - a damaged tail ends the scan
                    scan.truncated_at = pos
                    scan.error = (f"the {kind} record at byte {pos} cannot be read "
                                  f"({type(exc).__name__}: {' '.join(str(exc).split())[:120]})")
                    return
                pos += 9 + length
                for record in records:
                    if isinstance(record, Message):
                        if not want_messages:
                            continue
                        ch = scan.channels.get(record.channel_id)
                        if ch is None or not keep(ch.topic):
                            continue
                        yield LogMessage(
                            ch.topic, record.log_time, record.data, record.sequence, record.publish_time
                        )
                    elif isinstance(record, Schema):
                        scan.schemas[record.id] = record
                    elif isinstance(record, Channel):
                        scan.channels[record.id] = record
                    elif isinstance(record, Metadata):
                        scan.metadata.append((record.name, dict(record.metadata)))
                    elif isinstance(record, Attachment):
                        scan.attachments.append(
                            LogAttachment(record.name, record.media_type, bytes(record.data), record.log_time)
                        )
                    elif isinstance(record, Header):
                        scan.header = record
                    elif isinstance(record, DataEnd):
                        scan.data_end = True
                    elif isinstance(record, Footer):
                        scan.footer = record
                        return
                if progress is not None:
                    progress(pos)

    def _records(self, opcode: int, body: bytes, length: int) -> list:
        stream = ReadDataStream(io.BytesIO(body))
        if opcode == Opcode.CHUNK:
            chunk = Chunk.read(stream)
            if chunk.uncompressed_size > MAX_CHUNK_BYTES:
                raise _Refused(f"a chunk of {chunk.uncompressed_size} bytes (uncompressed), "
                               f"more than the {MAX_CHUNK_BYTES} bytes read")
            return breakup_chunk(chunk, validate_crc=self.validate_crcs)
        if opcode == Opcode.MESSAGE:
            return [Message.read(stream, length)]
        readers = {
            Opcode.SCHEMA: Schema.read,
            Opcode.CHANNEL: Channel.read,
            Opcode.METADATA: Metadata.read,
            Opcode.ATTACHMENT: Attachment.read,
            Opcode.HEADER: Header.read,
            Opcode.DATA_END: DataEnd.read,
            Opcode.FOOTER: Footer.read,
        }
        read = readers.get(opcode)
        return [read(stream)] if read else []


    def _decoded(self, m: LogMessage) -> LogMessage:
        try:
            return m._replace(data=json.loads(m.data))
        except (ValueError, RecursionError) as exc:  # not JSON, or nested past the parser
            raise bad_record(self.path, m, f"not JSON ({type(exc).__name__}: "
                             f"{str(exc)[:80]})") from None


class _Refused(ValueError):
    """A record whose own fields ask for more than is read (not a crash's leftover)."""


def _record_kind(opcode: int) -> str:
    try:
        return Opcode(opcode).name.title().replace("_", "")   # e.g. Chunk, MessageIndex
    except ValueError:
        return f"opcode {opcode:#04x}"


def read_messages(path: str | os.PathLike, topics: Iterable[str] | str | None = None) -> list[LogMessage]:
    """All (decoded) messages of ``path``, optionally only of ``topics``."""
    return list(LogFile(path).messages(topics))
