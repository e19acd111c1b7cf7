"""Validation of MCAP files: a small JSON-schema checker and an independent file check.

``validate_instance`` covers the subset of JSON Schema that vinjector's schemas use
(``type``, ``properties``, ``required``, ``additionalProperties``, ``items``, ``enum``,
``minimum``, ``maximum``); an unknown keyword is an error, so the subset cannot silently
grow past what is checked.

``check_file`` reads a file with the ``mcap`` library's own readers (CRC validation on)
and reports: summary present, every message indexed, every message valid JSON matching its
channel's schema, every schema one that Foxglove can parse (``foxglove_schema_errors``).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any

_KNOWN = {
    "type",
    "properties",
    "required",
    "additionalProperties",
    "items",
    "enum",
    "minimum",
    "maximum",
    "title",
    "description",
    "$schema",
    "$id",
}


def _is_type(value: Any, name: str) -> bool:
    if name == "object":
        return isinstance(value, dict)
    if name == "array":
        return isinstance(value, list)
    if name == "string":
        return isinstance(value, str)
    if name == "boolean":
        return isinstance(value, bool)
    if name == "null":
        return value is None
    if name == "integer":
        return isinstance(value, int) and not isinstance(value, bool) or (
            isinstance(value, float) and value.is_integer()
        )
    if name == "number":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    raise ValueError(f"unknown JSON schema type {name!r}")


def validate_instance(value: Any, schema: dict[str, Any], path: str = "$") -> list[str]:
    """Errors of ``value`` against ``schema`` (empty when valid)."""
    unknown = set(schema) - _KNOWN
    if unknown:
        return [f"{path}: schema uses unsupported keywords {sorted(unknown)}"]
    errors: list[str] = []
    types = schema.get("type")
    if types is not None:
        names = [types] if isinstance(types, str) else list(types)
        if not any(_is_type(value, t) for t in names):
            return [f"{path}: expected {'/'.join(names)}, got {type(value).__name__}"]
    if "enum" in schema and value not in schema["enum"]:
        errors.append(f"{path}: {value!r} not one of {schema['enum']}")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if "minimum" in schema and value < schema["minimum"]:
            errors.append(f"{path}: {value} < minimum {schema['minimum']}")
        if "maximum" in schema and value > schema["maximum"]:
            errors.append(f"{path}: {value} > maximum {schema['maximum']}")
    if isinstance(value, dict):
        props = schema.get("properties", {})
        for key in schema.get("required", []):
            if key not in value:
                errors.append(f"{path}: missing required {key!r}")
        extra = schema.get("additionalProperties", True)
        for key, item in value.items():
            if key in props:
                errors.extend(validate_instance(item, props[key], f"{path}.{key}"))
            elif extra is False:
                errors.append(f"{path}: unexpected property {key!r}")
            elif isinstance(extra, dict):
                errors.extend(validate_instance(item, extra, f"{path}.{key}"))
    if isinstance(value, list) and "items" in schema:
        item_schema = schema["items"]
        for i, item in enumerate(value):
            errors.extend(validate_instance(item, item_schema, f"{path}[{i}]"))
            if len(errors) > 20:
                break
    return errors


_FOXGLOVE_SCALARS = {"boolean", "string", "number", "integer"}


def foxglove_schema_errors(schema: Any, path: str = "$") -> list[str]:
    """What keeps Foxglove from reading a channel's JSON schema.

    Mirrors ``parseJsonSchema`` of Foxglove's mcap-support (as in Lichtblick's
    ``packages/mcap-support/src/parseJsonSchema.ts``): the root and every nested object must
    be ``"type": "object"`` with ``"properties"``; each property has a single type of boolean,
    string (no contentEncoding but base64), number, integer, object or array; array items
    a single type of boolean, string, number, integer or object. Anything else -- a type
    list like ``["number", "null"]``, ``"null"``, an object without properties -- throws
    there and the topic cannot be shown.
    """
    if not isinstance(schema, dict) or schema.get("type") != "object":
        return [f"{path}: must be \"type\": \"object\", got {schema.get('type') if isinstance(schema, dict) else schema!r}"]
    props = schema.get("properties")
    if not isinstance(props, dict):
        return [f"{path}: an object schema needs \"properties\""]
    errors: list[str] = []
    for name, sub in props.items():
        where = f"{path}.{name}"
        t = sub.get("type") if isinstance(sub, dict) else None
        if not isinstance(t, str):
            errors.append(f"{where}: unsupported field type {t!r} (one type name needed)")
        elif t in _FOXGLOVE_SCALARS:
            if t == "string" and sub.get("contentEncoding") not in (None, "base64"):
                errors.append(f"{where}: contentEncoding {sub.get('contentEncoding')!r}")
        elif t == "object":
            errors.extend(foxglove_schema_errors(sub, where))
        elif t == "array":
            items = sub.get("items")
            it = items.get("type") if isinstance(items, dict) else None
            if not isinstance(it, str):
                errors.append(f"{where}[]: unsupported array item type {it!r}")
            elif it == "object":
                errors.extend(foxglove_schema_errors(items, where + "[]"))
            elif it not in _FOXGLOVE_SCALARS:
                errors.append(f"{where}[]: unsupported array item type {it!r}")
            elif it == "string" and items.get("contentEncoding") is not None:
                errors.append(f"{where}[]: contentEncoding on array items")
        else:
            errors.append(f"{where}: unsupported field type {t!r}")
    return errors


@dataclass
class FileCheck:
    path: str
    summary_present: bool = False
    messages_linear: int = 0
    messages_indexed: int = 0
    messages_in_statistics: int | None = None
    schema_errors: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return (
            self.summary_present
            and not self.errors
            and not self.schema_errors
            and self.messages_linear == self.messages_indexed
            and self.messages_in_statistics in (None, self.messages_linear)
        )

    def describe(self) -> str:
        lines = [
            f"{self.path}: {'OK' if self.ok else 'FAILED'}",
            f"  summary present: {self.summary_present}",
            f"  messages: {self.messages_linear} in data section, {self.messages_indexed} "
            f"through indexes, {self.messages_in_statistics} in statistics",
        ]
        lines += [f"  error: {e}" for e in self.errors[:20]]
        lines += [f"  schema: {e}" for e in self.schema_errors[:20]]
        return "\n".join(lines)


def check_file(path: str | os.PathLike, *, max_schema_errors: int = 50) -> FileCheck:
    """Check a file with the ``mcap`` library's readers, CRC validation on."""
    from mcap.reader import NonSeekingReader, SeekingReader
    from mcap.stream_reader import StreamReader
    from mcap.records import Channel, Message, Schema

    result = FileCheck(str(path))
    schemas: dict[int, dict[str, Any]] = {}
    channels: dict[int, Channel] = {}
    linear_keys = []
    try:
        with open(path, "rb") as f:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Schema):
                    if record.encoding == "jsonschema":
                        schemas[record.id] = json.loads(record.data)
                        for err in foxglove_schema_errors(schemas[record.id]):
                            result.schema_errors.append(f"schema {record.name} (Foxglove): {err}")
                    else:
                        result.errors.append(
                            f"schema {record.id} ({record.name}) encoding {record.encoding!r}"
                        )
                elif isinstance(record, Channel):
                    channels[record.id] = record
                    if record.message_encoding != "json":
                        result.errors.append(f"channel {record.topic}: encoding not json")
                elif isinstance(record, Message):
                    result.messages_linear += 1
                    linear_keys.append((record.channel_id, record.log_time, record.sequence))
                    channel = channels.get(record.channel_id)
                    if channel is None:
                        result.errors.append(f"message on unknown channel {record.channel_id}")
                        continue
                    if len(result.schema_errors) >= max_schema_errors:
                        continue
                    try:
                        value = json.loads(record.data)
                    except ValueError as exc:
                        result.schema_errors.append(f"{channel.topic}: invalid JSON: {exc}")
                        continue
                    schema = schemas.get(channel.schema_id)
                    if schema is None:
                        result.schema_errors.append(f"{channel.topic}: no schema")
                        continue
                    for err in validate_instance(value, schema):
                        result.schema_errors.append(f"{channel.topic} @{record.log_time}: {err}")
    except Exception as exc:  # noqa: BLE001 - a check reports, never raises
        result.errors.append(f"linear read failed: {type(exc).__name__}: {exc}")

    try:
        with open(path, "rb") as f:
            reader = SeekingReader(f, validate_crcs=True)
            summary = reader.get_summary()
            result.summary_present = summary is not None and bool(summary.chunk_indexes)
            if summary is not None and summary.statistics is not None:
                result.messages_in_statistics = summary.statistics.message_count
            if result.summary_present:
                indexed = _indexed_messages(f, summary, result.errors)
                result.messages_indexed = len(indexed)
                if sorted(indexed) != sorted(linear_keys):
                    result.errors.append("indexed messages differ from the data section")
    except Exception as exc:  # noqa: BLE001
        result.errors.append(f"indexed read failed: {type(exc).__name__}: {exc}")

    try:  # the data-section CRC is only checked by a full non-seeking pass
        with open(path, "rb") as f:
            for _ in NonSeekingReader(f, validate_crcs=True).iter_messages():
                pass
    except Exception as exc:  # noqa: BLE001
        result.errors.append(f"non-seeking CRC pass failed: {type(exc).__name__}: {exc}")
    return result


