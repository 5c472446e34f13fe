"""MCAP records, read with every length checked against the record that holds it.

A record is ``u8 opcode, u64 length, content``. Every parser here takes the record's content
range and raises :class:`McapDamageError` (offset and reason) for a field that runs past it, a
string that is not UTF-8, or a count that the content cannot hold: nothing is read from a
neighbouring record and nothing is allocated beyond what the record holds.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

__all__ = [
    "MAGIC",
    "OP_ATTACHMENT",
    "OP_ATTACHMENT_INDEX",
    "OP_CHANNEL",
    "OP_CHUNK",
    "OP_CHUNK_INDEX",
    "OP_DATA_END",
    "OP_FOOTER",
    "OP_HEADER",
    "OP_MESSAGE",
    "OP_MESSAGE_INDEX",
    "OP_METADATA",
    "OP_METADATA_INDEX",
    "OP_SCHEMA",
    "OP_STATISTICS",
    "AttachmentIdx",
    "AttachmentRec",
    "ChannelRec",
    "ChunkHeader",
    "ChunkIdx",
    "McapDamageError",
    "MetadataIdx",
    "MetadataRec",
    "Schema",
    "Statistics",
    "parse_attachment",
    "parse_attachment_index",
    "parse_channel",
    "parse_chunk",
    "parse_chunk_index",
    "parse_metadata",
    "parse_metadata_index",
    "parse_schema",
    "parse_statistics",
    "records",
    "string",
]

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 7, 8, 9, 10
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_DATA_END = 11, 12, 13, 15

REC = struct.Struct("<BQ")
U16 = struct.Struct("<H")
U32 = struct.Struct("<I")
U64 = struct.Struct("<Q")
MSG = struct.Struct("<HIQQ")
REC_MSG = struct.Struct("<BQHIQQ")
CHUNK = struct.Struct("<QQQI")
FOOTER = struct.Struct("<QQI")
_CHUNK_INDEX = struct.Struct("<QQQQ")
_PAIR = struct.Struct("<HQ")
_STATS = struct.Struct("<QHIIIIQQ")
_TIMES = struct.Struct("<QQ")
_ATTACHMENT_INDEX = struct.Struct("<QQQQQ")


class McapDamageError(Exception):
    """A record or field that cannot be read: its byte offset and why (internal)."""

    def __init__(self, offset: int, reason: str = "truncated record") -> None:
        super().__init__(offset, reason)
        self.offset = offset
        self.reason = reason


def _fixed(st: struct.Struct, buf: memoryview | bytes, pos: int, end: int) -> tuple[int, ...]:
    if pos + st.size > end:
        raise McapDamageError(pos, "a field runs past its record")
    return st.unpack_from(buf, pos)


def string(buf: memoryview | bytes, pos: int, end: int) -> tuple[str, int]:
    """A ``u32`` length-prefixed UTF-8 string within ``buf[pos:end]``, and where it ends."""
    (n,) = _fixed(U32, buf, pos, end)
    stop = pos + 4 + n
    if stop > end:
        raise McapDamageError(pos, f"a string of {n} bytes runs past its record")
    try:
        return bytes(buf[pos + 4 : stop]).decode(), stop
    except UnicodeDecodeError:
        raise McapDamageError(pos, "a string that is not UTF-8") from None


def _blob(buf: memoryview | bytes, pos: int, end: int, width: struct.Struct) -> tuple[bytes, int]:
    (n,) = _fixed(width, buf, pos, end)
    stop = pos + width.size + n
    if stop > end:
        raise McapDamageError(pos, f"a byte array of {n} bytes runs past its record")
    return bytes(buf[pos + width.size : stop]), stop


@dataclass(slots=True)
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(slots=True)
class ChannelRec:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: Mapping[str, str] = field(default_factory=lambda: EMPTY_MAP)
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None


@dataclass(slots=True)
class ChunkIdx:
    start_ns: int
    end_ns: int
    offset: int
    length: int
    index_offsets: dict[int, int] = field(default_factory=dict)
    index_length: int = 0


@dataclass(frozen=True, slots=True)
class Statistics:
    """A statistics record: what the writer counted."""

    message_count: int
    schema_count: int
    channel_count: int
    attachment_count: int
    metadata_count: int
    chunk_count: int
    start_ns: int
    end_ns: int
    channel_counts: dict[int, int]


@dataclass(frozen=True, slots=True)
class AttachmentRec:
    log_ns: int
    create_ns: int
    name: str
    media_type: str
    data: bytes


@dataclass(frozen=True, slots=True)
class AttachmentIdx:
    offset: int
    length: int
    name: str


@dataclass(frozen=True, slots=True)
class MetadataRec:
    name: str
    metadata: Mapping[str, str]


@dataclass(frozen=True, slots=True)
class MetadataIdx:
    offset: int
    length: int
    name: str


@dataclass(frozen=True, slots=True)
class ChunkHeader:
    """A chunk record's fields; its compressed records are ``buf[data:stop]``."""

    start_ns: int
    end_ns: int
    size: int
    """Uncompressed size of the records."""
    crc: int
    compression: str
    data: int
    stop: int
    """Where the records' bytes end in the buffer."""
    declared_stop: int
    """Where the records end as the chunk declares it (past ``stop`` for a cut chunk)."""


def parse_schema(buf: memoryview | bytes, pos: int, end: int) -> Schema:
    (sid,) = _fixed(U16, buf, pos, end)
    name, pos = string(buf, pos + 2, end)
    enc, pos = string(buf, pos, end)
    data, _ = _blob(buf, pos, end, U32)
    return Schema(sid, name, enc, data)


