"""ROS1 bag (format 2.0) records, read with every length checked against its buffer.

A record is ``u32 header_len, header, u32 data_len, data``; the header is a list of
``u32 len, name=value`` fields. :func:`read_record` never reads past the buffer it is given and
never allocates more than the record holds: a damaged record is a :class:`DamageError` carrying its
offset and why, which the backend turns into a :class:`~replay.errors.RecordingError` (strict) or
a salvage entry. Field values are checked for their size before they are unpacked.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

__all__ = [
    "IDX_DTYPE",
    "OP_BAGHEADER",
    "OP_CHUNK",
    "OP_CHUNK_INFO",
    "OP_CONNECTION",
    "OP_IDXDATA",
    "OP_MSGDATA",
    "ROS1_MAGIC",
    "DamageError",
    "Record",
    "normalize_ros1_type",
    "read_fields",
    "read_record",
]

ROS1_MAGIC = b"#ROSBAG V2.0\n"
OP_MSGDATA, OP_BAGHEADER, OP_IDXDATA, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION = 2, 3, 4, 5, 6, 7
IDX_DTYPE = np.dtype([("sec", "<u4"), ("nsec", "<u4"), ("offset", "<u4")])
"""One entry of an index data record: the message's time and its offset in the chunk."""

_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_TIME = struct.Struct("<II")


def normalize_ros1_type(name: str) -> str:
    """``sensor_msgs/LaserScan`` → ``sensor_msgs/msg/LaserScan`` (rosbags' convention)."""
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


class DamageError(Exception):
    """A record that cannot be read: its offset in the buffer and the reason (internal).

    ``skip_to`` is where the next record starts when the damaged one's lengths could still be
    read (its fields are what is damaged), else ``None``.
    """

    def __init__(self, offset: int, reason: str, *, skip_to: int | None = None) -> None:
        super().__init__(offset, reason)
        self.offset = offset
        self.reason = reason
        self.skip_to = skip_to


def read_fields(buf: bytes | memoryview, pos: int, stop: int, at: int) -> dict[str, bytes]:
    """The ``name=value`` fields in ``buf[pos:stop]``; ``at`` is the record's offset."""
    out: dict[str, bytes] = {}
    unpack = _U32.unpack_from
    while pos < stop:
        if pos + 4 > stop:
            raise DamageError(at, "a header field is cut off")
        (n,) = unpack(buf, pos)
        end = pos + 4 + n
        if end > stop:
            raise DamageError(at, f"a header field of {n} bytes runs past its header")
        item = bytes(buf[pos + 4 : end])
        key, sep, value = item.partition(b"=")
        if not sep:
            raise DamageError(at, "a header field without '='")
        if not key.isascii():
            raise DamageError(at, "a header field name that is not ASCII")
        out[key.decode("ascii")] = value
        pos = end
    return out


@dataclass(slots=True)
class Record:
    """One record: where it starts, its op code, header fields and data range.

    ``end`` is where the data ends as the record declares it; it may lie past the buffer when
    the record is cut (the caller decides whether a cut record is usable).
    """

    start: int
    op: int
    fields: dict[str, bytes]
    data: int
    end: int

    def damage(self, reason: str) -> DamageError:
        """A :class:`DamageError` of this record, which the reader can step over."""
        return DamageError(self.start, reason, skip_to=self.end)

    def _value(self, name: str, size: int) -> bytes:
        value = self.fields.get(name)
        if value is None:
            raise self.damage(f"a record (op {self.op}) without its {name!r} field")
        if len(value) != size:
            raise self.damage(f"field {name!r} has {len(value)} bytes, not {size}")
        return value

    def u32(self, name: str) -> int:
        value: int = _U32.unpack(self._value(name, 4))[0]
        return value

    def u64(self, name: str) -> int:
        value: int = _U64.unpack(self._value(name, 8))[0]
        return value

    def time(self, name: str) -> int:
        """A ROS time field in nanoseconds."""
        sec, nsec = _TIME.unpack(self._value(name, 8))
        return int(sec) * 1_000_000_000 + int(nsec)

    def text(self, name: str) -> str:
        value = self.fields.get(name)
        if value is None:
            raise self.damage(f"a record (op {self.op}) without its {name!r} field")
        try:
            return value.decode()
        except UnicodeDecodeError:
            raise self.damage(f"field {name!r} is not UTF-8 text") from None


def read_record(buf: bytes | memoryview, pos: int, end: int, *, expect: int | None = None
                ) -> Record:
    """The record at ``buf[pos]``, its header within ``buf[pos:end]`` (the data may run past
    ``end``: see :attr:`Record.end`). Raises :class:`DamageError` for an unreadable header.

    ``expect``: the op the index says the record has; it is taken when the record's own
    ``op`` field is missing or damaged but its other fields read."""
    if pos + 4 > end:
        raise DamageError(pos, "a record is cut off before its header")
    (hlen,) = _U32.unpack_from(buf, pos)
    hend = pos + 4 + hlen
    if hend + 4 > end:
        raise DamageError(pos, f"a record header of {hlen} bytes runs past the end")
    (dlen,) = _U32.unpack_from(buf, hend)
    end_of_record = hend + 4 + dlen
    try:
        fields = read_fields(buf, pos + 4, hend, pos)
    except DamageError as err:
        raise DamageError(pos, err.reason, skip_to=end_of_record) from None
    op = fields.get("op")
    if expect is not None and (op is None or len(op) != 1 or op[0] != expect):
        op = bytes([expect])
    if op is None or len(op) != 1:
        raise DamageError(pos, "a record without a one-byte 'op' field", skip_to=end_of_record)
    return Record(pos, op[0], fields, hend + 4, end_of_record)