def _indexed_messages(f, summary, errors: list[str]) -> list[tuple[int, int, int]]:
    """Every message reached through chunk indexes -> message index records.

    Each message-index entry must point at a message record in its chunk with that channel
    and log time, and every message in a chunk must be pointed at.
    """
    import io

    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    from mcap.records import Chunk, Message, MessageIndex
    from mcap.stream_reader import get_chunk_data_stream

    found: list[tuple[int, int, int]] = []
    def record_at(offset: int, opcode: int, record_class: Any) -> Any:
        """The record at ``offset`` of the file if it has ``opcode``, else None."""
        f.seek(offset)
        stream = ReadDataStream(f)
        if stream.read1() != opcode:
            return None
        stream.read8()
        return record_class.read(stream)

    for ci in summary.chunk_indexes:
        chunk = record_at(ci.chunk_start_offset, Opcode.CHUNK, Chunk)
        if chunk is None:
            errors.append(f"chunk index -> offset {ci.chunk_start_offset} is not a chunk")
            continue
        data_stream, _ = get_chunk_data_stream(chunk, validate_crc=True)
        raw = data_stream.read(chunk.uncompressed_size) if chunk.uncompressed_size else b""
        messages: dict[int, Message] = {}
        pos = 0
        while pos < len(raw):
            opcode = raw[pos]
            length = int.from_bytes(raw[pos + 1 : pos + 9], "little")
            if opcode == Opcode.MESSAGE:
                body = ReadDataStream(io.BytesIO(raw[pos + 9 : pos + 9 + length]))
                messages[pos] = Message.read(body, length)
            pos += 9 + length
        pointed: set[int] = set()
        for channel_id, offset in ci.message_index_offsets.items():
            index = record_at(offset, Opcode.MESSAGE_INDEX, MessageIndex)
            if index is None:
                errors.append(f"message index for channel {channel_id} missing at {offset}")
                continue
            for log_time, msg_offset in index.records:
                m = messages.get(msg_offset)
                if m is None or m.channel_id != channel_id or m.log_time != log_time:
                    errors.append(f"message index entry ({channel_id}, {log_time}) is wrong")
                    continue
                pointed.add(msg_offset)
                found.append((m.channel_id, m.log_time, m.sequence))
        unindexed = set(messages) - pointed
        if unindexed:
            errors.append(
                f"{len(unindexed)} messages in chunk at {ci.chunk_start_offset} not indexed"
            )
    return found
