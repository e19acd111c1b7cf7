"""The pipe protocol between the recorder, the writer process and the trace stage: each
message a ``<u32 length>`` then a pickle."""

from __future__ import annotations

import pickle
import struct
from typing import Any, BinaryIO

_HEADER = struct.Struct("<I")


def read_frame(stream: BinaryIO) -> Any | None:
    head = _read_exact(stream, 4)
    if head is None:
        return None
    (length,) = _HEADER.unpack(head)
    body = _read_exact(stream, length)
    if body is None:
        return None
    return pickle.loads(body)


def _read_exact(stream: BinaryIO, n: int) -> bytes | None:
    chunks = []
    while n:
        data = stream.read(n)
        if not data:
            return None
        chunks.append(data)
        n -= len(data)
    return b"".join(chunks)


def frame_bytes(obj: Any) -> bytes:
    body = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    return _HEADER.pack(len(body)) + body
