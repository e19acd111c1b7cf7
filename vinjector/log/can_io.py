"""python-can log format plugin: ``.mcap``.

Registered through python-can's ``can.io.message_writer`` / ``can.io.message_reader``
entry points (see pyproject.toml), so with vinjector installed and no vinjector code::

    can.Logger("x.mcap")        # -> McapWriter
    can.LogReader("x.mcap")     # -> McapReader
    python -m can.logger -i virtual -c 0 -f x.mcap
    python -m can.player x.mcap

Frames are JSON messages (schema ``vinjector.CanFrame``: id, extended, FD, BRS, ESI, remote,
error, DLC, data bytes, channel, bus timestamp) on ``/can/rx`` (``is_rx`` true) and
``/can/tx``, chunked and zstd-compressed; log time = the frame's timestamp in integer
nanoseconds. The files open in Foxglove, and ``McapReader`` reads vinjector's device logs
(all frames, both directions) as well as its own files -- also when cut short.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from typing import Any, BinaryIO, Iterable, Union

import can
from can.io.generic import BinaryIOMessageReader, BinaryIOMessageWriter
from can.typechecking import StringPathLike

from vinjector.log import schema as S
from vinjector.log.reader import LogFile
from vinjector.log.sink import McapSink, copy_log


class McapWriter(BinaryIOMessageWriter):
    """Write CAN frames to an MCAP file.

    :param file: a path or a binary file object open for writing.
    :param append: keep the frames (and other messages) of an existing file; MCAP has its
        index at the end, so the file is rewritten with the old records first.
    :param chunk_size: uncompressed bytes per chunk.
    :param flush_interval_s: the chunk in progress is written out when a frame arrives
        this long after the last flush (crash safety).
    :param compression: ``"zstd"`` (default), ``"lz4"`` or ``""``.
    """

    def __init__(
        self,
        file: Union[StringPathLike, BinaryIO],
        append: bool = False,
        chunk_size: int = 256 * 1024,
        flush_interval_s: float = 0.5,
        compression: str = "zstd",
        **kwargs: Any,
    ) -> None:
        previous = None
        if append and isinstance(file, (str, os.PathLike)) and os.path.exists(file) and os.path.getsize(file) > 0:
            fd, previous = tempfile.mkstemp(suffix=".mcap", dir=os.path.dirname(os.path.abspath(file)))
            os.close(fd)
            shutil.copyfile(file, previous)
        super().__init__(file, mode="wb")
        self._sink = McapSink(self.file, chunk_size=chunk_size, compression=compression)
        self._sink.add_metadata(
            S.METADATA_RUN,
            {
                "writer": "vinjector.log.can_io.McapWriter",
                "python_can_version": can.__version__,
                "start_time_ns": str(time.time_ns()),
            },
        )
        self.flush_interval_s = float(flush_interval_s)
        self._last_flush = time.monotonic()
        self._stopped = False
        if previous is not None:
            try:
                copy_log(previous, self._sink, skip_metadata={S.METADATA_RUN})
            finally:
                os.unlink(previous)

    def on_message_received(self, msg: can.Message) -> None:
        t = max(0, int(round(msg.timestamp * 1e9)))
        self._sink.handle(("frame", t, "rx" if msg.is_rx else "tx", S.frame_dict(msg)))
        now = time.monotonic()
        if now - self._last_flush >= self.flush_interval_s:
            self._sink.flush()
            self._last_flush = now

    def file_size(self) -> int:
        return self._sink.bytes_out

    def stop(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        try:
            self._sink.finish()
        finally:
            super().stop()


class McapReader(BinaryIOMessageReader):
    """Read CAN frames from an MCAP file (complete or cut short).

    Yields every message of a channel whose schema is ``vinjector.CanFrame`` (or only of
    ``topics``), as ``can.Message`` in log-time order.
    """

    def __init__(
        self,
        file: Union[StringPathLike, BinaryIO],
        topics: Iterable[str] | None = None,
        **kwargs: Any,
    ) -> None:
        self._topics = list(topics) if topics is not None else None
        if isinstance(file, (str, os.PathLike)):
            self._path: str | None = os.fspath(file)
            super().__init__(file, mode="rb")
        else:
            name = getattr(file, "name", None)
            self._path = name if isinstance(name, str) and os.path.exists(name) else None
            self.file = file

    def __iter__(self) -> Iterator[can.Message]:
        if self._path is not None:
            log = LogFile(self._path)
            scan = log.scan()
            frame_topics = {
                ch.topic
                for ch in scan.channels.values()
                if _is_frame_schema(scan.schemas.get(ch.schema_id))
            }
            wanted = frame_topics if self._topics is None else set(self._topics)
            for m in log.messages(wanted):
                yield S.frame_message(m.data)
            return
        from mcap.reader import make_reader

        reader = make_reader(self.file)
        for schema, channel, message in reader.iter_messages(topics=self._topics):
            if self._topics is None and not _is_frame_schema(schema):
                continue
            yield S.frame_message(json.loads(message.data))


def _is_frame_schema(schema: Any) -> bool:
    return schema is not None and schema.name == S.FRAME_SCHEMA["title"]