EMPTY_MAP: Mapping[str, str] = MappingProxyType({})
"""The empty string map every record without metadata shares (a file may hold thousands)."""


def _string_map(buf: memoryview | bytes, pos: int, end: int) -> tuple[Mapping[str, str], int]:
    """A ``u32`` byte-length-prefixed map of string → string (read-only), and where it ends."""
    (nbytes,) = _fixed(U32, buf, pos, end)
    pos += 4
    stop = pos + nbytes
    if stop > end:
        raise McapDamageError(pos, f"a map of {nbytes} bytes does not fit its record")
    if not nbytes:
        return EMPTY_MAP, stop
    out = {}
    while pos < stop:
        key, pos = string(buf, pos, stop)
        value, pos = string(buf, pos, stop)
        out[key] = value
    return MappingProxyType(out), stop


def parse_channel(buf: memoryview | bytes, pos: int, end: int) -> ChannelRec:
    cid, sid = _fixed(struct.Struct("<HH"), buf, pos, end)
    topic, pos = string(buf, pos + 4, end)
    enc, pos = string(buf, pos, end)
    metadata, _ = _string_map(buf, pos, end)
    return ChannelRec(cid, sid, topic, enc, metadata)


def parse_attachment(buf: memoryview | bytes, pos: int, end: int) -> AttachmentRec:
    log_ns, create_ns = _fixed(_TIMES, buf, pos, end)
    name, pos = string(buf, pos + _TIMES.size, end)
    media_type, pos = string(buf, pos, end)
    data, _ = _blob(buf, pos, end, U64)
    return AttachmentRec(log_ns, create_ns, name, media_type, data)


def parse_attachment_index(buf: memoryview | bytes, pos: int, end: int) -> AttachmentIdx:
    offset, length, _log, _create, _size = _fixed(_ATTACHMENT_INDEX, buf, pos, end)
    name, _ = string(buf, pos + _ATTACHMENT_INDEX.size, end)
    return AttachmentIdx(offset, length, name)


def parse_metadata(buf: memoryview | bytes, pos: int, end: int) -> MetadataRec:
    name, pos = string(buf, pos, end)
    metadata, _ = _string_map(buf, pos, end)
    return MetadataRec(name, metadata)


def parse_metadata_index(buf: memoryview | bytes, pos: int, end: int) -> MetadataIdx:
    offset, length = _fixed(_TIMES, buf, pos, end)
    name, _ = string(buf, pos + _TIMES.size, end)
    return MetadataIdx(offset, length, name)


def _pairs(buf: memoryview | bytes, pos: int, end: int) -> tuple[dict[int, int], int]:
    """A ``u32`` byte-length-prefixed map of ``u16 → u64``, and where it ends."""
    (nbytes,) = _fixed(U32, buf, pos, end)
    pos += 4
    if pos + nbytes > end or nbytes % _PAIR.size:
        raise McapDamageError(pos, f"a map of {nbytes} bytes does not fit its record")
    out = {}
    for i in range(nbytes // _PAIR.size):
        key, value = _PAIR.unpack_from(buf, pos + _PAIR.size * i)
        out[key] = value
    return out, pos + nbytes


def parse_chunk_index(buf: memoryview | bytes, pos: int, end: int) -> ChunkIdx:
    start_ns, end_ns, offset, length = _fixed(_CHUNK_INDEX, buf, pos, end)
    offsets, pos = _pairs(buf, pos + _CHUNK_INDEX.size, end)
    (index_length,) = _fixed(U64, buf, pos, end)
    return ChunkIdx(start_ns, end_ns, offset, length, offsets, index_length)


def parse_statistics(buf: memoryview | bytes, pos: int, end: int) -> Statistics:
    if pos + _STATS.size > end:
        raise McapDamageError(pos, "a statistics record is too short")
    messages, schemas, channels, attachments, metadata, chunks, start_ns, end_ns = (
        _STATS.unpack_from(buf, pos))
    counts, _ = _pairs(buf, pos + _STATS.size, end)
    return Statistics(messages, schemas, channels, attachments, metadata, chunks, start_ns,
                      end_ns, counts)


def parse_chunk(buf: memoryview | bytes, pos: int, end: int) -> ChunkHeader:
    """The chunk record whose content starts at ``pos`` and whose bytes end at ``end`` (before
    its declared end when the file is cut inside it): only its fixed fields must fit."""
    start_ns, end_ns, size, crc = _fixed(CHUNK, buf, pos, end)
    compression, pos = string(buf, pos + CHUNK.size, end)
    (nbytes,) = _fixed(U64, buf, pos, end)
    pos += 8
    return ChunkHeader(start_ns, end_ns, size, crc, compression, pos, min(pos + nbytes, end),
                       pos + nbytes)


def records(buf: memoryview | bytes, start: int, end: int) -> Iterator[tuple[int, int, int]]:
    """(opcode, content start, content end) of each record in ``buf[start:end]``."""
    pos = start
    while pos < end:
        if pos + 9 > end:
            raise McapDamageError(pos, "a record header is cut off")
        op, length = REC.unpack_from(buf, pos)
        content = pos + 9
        stop = content + length
        if stop > end:
            raise McapDamageError(pos, f"a record (opcode {op}) of {length} bytes runs past "
                                       "its end")
        yield op, content, stop
        pos = stop
